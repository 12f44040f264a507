"""The one place where the policy network's raw 6 + D action vector meets the core's :class:`NavState`.

Convention (the official vnav layout, ``docs/original_code.md`` §3.2, §3.3): a raw action
is (B, 6 + D) in the network's head order::

    index  0      1      2      3    4     5     6 ... 6+D-1
           d_ax   d_ay   d_az   d_s  d_tx  d_ty  d_z
           elev   azim   inpl   scale, shift     latent

where ``ax = elevation / pi``, ``ay = azimuth / pi``, ``az = in-plane / pi`` (the official state is
degrees / 180). The tanh-squashed network output lies in (-1, 1). The NavState increment is

* rotation (azimuth, elevation, in-plane) = ``angle_scale * (d_ay, d_ax, d_az)``, radians;
* translation (tx, ty, s) = ``translation_scale * (d_tx, d_ty, d_s)``;
* latent = ``latent_scale * d_z``.

The defaults (``angle_scale = pi``, 1, 1) make one raw unit one official state unit. The official
environment applied only *half* of the angle action (``ax += a0 / 2``) while its expert label was the
unhalved residual; to reproduce that environment use ``angle_scale = pi / 2``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

from navpose_core.errors import InvalidInputError
from navpose_core.state import NavState

OFFICIAL_POSE_ORDER: tuple[str, ...] = ("d_elevation", "d_azimuth", "d_inplane", "d_scale", "d_tx", "d_ty")
"""Names of the first six raw action components, in the network's order."""


@dataclass(frozen=True)
class ActionMapping:
    """Maps raw network actions (official order, normalised units) to and from NavState increments.

    Convention: see the module docstring; raw (B, 6 + D), NavState rotation in radians
    (azimuth, elevation, in-plane), translation (tx, ty, s).
    """

    angle_scale: float = math.pi
    translation_scale: float = 1.0
    latent_scale: float = 1.0

    def __post_init__(self) -> None:
        for name in ("angle_scale", "translation_scale", "latent_scale"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise InvalidInputError(f"ActionMapping.{name} must be a finite number > 0, got {value}")

    def to_action(self, raw: Tensor) -> NavState:
        """(B, 6 + D) raw network action -> NavState increment."""
        if raw.ndim != 2 or raw.shape[1] < 6:
            raise InvalidInputError(
                f"a raw policy action must have shape (B, 6 + D) in the order {OFFICIAL_POSE_ORDER} + z, "
                f"got {tuple(raw.shape)}"
            )
        a = self.angle_scale
        t = self.translation_scale
        rotation = torch.stack([raw[:, 1], raw[:, 0], raw[:, 2]], dim=1) * a
        translation = torch.stack([raw[:, 4], raw[:, 5], raw[:, 3]], dim=1) * t
        return NavState(rotation, translation, raw[:, 6:] * self.latent_scale)

    def from_action(self, action: NavState, clamp: bool = True) -> Tensor:
        """NavState increment -> (B, 6 + D) raw action (the inverse of :meth:`to_action`).

        With ``clamp`` the result is clipped to [-1, 1], the range of the tanh-squashed network
        output (the official expert label is the clamped residual).
        """
        a = self.angle_scale
        t = self.translation_scale
        rot, trans = action.rotation, action.translation
        raw = torch.cat(
            [
                torch.stack([rot[:, 1], rot[:, 0], rot[:, 2]], dim=1) / a,
                torch.stack([trans[:, 2], trans[:, 0], trans[:, 1]], dim=1) / t,
                action.latent / self.latent_scale,
            ],
            dim=1,
        )
        return raw.clamp(-1.0, 1.0) if clamp else raw

    def clip(self, action: NavState) -> NavState:
        """The part of a NavState increment that one network action can take: each component clipped
        to the tanh range (angles to +-``angle_scale``, translation to +-``translation_scale``, z to
        +-``latent_scale``). The imitation label is the clipped expert residual, as in the official
        code; larger residuals take several steps."""
        return self.to_action(self.from_action(action, clamp=True))
