"""VoxelGenerator: the Generator contract, state mapping, checkpoint errors, shipped checkpoints."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
import torch

from navpose_core.errors import CheckpointError, ConfigError, InvalidInputError
from navpose_core.state import NavState
from navpose_voxel.checkpoint import save_checkpoint, shipped_names
from navpose_voxel.config import VoxelConfig
from navpose_voxel.generator import VoxelGenerator
from navpose_voxel.mapping import chen_pose_to_rotation, state_to_original

TINY = VoxelConfig(latent_dim=4, volume_size=8, const_channels=8, volume_channels=(8, 8), proj_channels=16,
                   decoder_channels=(8, 8), encoder_channels=(8, 8, 8, 8), encoder_hidden=16)


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


@pytest.fixture()
def tiny_ckpt(tmp_path: Path) -> Path:
    gen = VoxelGenerator.untrained(TINY, category="mug", seed=3)
    return save_checkpoint(tmp_path / "tiny.pt", gen.net_g.state_dict(), gen.net_e.state_dict(), TINY, "mug")


def test_state_mapping_degrees_and_order() -> None:
    rot = torch.tensor([[math.radians(30.0), math.radians(60.0), math.radians(-20.0)]])
    tr = torch.tensor([[0.1, -0.2, 1.1]])
    inp = state_to_original(NavState(rot, tr, torch.zeros(1, 4)))
    torch.testing.assert_close(inp.angle_deg, torch.tensor([[60.0, 30.0, 0.0]]))  # [elevation, azimuth, 0]
    torch.testing.assert_close(inp.inplane, rot[:, 2])
    assert torch.equal(inp.translation, tr)
    # Chen hdf5 poses (elevation, azimuth) degrees; azimuth 270 wraps to -90
    r = chen_pose_to_rotation(torch.tensor([[45.0, 270.0]]))
    torch.testing.assert_close(r, torch.tensor([[-math.pi / 2, math.pi / 4, 0.0]]))


def test_render_shape_range_and_gradients(tiny_ckpt: Path) -> None:
    gen = VoxelGenerator(str(tiny_ckpt))
    assert (gen.image_size, gen.latent_dim, gen.category) == (32, 4, "mug")
    assert all(not p.requires_grad for p in gen.parameters())
    st = gen.prior().sample(3, 4, generator=torch.Generator().manual_seed(0))
    rot = st.rotation.clone().requires_grad_(True)
    tr = st.translation.clone().requires_grad_(True)
    z = st.latent.clone().requires_grad_(True)
    img = gen.render(NavState(rot, tr, z))
    assert img.shape == (3, 3, 32, 32) and img.min() >= -1 and img.max() <= 1
    img.square().mean().backward()
    for t in (rot, tr, z):
        assert t.grad is not None and torch.isfinite(t.grad).all() and t.grad.abs().sum() > 0
    assert all(p.grad is None for p in gen.parameters())
    gen.train()  # the simulator stays in eval mode
    assert not gen.training and not gen.net_e.training


def test_azimuth_changes_the_image(tiny_ckpt: Path) -> None:
    gen = VoxelGenerator(str(tiny_ckpt))
    z = torch.randn(1, 4)
    a = gen.render(NavState(torch.tensor([[0.0, 0.5, 0.0]]), torch.tensor([[0.0, 0.0, 1.0]]), z))
    b = gen.render(NavState(torch.tensor([[1.0, 0.5, 0.0]]), torch.tensor([[0.0, 0.0, 1.0]]), z))
    assert (a - b).abs().max() > 1e-3


def test_encode_is_deterministic_mean(tiny_ckpt: Path) -> None:
    gen = VoxelGenerator(str(tiny_ckpt))
    x = torch.rand(2, 3, 32, 32) * 2 - 1
    z1, z2 = gen.encode(x), gen.encode(x)
    assert z1.shape == (2, 4) and torch.equal(z1, z2)
    assert gen.encode(torch.rand(2, 3, 40, 40) * 2 - 1).shape == (2, 4)  # other sizes are resized


def test_wrong_z_length_and_non_finite_state(tiny_ckpt: Path) -> None:
    gen = VoxelGenerator(str(tiny_ckpt))
    with pytest.raises(InvalidInputError, match="z of length 4, got 5"):
        gen.render(NavState(torch.zeros(1, 3), torch.tensor([[0.0, 0.0, 1.0]]), torch.zeros(1, 5)))
    with pytest.raises(InvalidInputError, match="NaN or inf"):
        gen.render(NavState(torch.tensor([[float("nan"), 0.0, 0.0]]), torch.tensor([[0.0, 0.0, 1.0]]),
                            torch.zeros(1, 4)))


def test_config_category_latent_mismatch_errors_name_both_values(tiny_ckpt: Path) -> None:
    with pytest.raises(CheckpointError, match=r"'mug', expected 'laptop'"):
        VoxelGenerator(str(tiny_ckpt), category="laptop")
    with pytest.raises(CheckpointError, match="latent size is 4, expected 16"):
        VoxelGenerator(str(tiny_ckpt), latent_dim=16)
    with pytest.raises(CheckpointError, match=r"const_channels': \(8, 64\)"):
        VoxelGenerator(str(tiny_ckpt), config=VoxelConfig(latent_dim=4))


def test_weights_that_do_not_fit_the_config(tmp_path: Path) -> None:
    gen = VoxelGenerator.untrained(TINY)
    other = VoxelConfig(latent_dim=4, volume_size=8, const_channels=16, volume_channels=(8, 8), proj_channels=16,
                        decoder_channels=(8, 8), encoder_channels=(8, 8, 8, 8), encoder_hidden=16)
    path = save_checkpoint(tmp_path / "bad.pt", gen.net_g.state_dict(), gen.net_e.state_dict(), other, "mug")
    with pytest.raises(CheckpointError, match="do not fit"):
        VoxelGenerator(str(path))


def test_missing_truncated_and_unknown(tiny_ckpt: Path, tmp_path: Path) -> None:
    with pytest.raises(CheckpointError, match="not found"):
        VoxelGenerator(str(tmp_path / "nope.pt"))
    data = tiny_ckpt.read_bytes()
    cut = tmp_path / "cut.pt"
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="truncated"):
        VoxelGenerator(str(cut))
    with pytest.raises(CheckpointError, match="shipped names are") as err:
        VoxelGenerator("teapot")
    for name in shipped_names():
        assert name in str(err.value)
    junk = tmp_path / "junk.pt"
    torch.save({"weights": torch.zeros(1)}, junk)
    with pytest.raises(CheckpointError, match="neither a navpose-voxel"):
        VoxelGenerator(str(junk))
    with pytest.raises(InvalidInputError, match="channel_order"):
        VoxelGenerator(str(tiny_ckpt), channel_order="rbg")


def test_config_validation_and_sizes() -> None:
    assert VoxelConfig().image_size == 32
    assert VoxelConfig.original().image_size == 64
    with pytest.raises(ConfigError, match="multiple of 4"):
        VoxelConfig(volume_size=6)
    with pytest.raises(ConfigError, match=">= 8"):
        VoxelConfig(volume_size=4)
    with pytest.raises(ConfigError, match="unknown VoxelConfig key"):
        VoxelConfig.from_dict({"volume": 8})
    assert VoxelConfig.from_dict(VoxelConfig().to_dict()) == VoxelConfig()


def test_priors_per_category() -> None:
    mug, bottle = VoxelGenerator.untrained(TINY, "mug").prior(), VoxelGenerator.untrained(TINY, "bottle").prior()
    car = VoxelGenerator.untrained(TINY, "car").prior()
    assert mug.limits.azimuth == pytest.approx((-math.pi / 2, math.pi / 2)) and not mug.periodic_azimuth
    assert not mug.symmetric
    assert bottle.symmetric and bottle.periodic_azimuth and bottle.limits.azimuth == pytest.approx((-math.pi, math.pi))
    assert car.periodic_azimuth and not car.symmetric
    assert mug.limits.elevation == pytest.approx((0.0, math.pi / 2))
    assert mug.initial == pytest.approx((0.0, math.pi / 4, 0.0, 0.0, 0.0, 1.0))
    assert mug.latent_limit == 3.0 and mug.limits.scale == (0.9, 1.2)


def test_conformance_kit(tiny_ckpt: Path) -> None:
    from navpose_core.testing import check_generator

    check_generator(VoxelGenerator(str(tiny_ckpt)))
    check_generator(VoxelGenerator("mug"))


@pytest.mark.parametrize("name", ["mug", "laptop", "bottle"])
def test_shipped_checkpoints_load(name: str) -> None:
    if name not in shipped_names():
        pytest.fail(f"shipped checkpoint {name!r} missing from the package (have {shipped_names()})")
    gen = VoxelGenerator(name)
    assert gen.category == name and gen.checkpoint_layout == "navpose" and gen.config == VoxelConfig()
    st = gen.prior().initial_state(2, gen.latent_dim)
    img = gen.render(st)
    assert img.shape == (2, 3, 32, 32) and torch.isfinite(img).all()
    assert gen.provenance.get("global_step", 0) > 0  # really trained
