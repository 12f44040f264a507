"""The synthetic camera (renders of :mod:`navpose_core.data.synth`): intrinsics and the exact state -> pose of a record.

Not the camera of a real photo seen through a detection crop: that is :mod:`navpose_core.crop_camera`.

Convention: OpenCV pinhole camera (x right, y down, z forward), pixel coordinates with the centre
of pixel (0, 0) at (0, 0) and the principal point at the image centre ((S - 1) / 2, (S - 1) / 2).
The focal length is Chen et al.'s 70 px at 64 px, scaled with the image side S (70 * S / 64).
Translations are in the object's unit: bounding-box diagonals (NOCS normalisation).

The image of a state (az, el, ip, tx, ty, s) is the centred render at (az, el) (object origin at
(0, 0, d)) warped by :func:`navpose_core.warp.similarity_warp` with (ip, tx, ty, s). Its pose is
``R = state_rotation_matrix(az, el, ip)`` and ``t = Z K^-1 (u0, v0, 1)`` with ``Z = d * s`` (the
apparent size scales by 1 / s) and (u0, v0) the pixel where the warp puts the centred image's
principal point: the output point p0 = -R2(ip)^T (tx, ty) in normalised coordinates
(``align_corners=True``: u = (p + 1) (S - 1) / 2).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from kornia.geometry.camera import project_points
from kornia.geometry.conversions import denormalize_pixel_coordinates
from torch import Tensor

from navpose_core.errors import InvalidInputError
from navpose_core.geometry import state_rotation_matrix

CHEN_FOCAL_PX = 70.0
CHEN_IMAGE_SIZE = 64


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of square synthetic images.

    Convention: pixels; principal point at ((S - 1) / 2, (S - 1) / 2) (pixel centres at integers).
    """

    size: int
    focal: float

    def __post_init__(self) -> None:
        if self.size < 8:
            raise InvalidInputError(f"image size {self.size} is too small; use at least 8 pixels")
        if not self.focal > 0:
            raise InvalidInputError(f"focal length {self.focal} must be > 0 pixels")

    @classmethod
    def chen(cls, size: int) -> "Intrinsics":
        """Chen et al.'s render camera (70 px at 64 px) scaled to ``size``."""
        return cls(size=size, focal=CHEN_FOCAL_PX * size / CHEN_IMAGE_SIZE)

    @property
    def principal(self) -> float:
        return (self.size - 1) / 2.0

    def matrix(self) -> list[list[float]]:
        c = self.principal
        return [[self.focal, 0.0, c], [0.0, self.focal, c], [0.0, 0.0, 1.0]]

    def tensor(self, dtype: torch.dtype = torch.float64) -> Tensor:
        return torch.tensor(self.matrix(), dtype=dtype)


def warped_centre(pose: Tensor) -> Tensor:
    """(B, 6) states -> (B, 2) normalised output position of the centred image's centre.

    The output pixel p samples the input at s (R2(ip) p + t); the input centre 0 is sampled where
    R2(ip) p + t = 0, i.e. p0 = -R2(ip)^T t.
    """
    ip, tx, ty = pose[:, 2], pose[:, 3], pose[:, 4]
    cos, sin = torch.cos(ip), torch.sin(ip)
    # R2 = [[cos, -sin], [sin, cos]]; R2^T t = (cos tx + sin ty, -sin tx + cos ty)
    px = -(cos * tx + sin * ty)
    py = -(-sin * tx + cos * ty)
    return torch.stack([px, py], dim=1)


def synth_state_to_camera_pose(pose: Tensor, intrinsics: Intrinsics, distance: float) -> tuple[Tensor, Tensor]:
    """(B, 6) states (az, el, ip, tx, ty, s) -> R (B, 3, 3), t (B, 3) of the warped image.

    Convention: see the module docstring; t in bounding-box diagonals, float64.
    """
    if pose.ndim != 2 or pose.shape[1] != 6:
        raise InvalidInputError(f"states must have shape (B, 6) (az, el, ip, tx, ty, s), got {tuple(pose.shape)}")
    pose = pose.to(torch.float64)
    if bool((pose[:, 5] <= 0).any()):
        raise InvalidInputError("state scale s must be > 0")
    rot = state_rotation_matrix(pose[:, 0:3])
    uv = denormalize_pixel_coordinates(warped_centre(pose), intrinsics.size, intrinsics.size)  # align_corners=True
    depth = distance * pose[:, 5]
    c, f = intrinsics.principal, intrinsics.focal
    t = torch.stack([(uv[:, 0] - c) / f * depth, (uv[:, 1] - c) / f * depth, depth], dim=1)
    return rot, t


def project(points: Tensor, rot: Tensor, t: Tensor, intrinsics: Intrinsics) -> Tensor:
    """Object points (B, N, 3) -> pixels (B, N, 2) by the pinhole model, float64."""
    cam = points.to(torch.float64) @ rot.to(torch.float64).transpose(1, 2) + t.to(torch.float64)[:, None, :]
    k = intrinsics.tensor(torch.float64).expand(*cam.shape[:-1], 3, 3)
    return project_points(cam, k)
