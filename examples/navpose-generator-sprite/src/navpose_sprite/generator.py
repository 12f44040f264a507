"""SpriteGenerator: a textured card (a "sprite") turned in 3D and seen by a pinhole camera.

A different kind of generator from the core's TinyGenerator (Gaussian blobs, orthographic): here
a flat card with a procedural texture (diagonal stripes, a dark corner dot, a soft-edged outline)
is rotated in 3D, projected with perspective, and drawn by a homography warp (kornia
``get_perspective_transform`` + ``warp_perspective``). Perspective makes the sign of azimuth and
elevation observable (the nearer edge of the card is longer). z changes the colours, the stripe
frequency and the card's width. Every step is differentiable, so gradients reach rotation,
translation and z.

Convention: state as in ``navpose_core.state`` (radians; (tx, ty, s) warp); the card lies in the
object's x-y plane facing the camera at azimuth = elevation = 0, object x right, y down (image
order); azimuth turns it about the object's vertical axis, then elevation about the camera's
horizontal axis; camera on the optical axis at ``distance`` with focal length ``focal``
(normalised image units); in-plane rotation, shift and scale are the core's similarity warp.
Output RGB in [-1, 1], white background.
"""

from __future__ import annotations

import math

import torch
from kornia.geometry.transform import get_perspective_transform, warp_perspective
from torch import Tensor, nn

from navpose_core import Generator, NavState, PoseRange, StatePrior
from navpose_core.errors import InvalidInputError
from navpose_core.warp import similarity_warp

_BASE = (0.85, 0.35, 0.20)
_STRIPE = (0.15, 0.35, 0.80)
_DOT = (0.08, 0.08, 0.08)


class SpriteGenerator(nn.Module, Generator):
    """A textured card in 3D (example plugin).

    Args:
        image_size: side of the rendered square image (>= 8).
        latent_dim: size of z (>= 1): colours, stripe frequency, card width.
        focal: focal length of the pinhole camera, normalised image units.
        distance: distance of the camera from the card's centre (> card size, so it stays in front).
        sharpness: steepness of the card's soft outline (higher: crisper edges, weaker gradients).
        seed: seed of the fixed map from z to the appearance parameters.
        category: category label reported to navpose.
    """

    def __init__(self, image_size: int = 32, latent_dim: int = 3, focal: float = 3.0, distance: float = 3.0,
                 sharpness: float = 12.0, seed: int = 0, category: str = "sprite") -> None:
        super().__init__()
        if isinstance(image_size, bool) or not isinstance(image_size, int) or image_size < 8:
            raise InvalidInputError(f"SpriteGenerator.image_size must be an int >= 8, got {image_size!r}")
        if isinstance(latent_dim, bool) or not isinstance(latent_dim, int) or latent_dim < 1:
            raise InvalidInputError(f"SpriteGenerator.latent_dim must be an int >= 1, got {latent_dim!r}")
        if not (focal > 0 and distance > 1.0):
            raise InvalidInputError(
                f"SpriteGenerator needs focal > 0 and distance > 1 (the card must stay in front of the camera), "
                f"got focal={focal}, distance={distance}"
            )
        self.image_size = image_size
        self.latent_dim = latent_dim
        self.category = category
        self.focal = float(focal)
        self.distance = float(distance)
        self.sharpness = float(sharpness)
        g = torch.Generator().manual_seed(seed)
        self.register_buffer("latent_map", 0.8 * torch.randn(latent_dim, 6, generator=g))
        lin = torch.linspace(-1.0, 1.0, image_size)
        v, u = torch.meshgrid(lin, lin, indexing="ij")
        self.register_buffer("uv", torch.stack([u, v]).unsqueeze(0))  # (1, 2, S, S): texture coordinates
        for name, colour in (("base", _BASE), ("stripe", _STRIPE), ("dot", _DOT)):
            self.register_buffer(f"{name}_colour", torch.tensor(colour).view(1, 3, 1, 1))

    def prior(self) -> StatePrior:
        limits = PoseRange.from_degrees(azimuth=(-60.0, 60.0), elevation=(-30.0, 50.0), inplane=(-45.0, 45.0),
                                        tx=(-0.15, 0.15), ty=(-0.15, 0.15), scale=(0.9, 1.2))
        targets = PoseRange.from_degrees(azimuth=(-45.0, 45.0), elevation=(-20.0, 40.0), inplane=(-30.0, 30.0),
                                         tx=(-0.1, 0.1), ty=(-0.1, 0.1), scale=(0.95, 1.15))
        return StatePrior(limits=limits, targets=targets, initial=(0.0, math.radians(10.0), 0.0, 0.0, 0.0, 1.0),
                          latent_limit=3.0)

    # ------------------------------------------------------------------------------------------ parts
    def appearance(self, latent: Tensor) -> Tensor:
        """(B, D) -> (B, 6) appearance parameters in (-1, 1): colour shift (3), stripe frequency, dot size, width."""
        return torch.tanh(latent @ self.latent_map)

    def texture(self, params: Tensor) -> Tensor:
        """(B, 6) -> the card's texture (B, 4, S, S): RGB in [0, 1] and alpha."""
        u, v = self.uv[:, 0:1], self.uv[:, 1:2]
        shift = params[:, 0:3].view(-1, 3, 1, 1)
        base = (self.base_colour + 0.15 * shift).clamp(0.0, 1.0)
        stripe = (self.stripe_colour - 0.15 * shift).clamp(0.0, 1.0)
        frequency = (3.0 + 1.5 * params[:, 3]).view(-1, 1, 1, 1)
        s = 0.5 + 0.5 * torch.sin(math.pi * frequency * (u + 0.3 * v))
        sigma = (0.2 * (1.0 + 0.3 * params[:, 4])).view(-1, 1, 1, 1)
        dot = torch.exp(-((u + 0.5) ** 2 + (v + 0.5) ** 2) / (2.0 * sigma**2))
        rgb = (base * s + stripe * (1.0 - s)) * (1.0 - dot) + self.dot_colour * dot
        k = self.sharpness
        alpha = torch.sigmoid(k * (0.9 - u.abs())) * torch.sigmoid(k * (0.9 - v.abs()))
        return torch.cat([rgb, alpha.expand_as(rgb[:, :1])], dim=1)

    def corners(self, rotation: Tensor, params: Tensor) -> Tensor:
        """Projected card corners (B, 4, 2), normalised image coordinates, order TL, TR, BR, BL."""
        half_w = 0.55 * (1.0 + 0.25 * params[:, 5])
        half_h = torch.full_like(half_w, 0.7)
        x = torch.stack([-half_w, half_w, half_w, -half_w], dim=1)  # (B, 4)
        y = torch.stack([-half_h, -half_h, half_h, half_h], dim=1)
        az, el = rotation[:, 0:1], rotation[:, 1:2]
        # azimuth about the vertical (y) axis, then elevation about the horizontal (x) axis
        x1, z1 = x * torch.cos(az), -x * torch.sin(az)
        y2 = y * torch.cos(el) - z1 * torch.sin(el)
        z2 = y * torch.sin(el) + z1 * torch.cos(el)
        depth = self.distance + z2
        return torch.stack([self.focal * x1 / depth, self.focal * y2 / depth], dim=-1)

    # ---------------------------------------------------------------------------------------- render
    def render(self, state: NavState) -> Tensor:
        if state.latent_dim != self.latent_dim:
            raise InvalidInputError(
                f"SpriteGenerator expects z of length {self.latent_dim}, got {state.latent_dim}; "
                "build the state with this generator's latent_dim"
            )
        dtype = self.uv.dtype
        params = self.appearance(state.latent.to(dtype))
        texture = self.texture(params).expand(state.batch_size, -1, -1, -1)
        size = self.image_size
        last = float(size - 1)
        src = torch.tensor([[0.0, 0.0], [last, 0.0], [last, last], [0.0, last]], device=texture.device, dtype=dtype)
        dst = (self.corners(state.rotation.to(dtype), params) + 1.0) * 0.5 * last
        homography = get_perspective_transform(src.expand(state.batch_size, 4, 2), dst)
        card = warp_perspective(texture, homography, (size, size), align_corners=True, padding_mode="zeros")
        alpha = card[:, 3:4]
        rgb = alpha * card[:, :3] + (1.0 - alpha)
        image = rgb * 2.0 - 1.0
        return similarity_warp(image, state.rotation[:, 2].to(dtype), state.translation.to(dtype), fill=1.0)
