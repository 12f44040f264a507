"""Episodes, their transitions, the eq. (3) reward and hindsight relabelling.

Hindsight relabelling (the paper's training-efficiency trick): the final rendering of a *failed*
trial is a target the trial did reach, so the same actions form a successful trial towards the
relabelled goal = the final state. Its rewards are recomputed against that goal:
``r'_t = reward(action_t, residual(s_T, s_t))`` (eq. 3, λ = 10, 5, 1).

Convention: an :class:`EpisodeBatch` holds B episodes of T steps. ``states`` (T + 1, B, 6 + D) are
NavState vectors (azimuth, elevation, in-plane, tx, ty, s, z...), ``renderings`` (T + 1, B, 3, H, W)
their images in [-1, 1], ``actions`` (T, B, 6 + D) raw network actions in the official order
(see :class:`navpose_core.networks.ActionMapping`), ``rewards`` (T, B) eq. (3), ``goal`` (B, 6 + D)
and ``target`` (B, 3, H, W) the goal's image. Transitions are time-major flattened (index t * B + b).
Images are stored in the replay buffer as uint8 ``round((x + 1) * 127.5)`` (:mod:`navpose_core.io`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch
from tensordict import TensorDict
from torch import Tensor

from navpose_core.errors import InvalidInputError
from navpose_core.expert import LossWeights, expert_action, reward
from navpose_core.geometry import state_rotation_error
from navpose_core.io import signed_to_uint8
from navpose_core.networks import ActionMapping
from navpose_core.state import NavState, StatePrior


@dataclass(frozen=True)
class EpisodeBatch:
    """B episodes of T steps (see the module convention)."""

    target: Tensor
    goal: Tensor
    states: Tensor
    renderings: Tensor
    actions: Tensor
    rewards: Tensor

    def __post_init__(self) -> None:
        t1, b = self.states.shape[:2]
        if t1 < 2:
            raise InvalidInputError(f"an episode needs at least one step, got states of shape {tuple(self.states.shape)}")
        expected = {
            "target": (b, *self.renderings.shape[2:]), "goal": (b, self.states.shape[2]),
            "renderings": (t1, b, *self.renderings.shape[2:]), "actions": (t1 - 1, b, self.states.shape[2]),
            "rewards": (t1 - 1, b),
        }
        for name, shape in expected.items():
            if tuple(getattr(self, name).shape) != tuple(shape):
                raise InvalidInputError(
                    f"EpisodeBatch.{name} has shape {tuple(getattr(self, name).shape)}, expected {shape}"
                )

    @property
    def horizon(self) -> int:
        return int(self.actions.shape[0])

    @property
    def batch_size(self) -> int:
        return int(self.states.shape[1])

    def returns(self) -> Tensor:
        """(B,) undiscounted sum of rewards."""
        return self.rewards.sum(0)

    def final_rotation_error_deg(self, symmetric: bool) -> Tensor:
        """(B,) degrees between the final state's rotation and the goal's."""
        return torch.rad2deg(state_rotation_error(self.states[-1, :, :3], self.goal[:, :3], symmetric))

    def select(self, mask: Tensor) -> "EpisodeBatch":
        """The episodes where ``mask`` (B,) is True."""
        return EpisodeBatch(self.target[mask], self.goal[mask], self.states[:, mask], self.renderings[:, mask],
                            self.actions[:, mask], self.rewards[:, mask])


def episode_rewards(episode: EpisodeBatch, goal: Tensor, prior: StatePrior, mapping: ActionMapping,
                    weights: LossWeights = LossWeights()) -> Tensor:
    """(T, B) eq. (3) rewards of the episode's actions against ``goal`` (B, 6 + D)."""
    t, b, dim = episode.actions.shape
    states = NavState.from_vector(episode.states[:-1].reshape(t * b, dim))
    goals = NavState.from_vector(goal.unsqueeze(0).expand(t, b, dim).reshape(t * b, dim))
    actions = mapping.to_action(episode.actions.reshape(t * b, dim))
    r = reward(actions, expert_action(prior, goals, states), weights, prior.symmetric)
    return r.view(t, b)


def hindsight_relabel(episode: EpisodeBatch, prior: StatePrior, mapping: ActionMapping,
                      weights: LossWeights = LossWeights(), success_threshold_deg: float = 10.0) -> EpisodeBatch | None:
    """Relabel the failed episodes (final rotation error above the threshold) as successful ones.

    The relabelled target is the episode's final rendering, the goal its final state, and the
    rewards are recomputed against that goal. Returns None when no episode failed.
    """
    failed = episode.final_rotation_error_deg(prior.symmetric) > success_threshold_deg
    if not bool(failed.any()):
        return None
    sub = episode.select(failed)
    goal = sub.states[-1]
    relabelled = replace(sub, target=sub.renderings[-1], goal=goal)
    return replace(relabelled, rewards=episode_rewards(relabelled, goal, prior, mapping, weights))


def to_transitions(episode: EpisodeBatch) -> TensorDict:
    """The episode's T * B transitions, ready for the replay buffer (images uint8).

    Keys: ``target``, ``rendering``, ``action``, ``state``, ``goal`` and under ``next``:
    ``rendering``, ``state``, ``reward`` (N, 1), ``done`` (the horizon's time limit) and
    ``terminated`` (always False: the time limit is a truncation, so the critic bootstraps).
    """
    t, b = episode.actions.shape[:2]
    n = t * b
    image_shape = episode.renderings.shape[2:]
    target = signed_to_uint8(episode.target).unsqueeze(0).expand(t, *episode.target.shape).reshape(n, *image_shape)
    done = torch.zeros(t, b, 1, dtype=torch.bool)
    done[-1] = True
    td = TensorDict(
        {
            "target": target,
            "rendering": signed_to_uint8(episode.renderings[:-1]).reshape(n, *image_shape),
            "action": episode.actions.reshape(n, -1).float(),
            "state": episode.states[:-1].reshape(n, -1).float(),
            "goal": episode.goal.unsqueeze(0).expand(t, *episode.goal.shape).reshape(n, -1).float(),
            "next": {
                "rendering": signed_to_uint8(episode.renderings[1:]).reshape(n, *image_shape),
                "state": episode.states[1:].reshape(n, -1).float(),
                "reward": episode.rewards.reshape(n, 1).float(),
                "done": done.reshape(n, 1),
                "terminated": torch.zeros(n, 1, dtype=torch.bool),
            },
        },
        batch_size=[n],
    )
    return td
