"""``GrafGenerator``: GRAF's generative radiance field as a navpose generator (entry point ``graf``).

Convention: state (azimuth, elevation) -> GRAF camera on the sphere by :mod:`navpose_graf.camera`
(``theta = azimuth``, ``phi = pi/2 - elevation``, radius fixed by the config); the field renders the centred
image; in-plane rotation and (tx, ty, s) are applied by ``navpose_core.warp.similarity_warp`` (``warp_points``
for :meth:`GrafGenerator.render_points`). Images are RGB in [-1, 1] (``rgb * 2 - 1``), white outside the
warp when the config has a white background, black otherwise. z = [z_shape | z_app] ~ N(0, I).
"""

from __future__ import annotations

import math
from typing import Any

import torch
from torch import Tensor, nn

from navpose_core.data.pose_ranges import prior_from_meta
from navpose_core.errors import CheckpointError, ConfigError, InvalidInputError
from navpose_core.protocols import Generator
from navpose_core.state import NavState, PoseRange, StatePrior
from navpose_core.warp import out_of_bounds, similarity_warp, warp_points
from navpose_graf.camera import rays_for_points, state_camera
from navpose_graf.checkpoint import parse_checkpoint, read_checkpoint
from navpose_graf.config import GrafConfig, preset as get_preset
from navpose_graf.encoder import ConvEncoder, EncoderConfig
from navpose_graf.nerf import ConditionalNeRF
from navpose_graf.rendering import RayOutputs, RenderOptions, render_rays

RANDOM = "random"
SHIPPED: dict[str, str] = {"car": "car.pt"}
"""Checkpoints shipped as package data (``navpose_graf/checkpoints/``), by name."""


def shipped_checkpoint(name: str) -> str:
    """The file path of a shipped checkpoint (``car``); a clear error when the package data is missing."""
    from importlib.resources import files

    path = files("navpose_graf").joinpath("checkpoints", SHIPPED[name])
    if not path.is_file():
        raise CheckpointError(f"the shipped GRAF checkpoint {name!r} is missing from the installed package ({path}); "
                              "reinstall navpose-generator-graf, or pass checkpoint=PATH")
    return str(path)


def render_view_points(net: ConditionalNeRF, config: GrafConfig, azimuth: Tensor, elevation: Tensor, z: Tensor,
                       points: Tensor, image_size: int, opts: RenderOptions, keep_raw: bool = False,
                       generator: torch.Generator | None = None,
                       image_offset: tuple[float, float] = (0.0, 0.0)) -> RayOutputs:
    """Render the centred view of (azimuth, elevation, z) at normalised points (B, N, 2) of an image of side
    ``image_size``; returns per-ray outputs flattened over (B, N).

    ``image_offset``: the field's learned principal-point offset in normalised units of this ``image_size``
    (:mod:`navpose_graf.checkpoint`, :func:`offset_at_size`), undone by casting each point's ray through the point
    moved by it.
    """
    if image_offset[0] or image_offset[1]:
        points = points + torch.tensor(image_offset, dtype=points.dtype, device=points.device)
    b, n = points.shape[:2]
    rot, pos = state_camera(azimuth, elevation, config.radius)
    rays_o, rays_d = rays_for_points(rot, pos, points, image_size, config.focal(image_size),
                                     config.centred_principal)
    z_rays = z.unsqueeze(1).expand(b, n, z.shape[1]).reshape(b * n, -1)
    return render_rays(net, rays_o.reshape(b * n, 3), rays_d.reshape(b * n, 3), z_rays, opts, keep_raw, generator)


def offset_at_size(offset: tuple[float, float], trained_size: int, image_size: int) -> tuple[float, float]:
    """A normalised offset learned at side ``trained_size``, in normalised units at side ``image_size``.

    Convention: the offset is a fixed fraction of the image width; normalised units (``align_corners=True``)
    are 2 / (S - 1) per pixel, so ``d_S = d_T (T - 1) / T * S / (S - 1)``.
    """
    scale = (trained_size - 1) / trained_size * image_size / (image_size - 1)
    return (offset[0] * scale, offset[1] * scale)


def pixel_grid_points(size: int, batch: int, dtype: torch.dtype, device: torch.device) -> Tensor:
    """Normalised coordinates whose pixel coordinates are exactly the integers 0..size-1 (row-major)."""
    idx = torch.arange(size, dtype=dtype, device=device)
    lin = idx * (2.0 / (size - 1)) - 1.0 if size > 1 else torch.zeros(1, dtype=dtype, device=device)
    yy, xx = torch.meshgrid(lin, lin, indexing="ij")
    return torch.stack([xx, yy], dim=-1).reshape(1, size * size, 2).expand(batch, -1, -1)


class GrafGenerator(nn.Module, Generator):
    """GRAF radiance-field generator.

    Args:
        checkpoint: a shipped name (``car``: the procedural-car field trained with ``navpose-graf-train --objective
            posed``, with its z encoder; the default), a path of a GRAF checkpoint (navpose layout from
            ``navpose-graf-train``, or the original GAN_stability layout with ``generator_test``), or ``"random"``
            for untrained weights (tests only). ``None`` is an error: an untrained generator is never used silently.
        preset: configuration to insist on (``carla`` = the original size, ``cpu`` = small). For a navpose
            checkpoint ``None`` uses the embedded config and a different preset is refused; an original
            checkpoint stores no camera, so ``None`` means ``carla``.
        image_size: render side in pixels (any; the field is resolution-free). ``None``: the config's.
        n_samples: samples per ray. ``None``: the config's.
        chunk: rays per network call (bounds memory). ``None``: the config's.
        use_ema: render with the EMA weights (``generator_test``), as GRAF's evaluation does.
        grad_checkpoint: recompute chunks in backward so a differentiable render keeps only one chunk's graph.
        seed: initialisation seed when ``checkpoint="random"``.

    A generator whose checkpoint holds a z encoder also has ``encode(image) -> z`` (the ``LatentEncoder``
    protocol); without one, ``hasattr(generator, "encode")`` is False.
    """

    @classmethod
    def conformance_example(cls) -> "GrafGenerator":
        """The shipped car at 16 px and 8 samples per ray for ``navpose plugins check graf`` (fast)."""
        return cls(image_size=16, n_samples=8)

    def __init__(self, checkpoint: str | None = "car", preset: str | None = None, image_size: int | None = None,
                 n_samples: int | None = None, chunk: int | None = None, use_ema: bool = True,
                 grad_checkpoint: bool = True, seed: int = 0) -> None:
        super().__init__()
        encoder_state: dict[str, Tensor] | None = None
        encoder_cfg: dict[str, Any] | None = None
        self.category_facts: dict[str, Any] | None = None
        trained_offset, trained_size = (0.0, 0.0), 2
        if checkpoint is None:
            raise CheckpointError(
                "GrafGenerator has no checkpoint: it is untrained. Train one with `navpose-graf-train` and pass "
                "checkpoint=PATH (or --generator.checkpoint PATH); checkpoint='random' gives random weights for tests"
            )
        if checkpoint == RANDOM:
            config = get_preset(preset or "carla")
            nerf_state = None
        else:
            if checkpoint in SHIPPED:
                checkpoint = shipped_checkpoint(checkpoint)
            requested = get_preset(preset) if preset is not None else None
            parsed = parse_checkpoint(read_checkpoint(checkpoint), requested, use_ema, source=f"checkpoint {checkpoint!r}")
            config, nerf_state = parsed.config, parsed.nerf_state
            encoder_state, encoder_cfg = parsed.encoder_state, parsed.encoder_config
            self.category_facts = parsed.category_facts
            trained_offset, trained_size = parsed.image_offset, parsed.config.image_size
        self.config = config.with_render(image_size=image_size, n_samples=n_samples, chunk=chunk)
        self.image_offset: tuple[float, float] = offset_at_size(trained_offset, trained_size, self.config.image_size)
        """The field's principal-point offset at this image size (normalised; :mod:`navpose_graf.checkpoint`),
        undone in every render; set it to (0, 0) to see the field as trained."""
        self.grad_checkpoint = bool(grad_checkpoint)
        if checkpoint == RANDOM:
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(seed)
                self.nerf = ConditionalNeRF(self.config)
        else:
            self.nerf = ConditionalNeRF(self.config)
            try:
                self.nerf.load_state_dict(nerf_state)
            except RuntimeError as exc:
                raise CheckpointError(f"checkpoint {checkpoint!r} does not fit the GRAF network of its config: {exc}") from exc
        self.encoder: ConvEncoder | None = None
        if encoder_state is not None:
            self.set_encoder(ConvEncoder(EncoderConfig.from_dict(encoder_cfg or {})))
            try:
                self.encoder.load_state_dict(encoder_state)  # type: ignore[union-attr]
            except RuntimeError as exc:
                raise CheckpointError(f"checkpoint {checkpoint!r} holds an encoder that does not fit its config: {exc}") from exc
        self.requires_grad_(False)

    # ---------------------------------------------------------------------------------------------- contract
    @property
    def latent_dim(self) -> int:  # type: ignore[override]
        return self.config.latent_dim

    @property
    def image_size(self) -> int:  # type: ignore[override]
        return self.config.image_size

    @property
    def category(self) -> str:  # type: ignore[override]
        return str((self.category_facts or {}).get("category") or self.config.category)

    def prior(self) -> StatePrior:
        """GRAF CARLA-like navigation space.

        Convention: azimuth over the config's u range (the full circle, periodic, for u in [0, 1]); elevation
        over the config's polar range (``pi/2 - arccos(1 - 2v)``, CARLA: 5..90 deg); in-plane within
        +-``inplane_deg``; s in [0.9, 1.2]; tx, ty in [-0.2, 0.2]; z ~ N(0, 1) clamped to +-3. A field trained on a
        user's category (``navpose data synth --meshes``) navigates the pose ranges its data's meta.json records
        (``category_facts``, :func:`navpose_core.data.pose_ranges.prior_from_meta`) instead.
        """
        facts_prior = prior_from_meta(self.category_facts or {})
        if facts_prior is not None:
            return facts_prior
        cfg = self.config
        el = cfg.elevation_range()
        u0, u1 = cfg.u_range
        full = (u1 - u0) >= 1.0 - 1e-9
        az = (-math.pi, math.pi) if full else (2 * math.pi * u0, 2 * math.pi * u1)
        ip = math.radians(cfg.inplane_deg)
        limits = PoseRange(azimuth=az, elevation=el, inplane=(-ip, ip), tx=(-0.2, 0.2), ty=(-0.2, 0.2), scale=(0.9, 1.2))
        initial = (0.0 if full else 0.5 * (az[0] + az[1]), 0.5 * (el[0] + el[1]), 0.0, 0.0, 0.0, 1.0)
        return StatePrior(limits=limits, targets=limits, initial=initial, latent_limit=3.0, latent_std=1.0,
                          periodic_azimuth=full, symmetric=False)

    def render(self, state: NavState) -> Tensor:
        """(B, 3, S, S) RGB in [-1, 1] of the states (S = ``image_size``)."""
        z = self._check_state(state)
        s = self.config.image_size
        pts = pixel_grid_points(s, state.batch_size, z.dtype, z.device)
        out = render_view_points(self.nerf, self.config, state.rotation[:, 0].to(z.dtype), state.rotation[:, 1].to(z.dtype),
                                 z, pts, s, self._opts(), image_offset=self.image_offset)
        img = (out.rgb * 2.0 - 1.0).view(state.batch_size, s, s, 3).permute(0, 3, 1, 2)
        return similarity_warp(img, state.rotation[:, 2].to(z.dtype), state.translation.to(z.dtype), fill=self._fill())

    def render_points(self, state: NavState, points: Tensor) -> Tensor:
        """(B, 3, N) colours at normalised points (B, N, 2) of the final (warped) image; rays only for those pixels.

        Convention: points (x, y) in [-1, 1], x right, y down, ``align_corners=True``; a point whose warped source
        leaves [-1, 1] is the background fill, as in :meth:`render`.
        """
        z = self._check_state(state)
        if points.ndim != 3 or points.shape[0] != state.batch_size or points.shape[2] != 2:
            raise InvalidInputError(f"render_points expects points (B={state.batch_size}, N, 2), got {tuple(points.shape)}")
        points = points.to(z.dtype)
        src = warp_points(points, state.rotation[:, 2].to(z.dtype), state.translation.to(z.dtype))
        s = self.config.image_size
        out = render_view_points(self.nerf, self.config, state.rotation[:, 0].to(z.dtype), state.rotation[:, 1].to(z.dtype),
                                 z, src, s, self._opts(), image_offset=self.image_offset)
        rgb = (out.rgb * 2.0 - 1.0).view(state.batch_size, points.shape[1], 3)
        outside = out_of_bounds(src.unsqueeze(1)).squeeze(1).unsqueeze(-1)  # (B, N, 1)
        rgb = torch.where(outside, torch.full_like(rgb, self._fill()), rgb)
        return rgb.permute(0, 2, 1)

    # ---------------------------------------------------------------------------------------------- encoder
    def set_encoder(self, encoder: ConvEncoder | None) -> None:
        """Attach (or remove) the z encoder; ``encode`` exists exactly while one is attached."""
        if encoder is not None and encoder.config.latent_dim != self.latent_dim:
            raise ConfigError(f"the encoder predicts z of length {encoder.config.latent_dim}, the generator needs {self.latent_dim}")
        self.encoder = encoder
        if encoder is not None:
            encoder.requires_grad_(False)

    def __getattr__(self, name: str) -> Any:
        if name == "encode":
            modules = self.__dict__.get("_modules", {})
            if modules.get("encoder") is not None:
                return self._encode
            raise AttributeError("this GrafGenerator has no z encoder (train one with `navpose-graf-train-encoder`)")
        return super().__getattr__(name)

    def _encode(self, image: Tensor) -> Tensor:
        """(B, 3, H, W) RGB in [-1, 1] -> z (B, latent_dim), clamped to the prior's +-3."""
        assert self.encoder is not None
        return self.encoder(image.to(next(self.encoder.parameters()).dtype)).clamp(-3.0, 3.0)

    # ---------------------------------------------------------------------------------------------- helpers
    def _opts(self) -> RenderOptions:
        c = self.config
        return RenderOptions(near=c.near, far=c.far, n_samples=c.n_samples, white_bkgd=c.white_bkgd, chunk=c.chunk,
                             grad_checkpoint=self.grad_checkpoint, bound_radius=c.bound_radius)

    def _fill(self) -> float:
        return 1.0 if self.config.white_bkgd else -1.0

    def _check_state(self, state: NavState) -> Tensor:
        if not isinstance(state, NavState):
            raise InvalidInputError(f"GrafGenerator.render expects a NavState, got {type(state).__name__}")
        if state.latent_dim != self.latent_dim:
            raise InvalidInputError(
                f"GrafGenerator expects z of length {self.latent_dim} ({self.config.dim_shape} shape + "
                f"{self.config.dim_appearance} appearance), got {state.latent_dim}; sample z with "
                "generator.prior().sample(batch, generator.latent_dim)"
            )
        param = next(self.nerf.parameters())
        return state.latent.to(device=param.device, dtype=param.dtype)
