"""Where imitation samples come from: the beta schedule, off-policy draws from the prior, on-policy rollouts.

Shaped as imitation's ``algorithms/dagger.py`` splits DAgger: a :class:`BetaSchedule` (its
``ExponentialBetaSchedule``), a :class:`RolloutCollector` (its ``InteractiveTrajectoryCollector``) that
drives the simulator's transition with the learner's actions, the expert's taking over per
episode and step with probability beta; the aggregate they feed is :mod:`navpose_core.data.aggregate`.

Convention: samples are (goal, state) state vectors (N, 6 + D) on the CPU; every sampled state is labelled
later by :func:`navpose_core.expert.expert_action`; rollout images are float16 CPU (N, 3, S, S) in [-1, 1].
All randomness comes from the ``torch.Generator`` passed in (CPU), so a seed gives the same samples on
every device.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch
from torch import Tensor

from navpose_core.data.render_workers import render_vectors
from navpose_core.data.rendered_targets import RenderedTargets
from navpose_core.env import initial_state
from navpose_core.errors import ConfigError
from navpose_core.expert import expert_action
from navpose_core.networks import ActionMapping
from navpose_core.protocols import Generator, Observation
from navpose_core.state import NavState, StatePrior
from navpose_core.validation import check_image_batch

Learner = Callable[[Observation, int], NavState]
"""The learner's action for an observation at step k (already damped for step k)."""


@dataclass(frozen=True)
class BetaSchedule:
    """DAgger's expert-mixing probability in round r: ``beta_r = beta * decay ** r``."""

    beta: float = 0.5
    decay: float = 0.5

    def __post_init__(self) -> None:
        if not 0.0 <= self.beta <= 1.0 or not 0.0 <= self.decay <= 1.0:
            raise ConfigError(f"beta ({self.beta}) and beta_decay ({self.decay}) must lie in [0, 1]")

    def __call__(self, round_index: int) -> float:
        return self.beta * self.decay ** round_index


def off_policy_samples(prior: StatePrior, latent_dim: int, n: int, rng: torch.Generator, start_fraction: float,
                       use_encoder: bool = False) -> tuple[Tensor, Tensor]:
    """n (goal, state) pairs from the prior; a fraction ``start_fraction`` of the states is the episode start."""
    goals = prior.sample(n, latent_dim, generator=rng).as_vector()
    states = prior.sample(n, latent_dim, generator=rng).as_vector()
    at_start = torch.rand(n, generator=rng) < start_fraction
    if at_start.any():
        start = prior.initial_state(int(at_start.sum()), latent_dim).as_vector()
        if use_encoder:  # the encoder's z is unknown before rendering: keep the sampled z as its stand-in
            start[:, 6:] = states[at_start, 6:]
        states[at_start] = start
    return goals, states


@dataclass(frozen=True)
class RolloutSamples:
    """What one collection returns: the visited (goal, state) pairs and the images the rollouts rendered."""

    goals: Tensor
    states: Tensor
    targets: Tensor
    renderings: Tensor
    sources: Tensor | None = None
    """(N,) bank index of each sample's rendered target, -1 for the generator's; None without a bank."""


class RolloutCollector:
    """Episodes of ``steps`` steps from the start state towards goals from the prior, the learner driving.

    At every step the state is recorded, then the expert's action (clipped by ``clip_to`` when given) replaces
    the learner's with probability beta, per episode and step. The transition is the simulator's
    (:class:`~navpose_core.env.NavSimulator`: ``state = clamp(state + action)``), applied here directly so that
    nothing unused is computed: no reward, no rendering of the state after the last step, the episode start
    (the same state for every episode without the encoder) rendered once, and the target's encoder features
    passed to the learner once per episode (``learner(observation, k)`` receives the same target tensor every
    step; :class:`~navpose_core.policies.target_features.TargetFeatureCache` keys on it).

    ``render`` renders (N, 6 + D) state vectors into (N, 3, S, S) images (default: the generator in this
    process; :class:`navpose_core.data.render_workers.RenderWorkers` splits each batch over CPU cores).
    """

    def __init__(self, generator: Generator, prior: StatePrior, steps: int, use_encoder: bool = False,
                 clip_to: ActionMapping | None = None, render: Callable[[Tensor], Tensor] | None = None) -> None:
        if steps <= 0:
            raise ConfigError(f"rollout_steps must be > 0, got {steps}")
        self.generator = generator
        self.prior = prior
        self.steps = int(steps)
        self.use_encoder = bool(use_encoder)
        self.clip_to = clip_to
        self.render = render or (lambda vectors: render_vectors(generator, vectors))

    def _render(self, state: NavState, device: torch.device | str) -> Tensor:
        return self.render(state.as_vector()).to(device)

    def _start(self, target: Tensor, episodes: int, device: torch.device | str) -> tuple[NavState, Tensor]:
        """The episodes' start state and its rendering (rendered once when every episode starts alike)."""
        state = initial_state(self.generator, target, self.prior, self.use_encoder)
        state.check_finite("initial state")
        if self.use_encoder:  # z0 differs per target
            return state, self._render(state, device)
        one = self._render(state.index(slice(0, 1)), device)
        return state, one.expand(episodes, -1, -1, -1).contiguous()

    @torch.no_grad()
    def collect(self, n: int, learner: Learner, beta: float, rng: torch.Generator,
                device: torch.device | str = "cpu", rendered: RenderedTargets | None = None,
                rendered_fraction: float = 0.0) -> RolloutSamples:
        """n samples from ``ceil(n / steps)`` parallel episodes (the last episode's tail is dropped).

        With ``rendered``, the first ``round(rendered_fraction * episodes)`` episodes go towards rendered targets
        drawn from it (goal pose = the render's exact pose; the expert's z action is the learner's, the goal's z
        being unknown); the rest towards the generator's images of prior goals.
        """
        episodes = max(1, -(-n // self.steps))
        goal = self.prior.sample(episodes, self.generator.latent_dim, generator=rng).to(device)
        goal.check_finite("goal state")
        m = int(round(rendered_fraction * episodes)) if rendered is not None else 0
        sources = torch.full((episodes,), -1, dtype=torch.long)
        if m:
            assert rendered is not None
            index = rendered.draw(m, rng)
            sources[:m] = index
            vector = goal.as_vector().clone()
            vector[:m, :6] = rendered.poses[index].to(vector)
            goal = NavState.from_vector(vector)
            target = torch.cat([rendered.images[index].to(device, torch.float32),
                                self._render(goal.index(slice(m, episodes)), device)]) if m < episodes else \
                rendered.images[index].to(device, torch.float32)
        else:
            target = self._render(goal, device)
        check_image_batch(target, self.generator.image_size, "target")
        state, rendering = self._start(target, episodes, device)
        goals, states, renderings = [], [], []
        for k in range(self.steps):
            goals.append(goal.as_vector().cpu())
            states.append(state.as_vector().cpu())
            renderings.append(rendering.to("cpu", torch.float16))
            action = learner(Observation(target, rendering, state, k), k)
            expert = expert_action(self.prior, goal, state, self.clip_to)
            if m:  # a rendered target's z is unknown: the expert moves the pose only
                vector = expert.as_vector().clone()
                vector[:m, 6:] = action.as_vector()[:m, 6:].to(vector)
                expert = NavState.from_vector(vector)
            use_expert = (torch.rand(episodes, 1, generator=rng) < beta).to(device)
            mixed = NavState.from_vector(torch.where(use_expert, expert.as_vector(), action.as_vector()))
            if k + 1 < self.steps:  # the state after the last step is never recorded: not rendered
                mixed.check_finite("action")
                state = self.prior.clamp(state + mixed.to(state.rotation.device, state.rotation.dtype))
                rendering = self._render(state, device)
        targets = target.to("cpu", torch.float16).repeat(self.steps, 1, 1, 1)
        return RolloutSamples(torch.cat(goals)[:n], torch.cat(states)[:n], targets[:n], torch.cat(renderings)[:n],
                              sources.repeat(self.steps)[:n] if rendered is not None else None)
