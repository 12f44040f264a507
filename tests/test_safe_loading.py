"""Every loader refuses a malicious torch file (a pickle that would run code) without running it."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

from navpose_core.errors import NavposeError


class _Exploit:
    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


@pytest.fixture
def malicious(tmp_path: Path) -> tuple[Path, Path]:
    marker = tmp_path / "PWNED"
    path = tmp_path / "evil.pt"
    torch.save({"netG": _Exploit(marker), "state_dict": _Exploit(marker), "generator_test": _Exploit(marker)}, path)
    return path, marker


def _loaders():
    from navpose_core.losses import PerceptualLoss
    from navpose_core.networks import PolicyNetwork
    from navpose_graf.generator import GrafGenerator
    from navpose_voxel.generator import VoxelGenerator

    return {
        "voxel checkpoint": lambda p: VoxelGenerator(str(p)),
        "graf checkpoint": lambda p: GrafGenerator(checkpoint=str(p)),
        "perceptual weights": lambda p: PerceptualLoss(weights_path=p),
        "official policy": lambda p: PolicyNetwork.from_official_checkpoint(p),
    }


@pytest.mark.parametrize("name", ["voxel checkpoint", "graf checkpoint", "perceptual weights", "official policy"])
def test_loader_refuses_malicious_pickle(name, malicious):
    path, marker = malicious
    with pytest.raises(NavposeError):
        _loaders()[name](path)
    assert not marker.exists(), f"{name}: the malicious payload ran"


def test_cli_ckpt_path_refuses_malicious_pickle(malicious, tmp_path):
    from navpose_core.commands.main import main

    path, marker = malicious
    code = main(["test", "--generator", "navpose_core.testing.TinyGenerator", "--policy", "dagger",
                 "--ckpt_path", str(path), "--trainer.logger", "false", "--trainer.enable_progress_bar", "false",
                 f"--trainer.default_root_dir={tmp_path}"])
    assert code != 0
    assert not marker.exists()


def test_predict_refuses_malicious_pickle(malicious, tmp_path):
    import cv2
    import numpy as np

    from navpose_core.commands.predict import main

    path, marker = malicious
    image = tmp_path / "img.png"
    cv2.imwrite(str(image), np.full((40, 40, 3), 200, np.uint8))
    code = main([str(image), "--generator", "navpose_core.testing.TinyGenerator", "--policy", "dagger",
                 "--ckpt_path", str(path), "--cropped", "--out", str(tmp_path / "p.json")])
    assert code != 0
    assert not marker.exists()
