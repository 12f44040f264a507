"""The state -> GRAF camera mapping agrees with navpose's camera-frame rotation (no offset)."""

from __future__ import annotations

import math

import pytest
import torch

from navpose_core.errors import InvalidInputError
from navpose_core.geometry import state_rotation_matrix
from navpose_graf.camera import (
    OBJECT_TO_WORLD,
    camera_rotation,
    look_at,
    object_rotation_in_camera,
    sphere_to_state,
    state_camera,
    state_to_sphere,
    to_sphere,
)


def _grid() -> tuple[torch.Tensor, torch.Tensor]:
    az = torch.linspace(-math.pi, math.pi, 13, dtype=torch.float64)
    el = torch.linspace(math.radians(2), math.radians(89), 9, dtype=torch.float64)
    a, e = torch.meshgrid(az, el, indexing="ij")
    return a.reshape(-1), e.reshape(-1)


def test_rendered_object_rotation_equals_state_rotation_matrix():
    az, el = _grid()
    theta, phi = state_to_sphere(az, el)
    cam_to_world = look_at(to_sphere(theta, phi) * 10.0)  # GRAF's own look_at, OpenGL camera
    r_graf = object_rotation_in_camera(cam_to_world)
    r_nav = state_rotation_matrix(torch.stack([az, el, torch.zeros_like(az)], dim=1))
    torch.testing.assert_close(r_graf, r_nav, atol=1e-9, rtol=0)


def test_object_up_is_world_z_and_frames_are_rotations():
    y_obj = torch.tensor([0.0, 1.0, 0.0])
    torch.testing.assert_close(OBJECT_TO_WORLD @ y_obj, torch.tensor([0.0, 0.0, 1.0]))
    assert torch.det(OBJECT_TO_WORLD).item() == pytest.approx(1.0)


def test_closed_form_camera_equals_look_at_and_handles_the_pole():
    az, el = _grid()
    theta, phi = state_to_sphere(az, el)
    torch.testing.assert_close(camera_rotation(theta, phi), look_at(to_sphere(theta, phi)), atol=1e-9, rtol=0)
    rot, pos = state_camera(torch.tensor([0.3]), torch.tensor([math.pi / 2]), 10.0)  # straight above
    assert torch.isfinite(rot).all() and pos[0, 2].item() == pytest.approx(10.0)
    with pytest.raises(InvalidInputError, match="up axis"):
        look_at(torch.tensor([[0.0, 0.0, 3.0]]))


def test_camera_looks_at_the_origin_and_moves_with_azimuth():
    rot, pos = state_camera(torch.tensor([0.0, math.pi / 2]), torch.tensor([0.0, 0.0]), 10.0)
    # the viewing direction (-z of the OpenGL camera) points from the camera to the origin
    torch.testing.assert_close(-rot[..., 2] * 10.0, -pos)
    torch.testing.assert_close(pos[0], torch.tensor([10.0, 0.0, 0.0]), atol=1e-6, rtol=0)
    torch.testing.assert_close(pos[1], torch.tensor([0.0, 10.0, 0.0]), atol=1e-6, rtol=0)


def test_sphere_state_roundtrip():
    az, el = _grid()
    a2, e2 = sphere_to_state(*state_to_sphere(az, el))
    torch.testing.assert_close(a2, az)
    torch.testing.assert_close(e2, el)
