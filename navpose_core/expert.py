"""The expert of the simulator: its action, the imitation loss (eq. 5) and the reward (eq. 3).

Convention: the expert action is the residual ``goal - state`` in state units (radians,
normalised image units, latent units), azimuth the short way round when the prior is periodic;
applied without clamping it reaches the goal in one step. Loss and reward weights are the paper's
λ1 = 10 (rotation, as the squared difference of the quaternions of the Euler-angle increments),
λ2 = 5 (translation (tx, ty, s)), λ3 = 1 (latent). For symmetric categories the azimuth (rotation
about the symmetry axis) is not penalised: its component is zeroed before the quaternion.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from navpose_core.geometry import euler_to_quaternion
from navpose_core.state import NavState, StatePrior


@dataclass(frozen=True)
class LossWeights:
    """λ1 (rotation), λ2 (translation), λ3 (latent) of the paper's eq. (3) and (5)."""

    rotation: float = 10.0
    translation: float = 5.0
    latent: float = 1.0


def expert_action(prior: StatePrior, goal: NavState, state: NavState) -> NavState:
    """The residual to the goal (see module convention)."""
    return prior.residual(goal, state)


def _rotation_for_loss(rotation: Tensor, symmetric: bool) -> Tensor:
    if symmetric:
        return torch.cat([torch.zeros_like(rotation[:, :1]), rotation[:, 1:]], dim=1)
    return rotation


def imitation_loss_per_sample(action: NavState, expert: NavState, weights: LossWeights = LossWeights(),
                              symmetric: bool = False, include_latent: bool = True) -> Tensor:
    """Eq. (5) per sample (B,): λ1 |q(θ*-θ) - q(Δθ)|² + λ2 |(t*-t) - Δt|² + λ3 |(z*-z) - Δz|².

    Squared norms are means over components (as the official MSE), so the weights keep the
    paper's balance independently of the latent size.
    """
    q_expert = euler_to_quaternion(_rotation_for_loss(expert.rotation, symmetric))
    q_action = euler_to_quaternion(_rotation_for_loss(action.rotation, symmetric))
    rot = ((q_expert - q_action) ** 2).mean(dim=1)
    trans = ((expert.translation - action.translation) ** 2).mean(dim=1)
    loss = weights.rotation * rot + weights.translation * trans
    if include_latent and action.latent.shape[1] > 0:
        loss = loss + weights.latent * ((expert.latent - action.latent) ** 2).mean(dim=1)
    return loss


def imitation_loss(action: NavState, expert: NavState, weights: LossWeights = LossWeights(),
                   symmetric: bool = False, include_latent: bool = True) -> Tensor:
    """Batch mean of :func:`imitation_loss_per_sample` (a scalar)."""
    return imitation_loss_per_sample(action, expert, weights, symmetric, include_latent).mean()


def reward(action: NavState, expert: NavState, weights: LossWeights = LossWeights(),
           symmetric: bool = False) -> Tensor:
    """Eq. (3): the negative imitation loss of the action against the expert action, (B,)."""
    return -imitation_loss_per_sample(action, expert, weights, symmetric, include_latent=True)
