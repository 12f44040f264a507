"""Procedural instances and headless rendering: every category, masks, backgrounds, reprojection."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import trimesh

from navpose_core.data.synth_camera import Intrinsics, project, synth_state_to_camera_pose
from navpose_core.data.categories import CATEGORIES, CATEGORY_TABLE, CategorySpec, category_spec
from navpose_core.data.render import PyBulletRenderer, warp_view
from navpose_core.data.shapes import Instance, Part, make_instance
from navpose_core.errors import InvalidInputError


@pytest.mark.parametrize("category", CATEGORIES)
def test_instances_are_nocs_normalised_and_vary(category: str) -> None:
    a, b, a2 = make_instance(category, 1), make_instance(category, 2), make_instance(category, 1)
    lo, hi = a.bounds()
    assert np.linalg.norm(hi - lo) == pytest.approx(1.0, abs=1e-9)
    np.testing.assert_allclose((lo + hi) / 2, 0.0, atol=1e-9)
    assert a.params == a2.params and all(np.array_equal(p.vertices, q.vertices) for p, q in zip(a.parts, a2.parts))
    assert a.params != b.params
    if category_spec(category).symmetric:  # solid of revolution about y
        assert hi[0] - lo[0] == pytest.approx(hi[2] - lo[2], rel=1e-2)


def test_canonical_directions() -> None:
    mug = make_instance("mug", 3)
    body, handle = mug.parts[0].vertices, mug.parts[1].vertices
    assert handle[:, 0].mean() > body[:, 0].mean() + 0.1  # handle toward +x
    assert np.ptp(body[:, 1]) > 0.3  # y up: the body's height
    car = make_instance("car", 3)
    head = [p for p in car.parts if p.name.startswith("headlight")][0].vertices
    tail = [p for p in car.parts if p.name.startswith("taillight")][0].vertices
    assert head[:, 0].mean() > 0.3 > -0.3 > tail[:, 0].mean()  # front toward +x
    cam = make_instance("camera", 3)
    glass = [p for p in cam.parts if p.name == "glass"][0].vertices
    assert glass[:, 0].mean() > 0.2  # lens toward +x
    lap = make_instance("laptop", 3)
    lid = [p for p in lap.parts if p.name == "lid"][0].vertices
    base = [p for p in lap.parts if p.name == "base"][0].vertices
    assert lid[:, 1].max() > base[:, 1].max() + 0.1 and lid[:, 2].mean() < base[:, 2].mean()  # hinge at the back (-z)
    assert np.ptp(lid[:, 0]) == pytest.approx(np.ptp(base[:, 0]))  # hinge along x


def test_unknown_category_and_impossible_ranges() -> None:
    with pytest.raises(InvalidInputError, match="valid categories: bottle, bowl, camera, can, laptop, mug, car"):
        make_instance("teapot", 0)
    with pytest.raises(InvalidInputError, match="min 90.0 > max 0.0"):
        CategorySpec("x", symmetric=False, elevation=(90.0, 0.0))
    assert set(CATEGORY_TABLE) == set(CATEGORIES)


@pytest.fixture(scope="module")
def renderer32():
    with PyBulletRenderer(Intrinsics.chen(32), 1.25, supersample=1) as r:
        yield r


@pytest.mark.parametrize("category", CATEGORIES)
def test_render_every_category(renderer32: PyBulletRenderer, category: str) -> None:
    for seed in (0, 1):
        renderer32.load(make_instance(category, seed))
        for az, el in ((0.3, 0.2), (2.0, 1.2)):
            rgb, alpha = renderer32.render_centred(az, el)
            assert rgb.shape == (32, 32, 3) and rgb.dtype == np.uint8
            mask = alpha > 0.5
            assert 20 < mask.sum() < 32 * 32 * 0.9
            assert (rgb[alpha == 0] == 255).all()  # white background exactly outside the object
            assert (rgb[mask] < 250).any(axis=-1).mean() > 0.5  # the object is not white-on-white
            assert not (mask[0].any() or mask[-1].any() or mask[:, 0].any() or mask[:, -1].any())  # never clipped at s=1


def _marker(centre: tuple[float, float, float], radius: float) -> Instance:
    s = trimesh.creation.icosphere(subdivisions=3, radius=radius)
    s.apply_translation(centre)
    return Instance("marker", 0, [Part("marker", np.asarray(s.vertices), np.asarray(s.faces), (0.8, 0.1, 0.1, 1.0), True)])


def _centroid(alpha: np.ndarray) -> np.ndarray:
    ys, xs = np.mgrid[0 : alpha.shape[0], 0 : alpha.shape[1]]
    return np.array([(xs * alpha).sum(), (ys * alpha).sum()]) / alpha.sum()


def test_recorded_pose_reprojects_object_centre_within_one_pixel() -> None:
    intr = Intrinsics.chen(64)
    rng = np.random.default_rng(0)
    spec = category_spec("mug")
    pr = spec.pose_range("navigation")
    with PyBulletRenderer(intr, spec.distance, supersample=2) as r:
        r.load(_marker((0.0, 0.0, 0.0), 0.06))
        for _ in range(12):
            pose = np.array(pr.low()) + (np.array(pr.high()) - np.array(pr.low())) * rng.uniform(size=6)
            rgb, alpha = warp_view(*r.render_centred(pose[0], pose[1]), pose)
            rot, t = synth_state_to_camera_pose(torch.from_numpy(pose[None]), intr, spec.distance)
            uv = project(torch.zeros(1, 1, 3, dtype=torch.float64), rot, t, intr)[0, 0].numpy()
            assert np.linalg.norm(_centroid(alpha) - uv) < 1.0, (pose, _centroid(alpha), uv)


def test_rotation_convention_matches_renderer() -> None:
    """An off-centre marker (+x, then +y) lands where K [R | t] projects it (centred views)."""
    intr = Intrinsics.chen(64)
    with PyBulletRenderer(intr, 1.25, supersample=2) as r:
        for point in ((0.3, 0.0, 0.0), (0.0, 0.3, 0.1)):
            r.load(_marker(point, 0.05))
            for az, el in ((0.0, 0.0), (math.radians(70), math.radians(30)), (math.radians(-150), math.radians(80))):
                pose = np.array([az, el, 0.0, 0.0, 0.0, 1.0])
                _, alpha = r.render_centred(az, el)
                rot, t = synth_state_to_camera_pose(torch.from_numpy(pose[None]), intr, 1.25)
                uv = project(torch.tensor([[point]], dtype=torch.float64), rot, t, intr)[0, 0].numpy()
                assert np.linalg.norm(_centroid(alpha) - uv) < 1.0, (point, az, el)



@pytest.mark.parametrize("size,supersample", [(32, 1), (32, 2), (64, 2), (32, 4)])
def test_principal_point_lands_on_the_image_centre_to_a_twentieth_of_a_pixel(size: int, supersample: int) -> None:
    """The renderer's principal point is at ((S - 1) / 2, (S - 1) / 2) to sub-pixel accuracy (issue 16 item 5).

    TinyRenderer once drew everything +0.5 raster px right and 0.5 px up (+0.25 / -0.25 px with 2x supersampling):
    held-out renders then disagreed with their own labels and with a generator trained on renders of another
    raster size by a fraction of a pixel, which costs translation AP at 0.02 (a third of a pixel at 32 px); the
    1-pixel tolerances above let it pass. A sphere on the optical axis is drawn exactly symmetric about the
    principal point; off the axis its silhouette's centroid moves by a perspective and quantisation term of up to
    ~0.2 px per view that averages out over views on both sides (measured |mean| <= 0.04 px; 0.25 px before the fix).
    """
    intr = Intrinsics.chen(size)
    errors = []
    with PyBulletRenderer(intr, 1.25, supersample=supersample) as r:
        for point in ((0.0, 0.0, 0.0), (0.25, 0.0, 0.0), (0.0, 0.2, 0.1)):
            r.load(_marker(point, 0.12))
            for az, el in ((math.radians(40), math.radians(25)), (math.radians(-100), math.radians(60))):
                pose = np.array([az, el, 0.0, 0.0, 0.0, 1.0])
                _, alpha = r.render_centred(az, el)
                rot, t = synth_state_to_camera_pose(torch.from_numpy(pose[None]), intr, 1.25)
                uv = project(torch.tensor([[point]], dtype=torch.float64), rot, t, intr)[0, 0].numpy()
                errors.append(_centroid(alpha) - uv)
    errors_px = np.array(errors)
    assert np.abs(errors_px[:2]).max() < 0.02, errors_px[:2]  # on the axis: exact
    assert np.abs(errors_px.mean(0)).max() < 0.06, errors_px.mean(0)
