"""GRAF's scale-annealed patch sampler (``graf/transforms.py`` ``FlexGridRaySampler``) and real-patch extraction.

Convention: a patch is a P x P grid of normalised image coordinates (x, y) in [-1, 1] (x right, y down,
``align_corners=True``), ``grid = scale * base + offset`` with ``base = linspace(-1, 1, P)^2``,
``scale ~ U(min_scale, max_scale)`` and each offset component ``~ U(0, 1 - scale) * (+-1)``, drawn per sample.
Annealing: ``min_scale = min(0.9, max(min_scale, max_scale * exp(-(it // 1000 * 3) * anneal)))``.
Rays are cast through the grid points (the same as GRAF's bilinear interpolation of its ray grid, since
rays are linear in pixel coordinates); real patches are ``grid_sample(image, grid, align_corners=True)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor


@dataclass(frozen=True)
class PatchSampler:
    """GRAF ray_sampler config: ``N_samples 1024`` (P = 32), ``min_scale 0.25``, ``max_scale 1``, ``scale_anneal 0.0025``."""

    patch_size: int = 32
    min_scale: float = 0.25
    max_scale: float = 1.0
    scale_anneal: float = 0.0025

    def current_min_scale(self, iteration: int) -> float:
        if self.scale_anneal <= 0:
            return self.min_scale
        k = iteration // 1000 * 3
        return min(0.9, max(self.min_scale, self.max_scale * math.exp(-k * self.scale_anneal)))

    def sample(self, batch: int, iteration: int, generator: torch.Generator | None = None,
               device: torch.device | str | None = None) -> Tensor:
        """(B, P, P, 2) sampling grids."""
        p = self.patch_size
        lin = torch.linspace(-1.0, 1.0, p)
        yy, xx = torch.meshgrid(lin, lin, indexing="ij")
        base = torch.stack([xx, yy], dim=-1).unsqueeze(0)  # (1, P, P, 2)
        lo = self.current_min_scale(iteration)
        scale = lo + (self.max_scale - lo) * torch.rand(batch, 1, 1, 1, generator=generator)
        sign = torch.randint(0, 2, (batch, 1, 1, 2), generator=generator).float() * 2 - 1
        offset = torch.rand(batch, 1, 1, 2, generator=generator) * (1 - scale) * sign
        return (base * scale + offset).to(device)


def extract_patches(images: Tensor, grids: Tensor) -> Tensor:
    """Bilinear real patches (B, 3, P, P) of images (B, 3, H, W) at grids (B, P, P, 2)."""
    return F.grid_sample(images, grids.to(images.dtype), mode="bilinear", padding_mode="border", align_corners=True)
