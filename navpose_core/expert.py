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
from typing import TYPE_CHECKING

import torch
from torch import Tensor

from navpose_core.geometry import euler_to_quaternion
from navpose_core.state import NavState, StatePrior, wrap_angle

if TYPE_CHECKING:  # the mapping is only called, never imported: expert stays below networks
    from navpose_core.networks.action_mapping import ActionMapping


@dataclass(frozen=True)
class LossWeights:
    """λ1 (rotation), λ2 (translation), λ3 (latent) of the paper's eq. (3) and (5)."""

    rotation: float = 10.0
    translation: float = 5.0
    latent: float = 1.0


def expert_action(prior: StatePrior, goal: NavState, state: NavState, clip_to: ActionMapping | None = None
                  ) -> NavState:
    """The expert's action, the one place it is defined: the residual ``goal - state`` (see module convention).

    With ``clip_to``, the residual is clipped to what one network action under that mapping can take
    (:meth:`ActionMapping.clip`): the imitation label of the official code; larger residuals take several steps.
    """
    diff = goal - state
    if prior.periodic_azimuth:
        rotation = torch.cat([wrap_angle(diff.rotation[:, :1]), diff.rotation[:, 1:]], dim=1)
        diff = NavState(rotation, diff.translation, diff.latent)
    return clip_to.clip(diff) if clip_to is not None else diff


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
