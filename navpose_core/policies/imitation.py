"""Behaviour cloning and DAgger: one imitation trainer, two ways of growing its data.

Both train the paper's policy network (:class:`navpose_core.networks.PolicyNetwork`) with eq. (5)
against the simulator's expert (the residual to the goal). Each epoch is a *round*: at its end the
training set grows by ``samples_per_round`` labelled samples and the next epoch trains on the whole
aggregate (the trainer reloads its dataloaders every epoch):

* ``bc``: off-policy samples: a goal drawn from the category prior and a state that is either random (drawn
  from the prior too) or, with probability ``start_fraction``, the episode start (the state every test
  episode begins in);
* ``dagger``: on-policy samples: episodes from the mean pose towards sampled goals, driven by the
  current policy (or, per sample and step, by the expert with probability beta_r =
  beta * beta_decay^r), every visited state labelled by the expert.

Round 0 (before the first epoch) is the same off-policy set for both (``initial_samples`` of them).
The label is the expert residual clipped to what one action can do (``clip_expert``). Samples are stored as
(goal, state) vectors; images are rendered from them on the fly, so the aggregate is small, exact
and saved in every checkpoint with the round counter: ``--ckpt_path`` resumes with the same data.

The parts, as imitation's DAgger and Lightning's DQN example separate them: the aggregate (goals, states,
render cache, trimming, state dict, epoch loader) is :class:`navpose_core.data.aggregate.ImitationAggregate`;
the beta schedule, the off-policy sampler and the rollout collector that drives
:class:`~navpose_core.env.NavSimulator` are in :mod:`navpose_core.policies.rollouts`; the expert is
:func:`navpose_core.expert.expert_action`. This module keeps the network, the loss, ``training_step``, the
round hook (:class:`AggregationCallback`) and the checkpoint layout.

Convention: the network's raw actions map to state increments by
:class:`navpose_core.networks.ActionMapping` (angles x ANGLE_ACTION_SCALE = pi/2, translation x 1,
z x latent_action_scale); the k-th inference step is scaled by ``step_decay ** k``.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import lightning as L
import torch
from torch import Tensor
from torch.utils.data import DataLoader

from navpose_core.data.aggregate import ImitationAggregate, LoaderConfig
from navpose_core.data.render_workers import RenderWorkers, render_vectors
from navpose_core.descent import GDConfig
from navpose_core.errors import CheckpointError, ConfigError
from navpose_core.data.rendered_targets import RenderedTargets
from navpose_core.expert import LossWeights, expert_action, imitation_loss, imitation_loss_per_sample
from navpose_core.networks import ActionMapping, PolicyNetwork
from navpose_core.policies.base import NavPolicyModule
from navpose_core.policies.rollouts import BetaSchedule, Learner, RolloutCollector, off_policy_samples
from navpose_core.policies.target_features import TargetFeatureCache
from navpose_core.protocols import Generator, Observation
from navpose_core.state import NavState


ANGLE_ACTION_SCALE = math.pi / 2
"""At most 90 degrees per angle and step. The loss compares quaternions of Euler-angle increments, and
Euler increments of +-pi alias: (pi, pi, pi) is the identity rotation. With actions up to +-pi a policy
can reach zero rotation loss by saturating every angle at pi, which the additive transition turns into
a 180-degree error (we observed exactly this collapse). Inside the open box (-pi/2, pi/2)^3 no two
increments give the same rotation, so the loss is unambiguous; larger residuals take several steps
(the official environment likewise applied only half of each angle action)."""


LR_SCHEDULES = ("constant", "cosine", "exponential")
"""The learning-rate schedules over rounds (``ImitationPolicy(lr_schedule=...)``; see :func:`round_lr`)."""


def round_lr(lr: float, round_index: int, schedule: str = "constant", rounds: int = 40, floor: float = 0.1) -> float:
    """The learning rate of round ``round_index`` (0 = the epoch on the initial samples) under ``schedule``.

    ``constant``: ``lr``. ``cosine``: ``lr * (floor + (1 - floor) * (1 + cos(pi * min(r, rounds) / rounds)) / 2)``,
    ``lr`` at round 0 and ``lr * floor`` from round ``rounds`` on. ``exponential``: ``lr * floor ** (min(r, rounds)
    / rounds)``, the same end points with a constant factor per round."""
    if schedule == "constant":
        return float(lr)
    t = min(max(int(round_index), 0), rounds) / rounds
    if schedule == "cosine":
        return float(lr) * (floor + (1.0 - floor) * 0.5 * (1.0 + math.cos(math.pi * t)))
    if schedule == "exponential":
        return float(lr) * floor ** t
    raise ConfigError(f"lr_schedule must be one of {', '.join(LR_SCHEDULES)}, got {schedule!r}")


BATCHNORM_BATCH = 256
"""Batch size of :meth:`ImitationPolicy.recalibrate_batchnorm` (its statistics are averaged over batches)."""


@torch.no_grad()
def recalibrate_batchnorm(network: PolicyNetwork, targets: Tensor, renderings: Tensor,
                          device: torch.device | str = "cpu",
                          transform: Callable[[Tensor], Tensor] | None = None) -> None:
    """Set every BatchNorm's running statistics of ``network`` to the plain average over ``(targets, renderings)``.

    The pairs pass through the network in train mode in batches of ``BATCHNORM_BATCH`` exactly as training feeds it
    (each encoder sees the target batch, then the rendering batch; ``transform``, e.g. the training augmentations,
    applied to the targets); ``momentum=None`` makes the running statistics the cumulative average over those
    batches; the momentum and the network's mode are restored afterwards. No weight changes. Eval mode otherwise
    uses the momentum average of the last training batches, collected while the weights still moved.
    """
    norms = [m for m in network.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    if not norms or targets.shape[0] == 0:
        return
    momenta = [m.momentum for m in norms]
    was_training = network.training
    for m in norms:
        m.reset_running_stats()
        m.momentum = None  # cumulative average
    network.train()
    try:
        for start in range(0, targets.shape[0], BATCHNORM_BATCH):
            part = slice(start, start + BATCHNORM_BATCH)
            target = targets[part].to(device).float()
            if transform is not None:
                target = transform(target)
            network.raw_action(target, renderings[part].to(device).float(), deterministic=True)
    finally:
        for m, momentum in zip(norms, momenta):
            m.momentum = momentum
        network.train(was_training)


class AggregationCallback(L.Callback):
    """Grows the policy's training set at the end of every training epoch (before checkpoints are written)."""

    def on_fit_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if trainer.reload_dataloaders_every_n_epochs != 1:
            raise ConfigError(
                "imitation training needs the dataloader reloaded every epoch to see the grown data set: "
                "set --trainer.reload_dataloaders_every_n_epochs=1 (navpose fit does this by default)"
            )

    def on_train_epoch_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        assert isinstance(pl_module, ImitationPolicy)
        pl_module.recalibrate_batchnorm()  # before DAgger's rollouts act in eval mode and before checkpoints
        pl_module.aggregate_round()


class ImitationPolicy(TargetFeatureCache, NavPolicyModule):
    """Imitation-trained navigation policy (base of ``bc`` and ``dagger``).

    Args:
        generator: the simulator.
        steps: navigation steps T at inference (paper: bc 1, dagger 10).
        refine_steps: GD steps after the policy (the hybrid ``+gd``; paper: 10).
        refine: every GD option of the refinement (``navpose_core.descent.GDConfig``; see ``NavPolicyModule``).
        lr: Adam learning rate.
        batch_size: training batch size.
        samples_per_round: labelled samples added per round (and in round 0).
        rollout_steps: DAgger episode length when collecting (default: ``steps``, at least 2).
        beta, beta_decay: DAgger's expert-mixing schedule beta_r = beta * beta_decay^r.
        max_aggregate: keep at most this many samples (oldest dropped); 0 keeps all.
        latent_action_scale: z increment per raw action unit.
        include_latent_loss: the eq. (5) z term (the paper's ablation turns it off).
        hidden_dim: width of the policy heads.
        augment: augment training targets (brightness, occlusion, shift), with ``augment_strength``.
        seed: seed of all sampling (rounds are reproducible).
        cache_renderings: render each aggregated sample once and keep the images in memory (float16)
            instead of re-rendering the whole aggregate every round.
        passes_per_round: passes over the aggregate in each round (epoch).
        clip_expert: label with the expert action clipped to what one network action can do
            (:meth:`ActionMapping.clip`, as the official code's clamped label; DAgger's expert steps in
            the rollouts are clipped the same way). Off: the unclipped residual of eq. (5), which a
            bounded action cannot reach (measured: single-step AP30 32.5 % unclipped vs 43.5 % clipped,
            3000 steps on 8192 full-azimuth mug samples, ``benchmarks/results/label_clipping.md``).
        start_fraction: fraction of the off-policy samples (BC's rounds, round 0 of DAgger) whose state is
            the episode start (the prior's mean pose, z = 0) instead of a random state: the state every test
            episode begins in.
        step_decay, select_best: damping of the k-th step and best-of-trajectory selection (see
            :class:`NavPolicyModule`); DAgger's rollouts apply the same damping to the learner's actions.
        initial_samples: size of round 0, the off-policy set both trainers start from (default:
            ``samples_per_round``).
        allow_untrained: run without trained weights (see :class:`NavPolicyModule`).
        render_workers: extra processes that render training images while training on a CPU (the round-0
            aggregate, every rollout step), each batch split over this process and the workers
            (:class:`navpose_core.data.render_workers.RenderWorkers`; 1 uses both cores of a 2-core machine,
            ``benchmarks/results/dagger_throughput.md``). 0 renders in this process; ignored on a GPU.
        rendered_targets: a navpose dataset folder of posed renders of *training* instances (its ``train``
            split; ``navpose data synth --purpose navigation --split 1,0,0``): a fraction ``rendered_fraction``
            of every round's targets (round 0's off-policy samples, DAgger's rollout episodes) is drawn from it
            instead of the generator. The expert's pose label is exact for them; their z is unknown, so the eq. (5)
            z term is left out for those samples (:mod:`navpose_core.data.rendered_targets`). None: the paper's
            recipe, the generator's images only.
        colour_augment: strength in [0, 1] of the colour and lighting augmentation of every training target
            (:class:`navpose_core.data.augment.RandomColour`; the pose, hence the label, is unchanged). 0: none.
        batchnorm_samples: at the end of every round, re-estimate the BatchNorm running statistics that eval mode
            (inference, DAgger's rollouts) uses from this many aggregate samples with the round's final weights
            (:meth:`recalibrate_batchnorm`). 0: keep the momentum-0.1 running average of the last training batches,
            a noisy estimate under weights that were still moving, which the policy benchmark's BC (mug, full
            circle, session 7) was sensitive to: eval-mode azimuth sign right on 18 % of its own start-state training
            samples, 90 % with recalibrated statistics and the same weights (``benchmarks/results/policies_mug.md``).
            Checkpoints written before the option load with 0 (how they were trained).
        lr_schedule: the learning rate over rounds (set at the start of every round's epoch from the round counter,
            so a resumed run continues the schedule): ``constant`` (default: ``lr`` throughout), ``cosine`` (from
            ``lr`` at round 0 to ``lr * lr_floor`` at round ``lr_schedule_rounds``, half a cosine, then constant) or
            ``exponential`` (a constant factor per round, ``lr * lr_floor ** (r / lr_schedule_rounds)``, down to
            ``lr * lr_floor``). Session 7's probe: 2 more passes at lr/10 on a round-33 DAgger aggregate gave
            +2.2 [+0.2, +4.2] points against the constant 1e-3 (``benchmarks/results/probe_learning_curve_*``).
        lr_schedule_rounds, lr_floor: the schedule's horizon in rounds (> 0) and its final factor in (0, 1].
        round_start_fraction: DAgger only: fraction of every on-policy round's samples drawn off-policy at the
            episode start instead (a goal from the prior, the state every test episode begins in; its label is the
            expert's first step), the rest collected on-policy as before. 0 (default): all on-policy, the paper's
            DAgger, whose aggregate then holds few start states (14 % at round 33 of the mug learning curve
            against BC's 50 %) while the first step decides most of the result.
    """

    policy_name = "imitation"
    on_policy = False

    def __init__(self, generator: Generator, steps: int = 10, refine_steps: int = 0, refine_loss: str = "ssim_l1",
                 lr: float = 1e-3, batch_size: int = 64, samples_per_round: int = 2048,
                 rollout_steps: int | None = None, beta: float = 0.5, beta_decay: float = 0.5,
                 max_aggregate: int = 0, latent_action_scale: float = 3.0, include_latent_loss: bool = True,
                 hidden_dim: int = 256, augment: bool = False, augment_strength: float = 0.5,
                 use_encoder: bool = False, full_azimuth: bool = False, report_dir: str | None = None,
                 grid_samples: int = 4, seed: int = 0, cache_renderings: bool = True,
                 passes_per_round: int = 1, clip_expert: bool = True, start_fraction: float = 0.5,
                 initial_samples: int | None = None, step_decay: float = 0.6, select_best: bool = False,
                 allow_untrained: bool = False, refine: GDConfig | None = None, render_workers: int = 0,
                 rendered_targets: str | None = None, rendered_fraction: float = 0.5,
                 colour_augment: float = 0.0, batchnorm_samples: int = 4096, lr_schedule: str = "constant",
                 lr_schedule_rounds: int = 40, lr_floor: float = 0.1, round_start_fraction: float = 0.0) -> None:
        super().__init__(generator, steps=steps, refine_steps=refine_steps, refine_loss=refine_loss,
                         use_encoder=use_encoder, full_azimuth=full_azimuth, report_dir=report_dir,
                         grid_samples=grid_samples, step_decay=step_decay, select_best=select_best,
                         allow_untrained=allow_untrained, refine=refine)
        for name, value in (("lr", lr), ("batch_size", batch_size), ("samples_per_round", samples_per_round)):
            if value <= 0:
                raise ConfigError(f"{name} must be > 0, got {value}")
        self.beta_schedule = BetaSchedule(beta, beta_decay)
        # render_workers is a setting of the machine, not of the policy: not a hyper-parameter (a checkpoint
        # trained with workers loads and trains on anywhere, and the experiments' cache keys stay the same)
        self.save_hyperparameters(ignore=["generator", "render_workers"])
        # the options of the mixed training are hyper-parameters only when used: a policy trained with the paper's
        # recipe keeps the hyper-parameters (and the experiments' cache keys) it had before they existed
        # (the same for the learning-rate schedule and the start samples of DAgger's rounds)
        for key, default in (("rendered_targets", None), ("rendered_fraction", 0.5), ("colour_augment", 0.0),
                             ("round_start_fraction", 0.0)):
            if self.hparams.get(key) == default:
                del self.hparams[key]
        if lr_schedule == "constant":
            for key in ("lr_schedule", "lr_schedule_rounds", "lr_floor"):
                del self.hparams[key]
        if lr_schedule not in LR_SCHEDULES:
            raise ConfigError(f"lr_schedule must be one of {', '.join(LR_SCHEDULES)}, got {lr_schedule!r}")
        if lr_schedule_rounds <= 0:
            raise ConfigError(f"lr_schedule_rounds must be > 0, got {lr_schedule_rounds}")
        if not 0.0 < lr_floor <= 1.0:
            raise ConfigError(f"lr_floor must lie in (0, 1], got {lr_floor}")
        if not 0.0 <= round_start_fraction <= 1.0:
            raise ConfigError(f"round_start_fraction must lie in [0, 1], got {round_start_fraction}")
        self.lr_schedule, self.lr_schedule_rounds, self.lr_floor = lr_schedule, int(lr_schedule_rounds), float(lr_floor)
        self.round_start_fraction = float(round_start_fraction)
        if not 0.0 <= rendered_fraction <= 1.0:
            raise ConfigError(f"rendered_fraction must lie in [0, 1], got {rendered_fraction}")
        if not 0.0 <= colour_augment <= 1.0:
            raise ConfigError(f"colour_augment must lie in [0, 1] (0 = none), got {colour_augment}")
        if batchnorm_samples < 0:
            raise ConfigError(f"batchnorm_samples must be >= 0 (0: no recalibration), got {batchnorm_samples}")
        self.batchnorm_samples = int(batchnorm_samples)
        self.rendered_targets_path = rendered_targets
        self.rendered_fraction = float(rendered_fraction) if rendered_targets else 0.0
        self.colour_augment = float(colour_augment)
        self.rendered: RenderedTargets | None = None
        self._colour: Any = None
        self.lr = lr
        self.samples_per_round = int(samples_per_round)
        self.rollout_steps = int(rollout_steps) if rollout_steps else max(2, self.steps)
        self.include_latent_loss = bool(include_latent_loss)
        self.augment = bool(augment)
        self.augment_strength = float(augment_strength)
        self.seed = int(seed)
        self.network = PolicyNetwork(latent_dim=generator.latent_dim, image_size=generator.image_size,
                                     hidden_dim=hidden_dim,
                                     action_mapping=ActionMapping(angle_scale=ANGLE_ACTION_SCALE,
                                                                  latent_scale=latent_action_scale))
        # imitation regresses the deterministic action tanh(mean): the log-std heads are not trained here
        # (SAC trains them); freezing them also keeps DDP from waiting for their gradients
        for name, param in self.network.named_parameters():
            if "log_std" in name:
                param.requires_grad_(False)
        self._augmenter: Any = None
        self.clip_expert = bool(clip_expert)
        if not 0.0 <= start_fraction <= 1.0:
            raise ConfigError(f"start_fraction must lie in [0, 1], got {start_fraction}")
        self.start_fraction = float(start_fraction)
        if initial_samples is not None and initial_samples <= 0:
            raise ConfigError(f"initial_samples must be > 0 (or unset: samples_per_round), got {initial_samples}")
        self.initial_samples = int(initial_samples) if initial_samples else self.samples_per_round
        if render_workers < 0:
            raise ConfigError(f"render_workers must be >= 0, got {render_workers}")
        self.render_workers = int(render_workers)
        self._render_pool: RenderWorkers | None = None
        self.aggregate = ImitationAggregate(
            generator.latent_dim, self._render_for_aggregate,
            LoaderConfig(batch_size=int(batch_size), passes=int(passes_per_round), seed=self.seed),
            max_size=int(max_aggregate), cache_renderings=cache_renderings)

    # --------------------------------------------------------------------------------- inference
    def act(self, observation: Observation, generator: Generator) -> NavState:
        """The deterministic action tanh(mean), always with eval-mode BatchNorm (stored statistics)."""
        was_training = self.network.training
        self.network.eval()
        try:
            features = self.target_features(observation.target)
            return self.network.act(observation.target, observation.rendering, deterministic=True,
                                    target_features=features)
        finally:
            self.network.train(was_training)

    @property
    def label_clip(self) -> ActionMapping | None:
        """The mapping the expert's label is clipped to (``clip_expert``), or None for the unclipped residual."""
        return self.network.action_mapping if self.clip_expert else None

    # -------------------------------------------------------------------------------------- data
    @property
    def training_data(self) -> ImitationAggregate:
        """What this policy trains on (:class:`navpose_core.data.simulator.SimulatorTargets` serves it)."""
        return self.aggregate

    def _rng(self, salt: int) -> torch.Generator:
        rank = self.global_rank if self._trainer is not None else 0
        return torch.Generator().manual_seed(self.seed * 1_000_003 + salt * 7919 + rank)

    def _render_vectors(self, vectors: Tensor) -> Tensor:
        """Training images of (N, 6 + D) state vectors: in this process, or split over the render workers."""
        if self.render_workers and self.device.type == "cpu":
            if self._render_pool is None:
                self._render_pool = RenderWorkers(self._generator, self.render_workers)
            return self._render_pool.render(vectors)
        return render_vectors(self.generator, vectors.to(self.device))

    def _render_for_aggregate(self, vectors: Tensor) -> Tensor:
        return self._render_vectors(vectors).to("cpu", torch.float16)

    def close_render_workers(self) -> None:
        """Stop the render worker processes (they start again when needed)."""
        if self._render_pool is not None:
            self._render_pool.close()
            self._render_pool = None

    def on_train_epoch_start(self) -> None:
        """Train in train mode (BatchNorm on batch statistics) even when the module was in eval mode before ``fit``:
        Lightning (2.6) keeps the mode it finds, so a policy evaluated before training trained with frozen BatchNorm
        statistics; with the end-of-round recalibration those would also jump every round.

        Also sets the round's learning rate (``lr_schedule``; a no-op for ``constant``): a function of the round
        counter, which checkpoints restore, so a resumed run continues the schedule whatever the optimiser state
        held."""
        self.train()
        if self.lr_schedule != "constant" and self._trainer is not None:
            lr = self.current_lr()
            for optimizer in self.trainer.optimizers:
                for group in optimizer.param_groups:
                    group["lr"] = lr
            self.log("train/lr", lr, rank_zero_only=True)

    def current_lr(self) -> float:
        """The learning rate of the current round under ``lr_schedule``."""
        return round_lr(self.lr, self.aggregate.round, self.lr_schedule, self.lr_schedule_rounds, self.lr_floor)

    def on_fit_end(self) -> None:
        self.close_render_workers()

    def teardown(self, stage: str) -> None:
        self.close_render_workers()

    def _learner(self) -> Learner:
        """The learner's rollout action at step k: the network's deterministic action, damped as at inference;
        the target's encoder features are computed once per episode (the collector passes the same target)."""
        cache: dict[str, Any] = {}

        def act(observation: Observation, k: int) -> NavState:
            if cache.get("target") is not observation.target:
                cache["target"], cache["features"] = observation.target, self.network.encode_target(observation.target)
            action = self.network.act(observation.target, observation.rendering, deterministic=True,
                                      target_features=cache["features"])
            return self.damped(action, k)

        return act

    def _load_rendered(self) -> None:
        if self.rendered_targets_path and self.rendered is None:
            from navpose_core.data.rendered_targets import load_rendered_targets

            self.rendered = load_rendered_targets(self.rendered_targets_path, self._generator.image_size,
                                                  str(getattr(self._generator, "category", "") or "") or None)
            self.aggregate.bank = self.rendered.images

    def _new_samples(self, n: int, salt: int, on_policy: bool) -> tuple[Tensor | None, ...]:
        rng = self._rng(salt)
        self._load_rendered()
        if not on_policy:
            goals, states = off_policy_samples(self.prior, self._generator.latent_dim, n, rng, self.start_fraction,
                                               self.use_encoder)
            if self.rendered is None or not self.rendered_fraction:
                return goals, states
            m = int(round(self.rendered_fraction * n))
            index = self.rendered.draw(m, rng)
            goals[:m, :6] = self.rendered.poses[index]
            sources = torch.full((n,), -1, dtype=torch.long)
            sources[:m] = index
            return goals, states, None, None, sources
        starts = int(round(self.round_start_fraction * n))
        collector = RolloutCollector(self.generator, self.prior, self.rollout_steps, self.use_encoder, self.label_clip,
                                     render=self._render_vectors)
        was_training = self.network.training
        self.network.eval()
        try:
            new = collector.collect(n - starts, self._learner(), self.beta_schedule(self.aggregate.round), rng,
                                    self.device, self.rendered, self.rendered_fraction) if n > starts else None
        finally:
            self.network.train(was_training)
        if not starts:
            assert new is not None
            return new.goals, new.states, new.targets, new.renderings, new.sources
        return self._with_start_samples(new, starts, self._rng(salt + 500_000))

    def _with_start_samples(self, new: Any, m: int, rng: torch.Generator) -> tuple[Tensor | None, ...]:
        """``new`` (on-policy samples, or None) followed by ``m`` episode-start samples (``round_start_fraction``):
        goals from the prior (the generator's), state = the episode start, images rendered here for the cache."""
        goals, states = off_policy_samples(self.prior, self._generator.latent_dim, m, rng, 1.0, self.use_encoder)
        unique, inverse = torch.unique(states, dim=0, return_inverse=True)  # without the encoder: one start state
        targets = self._render_for_aggregate(goals)
        renderings = self._render_for_aggregate(unique)[inverse]
        if new is None:
            return goals, states, targets, renderings, None
        sources = None
        if new.sources is not None:
            sources = torch.cat([new.sources, torch.full((m,), -1, dtype=torch.long)])
        return (torch.cat([new.goals, goals]), torch.cat([new.states, states]), torch.cat([new.targets, targets]),
                torch.cat([new.renderings, renderings]), sources)

    def setup(self, stage: str) -> None:
        if stage == "fit" and len(self.aggregate) == 0:
            self.aggregate.append(*self._new_samples(self.initial_samples, salt=0, on_policy=False))

    def aggregate_round(self) -> None:
        """End of round r: add r+1's samples (on-policy for DAgger, off-policy for BC)."""
        self.aggregate.append(*self._new_samples(self.samples_per_round, self.aggregate.round + 1, self.on_policy))
        self.aggregate.round += 1
        self.log("train/aggregate_size", float(len(self.aggregate)), rank_zero_only=True)
        self.log("train/round", float(self.aggregate.round), rank_zero_only=True)

    def train_dataloader(self) -> DataLoader:
        """Without a data module (``trainer.fit(policy)``): the aggregate's loader for this epoch."""
        return self.aggregate.dataloader(self.current_epoch)

    def configure_callbacks(self) -> list[L.Callback]:
        return [AggregationCallback()]

    # ---------------------------------------------------------------------------------- training
    @torch.no_grad()
    def recalibrate_batchnorm(self) -> None:
        """Re-estimate every BatchNorm's running statistics with the current weights (``batchnorm_samples``).

        Up to ``batchnorm_samples`` aggregate samples (a seeded draw per round), in batches of
        ``BATCHNORM_BATCH``, pass through the network in train mode exactly as ``training_step`` feeds it (each
        encoder sees the target batch, then the rendering batch; training augmentations applied); the running
        statistics become the plain average over those batches (``momentum=None``), then the module's momentum
        and mode are restored. Nothing else changes: no weight, no optimiser state.
        """
        n = min(self.batchnorm_samples, len(self.aggregate))
        if not n or not any(isinstance(m, torch.nn.modules.batchnorm._BatchNorm) for m in self.network.modules()):
            return
        index = torch.randperm(len(self.aggregate), generator=self._rng(1_000 + self.aggregate.round))[:n]
        if self.aggregate.cache_renderings:
            targets, renderings = self.aggregate.rendered()
            targets, renderings = targets[index], renderings[index]
        else:
            targets = self._render_vectors(self.aggregate.goals[index]).cpu()
            renderings = self._render_vectors(self.aggregate.states[index]).cpu()
        recalibrate_batchnorm(self.network, targets, renderings, device=self.device,
                              transform=lambda images: self._colour_augment(self._augment(images)))

    def _augment(self, images: Tensor) -> Tensor:
        if not self.augment:
            return images
        if self._augmenter is None:
            from navpose_core.data.augment import make_augmentation

            k = self.augment_strength
            self._augmenter = make_augmentation(brightness=k, occlusion=k, shift=k,
                                                seed=self.seed + 7 * self.global_rank).to(images.device)
        return self._augmenter(images)

    def _colour_augment(self, images: Tensor) -> Tensor:
        if not self.colour_augment:
            return images
        if self._colour is None:
            from navpose_core.data.augment import make_colour_augmentation

            self._colour = make_colour_augmentation(self.colour_augment,
                                                    seed=self.seed + 11 + 7 * self.global_rank).to(images.device)
        return self._colour(images)

    def training_step(self, batch: tuple[Tensor, ...], batch_idx: int) -> Tensor:
        goals, states = batch[0], batch[1]
        goal, state = NavState.from_vector(goals), NavState.from_vector(states)
        gen = self.generator
        with torch.no_grad():
            if len(batch) >= 4:  # cached renderings
                target, rendering = batch[2].float(), batch[3].float()
            else:
                target, rendering = gen.render(goal), gen.render(state)
            target = self._colour_augment(self._augment(target))
        raw = self.network.raw_action(target, rendering, deterministic=True)
        action = self.network.to_action(raw)
        expert = expert_action(self.prior, goal, state, self.label_clip)
        if len(batch) == 5:  # rendered targets (source >= 0) have no z label: their z term is left out
            known_z = batch[4] < 0
            with_z = imitation_loss_per_sample(action, expert, LossWeights(), self.prior.symmetric,
                                               self.include_latent_loss)
            pose_only = imitation_loss_per_sample(action, expert, LossWeights(), self.prior.symmetric, False)
            loss = torch.where(known_z.to(with_z.device), with_z, pose_only).mean()
        else:
            loss = imitation_loss(action, expert, LossWeights(), self.prior.symmetric, self.include_latent_loss)
        self.log("train/loss", loss, prog_bar=True, batch_size=goals.shape[0])
        return loss

    def configure_optimizers(self) -> torch.optim.Optimizer:
        params = [p for p in self.network.parameters() if p.requires_grad]
        if self.device.type == "cpu":  # torch's fused CPU Adam (torch >= 2.4): the same update within 1e-7, 1.20 ->
            try:  # 0.28 ms per step on this network (benchmarks/results/dagger_throughput.md)
                return torch.optim.Adam(params, lr=self.lr, fused=True)
            except (RuntimeError, TypeError, ValueError):  # an older torch: the loop implementation
                pass
        return torch.optim.Adam(params, lr=self.lr)

    # ------------------------------------------------------------------------------- checkpoints
    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        """The aggregate of every rank goes into the checkpoint: (world, N, 6 + D) under DDP."""
        super().on_save_checkpoint(checkpoint)
        data = self.aggregate.state_dict()
        world = self.trainer.world_size if self._trainer is not None else 1
        if world > 1:  # every rank runs this hook; all ranks hold the same number of samples
            for key in [k for k in ("goals", "states", "sources") if k in data]:
                data[key] = self.all_gather(data[key].to(self.device)).cpu()  # type: ignore[union-attr]
        checkpoint["imitation"] = {**data, "world_size": world, "on_policy": self.on_policy}

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        super().on_load_checkpoint(checkpoint)
        if "batchnorm_samples" not in checkpoint.get("hyper_parameters", {"batchnorm_samples": None}):
            # trained before the round recalibration existed: it resumes (and reports) as it was trained
            self.batchnorm_samples = 0
            self.hparams["batchnorm_samples"] = 0
        data = checkpoint.get("imitation")
        if data is None:
            raise CheckpointError("this checkpoint has no imitation data (round counter and aggregate); "
                                  "it was not written by navpose's bc/dagger trainer")
        dim = 6 + self._generator.latent_dim
        goals, states, sources = data["goals"], data["states"], data.get("sources")
        saved_world = int(data.get("world_size", 1))
        if saved_world > 1:
            world = self.trainer.world_size if self._trainer is not None else 1
            if world == saved_world:
                rank = self.global_rank
                goals, states = goals[rank], states[rank]
                sources = sources[rank] if sources is not None else None
            else:  # resumed with another process count: keep every sample, spread evenly
                goals, states = goals.reshape(-1, goals.shape[-1]), states.reshape(-1, states.shape[-1])
                sources = sources.reshape(-1) if sources is not None else None
                if world > 1:
                    goals, states = goals[self.global_rank::world], states[self.global_rank::world]
                    sources = sources[self.global_rank::world] if sources is not None else None
        if sources is not None:
            if not self.rendered_targets_path:
                raise CheckpointError("this checkpoint's aggregate holds rendered targets: give the policy the "
                                      "rendered_targets dataset it was trained with to resume it")
            self._load_rendered()
        if goals.shape[-1] != dim:
            raise CheckpointError(f"checkpoint aggregate has states of size {goals.shape[-1]}, the generator "
                                  f"needs {dim} (6 + latent {self._generator.latent_dim})")
        state = {"round": data["round"], "goals": goals, "states": states}
        self.aggregate.load_state_dict(state if sources is None else {**state, "sources": sources})


class BCPolicy(ImitationPolicy):
    """Behaviour cloning on off-policy simulator samples (the paper's IL_BC; single step by default)."""

    policy_name = "bc"
    on_policy = False

    def __init__(self, generator: Generator, steps: int = 1, **kwargs: Any) -> None:
        """Same options as :class:`ImitationPolicy`; only the default of ``steps`` (T = 1) differs."""
        super().__init__(generator, steps=steps, **kwargs)


class DAggerPolicy(ImitationPolicy):
    """DAgger: the aggregate grows with the states the current policy visits (the paper's IL_DA; T = 10)."""

    policy_name = "dagger"
    on_policy = True
