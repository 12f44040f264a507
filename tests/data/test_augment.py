"""Augmentations: identity at strength 0, seeded determinism, range, semantics of each."""

from __future__ import annotations

import pytest
import torch

from navpose_core.data.augment import RandomBrightness, RandomOcclusion, RandomShift, make_augmentation
from navpose_core.errors import InvalidInputError


def _images(b: int = 4, s: int = 24) -> torch.Tensor:
    return torch.rand(b, 3, s, s, generator=torch.Generator().manual_seed(0)) * 1.6 - 0.8


@pytest.mark.parametrize("cls", [RandomBrightness, RandomOcclusion, RandomShift])
def test_strength_zero_is_identity_and_seed_is_deterministic(cls) -> None:
    x = _images()
    if cls is RandomOcclusion:
        assert torch.equal(cls(0.0, generator=torch.Generator().manual_seed(1))(x), x)
    else:
        torch.testing.assert_close(cls(0.0)(x), x)
    a = cls(0.7, generator=torch.Generator().manual_seed(3))(x)
    b = cls(0.7, generator=torch.Generator().manual_seed(3))(x)
    c = cls(0.7, generator=torch.Generator().manual_seed(4))(x)
    assert torch.equal(a, b) and not torch.equal(a, c)
    assert a.shape == x.shape and float(a.min()) >= -1 and float(a.max()) <= 1


def test_brightness_shifts_mean_within_strength() -> None:
    x = _images()
    y = RandomBrightness(0.3, generator=torch.Generator().manual_seed(0))(x)
    d = (y - x).mean(dim=(1, 2, 3))
    assert (d.abs() <= 0.3 + 1e-6).all() and (d.abs() > 0).any()


def test_occlusion_fills_a_rectangle_white_or_noise() -> None:
    x = _images()
    y = RandomOcclusion(1.0, fill="white", generator=torch.Generator().manual_seed(0))(x)
    changed = (y != x).any(dim=1)
    assert (y.permute(0, 2, 3, 1)[changed] == 1.0).all()
    frac = changed.float().mean(dim=(1, 2))
    assert ((frac > 0.005) & (frac < 0.5)).all()
    n = RandomOcclusion(1.0, fill="noise", generator=torch.Generator().manual_seed(0))(x)
    assert ((n != x).any(dim=1) == changed).all()  # same rectangles from the same seed
    with pytest.raises(InvalidInputError, match="valid: white, noise"):
        RandomOcclusion(0.5, fill="black")


def test_shift_moves_content_by_the_drawn_amount() -> None:
    s = 33
    yy, xx = torch.meshgrid(torch.arange(s).float(), torch.arange(s).float(), indexing="ij")
    blob = torch.exp(-((xx - 16) ** 2 + (yy - 16) ** 2) / 8.0)
    x = (1.0 - 2.0 * blob).expand(1, 3, s, s).clone()  # a dark blob at the centre of a white image
    aug = RandomShift(1.0, generator=torch.Generator().manual_seed(5))
    y = aug(x)
    dx, dy = aug._params["shift"][0].tolist()
    assert max(abs(dx), abs(dy)) > 0.05
    w = (1.0 - y[0, 0]) / 2
    centroid = torch.stack([(xx * w).sum(), (yy * w).sum()]) / w.sum()
    torch.testing.assert_close(centroid, torch.tensor([16 + dx * 16, 16 + dy * 16]), atol=0.05, rtol=0)


def test_bad_inputs() -> None:
    with pytest.raises(InvalidInputError, match=r"strength 1.5 must lie in \[0, 1\]"):
        RandomBrightness(1.5)
    with pytest.raises(InvalidInputError, match=r"\(B, 3, H, W\)"):
        RandomBrightness(0.5)(torch.zeros(2, 1, 8, 8))


def test_sequence_is_seeded() -> None:
    x = _images()
    a = make_augmentation(0.3, 0.5, 0.5, seed=1)(x)
    b = make_augmentation(0.3, 0.5, 0.5, seed=1)(x)
    assert torch.equal(a, b) and not torch.equal(a, x)
