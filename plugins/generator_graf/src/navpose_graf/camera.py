"""GRAF's camera (sphere, look-at, pixel rays) and THE mapping from a navpose state to it.

GRAF (``graf/utils.py``): world z up; camera at ``loc = r [sin(phi) cos(theta), sin(phi) sin(theta), cos(phi)]``
with ``theta = 2 pi u`` and ``phi = arccos(1 - 2 v)`` (polar angle from +z); ``look_at`` the origin with
up = +z gives the camera-to-world rotation with columns ``[x, y, z]``, ``z = loc / |loc|``: an OpenGL camera
(x right, y up, looking along -z). Pixel rays (``get_rays``): ``d = R [(i - W/2)/f, -(j - H/2)/f, -1]``
for column i and row j, no half-pixel offset, unnormalised.

The navpose mapping (the one place it is defined; ``tests/test_camera_mapping.py`` proves it):

Convention: object frame = NOCS (y up); GRAF world = ``OBJECT_TO_WORLD @ object``
= (x_obj, -z_obj, y_obj), i.e. world z = object y; camera frame = OpenCV (x right, y down, z forward)
= ``diag(1, -1, -1)`` times GRAF's OpenGL camera. With

    theta = azimuth,            phi = pi/2 - elevation        (u = azimuth / 2 pi, v = (1 - sin(elevation)) / 2)

the camera-frame rotation of the object,
``diag(1,-1,-1) @ look_at(loc)^T @ OBJECT_TO_WORLD``, equals
``navpose_core.geometry.state_rotation_matrix((azimuth, elevation, 0))`` exactly: no offset.
In-plane rotation, scale and shift are 2D (``navpose_core.warp``), applied after rendering.
"""

from __future__ import annotations

import math

import torch
from kornia.geometry.conversions import denormalize_pixel_coordinates
from torch import Tensor

from navpose_core.errors import InvalidInputError

OBJECT_TO_WORLD = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
"""Rotation taking NOCS object coordinates (y up) to GRAF world coordinates (z up): Rx(+90 deg)."""

OPENGL_TO_OPENCV = torch.diag(torch.tensor([1.0, -1.0, -1.0]))
"""Camera-axis flip from GRAF's OpenGL camera (y up, looks along -z) to OpenCV (y down, looks along +z)."""


def uv_to_angles(u: Tensor, v: Tensor) -> tuple[Tensor, Tensor]:
    """GRAF's (u, v) -> (theta, phi): ``theta = 2 pi u``, ``phi = arccos(1 - 2 v)`` (radians)."""
    return 2 * math.pi * u, torch.arccos(1 - 2 * v)


def state_to_sphere(azimuth: Tensor, elevation: Tensor) -> tuple[Tensor, Tensor]:
    """navpose (azimuth, elevation) -> GRAF (theta, phi).

    Convention: ``theta = azimuth``, ``phi = pi/2 - elevation`` (radians); see the module docstring.
    """
    return azimuth, math.pi / 2 - elevation


def sphere_to_state(theta: Tensor, phi: Tensor) -> tuple[Tensor, Tensor]:
    """GRAF (theta, phi) -> navpose (azimuth, elevation); the inverse of :func:`state_to_sphere`."""
    return theta, math.pi / 2 - phi


def to_sphere(theta: Tensor, phi: Tensor) -> Tensor:
    """(B,), (B,) radians -> (B, 3) unit vectors ``[sin(phi) cos(theta), sin(phi) sin(theta), cos(phi)]``."""
    return torch.stack([torch.sin(phi) * torch.cos(theta), torch.sin(phi) * torch.sin(theta), torch.cos(phi)], dim=-1)


def look_at(eye: Tensor, up: Tensor | None = None, eps: float = 1e-5) -> Tensor:
    """GRAF's ``look_at`` towards the origin: (B, 3) eye -> (B, 3, 3) camera-to-world rotation [x y z].

    Convention: ``z = eye / |eye|`` (the camera looks along -z), ``x = normalize(up x z)``,
    ``y = normalize(z x x)``; up = +z. Each row is normalised on its own (GRAF's numpy code
    normalises by the batch maximum, which only matters for batches of different radii).
    Degenerate (eye parallel to up) is an error here; :func:`camera_rotation` handles the pole.
    """
    if eye.ndim != 2 or eye.shape[1] != 3:
        raise InvalidInputError(f"look_at expects eye positions (B, 3), got {tuple(eye.shape)}")
    if up is None:
        up = torch.tensor([0.0, 0.0, 1.0], dtype=eye.dtype, device=eye.device).expand_as(eye)
    z = eye / eye.norm(dim=1, keepdim=True).clamp_min(eps)
    x = torch.linalg.cross(up, z, dim=1)
    xn = x.norm(dim=1, keepdim=True)
    if bool((xn < eps).any()):
        raise InvalidInputError("look_at: the eye is on the up axis (polar angle 0), the camera's x axis is undefined")
    x = x / xn
    y = torch.linalg.cross(z, x, dim=1)
    y = y / y.norm(dim=1, keepdim=True).clamp_min(eps)
    return torch.stack([x, y, z], dim=2)


def camera_rotation(theta: Tensor, phi: Tensor) -> Tensor:
    """Closed form of ``look_at(to_sphere(theta, phi))`` (B, 3, 3), smooth and defined at the pole.

    Convention: columns x = (-sin t, cos t, 0), y = (-cos p cos t, -cos p sin t, sin p),
    z = (sin p cos t, sin p sin t, cos p): GRAF's look_at with up = +z, in its limit at phi = 0.
    """
    st, ct, sp, cp = torch.sin(theta), torch.cos(theta), torch.sin(phi), torch.cos(phi)
    zero = torch.zeros_like(theta)
    x = torch.stack([-st, ct, zero], dim=-1)
    y = torch.stack([-cp * ct, -cp * st, sp], dim=-1)
    z = torch.stack([sp * ct, sp * st, cp], dim=-1)
    return torch.stack([x, y, z], dim=-1)


def state_camera(azimuth: Tensor, elevation: Tensor, radius: float) -> tuple[Tensor, Tensor]:
    """Camera-to-world (R (B, 3, 3), position (B, 3)) of navpose (azimuth, elevation), differentiable."""
    theta, phi = state_to_sphere(azimuth, elevation)
    rot = camera_rotation(theta, phi)
    return rot, radius * rot[..., 2]


def object_rotation_in_camera(cam_to_world: Tensor) -> Tensor:
    """OpenCV camera-frame rotation of the NOCS object seen by a GRAF camera (B, 3, 3)."""
    flip = OPENGL_TO_OPENCV.to(cam_to_world)
    o2w = OBJECT_TO_WORLD.to(cam_to_world)
    return flip @ cam_to_world.transpose(1, 2) @ o2w


def pixel_directions(cols: Tensor, rows: Tensor, width: int, height: int, focal: float,
                     centred_principal: bool = False) -> Tensor:
    """Camera-frame ray directions of (possibly fractional) pixel coordinates, GRAF's ``get_rays``.

    Convention: ``[(i - cx)/f, -(j - cy)/f, -1]`` for column i, row j (OpenGL camera); GRAF's principal point
    ``(cx, cy) = (W/2, H/2)`` (no half-pixel offset), or ``((W-1)/2, (H-1)/2)`` with ``centred_principal``
    (the navpose dataset convention: pixel centres at integer coordinates).
    """
    off = 0.5 if centred_principal else 0.0
    cx, cy = width * 0.5 - off, height * 0.5 - off
    return torch.stack([(cols - cx) / focal, -(rows - cy) / focal, -torch.ones_like(cols)], dim=-1)


def normalised_to_pixels(points: Tensor, size: int) -> tuple[Tensor, Tensor]:
    """Normalised (x, y) in [-1, 1] (align_corners=True) -> (column, row) pixel coordinates (kornia's op)."""
    pixels = denormalize_pixel_coordinates(points, size, size)
    return pixels[..., 0], pixels[..., 1]


def rays_for_points(cam_to_world: Tensor, position: Tensor, points: Tensor, size: int, focal: float,
                    centred_principal: bool = False) -> tuple[Tensor, Tensor]:
    """World rays (origins, unnormalised directions), each (B, N, 3), through normalised image points (B, N, 2)."""
    cols, rows = normalised_to_pixels(points, size)
    dirs_cam = pixel_directions(cols, rows, size, size, focal, centred_principal)  # (B, N, 3)
    dirs = dirs_cam @ cam_to_world.transpose(1, 2)
    return position.unsqueeze(1).expand_as(dirs), dirs


def full_image_points(size: int, batch: int, dtype: torch.dtype = torch.float32, device: torch.device | str | None = None) -> Tensor:
    """(B, size*size, 2) normalised coordinates of every pixel, row-major (index = j * W + i)."""
    lin = torch.linspace(-1.0, 1.0, size, dtype=dtype, device=device)
    yy, xx = torch.meshgrid(lin, lin, indexing="ij")
    pts = torch.stack([xx, yy], dim=-1).reshape(1, size * size, 2)
    return pts.expand(batch, -1, -1)
