"""Gradient descent through the generator (Chen et al. 2020): its config, the descent, multi-start voting, patches.

This is the machinery behind the GD policy (:class:`navpose_core.policies.gd.GDPolicy`) and behind
the refinement every policy can run after its own steps (the paper's hybrid, ``X+gd``). It sits beside
:mod:`navpose_core.env` and imports nothing from :mod:`navpose_core.policies`.

Convention: Adam runs on the state with angles in units of pi (the official ``ax = elevation / pi``
parametrisation), so the learning rates are Chen et al.'s: z 0.3, azimuth 0.03, elevation 0.01,
in-plane 0.01, tx/ty/s 0.03, betas (0.5, 0.999). The objective per sample is
``image_loss(G(state), target) + w * mean(z^2)``, where the z-prior weight ``w`` belongs to the image
loss (each loss class states its ``latent_weight``, e.g. 1 for Chen's VGG loss; ``GDConfig.latent_reg``
overrides it). After every step the state is clamped into the prior's limits; a sample whose update
would become non-finite keeps its last finite state (GD never writes NaN into the state).

Returned state (``GDConfig.return_best``, default True): per sample, the state with the lowest objective
GD evaluated. Full-image GD compares the states it rendered at its steps (the initial state and the
state after each update but the last) and the state after the last update, evaluated once more
without gradient (one extra forward render per call); ties keep the earlier state, non-finite
objectives never win. GD therefore never returns a state whose objective is above the initial
state's; with a z-prior weight of 0 (SSIM+L1's default) that is "GD never makes the image worse".
Patch GD's per-step objective is on a random patch per step, so its values are not comparable across
steps: there "best" compares only the initial state and the state after the last update, both on the
full image (two extra forward renders per call, no per-step full render). ``return_best`` False gives
the old semantics: the state after the last update, ``loss`` that of the state before it.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any, Mapping

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from navpose_core.errors import ConfigError
from navpose_core.geometry import rotation_error, state_rotation_matrix
from navpose_core.losses import LOSSES, default_latent_weight, loss_by_name
from navpose_core.protocols import Generator, PointRenderer
from navpose_core.state import NavState, StatePrior
from navpose_core.validation import check_image_batch


DECAYS = ("none", "cosine", "step")


def translation_lr_factor(config: "GDConfig", step: int) -> float:
    """The factor on the (tx, ty, s) learning rates at ``step`` (0-based) under ``config.translation_decay``."""
    d = min(config.decay_steps, config.steps)
    j = step - (config.steps - d)
    if config.translation_decay == "none" or j < 0:
        return 1.0
    if config.translation_decay == "cosine":
        return 0.5 * (1.0 + math.cos(math.pi * j / d))
    return 0.1 if j >= d - d // 2 else 0.3


@dataclass(frozen=True)
class GDConfig:
    """Options of :func:`gradient_descent` (see the module convention for units).

    ``latent_reg`` None uses the loss's own z-prior weight (:func:`navpose_core.losses.default_latent_weight`);
    ``loss_options`` go to the loss's constructor (``perceptual`` needs ``weights_path``); ``patch_size`` > 0
    renders only a random square patch of that side per step (GRAF's sampler, scales in [patch_min_scale, 1]);
    ``return_best`` returns each sample's lowest-objective state (see the module's convention), False the state
    after the last update. Schedules (off by default): ``translation_warmup`` k > 0 updates only (tx, ty, s) in
    the first k steps (rotation and z learning rates 0, their Adam moments still accumulate); ``translation_decay``
    ``"cosine"`` scales the (tx, ty, s) learning rates by ``0.5 (1 + cos(pi j / D))`` in the last D =
    ``decay_steps`` steps (j = 0 .. D-1), ``"step"`` by 0.3 in the last D steps and 0.1 in the last D // 2.
    """

    steps: int = 50
    lr_latent: float = 0.3
    lr_azimuth: float = 0.03
    lr_elevation: float = 0.01
    lr_inplane: float = 0.01
    lr_translation: float = 0.03
    lr_scale: float = 0.03
    betas: tuple[float, float] = (0.5, 0.999)
    latent_reg: float | None = None
    optimise_latent: bool = True
    loss: str = "ssim_l1"
    loss_options: dict[str, Any] = field(default_factory=dict)
    patch_size: int = 0
    patch_min_scale: float = 0.5
    return_best: bool = True
    translation_warmup: int = 0
    translation_decay: str = "none"
    decay_steps: int = 20

    def __post_init__(self) -> None:
        if self.steps <= 0:
            raise ConfigError(f"GD steps must be > 0, got {self.steps}")
        if self.patch_size < 0:
            raise ConfigError(f"GD patch_size must be >= 0 (0 = full image), got {self.patch_size}")
        if self.loss not in LOSSES:
            raise ConfigError(f"unknown GD image loss {self.loss!r}; choose one of {sorted(LOSSES)}")
        if self.latent_reg is not None and not self.latent_reg >= 0:
            raise ConfigError(f"GD latent_reg must be >= 0 (or None for the loss's own weight), got {self.latent_reg}")
        if self.translation_warmup < 0:
            raise ConfigError(f"GD translation_warmup must be >= 0, got {self.translation_warmup}")
        if self.translation_decay not in DECAYS:
            raise ConfigError(f"GD translation_decay must be one of {DECAYS}, got {self.translation_decay!r}")
        if self.decay_steps <= 0:
            raise ConfigError(f"GD decay_steps must be > 0, got {self.decay_steps}")
        if not 0.0 < self.patch_min_scale <= 1.0:
            raise ConfigError(f"GD patch_min_scale must lie in (0, 1], got {self.patch_min_scale}")
        object.__setattr__(self, "betas", tuple(float(b) for b in self.betas))
        object.__setattr__(self, "loss_options", dict(self.loss_options or {}))

    @property
    def latent_weight(self) -> float:
        """The z-prior weight in force: ``latent_reg`` or, when None, the loss's own default."""
        return default_latent_weight(self.loss) if self.latent_reg is None else float(self.latent_reg)

    def replace(self, **changes: Any) -> "GDConfig":
        return GDConfig(**{**self.as_dict(), **changes})

    def as_dict(self) -> dict[str, Any]:
        """Plain values only (checkpoint hyper-parameters load with ``weights_only=True``)."""
        out = asdict(self)
        out["betas"] = list(self.betas)
        return out

    @classmethod
    def from_value(cls, value: "GDConfig | Mapping[str, Any] | None") -> "GDConfig":
        """A config from a GDConfig, a mapping of its fields (e.g. saved hyper-parameters) or None (defaults)."""
        if value is None:
            return cls()
        if isinstance(value, GDConfig):
            return value
        if not isinstance(value, Mapping):
            raise ConfigError(f"a GD config must be a GDConfig or a mapping of its fields, got {type(value).__name__}")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(value) - known)
        if unknown:
            raise ConfigError(f"unknown GD option(s) {unknown}; valid: {sorted(known)}")
        return cls(**dict(value))


@dataclass
class DescentResult:
    """What :func:`gradient_descent` returns.

    Convention (``return_best`` True, the default): ``state`` each sample's lowest-objective state (module
    docstring); ``loss`` (B,) its objective (image loss + z prior; full image, also in patch mode), so GD-32's
    vote and the hybrid's refinement see the best states; ``start_image_loss`` (B,) the full image loss of the
    initial state; ``final_image_loss`` (B,) the full image loss of the returned state (free in full-image
    mode; only when asked). ``return_best`` False (Chen et al.'s loop): ``state`` after the last update,
    ``loss`` the objective of the state before it (as Chen et al. vote), ``start_image_loss`` the first step's
    image loss (a patch's in patch mode), ``final_image_loss`` one extra full render when asked.
    """

    state: NavState
    loss: Tensor
    start_image_loss: Tensor
    final_image_loss: Tensor | None = None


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


def build_loss(config: GDConfig) -> nn.Module:
    """The image loss of ``config`` (built once per policy: a perceptual loss loads its weights file)."""
    return loss_by_name(config.loss, **config.loss_options)


def gradient_descent(generator: Generator, target: Tensor, init: NavState, config: GDConfig = GDConfig(),
                     prior: StatePrior | None = None, seed: int = 0, final_image_loss: bool = False,
                     check_target: bool = True, loss_fn: nn.Module | None = None) -> DescentResult:
    """Adam on (rotation, translation, z) from ``init`` towards ``target`` (B, 3, S, S) RGB in [-1, 1].

    ``check_target`` False skips the target's validation (for callers that validated it already);
    ``final_image_loss`` True reports the returned state's full image loss (free with ``return_best`` in
    full-image mode, else one extra render); ``loss_fn`` is
    ``build_loss(config)`` built by the caller once (default: built here).
    """
    prior = prior or generator.prior()
    if check_target:
        check_image_batch(target, generator.image_size, "target")
    init.check_finite("GD initial state")
    loss_fn = (loss_fn if loss_fn is not None else build_loss(config)).to(target.device)
    latent_weight = config.latent_weight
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
    names = [k for k in leaves if leaves[k].requires_grad]
    groups = [{"params": [leaves[k]], "lr": lrs[k]} for k in names]
    optim = torch.optim.Adam(groups, betas=config.betas)
    scheduled = config.translation_warmup > 0 or config.translation_decay != "none"

    def set_learning_rates(step: int) -> None:
        factor = translation_lr_factor(config, step)
        for name, group in zip(names, optim.param_groups):
            if name in ("txy", "scale"):
                group["lr"] = lrs[name] * factor
            else:
                group["lr"] = 0.0 if step < config.translation_warmup else lrs[name]
    rng = torch.Generator().manual_seed(seed)
    use_points = config.patch_size > 0

    def assemble() -> NavState:
        r = torch.cat([leaves["azimuth"], leaves["elevation"], leaves["inplane"]], dim=1) * math.pi
        t = torch.cat([leaves["txy"], leaves["scale"]], dim=1)
        return NavState(r, t, leaves["latent"])

    def objective(state: NavState) -> tuple[Tensor, Tensor]:
        """(objective, image loss) of ``state`` on the full image, without gradient."""
        with torch.no_grad():
            image = loss_fn(generator.render(state), target).detach()
            total = image + latent_weight * (state.latent ** 2).mean(dim=1) if latent_weight and state.latent.shape[1] \
                else image
        return total, image

    def keep_better(state: NavState, total: Tensor, image: Tensor) -> None:
        """Per sample, ``state`` replaces the best one where its objective is finite and strictly lower."""
        nonlocal best_state, best_loss, best_image
        better = torch.isfinite(total) & (total < best_loss)
        if best_state is None:
            best_state = NavState(state.rotation.detach().clone(), state.translation.detach().clone(),
                                  state.latent.detach().clone())
        else:
            m = better.unsqueeze(1)
            best_state = NavState(torch.where(m, state.rotation.detach(), best_state.rotation),
                                  torch.where(m, state.translation.detach(), best_state.translation),
                                  torch.where(m, state.latent.detach(), best_state.latent))
        best_loss = torch.where(better, total, best_loss)
        best_image = torch.where(better, image, best_image)

    n = target.shape[0]
    last_loss = torch.full((n,), float("inf"), device=target.device)
    start_image = last_loss
    best_state: NavState | None = None
    best_loss = torch.full((n,), float("inf"), device=target.device)
    best_image = torch.full((n,), float("inf"), device=target.device)
    track = config.return_best
    if track:
        keep_better(init, torch.full((n,), float("inf"), device=target.device), best_image)  # the fallback state
        if use_points:  # patch losses are not comparable across steps: the start is scored on the full image
            start_total, start_image = objective(assemble().detach())
            keep_better(assemble().detach(), start_total, start_image)
    for step in range(config.steps):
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
        image_term = loss_fn(rendering, goal)
        if step == 0 and not (track and use_points):
            start_image = image_term.detach().clone()
        per_sample = image_term
        if latent_weight and leaves["latent"].shape[1]:
            per_sample = per_sample + latent_weight * (leaves["latent"] ** 2).mean(dim=1)
        per_sample.sum().backward()
        before = {k: v.detach().clone() for k, v in leaves.items()}
        if scheduled:
            set_learning_rates(step)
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
            if track and not use_points:  # the state just rendered (before this update), full image
                rendered = NavState(torch.cat([before["azimuth"], before["elevation"], before["inplane"]], dim=1)
                                    * math.pi, torch.cat([before["txy"], before["scale"]], dim=1), before["latent"])
                keep_better(rendered, loss_now, image_term.detach())
    final = assemble().detach()
    if track:
        final_total, final_image = objective(final)
        keep_better(final, final_total, final_image)
        assert best_state is not None
        result = DescentResult(best_state, best_loss, start_image)
        if final_image_loss:
            result.final_image_loss = best_image
        return result
    result = DescentResult(final, last_loss, start_image)
    if final_image_loss:
        with torch.no_grad():
            result.final_image_loss = loss_fn(generator.render(final), target).detach()
    return result


def silhouette(images: Tensor, threshold: float = 0.05) -> Tensor:
    """(B, H, W) foreground of images on a white background: pixels at least ``2 * threshold`` darker than white
    (the mean over RGB in [-1, 1])."""
    return (((1.0 - images.mean(1)) / 2.0) > threshold).to(images.dtype)


def _moments(weights: Tensor) -> tuple[Tensor, Tensor]:
    """Centroid (B, 2) (x, y normalised, align_corners=True) and sqrt(area) (B,) in normalised units."""
    size = weights.shape[-1]
    g = torch.linspace(-1.0, 1.0, size, device=weights.device, dtype=weights.dtype)
    total = weights.flatten(1).sum(1)
    safe = total.clamp_min(1.0)
    cx = (weights * g[None, None, :]).flatten(1).sum(1) / safe
    cy = (weights * g[None, :, None]).flatten(1).sum(1) / safe
    return torch.stack([cx, cy], 1), total.sqrt() * (2.0 / (size - 1))


def silhouette_translation(generator: Generator, target: Tensor, base: NavState, prior: StatePrior,
                           mask: Tensor | None = None, min_pixels: int = 4) -> NavState:
    """``base`` with (tx, ty, s) set from the target's silhouette moments (an optional GD initialisation).

    The reference is the generator's image of ``base`` at (tx, ty, s) = (0, 0, 1); the target's silhouette is
    ``mask`` (B, 1, H, W) where one exists (a dataset render's object mask), else :func:`silhouette` of the
    target. With the warp's convention (the output samples the centred image at ``s (R p + t)``), a centred
    silhouette of centroid c and size r appears at ``R^T (c / s - t)`` with size r / s, so s = r_ref / r_target
    (sizes are sqrt(area)) and t = c_ref / s - R c_target (R of base's in-plane angle). Targets with fewer
    than ``min_pixels`` foreground pixels keep base's translation; the result is clamped into the prior.
    """
    with torch.no_grad():
        centred = NavState(base.rotation, torch.tensor([[0.0, 0.0, 1.0]], dtype=base.translation.dtype,
                                                       device=base.translation.device).expand_as(base.translation),
                           base.latent)
        c_ref, r_ref = _moments(silhouette(generator.render(centred)))
        w = mask[:, 0].to(target.dtype) if mask is not None else silhouette(target)
        c_tgt, r_tgt = _moments(w)
        s = r_ref / r_tgt.clamp_min(1e-6)
        a = base.rotation[:, 2]
        cos, sin = torch.cos(a), torch.sin(a)
        rc = torch.stack([cos * c_tgt[:, 0] - sin * c_tgt[:, 1], sin * c_tgt[:, 0] + cos * c_tgt[:, 1]], 1)
        t = c_ref / s.unsqueeze(1) - rc
        est = torch.cat([t, s.unsqueeze(1)], 1)
        ok = (w.flatten(1).sum(1) >= min_pixels) & (r_ref > 0) & torch.isfinite(est).all(1)
        translation = torch.where(ok.unsqueeze(1), est, base.translation)
        return prior.clamp(NavState(base.rotation, translation, base.latent))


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


def multi_starts(base: NavState, prior: StatePrior, starts: int, latent_noise: float, seed: int) -> NavState:
    """``starts`` initialisations per sample of ``base`` (start index fastest), Chen et al.'s layout.

    Azimuths spread evenly over the prior's azimuth range (the last point dropped when periodic); the
    other pose components are the base's; z = base z + ``latent_noise`` * N(0, 1) (the first start keeps
    the base z itself). Convention: radians, as :mod:`navpose_core.state`.
    """
    b, n = base.batch_size, starts
    rep = base.repeat_interleave(n)
    if n == 1:
        return rep
    device, dtype = base.rotation.device, base.rotation.dtype
    lo, hi = prior.limits.azimuth
    az = torch.linspace(lo, hi, n + 1)[:-1] if prior.periodic_azimuth else torch.linspace(lo, hi, n)
    az = az.to(device, dtype).repeat(b)
    rot = torch.cat([az.unsqueeze(1), rep.rotation[:, 1:]], dim=1)
    g = torch.Generator().manual_seed(seed)
    noise = torch.randn(b * n, base.latent_dim, generator=g).to(device, dtype)
    noise[::n] = 0.0  # the first start keeps z0 itself
    return prior.clamp(NavState(rot, rep.translation, rep.latent + latent_noise * noise))


__all__ = ["GDConfig", "DescentResult", "build_loss", "gradient_descent", "vote", "multi_starts", "silhouette",
           "silhouette_translation", "translation_lr_factor"]
