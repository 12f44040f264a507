import math

import numpy as np
import pytest
import torch
from kornia.geometry.conversions import quaternion_to_rotation_matrix
from scipy.spatial.transform import Rotation

from navpose_core.geometry import (
    euler_to_matrix,
    euler_to_quaternion,
    geodesic_error,
    rotation_error,
    state_rotation_error,
    state_rotation_matrix,
    symmetry_axis_error,
)


def _angles(n=16, seed=0):
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(n, 3, generator=g, dtype=torch.float64) * 2 - 1) * math.pi


def test_quaternion_matches_matrix_via_kornia():
    e = _angles()
    q = euler_to_quaternion(e)
    assert torch.allclose(q.norm(dim=1), torch.ones(len(e), dtype=e.dtype))
    assert torch.allclose(quaternion_to_rotation_matrix(q), euler_to_matrix(e), atol=1e-10)


def test_state_rotation_matches_reference_scipy_conversion():
    # Chen et al. / vnav: Rotation.from_euler('yxz', [-azi - 90, elev + 180, -inplane], degrees=True)
    e = _angles()
    ref = Rotation.from_euler("yxz", np.stack([-np.degrees(e[:, 0]) - 90, np.degrees(e[:, 1]) + 180,
                                              -np.degrees(e[:, 2])], 1), degrees=True).as_matrix()
    assert np.allclose(state_rotation_matrix(e).numpy(), ref, atol=1e-10)


def test_rotation_is_orthonormal():
    r = state_rotation_matrix(_angles())
    eye = torch.eye(3, dtype=r.dtype).expand_as(r)
    assert torch.allclose(r @ r.transpose(1, 2), eye, atol=1e-10)
    assert torch.allclose(torch.linalg.det(r), torch.ones(len(r), dtype=r.dtype))


def test_geodesic_error_of_known_angle():
    e = torch.zeros(1, 3, dtype=torch.float64)
    f = e.clone()
    f[0, 2] = math.radians(37.0)
    err = state_rotation_error(f, e)
    assert math.isclose(math.degrees(float(err)), 37.0, abs_tol=1e-6)
    assert float(geodesic_error(state_rotation_matrix(e), state_rotation_matrix(e))) == pytest.approx(0.0, abs=1e-6)


def test_symmetric_error_ignores_azimuth():
    e = _angles(8)
    f = e.clone()
    f[:, 0] += 1.234  # rotation about the symmetry (y) axis
    assert torch.allclose(state_rotation_error(f, e, symmetric=True), torch.zeros(8, dtype=e.dtype), atol=1e-6)
    assert bool((state_rotation_error(f, e, symmetric=False) > 0.1).all())


def test_symmetric_error_is_axis_angle():
    a = state_rotation_matrix(torch.tensor([[0.0, 0.3, 0.0]], dtype=torch.float64))
    b = state_rotation_matrix(torch.tensor([[0.7, 0.5, 0.0]], dtype=torch.float64))
    ya, yb = a[0, :, 1], b[0, :, 1]
    expected = math.acos(float((ya @ yb) / (ya.norm() * yb.norm())))
    assert float(symmetry_axis_error(a, b)) == pytest.approx(expected, abs=1e-9)
    mask = torch.tensor([True])
    assert float(rotation_error(a, b, mask)) == pytest.approx(expected, abs=1e-9)
