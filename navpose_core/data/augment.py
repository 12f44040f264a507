"""Image augmentations for robustness studies and policy training, as kornia augmentation modules.

Convention: inputs (B, 3, H, W) float in [-1, 1] (navpose images; white = 1). Each module has a
``strength`` in [0, 1] (0 = identity) and an optional ``torch.Generator``: all randomness is drawn
from it on the CPU, so a seeded generator gives the same augmentation on every device (kornia's
own probability gate is disabled, p = 1; use ``p`` here for a per-sample gate drawn from the same
generator). The parameters drawn for the last call are in ``module._params`` (kornia's habit).

* :class:`RandomBrightness`: adds delta ~ U(-strength, strength) * 0.5 in [0, 1] units (so up to
  ± strength in the [-1, 1] range), clamped.
* :class:`RandomOcclusion`: random erasing of one rectangle of area fraction U(0.02, 0.02 + 0.4 strength),
  aspect ratio in [0.5, 2], filled with white or uniform noise.
* :class:`RandomColour`: colour and lighting: per image a gain exp(U(-0.4, 0.4) strength) (light intensity),
  gamma exp(U(-0.4, 0.4) strength), contrast exp(U(-0.4, 0.4) strength), saturation exp(U(-0.6, 0.6) strength)
  and a hue shift U(-0.05, 0.05) strength turns, with kornia's ``enhance`` functions in [0, 1] units; pixels that
  were white (the background, all channels >= 0.99 in [0, 1]) stay white. Poses are unchanged: a pure
  appearance change, so the expert's label stays exact.
* :class:`RandomShift`: moves the image content by (dx, dy) ~ U(-0.2 strength, 0.2 strength) in
  normalised coordinates (white fill), with :func:`navpose_core.warp.similarity_warp`; on a
  navpose image of state (ip, tx, ty, s) this is the state with (tx, ty) += R2(ip) (-dx, -dy).
"""

from __future__ import annotations

import math
from typing import Any

import torch
from kornia.augmentation import AugmentationSequential, IntensityAugmentationBase2D
from torch import Tensor

from navpose_core.errors import InvalidInputError
from navpose_core.warp import similarity_warp

OCCLUSION_FILLS: tuple[str, ...] = ("white", "noise")


def _check_strength(strength: float) -> float:
    if not 0.0 <= float(strength) <= 1.0:
        raise InvalidInputError(f"augmentation strength {strength} must lie in [0, 1] (0 = no change)")
    return float(strength)


def _check_images(x: Tensor) -> None:
    if x.ndim != 4 or x.shape[1] != 3:
        raise InvalidInputError(f"augmentations expect images (B, 3, H, W) in [-1, 1], got {tuple(x.shape)}")


class _SeededAugmentation(IntensityAugmentationBase2D):
    """Base: parameters come from ``generate_parameters`` drawing on ``self.generator`` (CPU)."""

    def __init__(self, strength: float, p: float = 1.0, generator: torch.Generator | None = None) -> None:
        super().__init__(p=1.0)
        self.strength = _check_strength(strength)
        if not 0.0 <= p <= 1.0:
            raise InvalidInputError(f"probability p={p} must lie in [0, 1]")
        self.p_apply = float(p)
        self.generator = generator

    def _rand(self, *shape: int) -> Tensor:
        return torch.rand(*shape, generator=self.generator, dtype=torch.float64)

    def _gate(self, b: int) -> Tensor:
        return (self._rand(b) < self.p_apply) if self.p_apply < 1.0 else torch.ones(b, dtype=torch.bool)

    def forward(self, input: Tensor, params: dict[str, Tensor] | None = None, **kwargs: Any) -> Tensor:  # noqa: A002
        _check_images(input)
        return super().forward(input, params, **kwargs)


class RandomBrightness(_SeededAugmentation):
    """Additive brightness change; see the module docstring."""

    def generate_parameters(self, batch_shape: tuple[int, ...]) -> dict[str, Tensor]:
        b = batch_shape[0]
        delta = (self._rand(b) * 2 - 1) * self.strength
        return {"delta": torch.where(self._gate(b), delta, torch.zeros_like(delta))}

    def apply_transform(self, input: Tensor, params: dict[str, Tensor], flags: dict[str, Any],  # noqa: A002
                        transform: Tensor | None = None) -> Tensor:
        delta = params["delta"].to(input).view(-1, 1, 1, 1)
        return (input + delta).clamp(-1.0, 1.0)


class RandomOcclusion(_SeededAugmentation):
    """Random erasing with white or noise; see the module docstring."""

    def __init__(self, strength: float, fill: str = "white", p: float = 1.0, generator: torch.Generator | None = None) -> None:
        super().__init__(strength, p, generator)
        if fill not in OCCLUSION_FILLS:
            raise InvalidInputError(f"unknown occlusion fill {fill!r}; valid: {', '.join(OCCLUSION_FILLS)}")
        self.fill = fill

    def generate_parameters(self, batch_shape: tuple[int, ...]) -> dict[str, Tensor]:
        b, _, h, w = batch_shape
        area = 0.02 + 0.4 * self.strength * self._rand(b)
        aspect = torch.exp((self._rand(b) * 2 - 1) * 0.6931)  # [0.5, 2]
        rh = (area * aspect).sqrt().clamp(max=1.0)
        rw = (area / aspect).sqrt().clamp(max=1.0)
        y0 = self._rand(b) * (1 - rh)
        x0 = self._rand(b) * (1 - rw)
        boxes = torch.stack([x0 * w, y0 * h, (x0 + rw) * w, (y0 + rh) * h], dim=1).round().long()
        active = self._gate(b) & (self.strength > 0)
        params = {"boxes": boxes, "active": active}
        if self.fill == "noise":
            params["noise"] = (self._rand(b, 3, h, w) * 2 - 1).float()
        return params

    def apply_transform(self, input: Tensor, params: dict[str, Tensor], flags: dict[str, Any],  # noqa: A002
                        transform: Tensor | None = None) -> Tensor:
        b, _, h, w = input.shape
        ys = torch.arange(h, device=input.device).view(1, h, 1)
        xs = torch.arange(w, device=input.device).view(1, 1, w)
        bx = params["boxes"].to(input.device)
        inside = ((xs >= bx[:, 0, None, None]) & (xs < bx[:, 2, None, None]) & (ys >= bx[:, 1, None, None])
                  & (ys < bx[:, 3, None, None]) & params["active"].to(input.device).view(-1, 1, 1))
        fill = params["noise"].to(input) if "noise" in params else torch.ones_like(input)
        return torch.where(inside.unsqueeze(1), fill, input)


class RandomColour(_SeededAugmentation):
    """Colour and lighting change that keeps the white background; see the module docstring."""

    def generate_parameters(self, batch_shape: tuple[int, ...]) -> dict[str, Tensor]:
        b = batch_shape[0]
        k = self.strength
        gate = self._gate(b)

        def factor(spread: float) -> Tensor:
            value = torch.exp((self._rand(b) * 2 - 1) * spread * k)
            return torch.where(gate, value, torch.ones_like(value))

        params = {"gain": factor(0.4), "gamma": factor(0.4), "contrast": factor(0.4), "saturation": factor(0.6)}
        hue = (self._rand(b) * 2 - 1) * 0.05 * k * 2 * math.pi
        params["hue"] = torch.where(gate, hue, torch.zeros_like(hue))
        return params

    def apply_transform(self, input: Tensor, params: dict[str, Tensor], flags: dict[str, Any],  # noqa: A002
                        transform: Tensor | None = None) -> Tensor:
        from kornia.enhance import adjust_contrast, adjust_gamma, adjust_hue, adjust_saturation

        if self.strength == 0.0:
            return input
        x = ((input + 1) / 2).clamp(0.0, 1.0)
        background = (x >= 0.99).all(dim=1, keepdim=True)
        p = {key: value.to(x) for key, value in params.items()}
        y = (x * p["gain"].view(-1, 1, 1, 1)).clamp(0.0, 1.0)
        y = adjust_gamma(y, p["gamma"])
        y = adjust_contrast(y, p["contrast"])
        y = adjust_saturation(y, p["saturation"])
        y = adjust_hue(y, p["hue"])
        return torch.where(background, input, y.clamp(0.0, 1.0) * 2 - 1)


class RandomShift(_SeededAugmentation):
    """Image shift with white fill; see the module docstring."""

    def generate_parameters(self, batch_shape: tuple[int, ...]) -> dict[str, Tensor]:
        b = batch_shape[0]
        shift = (self._rand(b, 2) * 2 - 1) * 0.2 * self.strength
        return {"shift": torch.where(self._gate(b)[:, None], shift, torch.zeros_like(shift))}

    def apply_transform(self, input: Tensor, params: dict[str, Tensor], flags: dict[str, Any],  # noqa: A002
                        transform: Tensor | None = None) -> Tensor:
        shift = params["shift"].to(input)
        b = input.shape[0]
        translation = torch.cat([-shift, torch.ones(b, 1, dtype=input.dtype, device=input.device)], dim=1)
        return similarity_warp(input, torch.zeros(b, dtype=input.dtype, device=input.device), translation, fill=1.0)


def make_colour_augmentation(strength: float, seed: int | None = None) -> AugmentationSequential:
    """:class:`RandomColour` alone (the pose-preserving colour and lighting augmentation), seeded."""
    gen = torch.Generator().manual_seed(seed) if seed is not None else None
    return AugmentationSequential(RandomColour(strength, generator=gen))


def make_augmentation(brightness: float = 0.0, occlusion: float = 0.0, shift: float = 0.0, occlusion_fill: str = "white",
                      seed: int | None = None) -> AugmentationSequential:
    """The three augmentations in sequence (shift, occlusion, brightness), sharing one seeded generator."""
    gen = torch.Generator().manual_seed(seed) if seed is not None else None
    return AugmentationSequential(RandomShift(shift, generator=gen), RandomOcclusion(occlusion, occlusion_fill, generator=gen),
                                  RandomBrightness(brightness, generator=gen))
