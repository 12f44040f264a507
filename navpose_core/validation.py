"""Checks at the edges: images, masks and tensors entering navpose.

Convention: images in the core are float tensors (B, 3, H, W), RGB, values in [-1, 1].
"""

from __future__ import annotations

import torch
from torch import Tensor

from navpose_core.errors import ImageError, InvalidInputError


def check_image_batch(image: object, size: int | None = None, what: str = "image") -> Tensor:
    """Validate a (B, 3, H, W) float image batch in [-1, 1]; returns it unchanged."""
    if not isinstance(image, Tensor):
        raise ImageError(f"{what} must be a torch.Tensor (B, 3, H, W), got {type(image).__name__}")
    if image.ndim == 3:
        raise ImageError(
            f"{what} has shape {tuple(image.shape)}: expected a batch (B, 3, H, W); add a batch dimension "
            "with image.unsqueeze(0)"
        )
    if image.ndim != 4:
        raise ImageError(f"{what} must have 4 dimensions (B, 3, H, W), got shape {tuple(image.shape)}")
    if image.shape[1] != 3:
        hint = " (channels last? use image.permute(0, 3, 1, 2))" if image.shape[-1] == 3 else ""
        hint = hint or (" (RGBA? drop alpha with image[:, :3])" if image.shape[1] == 4 else "")
        raise ImageError(f"{what} must have 3 channels (RGB) in dim 1, got {image.shape[1]}{hint}")
    if not image.is_floating_point():
        raise ImageError(
            f"{what} has dtype {image.dtype}: expected float in [-1, 1]; convert uint8 with x.float() / 127.5 - 1"
        )
    if size is not None and (image.shape[2] != size or image.shape[3] != size):
        raise ImageError(
            f"{what} is {image.shape[2]}x{image.shape[3]} but the generator renders {size}x{size}; "
            f"resize or crop it to {size}x{size} (navpose_core.crop_camera.crop_object does this)"
        )
    if not bool(torch.isfinite(image).all()):
        raise ImageError(f"{what} contains NaN or inf values")
    lo, hi = float(image.min()), float(image.max())
    if lo < -1.0 - 1e-3 or hi > 1.0 + 1e-3:
        hint = " (looks like [0, 255]: use x / 127.5 - 1)" if hi > 2 else " (looks like [0, 1]? use 2x - 1)"
        raise ImageError(f"{what} values span [{lo:.3g}, {hi:.3g}], expected [-1, 1]{hint}")
    return image


def check_positive_int(value: object, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value <= 0:
        raise InvalidInputError(f"{name} must be a positive integer, got {value!r}")
    return value
