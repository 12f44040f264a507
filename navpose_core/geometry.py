"""Rotation geometry on kornia: Euler angles of the state, matrices, quaternions and errors.

Convention: the state's Euler angles are (azimuth, elevation, in-plane) in radians (see
:mod:`navpose_core.state`). The camera-frame object rotation of a state follows Chen et al.'s
NOCS conversion (``docs/original_code.md`` §1.3)::

    R_cam_obj = Rz(-inplane) @ Rx(elevation + pi) @ Ry(-azimuth - pi/2)

with elementary right-handed rotations about the camera axes (x right, y down, z forward, the
NOCS/OpenCV camera). Quaternions are (w, x, y, z), kornia's order. Errors are in radians unless a
function says degrees.
"""

from __future__ import annotations

import math

import torch
from kornia.geometry.conversions import axis_angle_to_rotation_matrix, quaternion_from_euler
from torch import Tensor

from navpose_core.errors import InvalidInputError


def _axis_rotation(angle: Tensor, axis: int) -> Tensor:
    """(B,) radians -> (B, 3, 3) rotation about the x (0), y (1) or z (2) axis."""
    aa = torch.zeros(angle.shape[0], 3, dtype=angle.dtype, device=angle.device)
    aa = aa.index_copy(1, torch.tensor([axis], device=angle.device), angle.unsqueeze(1))
    return axis_angle_to_rotation_matrix(aa)


def rotation_x(angle: Tensor) -> Tensor:
    return _axis_rotation(angle, 0)


def rotation_y(angle: Tensor) -> Tensor:
    return _axis_rotation(angle, 1)


def rotation_z(angle: Tensor) -> Tensor:
    return _axis_rotation(angle, 2)


def _check_euler(rotation: Tensor) -> None:
    if rotation.ndim != 2 or rotation.shape[1] != 3:
        raise InvalidInputError(
            f"Euler angles must have shape (B, 3) (azimuth, elevation, in-plane), got {tuple(rotation.shape)}"
        )


def state_rotation_matrix(rotation: Tensor) -> Tensor:
    """Camera-frame object rotation of a state's Euler angles.

    Convention: ``R = Rz(-inplane) Rx(elevation + pi) Ry(-azimuth - pi/2)`` (Chen et al. / NOCS);
    input (B, 3) radians (azimuth, elevation, in-plane); output (B, 3, 3).
    """
    _check_euler(rotation)
    az, el, ip = rotation.unbind(1)
    return rotation_z(-ip) @ rotation_x(el + math.pi) @ rotation_y(-az - math.pi / 2)


def euler_to_quaternion(rotation: Tensor) -> Tensor:
    """Quaternion (w, x, y, z) of Euler angles, used by the paper's loss and reward (eq. 3, 5).

    Convention: as the official code, roll = elevation (about x), pitch = azimuth (about y),
    yaw = in-plane (about z); kornia's ``quaternion_from_euler`` composes ``Rz(yaw) Ry(pitch) Rx(roll)``.
    Input (B, 3) radians (azimuth, elevation, in-plane), output (B, 4).
    """
    _check_euler(rotation)
    az, el, ip = rotation.unbind(1)
    w, x, y, z = quaternion_from_euler(el, az, ip)
    return torch.stack([w, x, y, z], dim=1)


def euler_to_matrix(rotation: Tensor) -> Tensor:
    """Matrix of the same Euler composition as :func:`euler_to_quaternion`: ``Rz(in-plane) Ry(azimuth) Rx(elevation)``."""
    _check_euler(rotation)
    az, el, ip = rotation.unbind(1)
    return rotation_z(ip) @ rotation_y(az) @ rotation_x(el)


def _check_matrices(a: Tensor, b: Tensor) -> None:
    if a.shape[-2:] != (3, 3) or b.shape[-2:] != (3, 3) or a.shape != b.shape:
        raise InvalidInputError(f"rotation matrices must both be (..., 3, 3), got {tuple(a.shape)} and {tuple(b.shape)}")


def geodesic_error(r_pred: Tensor, r_true: Tensor) -> Tensor:
    """``arccos((tr(R_true R_pred^T) - 1) / 2)`` in radians, clipped to the valid range (..., ) ."""
    _check_matrices(r_pred, r_true)
    trace = (r_true @ r_pred.transpose(-1, -2)).diagonal(dim1=-2, dim2=-1).sum(-1)
    return torch.arccos(((trace - 1.0) / 2.0).clamp(-1.0, 1.0))


def symmetry_axis_error(r_pred: Tensor, r_true: Tensor, axis: int = 1) -> Tensor:
    """Angle between the objects' symmetry axes (NOCS: the object y axis), radians.

    Convention: the object axis in the camera frame is the matrix column ``R[:, axis]``.
    """
    _check_matrices(r_pred, r_true)
    a = r_pred[..., :, axis]
    b = r_true[..., :, axis]
    cos = (a * b).sum(-1) / (a.norm(dim=-1) * b.norm(dim=-1)).clamp_min(1e-12)
    return torch.arccos(cos.clamp(-1.0, 1.0))


def rotation_error(r_pred: Tensor, r_true: Tensor, symmetric: bool | Tensor = False) -> Tensor:
    """Geodesic error, or the symmetry-axis error where ``symmetric`` (bool or per-sample bool tensor)."""
    geo = geodesic_error(r_pred, r_true)
    if isinstance(symmetric, bool):
        return symmetry_axis_error(r_pred, r_true) if symmetric else geo
    sym = symmetry_axis_error(r_pred, r_true)
    return torch.where(symmetric.to(torch.bool), sym, geo)


def state_rotation_error(rot_pred: Tensor, rot_true: Tensor, symmetric: bool = False) -> Tensor:
    """Rotation error (radians) between two batches of state Euler angles."""
    return rotation_error(state_rotation_matrix(rot_pred), state_rotation_matrix(rot_true), symmetric)
