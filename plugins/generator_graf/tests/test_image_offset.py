"""The field's learned principal-point offset: read from the checkpoint (legacy rule), undone in every render."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from navpose_core.errors import CheckpointError
from navpose_core.state import NavState
from navpose_graf.checkpoint import legacy_image_offset, legacy_render_offset, parse_checkpoint, read_checkpoint
from navpose_graf.generator import GrafGenerator, offset_at_size


def _state(batch: int = 1, latent: int = 8) -> NavState:
    return NavState(torch.tensor([[0.6, 0.3, 0.0]]).repeat(batch, 1), torch.tensor([[0.0, 0.0, 1.0]]).repeat(batch, 1),
                    torch.zeros(batch, latent))


def test_new_checkpoints_record_no_offset_and_old_ones_get_the_vertical_legacy_part(tiny_checkpoint):
    data = read_checkpoint(tiny_checkpoint)
    assert parse_checkpoint(data).image_offset == (0.0, 0.0)
    legacy = {k: v for k, v in data.items() if k != "image_offset"}
    size = parse_checkpoint(legacy).config.image_size
    assert parse_checkpoint(legacy).image_offset == legacy_image_offset(size)
    # the pre-v2 renderer: a quarter pixel right and up at the data's size; a field keeps only the vertical part
    dx, dy = legacy_render_offset(32)
    assert dx == pytest.approx(0.25 * 2 / 31) and dy == pytest.approx(-0.25 * 2 / 31)
    assert legacy_image_offset(32) == (0.0, dy)
    with pytest.raises(CheckpointError, match="image_offset must be two numbers"):
        parse_checkpoint({**data, "image_offset": "left"})


def test_the_shipped_car_undoes_its_legacy_offset_at_every_image_size():
    gen = GrafGenerator(image_size=16, n_samples=8)
    assert gen.image_offset == pytest.approx(offset_at_size(legacy_image_offset(32), 32, 16))
    # a fixed fraction of the width: the same number of pixels per image side
    d32, d16 = legacy_image_offset(32)[1], gen.image_offset[1]
    assert d32 * 31 / 2 / 32 == pytest.approx(d16 * 15 / 2 / 16)


def test_an_offset_moves_the_image_by_exactly_that_many_pixels(tiny_checkpoint):
    """Sign and units: an offset of +2 px in x and -1 px in y draws what was at column j + 2, row i - 1 at (i, j)."""
    gen = GrafGenerator(str(tiny_checkpoint))
    s = gen.config.image_size
    state = _state(latent=gen.latent_dim)
    with torch.no_grad():
        plain = gen.render(state)
        gen.image_offset = (2 * 2.0 / (s - 1), -1 * 2.0 / (s - 1))
        moved = gen.render(state)
    torch.testing.assert_close(moved[..., 1:, : s - 2], plain[..., : s - 1, 2:], atol=1e-5, rtol=0)
    assert (moved - plain).abs().max() > 1e-3  # it did move


def test_render_points_applies_the_same_offset(tiny_checkpoint):
    gen = GrafGenerator(str(tiny_checkpoint))
    gen.image_offset = (0.05, -0.03)
    state = _state(latent=gen.latent_dim)
    s = gen.config.image_size
    lin = torch.linspace(-1.0, 1.0, s)
    points = torch.stack([lin[[1, 3, 5]], lin[[2, 2, 6]]], -1)[None]  # (1, 3, 2): columns 1, 3, 5; rows 2, 2, 6
    with torch.no_grad():
        full = gen.render(state)[0]
        some = gen.render_points(state, points)[0]
    torch.testing.assert_close(some, full[:, [2, 2, 6], [1, 3, 5]], atol=1e-5, rtol=0)


def _soft_centroid(image: torch.Tensor) -> np.ndarray:
    w = ((1.0 - image.mean(0)) / 2.0).clamp_min(0.0)
    g = torch.linspace(-1.0, 1.0, image.shape[-1])
    return np.array([float((w * g[None, :]).sum() / w.sum()), float((w * g[:, None]).sum() / w.sum())])


def test_the_shipped_car_is_centred_on_the_fixed_renderers_images(tmp_path):
    """The car's training views re-rendered by today's renderer (synth v2) against the field at the same pose and
    the instance's learned code: vertically centred only with the offset undone (the field learned the old
    renderer's quarter pixel up)."""
    from navpose_core.data.synth import SynthConfig, synthesize
    from navpose_graf.generator import shipped_checkpoint
    from navpose_graf.train_posed import load_posed_views

    gen = GrafGenerator()
    codes = read_checkpoint(shipped_checkpoint("car"))["code_prior"]["codes_whitened"]
    root = synthesize(SynthConfig(category="car", out=tmp_path / "car", instances=100, views=1, size=32, seed=0,
                                  purpose="generator"), progress=False)
    views = load_posed_views(root, 32, "train", config=gen.config, limit_instances=24)
    dy = {}
    for name, offset in (("undone", gen.image_offset), ("kept", (0.0, 0.0))):
        gen.image_offset = offset
        state = NavState(torch.stack([views.azimuth, views.elevation, torch.zeros_like(views.azimuth)], 1),
                         torch.tensor([[0.0, 0.0, 1.0]]).repeat(len(views.code), 1), codes[views.code])
        with torch.no_grad():
            images = gen.render(state)
        dy[name] = float(np.mean([_soft_centroid(a)[1] - _soft_centroid(b * 2 - 1)[1]
                                  for a, b in zip(images, views.images)]))
    assert abs(dy["undone"]) < 0.006, dy
    assert dy["kept"] < -0.010, dy  # a quarter pixel (0.016) up without the compensation
