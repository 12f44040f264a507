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

Convention: the network's raw actions map to state increments by
:class:`navpose_core.networks.ActionMapping` (angles x ANGLE_ACTION_SCALE = pi/2, translation x 1,
z x latent_action_scale); the k-th inference step is scaled by ``step_decay ** k``.
"""

from __future__ import annotations

import math
from typing import Any

import lightning as L
import torch
from torch import Tensor
from torch.utils.data import DataLoader, TensorDataset

from navpose_core.descent import GDConfig
from navpose_core.env import initial_state
from navpose_core.errors import CheckpointError, ConfigError
from navpose_core.expert import LossWeights, expert_action, imitation_loss
from navpose_core.networks import ActionMapping, PolicyNetwork
from navpose_core.policies.base import NavPolicyModule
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
                 refine: GDConfig | None = None) -> None:
        super().__init__(generator, steps=steps, refine_steps=refine_steps, refine_loss=refine_loss,
                         use_encoder=use_encoder, full_azimuth=full_azimuth, report_dir=report_dir,
                         grid_samples=grid_samples, step_decay=step_decay, select_best=select_best, refine=refine)
        for name, value in (("lr", lr), ("batch_size", batch_size), ("samples_per_round", samples_per_round)):
            if value <= 0:
                raise ConfigError(f"{name} must be > 0, got {value}")
        if not 0.0 <= beta <= 1.0 or not 0.0 <= beta_decay <= 1.0:
            raise ConfigError(f"beta ({beta}) and beta_decay ({beta_decay}) must lie in [0, 1]")
        self.save_hyperparameters(ignore=["generator"])
        self.lr = lr
        self.batch_size = int(batch_size)
        self.samples_per_round = int(samples_per_round)
        self.rollout_steps = int(rollout_steps) if rollout_steps else max(2, self.steps)
        self.beta = float(beta)
        self.beta_decay = float(beta_decay)
        self.max_aggregate = int(max_aggregate)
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
        self.round = 0
        dim = 6 + generator.latent_dim
        self.goals = torch.zeros(0, dim)
        self.states = torch.zeros(0, dim)
        self._augmenter: Any = None
        self.cache_renderings = bool(cache_renderings)
        if passes_per_round <= 0:
            raise ConfigError(f"passes_per_round must be > 0, got {passes_per_round}")
        self.passes_per_round = int(passes_per_round)
        self.clip_expert = bool(clip_expert)
        if not 0.0 <= start_fraction <= 1.0:
            raise ConfigError(f"start_fraction must lie in [0, 1], got {start_fraction}")
        self.start_fraction = float(start_fraction)
        if initial_samples is not None and initial_samples <= 0:
            raise ConfigError(f"initial_samples must be > 0 (or unset: samples_per_round), got {initial_samples}")
        self.initial_samples = int(initial_samples) if initial_samples else self.samples_per_round
        self._cache_targets: Tensor | None = None
        self._cache_renderings: Tensor | None = None
        self._cache_key: tuple[float, float] = (0.0, 0.0)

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

    def expert_label(self, goal: NavState, state: NavState) -> NavState:
        """The expert action the policy imitates (clipped to one action's range unless ``clip_expert`` is off)."""
        expert = expert_action(self.prior, goal, state)
        return self.network.action_mapping.clip(expert) if self.clip_expert else expert

    # -------------------------------------------------------------------------------------- data
    def _rng(self, salt: int) -> torch.Generator:
        rank = self.global_rank if self._trainer is not None else 0
        return torch.Generator().manual_seed(self.seed * 1_000_003 + salt * 7919 + rank)

    def _off_policy_samples(self, n: int, salt: int) -> tuple[Tensor, Tensor]:
        """n (goal, state) pairs from the prior; a fraction ``start_fraction`` of the states is the episode start."""
        rng = self._rng(salt)
        d = self._generator.latent_dim
        goals = self.prior.sample(n, d, generator=rng).as_vector()
        states = self.prior.sample(n, d, generator=rng).as_vector()
        at_start = torch.rand(n, generator=rng) < self.start_fraction
        if at_start.any():
            start = self.prior.initial_state(int(at_start.sum()), d).as_vector()
            if self.use_encoder:  # the encoder's z is unknown before rendering: keep the sampled z as its stand-in
                start[:, 6:] = states[at_start, 6:]
            states[at_start] = start
        return goals, states

    @torch.no_grad()
    def _on_policy_samples(self, n: int, salt: int) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """n (goal, state) pairs visited by rollouts, with the target and current renderings the rollouts made."""
        rng = self._rng(salt)
        gen = self.generator
        episodes = max(1, -(-n // self.rollout_steps))
        goal = self.prior.sample(episodes, gen.latent_dim, generator=rng).to(self.device)
        target = gen.render(goal)
        state = initial_state(gen, target, self.prior, self.use_encoder)
        beta_r = self.beta * self.beta_decay ** self.round
        goals, states, renderings = [], [], []
        was_training = self.network.training
        self.network.eval()
        for k in range(self.rollout_steps):
            goals.append(goal.as_vector().cpu())
            states.append(state.as_vector().cpu())
            rendering = gen.render(state)
            renderings.append(rendering.to("cpu", torch.float16))
            learner = self.damped(self.network.act(target, rendering, deterministic=True), k)
            expert = self.expert_label(goal, state)
            use_expert = (torch.rand(episodes, 1, generator=rng) < beta_r).to(self.device)
            mixed = NavState.from_vector(torch.where(use_expert, expert.as_vector(), learner.as_vector()))
            state = self.prior.clamp(state + mixed)
        self.network.train(was_training)
        targets = target.to("cpu", torch.float16).repeat(self.rollout_steps, 1, 1, 1)
        return torch.cat(goals)[:n], torch.cat(states)[:n], targets[:n], torch.cat(renderings)[:n]

    def _cache_is_complete(self) -> bool:
        return (self._cache_targets is not None and self._cache_targets.shape[0] == self.goals.shape[0]
                and self._cache_key == (self.goals.sum().item(), self.states.sum().item()))

    def _append(self, goals: Tensor, states: Tensor, targets: Tensor | None = None,
                renderings: Tensor | None = None) -> None:
        """Grow the aggregate; renderings made while collecting go straight into the render cache."""
        extend_cache = (self.cache_renderings and targets is not None and renderings is not None
                        and (self.goals.shape[0] == 0 or self._cache_is_complete()))
        self.goals = torch.cat([self.goals, goals.cpu().float()])
        self.states = torch.cat([self.states, states.cpu().float()])
        if extend_cache:
            assert targets is not None and renderings is not None
            if self._cache_targets is None or self._cache_renderings is None or self._cache_targets.shape[0] == 0:
                self._cache_targets, self._cache_renderings = targets, renderings
            else:
                self._cache_targets = torch.cat([self._cache_targets, targets])
                self._cache_renderings = torch.cat([self._cache_renderings, renderings])
        if self.max_aggregate and self.goals.shape[0] > self.max_aggregate:
            self.goals = self.goals[-self.max_aggregate:]
            self.states = self.states[-self.max_aggregate:]
            if extend_cache and self._cache_targets is not None and self._cache_renderings is not None:
                self._cache_targets = self._cache_targets[-self.max_aggregate:]
                self._cache_renderings = self._cache_renderings[-self.max_aggregate:]
        if extend_cache:
            self._cache_key = (self.goals.sum().item(), self.states.sum().item())

    def setup(self, stage: str) -> None:
        if stage == "fit" and self.goals.shape[0] == 0:
            self._append(*self._off_policy_samples(self.initial_samples, salt=0))

    def aggregate_round(self) -> None:
        """End of round r: add r+1's samples (on-policy for DAgger, off-policy for BC)."""
        salt = self.round + 1
        if self.on_policy:
            new = self._on_policy_samples(self.samples_per_round, salt)
        else:
            new = self._off_policy_samples(self.samples_per_round, salt)
        self._append(*new)
        self.round += 1
        self.log("train/aggregate_size", float(self.goals.shape[0]), rank_zero_only=True)
        self.log("train/round", float(self.round), rank_zero_only=True)

    @torch.no_grad()
    def _render_cache(self) -> tuple[Tensor, Tensor]:
        """Target and current renderings of every aggregated sample, rendered once (not checkpointed).

        Renderings are a deterministic function of the stored states, so a resumed run rebuilds the
        same cache; it only saves re-rendering the whole aggregate every round.
        """
        n = self.goals.shape[0]
        done = self._cache_targets.shape[0] if self._cache_targets is not None else 0
        if done > n or (done and self._cache_key != (self.goals[:done].sum().item(), self.states[:done].sum().item())):
            done, self._cache_targets, self._cache_renderings = 0, None, None  # the aggregate was trimmed/replaced
        if done < n:
            gen = self.generator
            targets, renderings = [], []
            for start in range(done, n, 256):
                goal = NavState.from_vector(self.goals[start:start + 256].to(self.device))
                state = NavState.from_vector(self.states[start:start + 256].to(self.device))
                targets.append(gen.render(goal).to("cpu", torch.float16))
                renderings.append(gen.render(state).to("cpu", torch.float16))
            new_t, new_r = torch.cat(targets), torch.cat(renderings)
            if self._cache_targets is None:
                self._cache_targets, self._cache_renderings = new_t, new_r
            else:
                self._cache_targets = torch.cat([self._cache_targets, new_t])
                self._cache_renderings = torch.cat([self._cache_renderings, new_r])
            self._cache_key = (self.goals.sum().item(), self.states.sum().item())
        assert self._cache_targets is not None and self._cache_renderings is not None
        return self._cache_targets, self._cache_renderings

    def train_dataloader(self) -> DataLoader:
        if self.cache_renderings:
            targets, renderings = self._render_cache()
            data = TensorDataset(self.goals.clone(), self.states.clone(), targets, renderings)
        else:
            data = TensorDataset(self.goals.clone(), self.states.clone())
        order = torch.Generator().manual_seed(self.seed + 104729 * (self.current_epoch + 1))
        n = len(data)
        index = torch.cat([torch.randperm(n, generator=order) for _ in range(self.passes_per_round)])
        return DataLoader(torch.utils.data.Subset(data, index.tolist()), batch_size=self.batch_size, shuffle=False,
                          drop_last=False)

    def configure_callbacks(self) -> list[L.Callback]:
        return [AggregationCallback()]

    # ---------------------------------------------------------------------------------- training
    def _augment(self, images: Tensor) -> Tensor:
        if not self.augment:
            return images
        if self._augmenter is None:
            from navpose_core.data.augment import make_augmentation

            k = self.augment_strength
            self._augmenter = make_augmentation(brightness=k, occlusion=k, shift=k,
                                                seed=self.seed + 7 * self.global_rank).to(images.device)
        return self._augmenter(images)

    def training_step(self, batch: tuple[Tensor, ...], batch_idx: int) -> Tensor:
        goals, states = batch[0], batch[1]
        goal, state = NavState.from_vector(goals), NavState.from_vector(states)
        gen = self.generator
        with torch.no_grad():
            if len(batch) == 4:  # cached renderings
                target, rendering = batch[2].float(), batch[3].float()
            else:
                target, rendering = gen.render(goal), gen.render(state)
            target = self._augment(target)
        raw = self.network.raw_action(target, rendering, deterministic=True)
        action = self.network.to_action(raw)
        expert = self.expert_label(goal, state)
        loss = imitation_loss(action, expert, LossWeights(), self.prior.symmetric, self.include_latent_loss)
        self.log("train/loss", loss, prog_bar=True, batch_size=goals.shape[0])
        return loss

    def configure_optimizers(self) -> torch.optim.Optimizer:
        return torch.optim.Adam([p for p in self.network.parameters() if p.requires_grad], lr=self.lr)

    # ------------------------------------------------------------------------------- checkpoints
    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        """The aggregate of every rank goes into the checkpoint: (world, N, 6 + D) under DDP."""
        super().on_save_checkpoint(checkpoint)
        goals, states = self.goals.clone(), self.states.clone()
        world = self.trainer.world_size if self._trainer is not None else 1
        if world > 1:  # every rank runs this hook; all ranks hold the same number of samples
            goals = self.all_gather(goals.to(self.device)).cpu()
            states = self.all_gather(states.to(self.device)).cpu()
        checkpoint["imitation"] = {"round": self.round, "goals": goals, "states": states, "world_size": world,
                                   "on_policy": self.on_policy}

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        super().on_load_checkpoint(checkpoint)
        data = checkpoint.get("imitation")
        if data is None:
            raise CheckpointError("this checkpoint has no imitation data (round counter and aggregate); "
                                  "it was not written by navpose's bc/dagger trainer")
        dim = 6 + self._generator.latent_dim
        goals, states = data["goals"], data["states"]
        saved_world = int(data.get("world_size", 1))
        if saved_world > 1:
            world = self.trainer.world_size if self._trainer is not None else 1
            if world == saved_world:
                rank = self.global_rank
                goals, states = goals[rank], states[rank]
            else:  # resumed with another process count: keep every sample, spread evenly
                goals, states = goals.reshape(-1, goals.shape[-1]), states.reshape(-1, states.shape[-1])
                if world > 1:
                    goals, states = goals[self.global_rank::world], states[self.global_rank::world]
        if goals.shape[-1] != dim:
            raise CheckpointError(f"checkpoint aggregate has states of size {goals.shape[-1]}, the generator "
                                  f"needs {dim} (6 + latent {self._generator.latent_dim})")
        self.round = int(data["round"])
        self.goals = goals.float()
        self.states = states.float()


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
