"""The navigation MDP of the paper: a batched torch simulator and a gymnasium ``Env`` over it.

Convention: the observation is (target image, current rendering, current state); the action is a
state increment; the transition is ``state_{t+1} = clamp(state_t + action_t)`` within the
generator's prior limits (azimuth wrapped when periodic); the reward is the paper's eq. (3)
(:func:`navpose_core.expert.reward`). Images are (B, 3, H, W) RGB in [-1, 1].

In :class:`NavEnv` (the gymnasium API, one episode at a time) actions are normalised to [-1, 1]:
the state increment is ``action * action_scale`` with ``action_scale`` = (pi, pi, pi, 1, 1, 1,
latent_scale, ...), i.e. angles in units of pi as in the official code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import Tensor

from navpose_core.errors import InvalidInputError
from navpose_core.expert import LossWeights, expert_action, reward
from navpose_core.geometry import state_rotation_error
from navpose_core.io import tensor_to_image
from navpose_core.protocols import Generator, LatentEncoder, Observation
from navpose_core.state import POSE_DIM, NavState, StatePrior
from navpose_core.validation import check_image_batch


def action_scale(latent_dim: int, latent_scale: float = 1.0) -> Tensor:
    """(6 + D,) scale from normalised actions in [-1, 1] to state increments (see module convention)."""
    pose = [math.pi, math.pi, math.pi, 1.0, 1.0, 1.0]
    return torch.tensor(pose + [latent_scale] * latent_dim, dtype=torch.float32)


def initial_state(generator: Generator, target: Tensor, prior: StatePrior | None = None,
                  use_encoder: bool = False) -> NavState:
    """The start of an episode: the prior's mean pose, z0 = 0 or the generator's encoder estimate."""
    prior = prior or generator.prior()
    state = prior.initial_state(target.shape[0], generator.latent_dim, device=target.device, dtype=target.dtype)
    if use_encoder:
        if not isinstance(generator, LatentEncoder):
            raise InvalidInputError(
                f"use_encoder=True but generator {type(generator).__name__} has no encode(image) method; "
                "use z0 = 0 (use_encoder=False) or a generator with an encoder"
            )
        with torch.no_grad():
            z = generator.encode(target)
        state = NavState(state.rotation, state.translation, z.to(target.dtype))
        state = prior.clamp(state)
    return state


class NavSimulator:
    """Batched episodes in a generator: reset to the mean pose, step by clamped increments.

    Rendering happens under ``torch.no_grad()`` (policies that need gradients call the generator).
    """

    def __init__(self, generator: Generator, prior: StatePrior | None = None, use_encoder: bool = False,
                 weights: LossWeights = LossWeights()) -> None:
        self.generator = generator
        self.prior = prior or generator.prior()
        self.use_encoder = use_encoder
        self.weights = weights
        self.goal: NavState | None = None
        self.target: Tensor | None = None
        self.state: NavState | None = None
        self.rendering: Tensor | None = None
        self.step_count = 0

    def render(self, state: NavState) -> Tensor:
        with torch.no_grad():
            image = self.generator.render(state)
        if not bool(torch.isfinite(image).all()):
            raise InvalidInputError(
                f"generator {type(self.generator).__name__} rendered NaN/inf; check its checkpoint and the state"
            )
        return image

    def reset(self, goal: NavState | None = None, target: Tensor | None = None,
              initial: NavState | None = None, check_target: bool = True) -> Observation:
        """Start episodes towards ``goal`` (its rendering is the target) and/or an observed ``target``.

        Without a goal, :meth:`step` computes no reward (navigation at test time needs none);
        ``check_target`` False skips validating a target the caller validated already.
        """
        if goal is None and target is None:
            raise InvalidInputError("NavSimulator.reset needs a goal state or a target image (or both)")
        if goal is not None:
            goal.check_finite("goal state")
            if goal.latent_dim != self.generator.latent_dim:
                raise InvalidInputError(
                    f"goal latent has {goal.latent_dim} values, generator {type(self.generator).__name__} "
                    f"expects {self.generator.latent_dim}"
                )
        if target is None:
            assert goal is not None
            target = self.render(goal)
        if check_target:
            check_image_batch(target, self.generator.image_size, "target")
        self.goal = goal
        self.target = target
        self.state = initial if initial is not None else initial_state(self.generator, target, self.prior,
                                                                       self.use_encoder)
        self.state.check_finite("initial state")
        self.rendering = self.render(self.state)
        self.step_count = 0
        return self.observation()

    def observation(self) -> Observation:
        assert self.target is not None and self.state is not None and self.rendering is not None
        return Observation(self.target, self.rendering, self.state, self.step_count)

    def step(self, action: NavState) -> tuple[Observation, Tensor | None]:
        """Apply an action; returns the new observation and the reward (None without a goal)."""
        if self.state is None:
            raise InvalidInputError("call reset() before step()")
        action.check_finite("action")
        rew = None
        if self.goal is not None:
            rew = reward(action, expert_action(self.prior, self.goal, self.state), self.weights, self.prior.symmetric)
        self.state = self.prior.clamp(self.state + action.to(self.state.rotation.device, self.state.rotation.dtype))
        self.rendering = self.render(self.state)
        self.step_count += 1
        return self.observation(), rew


@dataclass(frozen=True)
class EnvConfig:
    """Options of :class:`NavEnv`: horizon T, latent action scale, encoder initialisation, full azimuth."""

    horizon: int = 10
    latent_scale: float = 1.0
    use_encoder: bool = False
    full_azimuth: bool = False


class NavEnv(gym.Env):
    """The navigation task as a gymnasium Env (one episode at a time, batched torch inside).

    Observation: Dict(target (3,H,W), rendering (3,H,W) float32 in [-1, 1], state (6+D,) float32).
    Action: Box([-1, 1]^(6+D)) scaled by :func:`action_scale`. Reward: eq. (3). Episodes truncate
    after ``horizon`` steps; ``info`` carries the rotation error in degrees.
    """

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, generator: Generator, config: EnvConfig = EnvConfig(), render_mode: str | None = None) -> None:
        super().__init__()
        if config.horizon <= 0:
            raise InvalidInputError(f"NavEnv horizon must be > 0, got {config.horizon}")
        self.generator = generator
        self.config = config
        prior = generator.prior()
        self.prior = prior.with_full_azimuth() if config.full_azimuth else prior
        self.sim = NavSimulator(generator, self.prior, use_encoder=config.use_encoder)
        size = generator.image_size
        dim = POSE_DIM + generator.latent_dim
        image_space = gym.spaces.Box(-1.0, 1.0, shape=(3, size, size), dtype=np.float32)
        self.observation_space = gym.spaces.Dict({
            "target": image_space,
            "rendering": image_space,
            "state": gym.spaces.Box(-np.inf, np.inf, shape=(dim,), dtype=np.float32),
        })
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(dim,), dtype=np.float32)
        self.scale = action_scale(generator.latent_dim, config.latent_scale)
        self.render_mode = render_mode
        self._rng = torch.Generator()
        self._device = _module_device(generator)

    def _obs(self, obs: Observation) -> dict[str, np.ndarray]:
        return {
            "target": obs.target[0].detach().cpu().numpy().astype(np.float32).clip(-1, 1),
            "rendering": obs.rendering[0].detach().cpu().numpy().astype(np.float32).clip(-1, 1),
            "state": obs.state.as_vector()[0].detach().cpu().numpy().astype(np.float32),
        }

    def _info(self) -> dict[str, Any]:
        assert self.sim.goal is not None and self.sim.state is not None
        err = state_rotation_error(self.sim.state.rotation, self.sim.goal.rotation, self.prior.symmetric)
        return {"rotation_error_deg": float(torch.rad2deg(err)[0]), "step": self.sim.step_count}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        if seed is not None:
            self._rng.manual_seed(seed)
        elif not hasattr(self, "_seeded"):
            self._rng.manual_seed(int(self.np_random.integers(0, 2**31 - 1)))
        self._seeded = True
        goal = None
        if options and "goal" in options:
            goal = NavState.from_vector(torch.as_tensor(options["goal"], dtype=torch.float32).view(1, -1))
        if goal is None:
            goal = self.prior.sample(1, self.generator.latent_dim, generator=self._rng)
        obs = self.sim.reset(goal=goal.to(self._device))
        return self._obs(obs), self._info()

    def step(self, action: np.ndarray) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        a = torch.as_tensor(np.asarray(action, dtype=np.float32)).view(1, -1)
        if a.shape[1] != self.scale.shape[0]:
            raise InvalidInputError(f"NavEnv action must have {self.scale.shape[0]} values, got {a.shape[1]}")
        if not bool(torch.isfinite(a).all()):
            raise InvalidInputError("NavEnv action contains NaN or inf")
        inc = NavState.from_vector((a.clamp(-1, 1) * self.scale).to(self._device))
        obs, rew = self.sim.step(inc)
        assert rew is not None
        truncated = self.sim.step_count >= self.config.horizon
        return self._obs(obs), float(rew[0]), False, truncated, self._info()

    def render(self) -> np.ndarray | None:
        if self.sim.rendering is None:
            return None
        pair = torch.cat([self.sim.target[0], self.sim.rendering[0]], dim=2)  # type: ignore[index]
        return tensor_to_image(pair)


def _module_device(module: object) -> torch.device:
    if isinstance(module, torch.nn.Module):
        for t in list(module.parameters()) + list(module.buffers()):
            return t.device
    return torch.device("cpu")
