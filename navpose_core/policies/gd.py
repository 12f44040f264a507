"""The paper's GD policy: gradient descent through the generator (Chen et al. 2020), single or multi-start.

The machinery (config, descent, voting, patches, multi-start layout) lives in :mod:`navpose_core.descent`;
this module wraps it as a navigation policy. Convention: see :mod:`navpose_core.descent` (angles in units
of pi inside Adam, Chen et al.'s learning rates, the z-prior weight of the loss).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor

from navpose_core.descent import DescentResult, GDConfig, build_loss, gradient_descent, multi_starts, vote
from navpose_core.errors import ConfigError
from navpose_core.policies.base import NavPolicyModule, Trajectory
from navpose_core.protocols import Generator, Observation
from navpose_core.state import NavState
from navpose_core.validation import check_image_batch

__all__ = ["GDConfig", "DescentResult", "GDPolicy", "gradient_descent", "vote"]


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
        latent_reg: weight of mean(z^2); None (default) takes the loss's own weight
            (``navpose_core.losses.default_latent_weight``: 1 for Chen's VGG loss, 0 for SSIM+L1, as measured).
        lr_scale: multiplies all of Chen's learning rates.
        lr_latent: overrides Chen's z learning rate (0.3, tuned for his VGG loss).
        return_best: return each start's lowest-objective state (default; ``GDConfig.return_best``), False the
            state after the last update (Chen et al.'s loop).
        seed: seed of the patch sampler and of the start latents.
    """

    policy_name = "gd"
    _outside_modules = NavPolicyModule._outside_modules + ("_loss_fn",)

    def __init__(self, generator: Generator, steps: int = 50, starts: int = 1, start_latent_noise: float = 0.5,
                 loss: str = "ssim_l1", loss_options: dict[str, Any] | None = None, patch_size: int = 0,
                 latent_reg: float | None = None, lr_scale: float = 1.0, lr_latent: float | None = None,
                 use_encoder: bool = False,
                 full_azimuth: bool = False, report_dir: str | None = None, grid_samples: int = 4,
                 seed: int = 0, return_best: bool = True) -> None:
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
                               patch_size=patch_size, return_best=return_best)
        object.__setattr__(self, "_loss_fn", build_loss(self.config))  # once; out of the state dict
        # a learnable-free policy still needs one parameter for Lightning's device placement
        self.register_buffer("_device_anchor", torch.zeros(1), persistent=False)
        if starts > 1:
            self.policy_name = f"gd{starts}"

    @property
    def display_name(self) -> str:
        return self.policy_name

    def act(self, observation: Observation, generator: Generator) -> NavState:
        """One Adam-free gradient step would lose Adam's moments; GD navigates whole episodes.

        For step-wise use (e.g. inside another controller) this runs a fresh single-step GD and returns its update
        (never the best-state fallback, which would be a zero action repeated forever from the same state).
        """
        cfg = self.config.replace(steps=1, return_best=False)
        with torch.enable_grad():
            new = gradient_descent(generator, observation.target, observation.state, cfg, self.prior, self.seed,
                                   loss_fn=self._loss_fn).state
        return new - observation.state

    def _starts(self, target: Tensor, start: NavState | None = None) -> NavState:
        base = start if start is not None else self.start_state(target)
        return multi_starts(base.to(target.device, target.dtype), self.prior, self.starts, self.start_latent_noise,
                            self.seed)

    def navigate(self, target: Tensor, goal: NavState | None = None, keep_frames: int = 0,
                 start: NavState | None = None) -> Trajectory:
        """GD from ``start`` (default: the mean pose, z0 = 0 or the encoder's); multi-start spreads around it."""
        gen = self.generator
        check_image_batch(target, gen.image_size, "target")
        init = self._starts(target, start)
        targets = target.repeat_interleave(self.starts, 0)
        with torch.inference_mode(False), torch.enable_grad():
            result = gradient_descent(gen, targets, init, self.config, self.prior, self.seed, check_target=False,
                                      loss_fn=self._loss_fn)
        final = result.state
        if self.starts > 1:
            final = vote(final, result.loss, self.starts, self.prior.symmetric)
            first = init.index(slice(0, None, self.starts))
        else:
            first = init
        traj = Trajectory([first, final])
        if keep_frames:
            with torch.no_grad():
                traj.frames = [gen.render(first)[:keep_frames].cpu(), gen.render(final)[:keep_frames].cpu()]
        return traj
