"""The generator's image offset: where its training renders drew the principal point, undone in the warp (issue 16).

The pre-fix pybullet renderer drew the principal point (+0.5, -0.5) raster px off centre; the shipped checkpoints
learned that from their 64 px, 2x-supersampled training renders, lack the ``image_offset`` key and get
:func:`legacy_image_offset`; checkpoints written now record (0, 0).
"""

from __future__ import annotations

import torch

from navpose_core.state import NavState
from navpose_voxel.checkpoint import legacy_image_offset, read_checkpoint, save_checkpoint
from navpose_voxel.config import VoxelConfig
from navpose_voxel.generator import VoxelGenerator
from navpose_voxel.mapping import state_to_original
from navpose_voxel.networks import VoxelEncoder, VoxelGeneratorNet


def test_legacy_offset_is_an_eighth_pixel_up_and_right_at_32_px() -> None:
    dx, dy = legacy_image_offset(32)
    px = 2.0 / 31.0  # one pixel in normalised units at 32 px
    assert abs(dx / px - 0.125) < 1e-9 and abs(dy / px + 0.125) < 1e-9


def test_shipped_checkpoints_get_the_legacy_offset_and_new_ones_record_zero(tmp_path) -> None:
    assert read_checkpoint("mug").image_offset == legacy_image_offset(32)
    config = VoxelConfig()
    path = save_checkpoint(tmp_path / "g.pt", VoxelGeneratorNet(config).state_dict(), VoxelEncoder(config).state_dict(),
                           config, "mug")
    assert read_checkpoint(path).image_offset == (0.0, 0.0)
    assert VoxelGenerator(str(path)).image_offset == (0.0, 0.0)


def test_offset_moves_the_warp_by_offset_over_scale() -> None:
    state = NavState(torch.zeros(2, 3), torch.tensor([[0.1, -0.2, 1.0], [0.0, 0.05, 1.25]]), torch.zeros(2, 4))
    inputs = state_to_original(state, (0.01, -0.02))
    want = torch.tensor([[0.11, -0.22, 1.0], [0.008, 0.05 - 0.016, 1.25]])
    torch.testing.assert_close(inputs.translation, want)
    torch.testing.assert_close(state_to_original(state).translation, state.translation)


def test_render_undoes_the_offset_of_the_centred_image() -> None:
    """The warped image at t = 0, s = 1 is the centred image moved by -offset (same pixels as warping it there)."""
    gen = VoxelGenerator("mug")
    state = NavState(torch.tensor([[0.3, 0.4, 0.0]]), torch.tensor([[0.0, 0.0, 1.0]]), torch.zeros(1, gen.latent_dim))
    dx, dy = gen.image_offset
    with torch.no_grad():
        centred = gen.render_centred(state)
        warped = gen.render(state)
        gen.image_offset = (0.0, 0.0)
        plain = gen.render(state)
    torch.testing.assert_close(plain, centred, atol=1e-5, rtol=0)  # identity warp
    w = ((1 - warped.mean(1)) / 2).clamp_min(0)[0]
    c = ((1 - centred.mean(1)) / 2).clamp_min(0)[0]
    g = torch.linspace(-1, 1, w.shape[-1])
    shift_x = float((w * g[None]).sum() / w.sum() - (c * g[None]).sum() / c.sum())
    shift_y = float((w * g[:, None]).sum() / w.sum() - (c * g[:, None]).sum() / c.sum())
    assert abs(shift_x + dx) < 0.002 and abs(shift_y + dy) < 0.002, (shift_x, shift_y, dx, dy)
