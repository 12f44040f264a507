"""Gradient descent through the generator (Chen et al. 2020; the paper's GD policy), single or multi-start.

Convention: Adam runs on the state with angles in units of pi (the official ``ax = elevation / pi``
parametrisation), so the learning rates are Chen et al.'s: z 0.3, azimuth 0.03, elevation 0.01,
in-plane 0.01, tx/ty/s 0.03, betas (0.5, 0.999). The objective per sample is
``image_loss(G(state), target) + latent_reg * mean(z^2)``. After every step the state is clamped
into the prior's limits; a sample whose update would become non-finite keeps its last finite state
(GD never writes NaN into the state). The returned state is the one after the last update.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor

from navpose_core.errors import ConfigError, InvalidInputError
from navpose_core.geometry import state_rotation_matrix, rotation_error
from navpose_core.losses import loss_by_name
from navpose_core.policies.base import NavPolicyModule, Trajectory
from navpose_core.protocols import Generator, LatentEncoder, Observation, PointRenderer
from navpose_core.state import NavState, StatePrior
from navpose_core.validation import check_image_batch


@dataclass(frozen=True)
class GDConfig:
    """Options of :func:`gradient_descent` (see the module convention for units)."""

    steps: int = 50
    lr_latent: float = 0.3
    lr_azimuth: float = 0.03
    lr_elevation: float = 0.01
    lr_inplane: float = 0.01
    lr_translation: float = 0.03
    lr_scale: float = 0.03
    betas: tuple[float, float] = (0.5, 0.999)
    latent_reg: float = 1.0
    optimise_latent: bool = True
    loss: str = "ssim_l1"
    loss_options: dict[str, Any] = field(default_factory=dict)
    patch_size: int = 0
    patch_min_scale: float = 0.5

    def __post_init__(self) -> None:
        if self.steps <= 0:
            raise ConfigError(f"GD steps must be > 0, got {self.steps}")
        if self.patch_size < 0:
            raise ConfigError(f"GD patch_size must be >= 0 (0 = full image), got {self.patch_size}")


def _patch_points(batch: int, size: int, min_scale: float, generator: torch.Generator | None,
                  device: torch.device) -> Tensor:
    """A random square patch grid per sample, (B, size*size, 2) normalised (x, y) (GRAF's flexible sampler)."""
    scale = min_scale + (1.0 - min_scale) * torch.rand(batch, 1, 1, generator=generator)
    offset = (torch.rand(batch, 1, 2, generator=generator) * 2.0 - 1.0) * (1.0 - scale)
    lin = torch.linspace(-1.0, 1.0, size)
    yy, xx = torch.meshgrid(lin, lin, indexing="ij")
    base = torch.stack([xx, yy], dim=-1).view(1, -1, 2)
    return (base * scale + offset).to(device)


def _sample_image(image: Tensor, points: Tensor, size: int) -> Tensor:
    grid = points.view(points.shape[0], size, size, 2).to(image.dtype)
    return F.grid_sample(image, grid, mode="bilinear", padding_mode="border", align_corners=True)


def gradient_descent(generator: Generator, target: Tensor, init: NavState, config: GDConfig = GDConfig(),
                     prior: StatePrior | None = None, seed: int = 0) -> tuple[NavState, Tensor]:
    """Adam on (rotation, translation, z) from ``init``; returns (final state, last per-sample loss (B,))."""
    prior = prior or generator.prior()
    check_image_batch(target, generator.image_size, "target")
    init.check_finite("GD initial state")
    loss_fn = loss_by_name(config.loss, **config.loss_options).to(target.device)
    target = target.detach().clone()  # a normal tensor even when called under inference mode
    rot = init.rotation.detach().clone() / math.pi
    leaves = {
        "azimuth": rot[:, 0:1].clone().requires_grad_(True),
        "elevation": rot[:, 1:2].clone().requires_grad_(True),
        "inplane": rot[:, 2:3].clone().requires_grad_(True),
        "txy": init.translation[:, 0:2].detach().clone().requires_grad_(True),
        "scale": init.translation[:, 2:3].detach().clone().requires_grad_(True),
        "latent": init.latent.detach().clone().requires_grad_(config.optimise_latent),
    }
    lrs = {"azimuth": config.lr_azimuth, "elevation": config.lr_elevation, "inplane": config.lr_inplane,
           "txy": config.lr_translation, "scale": config.lr_scale, "latent": config.lr_latent}
    groups = [{"params": [leaves[k]], "lr": lrs[k]} for k in leaves if leaves[k].requires_grad]
    optim = torch.optim.Adam(groups, betas=config.betas)
    rng = torch.Generator().manual_seed(seed)
    use_points = config.patch_size > 0

    def assemble() -> NavState:
        r = torch.cat([leaves["azimuth"], leaves["elevation"], leaves["inplane"]], dim=1) * math.pi
        t = torch.cat([leaves["txy"], leaves["scale"]], dim=1)
        return NavState(r, t, leaves["latent"])

    last_loss = torch.full((target.shape[0],), float("inf"), device=target.device)
    for _ in range(config.steps):
        optim.zero_grad(set_to_none=True)
        state = assemble()
        if use_points:
            pts = _patch_points(target.shape[0], config.patch_size, config.patch_min_scale, rng, target.device)
            if isinstance(generator, PointRenderer):
                colours = generator.render_points(state, pts)
                rendering = colours.view(colours.shape[0], 3, config.patch_size, config.patch_size)
            else:
                rendering = _sample_image(generator.render(state), pts, config.patch_size)
            goal = _sample_image(target, pts, config.patch_size)
        else:
            rendering, goal = generator.render(state), target
        per_sample = loss_fn(rendering, goal)
        if config.latent_reg and leaves["latent"].shape[1]:
            per_sample = per_sample + config.latent_reg * (leaves["latent"] ** 2).mean(dim=1)
        per_sample.sum().backward()
        before = {k: v.detach().clone() for k, v in leaves.items()}
        optim.step()
        with torch.no_grad():
            clamped = prior.clamp(assemble())
            leaves["azimuth"].copy_(clamped.rotation[:, 0:1] / math.pi)
            leaves["elevation"].copy_(clamped.rotation[:, 1:2] / math.pi)
            leaves["inplane"].copy_(clamped.rotation[:, 2:3] / math.pi)
            leaves["txy"].copy_(clamped.translation[:, 0:2])
            leaves["scale"].copy_(clamped.translation[:, 2:3])
            leaves["latent"].copy_(clamped.latent)
            finite = torch.ones(target.shape[0], dtype=torch.bool, device=target.device)
            for v in leaves.values():
                finite &= torch.isfinite(v).all(dim=1)
            if not bool(finite.all()):
                for k, v in leaves.items():
                    v[~finite] = before[k][~finite]
            loss_now = per_sample.detach()
            last_loss = torch.where(torch.isfinite(loss_now), loss_now, last_loss)
    return assemble().detach(), last_loss


def vote(states: NavState, losses: Tensor, starts: int, symmetric: bool, topk: int = 5,
         threshold_deg: float = 10.0) -> NavState:
    """Chen et al.'s selection among multi-start results.

    ``states``/``losses`` hold B * starts results (start index fastest). Among each target's
    ``topk`` lowest-loss starts, the largest cluster of rotations within ``threshold_deg`` of a
    member wins; its lowest-loss member is returned.
    """
    b = losses.shape[0] // starts
    losses = losses.view(b, starts)
    k = min(topk, starts)
    order = losses.argsort(dim=1)[:, :k]  # (b, k) start indices, lowest loss first
    mats = state_rotation_matrix(states.rotation).view(b, starts, 3, 3)
    picked = []
    for i in range(b):
        cand = mats[i, order[i]]  # (k, 3, 3)
        a = cand.unsqueeze(1).expand(k, k, 3, 3).reshape(-1, 3, 3)
        c = cand.unsqueeze(0).expand(k, k, 3, 3).reshape(-1, 3, 3)
        dist = torch.rad2deg(rotation_error(a, c, symmetric)).view(k, k)
        support = (dist <= threshold_deg).sum(dim=1)  # cluster size around each candidate
        centre = int(torch.argmax(support))  # first max = lowest loss among ties
        members = torch.nonzero(dist[centre] <= threshold_deg).flatten()
        best = int(members.min())  # candidates are sorted by loss
        picked.append(i * starts + int(order[i, best]))
    return states.index(torch.tensor(picked, device=states.rotation.device))


class GDPolicy(NavPolicyModule):
    """The paper's GD policy: Adam through the generator for T steps, optionally from N starts.

    Args:
        generator: the simulator.
        steps: Adam steps T (paper: 50).
        starts: number of initialisations N (Chen et al.: 32); azimuths spread evenly over the
            prior's azimuth range, one latent sample per start; selection by :func:`vote`.
        start_latent_noise: std of the per-start perturbation of z0 (z0 = encoder(target) or 0).
        loss: image loss name (``ssim_l1`` default, ``l1``, ``mse``, ``perceptual``).
        loss_options: options of the loss (``perceptual`` needs ``weights_path``).
        patch_size: render only a random patch of patch_size^2 pixels per step (0 = full image).
        latent_reg: weight of mean(z^2).
        lr_scale: multiplies all of Chen's learning rates.
        lr_latent: overrides Chen's z learning rate (0.3, tuned for his VGG loss).
        seed: seed of the patch sampler and of the start latents.
    """

    policy_name = "gd"

    def __init__(self, generator: Generator, steps: int = 50, starts: int = 1, start_latent_noise: float = 0.5,
                 loss: str = "ssim_l1", loss_options: dict[str, Any] | None = None, patch_size: int = 0,
                 latent_reg: float = 1.0, lr_scale: float = 1.0, lr_latent: float | None = None,
                 use_encoder: bool = False,
                 full_azimuth: bool = False, report_dir: str | None = None, grid_samples: int = 4,
                 seed: int = 0) -> None:
        if steps <= 0:
            raise ConfigError(f"GD steps must be > 0, got {steps}")
        super().__init__(generator, steps=steps, refine_steps=0, use_encoder=use_encoder,
                         full_azimuth=full_azimuth, report_dir=report_dir, grid_samples=grid_samples)
        if starts <= 0:
            raise ConfigError(f"GD starts must be >= 1, got {starts}")
        self.save_hyperparameters(ignore=["generator"])
        self.starts = int(starts)
        self.start_latent_noise = float(start_latent_noise)
        self.seed = int(seed)
        base = GDConfig()
        lr_z = base.lr_latent if lr_latent is None else lr_latent
        self.config = GDConfig(steps=steps, lr_latent=lr_z * lr_scale, lr_azimuth=base.lr_azimuth * lr_scale,
                               lr_elevation=base.lr_elevation * lr_scale, lr_inplane=base.lr_inplane * lr_scale,
                               lr_translation=base.lr_translation * lr_scale, lr_scale=base.lr_scale * lr_scale,
                               latent_reg=latent_reg, loss=loss, loss_options=dict(loss_options or {}),
                               patch_size=patch_size)
        self._step_state: tuple[Tensor, NavState] | None = None
        # a learnable-free policy still needs one parameter for Lightning's device placement
        self.register_buffer("_device_anchor", torch.zeros(1), persistent=False)
        if starts > 1:
            self.policy_name = f"gd{starts}"

    @property
    def display_name(self) -> str:
        return self.policy_name

    def act(self, observation: Observation, generator: Generator) -> NavState:
        """One Adam-free gradient step would lose Adam's moments; GD navigates whole episodes.

        For step-wise use (e.g. inside another controller) this runs a fresh single-step GD.
        """
        cfg = GDConfig(**{**self.config.__dict__, "steps": 1})
        with torch.enable_grad():
            new, _ = gradient_descent(generator, observation.target, observation.state, cfg, self.prior, self.seed)
        return new - observation.state

    def _starts(self, target: Tensor) -> NavState:
        gen = self.generator
        b, n = target.shape[0], self.starts
        base = self.start_state(target).repeat_interleave(n)
        if n == 1:
            return base
        lo, hi = self.prior.limits.azimuth
        if self.prior.periodic_azimuth:
            az = torch.linspace(lo, hi, n + 1)[:-1]
        else:
            az = torch.linspace(lo, hi, n)
        az = az.to(target.device, target.dtype).repeat(b)
        rot = torch.cat([az.unsqueeze(1), base.rotation[:, 1:]], dim=1)
        g = torch.Generator().manual_seed(self.seed)
        noise = torch.randn(b * n, gen.latent_dim, generator=g).to(target.device, target.dtype)
        noise[::n] = 0.0  # the first start keeps z0 itself
        latent = base.latent + self.start_latent_noise * noise
        return self.prior.clamp(NavState(rot, base.translation, latent))

    def navigate(self, target: Tensor, goal: NavState | None = None, keep_frames: int = 0) -> Trajectory:
        gen = self.generator
        check_image_batch(target, gen.image_size, "target")
        init = self._starts(target)
        targets = target.repeat_interleave(self.starts, 0)
        with torch.inference_mode(False), torch.enable_grad():
            final, losses = gradient_descent(gen, targets, init, self.config, self.prior, self.seed)
        if self.starts > 1:
            final = vote(final, losses, self.starts, self.prior.symmetric)
            first = init.index(slice(0, None, self.starts))
        else:
            first = init
        traj = Trajectory([first, final])
        if keep_frames:
            with torch.no_grad():
                traj.frames = [gen.render(first)[:keep_frames].cpu(), gen.render(final)[:keep_frames].cpu()]
        return traj
