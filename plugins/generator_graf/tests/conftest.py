"""Shared helpers of the GRAF plugin tests (small configs so the suite stays fast on a CPU)."""

from __future__ import annotations

import pytest
import torch

from navpose_graf.config import GrafConfig


@pytest.fixture(autouse=True)
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture
def tiny_config() -> GrafConfig:
    """A tiny field: 3 x 32 MLP, 8 samples, 8 x 8 images, z = 4 + 4."""
    return GrafConfig(netdepth=3, netwidth=32, skips=(1,), multires=3, multires_views=2, dim_shape=4, dim_appearance=4,
                      image_size=8, n_samples=8, chunk=32)


@pytest.fixture
def tiny_checkpoint(tmp_path, tiny_config):
    """A navpose-graf checkpoint of the tiny field (untrained, seed 0, with some density so images are not blank),
    in the layout navpose-graf-train writes (without the training state)."""
    from navpose_graf.checkpoint import FORMAT, VERSION, atomic_save
    from navpose_graf.nerf import ConditionalNeRF

    torch.manual_seed(0)
    net = ConditionalNeRF(tiny_config)
    with torch.no_grad():
        net.alpha_linear.bias.fill_(0.5)
        net.alpha_linear.weight.mul_(20.0)
    path = tmp_path / "tiny.pt"
    sd = net.state_dict()
    atomic_save({"format": FORMAT, "version": VERSION, "config": tiny_config.to_dict(), "generator": sd,
                 "generator_test": sd, "image_offset": [0.0, 0.0]}, path)
    return path
