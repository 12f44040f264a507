"""A small, analytic, differentiable generator for tests and demos of the plugin contract.

Not registered as a user-facing plugin. It renders a category-like object made of coloured 3D
Gaussian blobs (a body along the y axis and an off-axis "handle", so azimuth is observable unless
``symmetric``) with an orthographic camera, then applies the core's 2D similarity warp.

Convention: object frame y up (NOCS); the camera-frame rotation of the blobs is
``state_rotation_matrix`` of (azimuth, elevation, 0); orthographic projection of camera (x, y) to
normalised image coordinates; output RGB in [-1, 1], white background.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from navpose_core.errors import InvalidInputError
from navpose_core.geometry import state_rotation_matrix
from navpose_core.protocols import Generator
from navpose_core.state import NavState, PoseRange, StatePrior
from navpose_core.warp import similarity_warp


class TinyGenerator(nn.Module, Generator):
    """Analytic blob generator (tests only).

    Args:
        image_size: side of the rendered square image.
        latent_dim: size of z (shape and colour variation).
        symmetric: drop the off-axis blobs so the object is rotationally symmetric about y.
        seed: seed of the fixed random maps from z to blob sizes and colours.
        category: category label reported to the core.
    """

    def __init__(self, image_size: int = 32, latent_dim: int = 4, symmetric: bool = False, seed: int = 0,
                 category: str = "tiny") -> None:
        super().__init__()
        if image_size < 8:
            raise InvalidInputError(f"TinyGenerator.image_size must be >= 8, got {image_size}")
        if latent_dim < 1:
            raise InvalidInputError(f"TinyGenerator.latent_dim must be >= 1, got {latent_dim}")
        self.image_size = int(image_size)
        self.latent_dim = int(latent_dim)
        self.category = category
        self.symmetric = bool(symmetric)
        g = torch.Generator().manual_seed(seed)
        centres = [[0.0, -0.35, 0.0], [0.0, 0.0, 0.0], [0.0, 0.35, 0.0]]
        sigmas = [0.17, 0.19, 0.16]
        colours = [[0.85, 0.25, 0.2], [0.9, 0.6, 0.15], [0.2, 0.45, 0.85]]
        if not symmetric:
            centres += [[0.42, 0.05, 0.0], [0.0, 0.1, 0.38]]
            sigmas += [0.11, 0.09]
            colours += [[0.15, 0.7, 0.3], [0.55, 0.2, 0.7]]
        self.register_buffer("centres", torch.tensor(centres))
        self.register_buffer("sigmas", torch.tensor(sigmas))
        self.register_buffer("colours", torch.tensor(colours))
        k = len(sigmas)
        self.register_buffer("size_map", 0.15 * torch.randn(latent_dim, k, generator=g))
        self.register_buffer("colour_map", 0.12 * torch.randn(latent_dim, 3, generator=g))
        lin = torch.linspace(-1.0, 1.0, self.image_size)
        yy, xx = torch.meshgrid(lin, lin, indexing="ij")
        self.register_buffer("pixels", torch.stack([xx, yy], dim=-1).view(1, 1, -1, 2))

    def prior(self) -> StatePrior:
        limits = PoseRange.from_degrees(azimuth=(-90.0, 90.0), elevation=(0.0, 90.0), inplane=(-50.0, 50.0),
                                        tx=(-0.2, 0.2), ty=(-0.2, 0.2), scale=(0.9, 1.2))
        return StatePrior(limits=limits, targets=limits, initial=(0.0, math.pi / 4, 0.0, 0.0, 0.0, 1.0),
                          symmetric=self.symmetric)

    def render(self, state: NavState) -> Tensor:
        if state.latent_dim != self.latent_dim:
            raise InvalidInputError(
                f"TinyGenerator expects z of length {self.latent_dim}, got {state.latent_dim}"
            )
        b = state.batch_size
        dtype = self.centres.dtype
        rot = torch.stack([state.rotation[:, 0], state.rotation[:, 1], torch.zeros_like(state.rotation[:, 0])], 1)
        r = state_rotation_matrix(rot.to(dtype))  # (B, 3, 3)
        cam = self.centres.unsqueeze(0) @ r.transpose(1, 2)  # (B, K, 3)
        z = state.latent.to(dtype)
        sig = self.sigmas.unsqueeze(0) * torch.exp(z @ self.size_map).clamp(0.5, 2.0)  # (B, K)
        col = (self.colours.unsqueeze(0) + torch.tanh(z @ self.colour_map).unsqueeze(1)).clamp(0.0, 1.0)  # (B,K,3)
        d2 = ((self.pixels - cam[:, :, None, :2]) ** 2).sum(-1)  # (B, K, P)
        alpha = 0.95 * torch.exp(-0.5 * d2 / sig.unsqueeze(-1) ** 2)
        # soft depth order: nearer blobs (smaller camera z) weigh more
        w = alpha * torch.softmax(-4.0 * cam[:, :, 2], dim=1).unsqueeze(-1) * alpha.shape[1]
        coverage = 1.0 - torch.prod(1.0 - alpha, dim=1)  # (B, P)
        colour = (w.unsqueeze(-1) * col.unsqueeze(2)).sum(1) / w.sum(1).clamp_min(1e-6).unsqueeze(-1)
        rgb = coverage.unsqueeze(-1) * colour + (1.0 - coverage.unsqueeze(-1))
        img = (rgb * 2.0 - 1.0).permute(0, 2, 1).reshape(b, 3, self.image_size, self.image_size)
        return similarity_warp(img, state.rotation[:, 2].to(dtype), state.translation.to(dtype), fill=1.0)
