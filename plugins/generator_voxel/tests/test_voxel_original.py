"""The original Chen et al. checkpoint layout loads and reproduces the original code's outputs."""

from __future__ import annotations

import math

import pytest
import torch

from navpose_core.state import NavState
from navpose_core.testing.fixtures import fixtures_dir
from navpose_core.warp import similarity_grid, out_of_bounds
from navpose_voxel.checkpoint import read_checkpoint
from navpose_voxel.config import VoxelConfig
from navpose_voxel.generator import VoxelGenerator
from navpose_voxel.mapping import state_to_original
from navpose_voxel.networks import euler2mat

CHEN = fixtures_dir() / "official" / "chen_voxel"
pytestmark = pytest.mark.skipif(not (CHEN / "model_latest.pth").is_file(), reason="shared fixtures not present")


@pytest.fixture(scope="module")
def expected() -> dict:
    return torch.load(CHEN / "expected.pt", weights_only=True)


@pytest.fixture(scope="module")
def original() -> VoxelGenerator:
    torch.set_num_threads(1)
    return VoxelGenerator(str(CHEN / "model_latest.pth"), channel_order="bgr", category="mug")


def _state(e: dict) -> NavState:
    """The fixture's env state in core units: radians (azimuth, elevation, in-plane), (tx, ty, s)."""
    rot = torch.cat([e["ay"], e["ax"], e["az"]], dim=1) * math.pi
    tr = torch.cat([e["tx"], e["ty"], e["s"]], dim=1)
    return NavState(rot, tr, e["z"])


def test_original_layout_is_detected_with_its_config(original: VoxelGenerator) -> None:
    assert original.checkpoint_layout == "original"
    assert original.config == VoxelConfig.original()
    assert original.image_size == 64 and original.latent_dim == 16
    n_g = sum(p.numel() for p in original.net_g.parameters())
    n_e = sum(p.numel() for p in original.net_e.parameters())
    assert n_g == 10_294_467 and n_e == 2_603_808


def test_state_maps_to_the_original_angle_input(expected: dict) -> None:
    inputs = state_to_original(_state(expected))
    torch.testing.assert_close(inputs.angle_deg, expected["angle_deg"], atol=1e-4, rtol=0)
    torch.testing.assert_close(euler2mat(torch.deg2rad(inputs.angle_deg)), expected["rotation_matrix"], atol=1e-6,
                               rtol=0)


def test_warp_grid_and_mask_match(expected: dict) -> None:
    st = _state(expected)
    grid = similarity_grid(st.rotation[:, 2], st.translation, 64)
    torch.testing.assert_close(grid, expected["warp_grid"], atol=1e-5, rtol=0)
    assert torch.equal(out_of_bounds(grid), expected["warp_out_of_bounds"])


def test_raw_warped_and_encoder_outputs_match(original: VoxelGenerator, expected: dict) -> None:
    st = _state(expected)
    with torch.no_grad():
        # channel_order="bgr" flips; flip back to compare with the original's raw channel order
        raw = original.render_centred(st).flip(1)
        warped = original.render(st).flip(1)
        mu, logvar = original.encode_stats(expected["encoder_input"].flip(1))
    torch.testing.assert_close(raw, expected["raw_image"], atol=1e-4, rtol=0)
    torch.testing.assert_close(warped, expected["warped_image"], atol=1e-4, rtol=0)
    white = expected["warp_out_of_bounds"].unsqueeze(1).expand_as(warped)
    assert torch.equal(warped[white], torch.ones_like(warped[white]))  # the out-of-bounds mask exactly
    torch.testing.assert_close(mu, expected["mu"], atol=1e-4, rtol=0)
    torch.testing.assert_close(logvar, expected["logvar"], atol=1e-4, rtol=0)


def test_stored_spectral_norm_vectors_are_used(original: VoxelGenerator) -> None:
    """sigma = u.(W v) with the STORED u, v (5-12 % below the true top singular value in this fixture)."""
    raw = read_checkpoint(CHEN / "model_latest.pth").encoder_state
    w = raw["model.0.weight_orig"].reshape(64, -1)
    sigma_stored = torch.dot(raw["model.0.weight_u"], w @ raw["model.0.weight_v"])
    sigma_true = torch.linalg.matrix_norm(w, ord=2)
    assert sigma_stored < 0.97 * sigma_true
    with torch.no_grad():
        original.net_e(torch.zeros(1, 3, 64, 64))
    torch.testing.assert_close(original.net_e.model[0].weight, raw["model.0.weight_orig"] / sigma_stored)
    # eval mode: no power iteration happened
    assert torch.equal(original.net_e.model[0].weight_u, raw["model.0.weight_u"])


def test_bgr_flips_output_channels(original: VoxelGenerator, expected: dict) -> None:
    st = _state(expected).index(slice(0, 1))
    rgb_gen = VoxelGenerator(str(CHEN / "model_latest.pth"), channel_order="rgb")
    with torch.no_grad():
        a, b = original.render(st), rgb_gen.render(st)
    assert torch.equal(a, b.flip(1))
    assert not torch.equal(a, b)
