"""The SAC critic: one soft Q-function Q(target, rendering, action) (torchrl builds the twin).

The layout follows the official vnav ``QNetwork`` (``docs/original_code.md`` §3.2): a
Siamese convolutional encoder applied to the target and the current rendering with shared weights
(64-d state), a rotation branch ``linear1([state, a_rot]) -> 256`` and a rest branch
``linear1_([state, a_rest]) -> 256``, merged by ``linear2_(512 -> 256)`` and ``linear3 (-> 1)``.
The official network computed both twins in one module; here one module is one Q-function and
torchrl's ``SACLoss(num_qvalue_nets=2)`` makes the independent twin (and the target copies).

Deviation (on purpose): the encoder has no BatchNorm. torchrl evaluates the twin Q-functions with
``vmap`` over stacked parameters, where in-place running-statistics updates are not allowed, and
batch statistics would couple the replayed samples of a minibatch.

Convention: images (B, 3, H, W) in [-1, 1]; action (B, 6 + D) raw, official order (d_elev, d_azi,
d_inplane, d_s, d_tx, d_ty, d_z...) in [-1, 1]; output (B, 1).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from navpose_core.errors import ImageError, InvalidInputError
from navpose_core.networks.policy_network import encoder_output_side

ROTATION_ACTION_DIM = 3


class QNetwork(nn.Module):
    """A soft Q-function over (target, rendering, raw action).

    Args:
        action_dim: 6 + D.
        image_size: side of the square input images (>= 15).
        hidden_dim: width of the branches (official 256).
        feature_dim: per-image encoder output (official 32).
    """

    def __init__(self, action_dim: int, image_size: int, hidden_dim: int = 256, feature_dim: int = 32) -> None:
        super().__init__()
        if action_dim <= ROTATION_ACTION_DIM:
            raise InvalidInputError(f"QNetwork.action_dim must be 6 + latent_dim (> 3), got {action_dim}")
        if image_size < 15:
            raise InvalidInputError(f"QNetwork.image_size must be >= 15, got {image_size}")
        self.action_dim = int(action_dim)
        self.image_size = int(image_size)
        side = encoder_output_side(self.image_size)
        self.conv1 = nn.Conv2d(3, 16, kernel_size=3, stride=2)
        self.conv2 = nn.Conv2d(16, 32, kernel_size=3, stride=2)
        self.conv3 = nn.Conv2d(32, 32, kernel_size=3, stride=2)
        self.head = nn.Linear(32 * side * side, feature_dim)
        state_dim = 2 * feature_dim
        self.linear1 = nn.Linear(state_dim + ROTATION_ACTION_DIM, hidden_dim)
        self.linear1_ = nn.Linear(state_dim + self.action_dim - ROTATION_ACTION_DIM, hidden_dim)
        self.linear2_ = nn.Linear(2 * hidden_dim, hidden_dim)
        self.linear3 = nn.Linear(hidden_dim, 1)
        for module in self.modules():
            if isinstance(module, nn.Linear):
                nn.init.xavier_uniform_(module.weight)
                nn.init.zeros_(module.bias)

    def encode_image(self, image: Tensor) -> Tensor:
        x = F.relu(self.conv1(image))
        x = F.relu(self.conv2(x))
        x = F.relu(self.conv3(x))
        return self.head(x.flatten(-3))

    def forward(self, target: Tensor, rendering: Tensor, action: Tensor) -> Tensor:
        if target.shape[-1] != self.image_size or target.shape[-3] != 3:
            raise ImageError(
                f"QNetwork expects (B, 3, {self.image_size}, {self.image_size}) images, got {tuple(target.shape)}"
            )
        if action.shape[-1] != self.action_dim:
            raise InvalidInputError(f"QNetwork expects (B, {self.action_dim}) actions, got {tuple(action.shape)}")
        state = torch.cat([self.encode_image(target), self.encode_image(rendering)], dim=-1)
        rot = F.relu(self.linear1(torch.cat([state, action[..., :ROTATION_ACTION_DIM]], dim=-1)))
        rest = F.relu(self.linear1_(torch.cat([state, action[..., ROTATION_ACTION_DIM:]], dim=-1)))
        x = F.relu(self.linear2_(torch.cat([rot, rest], dim=-1)))
        return self.linear3(x)


class StateQNetwork(nn.Module):
    """A privileged soft Q-function over (state, goal, raw action) (asymmetric actor-critic).

    In the simulator the goal state is known, so the critic can see it while the actor sees only
    the images (Pinto et al., 2018, "Asymmetric actor critic for image-based robot learning"): the
    critic is then an MLP that learns the eq. (3) reward's dependence on ``goal - state`` quickly,
    and it is not needed at test time. Input ``[state, goal - state, action]``.

    Convention: state and goal (B, 6 + D) NavState vectors (azimuth, elevation, in-plane, tx, ty,
    s, z...); action (B, 6 + D) raw, official order; output (B, 1).
    """

    def __init__(self, action_dim: int, hidden_dim: int = 256) -> None:
        super().__init__()
        if action_dim <= ROTATION_ACTION_DIM:
            raise InvalidInputError(f"StateQNetwork.action_dim must be 6 + latent_dim (> 3), got {action_dim}")
        self.action_dim = int(action_dim)
        self.net = nn.Sequential(
            nn.Linear(3 * self.action_dim, hidden_dim), nn.ReLU(),
            nn.Linear(hidden_dim, hidden_dim), nn.ReLU(),
            nn.Linear(hidden_dim, 1),
        )

    def forward(self, state: Tensor, goal: Tensor, action: Tensor) -> Tensor:
        for name, value in (("state", state), ("goal", goal), ("action", action)):
            if value.shape[-1] != self.action_dim:
                raise InvalidInputError(
                    f"StateQNetwork expects (B, {self.action_dim}) {name} vectors, got {tuple(value.shape)}"
                )
        return self.net(torch.cat([state, goal - state, action], dim=-1))
