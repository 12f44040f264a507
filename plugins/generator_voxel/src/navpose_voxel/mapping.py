"""The ONE place where navpose's state meets the original voxel generator's inputs.

Convention (core state, ``navpose_core.state``: rotation (azimuth, elevation, in-plane) radians,
translation (tx, ty, s)):

* 3D part -> the original ``angle`` input, DEGREES, columns ``[elevation, azimuth, 0]`` (rotation about
  x, about y, about z), i.e. ``180 * [ax, ay, 0]`` of the original env with ax = elevation/pi,
  ay = azimuth/pi. The original's third slot is always 0.
* In-plane, tx, ty, s -> the 2D similarity warp (:func:`navpose_core.warp.similarity_warp`), the
  original's ``warp_image(raw, az * pi, s, tx, ty)``: in-plane radians = az * pi.
* Chen's hdf5 ``poses`` (elevation, azimuth) degrees -> state (azimuth, elevation) radians, azimuth
  wrapped to [-180, 180) as vnav does (its data spans [0, 360)).
* The generator's image offset (dx, dy) (:mod:`navpose_voxel.checkpoint`: where its training renders drew the
  principal point, normalised units of the centred image) is undone in the warp: the output samples the centred
  image at s (R2 p + t) + (dx, dy) = s (R2 p + t + (dx, dy) / s), so the warp's (tx, ty) is
  (tx + dx / s, ty + dy / s).
* Colour: the core speaks RGB; ``channel_order="bgr"`` (original Chen checkpoints, trained on BGR data)
  reverses the channels of the generator's output and of the encoder's input.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import torch
from torch import Tensor

from navpose_core.errors import InvalidInputError
from navpose_core.state import NavState

ChannelOrder = Literal["rgb", "bgr"]
CHANNEL_ORDERS: tuple[str, ...] = ("rgb", "bgr")


@dataclass(frozen=True)
class OriginalInputs:
    """Inputs of the original generator and warp for a batch of states.

    Convention: ``angle_deg`` (B, 3) degrees [elevation, azimuth, 0]; ``inplane`` (B,) radians;
    ``translation`` (B, 3) (tx, ty, s); ``latent`` (B, D).
    """

    angle_deg: Tensor
    inplane: Tensor
    translation: Tensor
    latent: Tensor


def state_to_original(state: NavState, image_offset: tuple[float, float] = (0.0, 0.0)) -> OriginalInputs:
    """Map a core state to the original generator's ``angle`` and the 2D warp parameters.

    ``image_offset`` (dx, dy): the generator's principal-point offset, undone in the warp's (tx, ty) (module docstring).
    """
    az, el, ip = state.rotation.unbind(1)
    angle_deg = torch.stack([torch.rad2deg(el), torch.rad2deg(az), torch.zeros_like(az)], dim=1)
    translation = state.translation
    if image_offset[0] or image_offset[1]:
        s = translation[:, 2:3]
        shift = torch.tensor(image_offset, dtype=translation.dtype, device=translation.device)[None]
        translation = torch.cat([translation[:, :2] + shift / s, s], dim=1)
    return OriginalInputs(angle_deg=angle_deg, inplane=ip, translation=translation, latent=state.latent)


def chen_pose_to_rotation(poses_deg: Tensor) -> Tensor:
    """Chen hdf5 ``poses`` (N, 2) (elevation, azimuth) degrees -> (N, 3) state rotation, radians.

    Convention: azimuth wrapped to [-pi, pi), in-plane 0.
    """
    if poses_deg.ndim != 2 or poses_deg.shape[1] != 2:
        raise InvalidInputError(f"Chen poses must be (N, 2) (elevation, azimuth) degrees, got {tuple(poses_deg.shape)}")
    el = torch.deg2rad(poses_deg[:, 0])
    az = torch.remainder(torch.deg2rad(poses_deg[:, 1]) + math.pi, 2 * math.pi) - math.pi
    return torch.stack([az, el, torch.zeros_like(az)], dim=1)


def check_channel_order(channel_order: str) -> ChannelOrder:
    if channel_order not in CHANNEL_ORDERS:
        raise InvalidInputError(
            f"channel_order must be one of {CHANNEL_ORDERS}, got {channel_order!r}: use 'rgb' for navpose-trained "
            "checkpoints and 'bgr' for original Chen et al. checkpoints"
        )
    return channel_order  # type: ignore[return-value]


def to_generator_colours(image: Tensor, channel_order: ChannelOrder) -> Tensor:
    """RGB (B, 3, H, W) -> the generator's colour order (a no-op for 'rgb'; the flip is its own inverse)."""
    return image.flip(1) if channel_order == "bgr" else image


from_generator_colours = to_generator_colours
