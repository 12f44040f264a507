"""The 2D similarity warp that applies in-plane rotation, scale and shift to a centred rendering.

Convention (Chen et al. 2020, ``docs/original_code.md`` §1.3): with normalised output
pixel coordinates p in [-1, 1] (x right, y down, ``align_corners=True``), the output samples the
input at ``s * (R(a) p + t)`` where ``R(a) = [[cos a, -sin a], [sin a, cos a]]``, a = in-plane angle
in radians, t = (tx, ty). Samples whose source coordinate leaves [-1, 1] (strictly) are set to the
fill value (white, 1.0, for images in [-1, 1]). Bilinear, border padding inside.

``F.affine_grid``/``grid_sample`` are used instead of kornia's ``warp_affine`` because the
original checkpoints must be reproduced bit-for-bit in these normalised-coordinate semantics.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from navpose_core.errors import InvalidInputError


def similarity_theta(inplane: Tensor, translation: Tensor) -> Tensor:
    """(B,), (B, 3) = (tx, ty, s) -> (B, 2, 3) affine matrices ``s [[cos, -sin, tx], [sin, cos, ty]]``."""
    if inplane.ndim == 2:
        inplane = inplane[:, 0]
    tx, ty, s = translation.unbind(1)
    cos, sin = torch.cos(inplane), torch.sin(inplane)
    row0 = torch.stack([cos, -sin, tx], dim=1)
    row1 = torch.stack([sin, cos, ty], dim=1)
    return s.view(-1, 1, 1) * torch.stack([row0, row1], dim=1)


def similarity_grid(inplane: Tensor, translation: Tensor, size: int) -> Tensor:
    """Sampling grid (B, size, size, 2), (x, y) normalised source coordinates."""
    theta = similarity_theta(inplane, translation)
    return F.affine_grid(theta, [theta.shape[0], 1, size, size], align_corners=True)


def out_of_bounds(grid: Tensor) -> Tensor:
    """(B, H, W) bool: grid coordinates strictly outside [-1, 1]."""
    return (grid.abs() > 1).any(dim=-1)


def similarity_warp(image: Tensor, inplane: Tensor, translation: Tensor, fill: float = 1.0) -> Tensor:
    """Warp centred renderings (B, C, H, W) by the state's in-plane angle and (tx, ty, s)."""
    if image.ndim != 4 or image.shape[-1] != image.shape[-2]:
        raise InvalidInputError(f"similarity_warp expects square images (B, C, H, H), got {tuple(image.shape)}")
    if translation.ndim != 2 or translation.shape[1] != 3:
        raise InvalidInputError(f"translation must be (B, 3) (tx, ty, s), got {tuple(translation.shape)}")
    grid = similarity_grid(inplane.to(image.dtype), translation.to(image.dtype), image.shape[-1])
    warped = F.grid_sample(image, grid, mode="bilinear", padding_mode="border", align_corners=True)
    outside = out_of_bounds(grid).unsqueeze(1)
    return torch.where(outside, torch.full_like(warped, fill), warped)


def warp_points(points: Tensor, inplane: Tensor, translation: Tensor) -> Tensor:
    """Map output-image points (B, N, 2) to the centred rendering's coordinates (the same warp)."""
    theta = similarity_theta(inplane.to(points.dtype), translation.to(points.dtype))
    ones = torch.ones_like(points[..., :1])
    return torch.cat([points, ones], dim=-1) @ theta.transpose(1, 2)
