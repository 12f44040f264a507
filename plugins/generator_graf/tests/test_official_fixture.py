"""The original GRAF checkpoint layout loads and reproduces the original code's rays, raw outputs and image."""

from __future__ import annotations

import pytest
import torch

from navpose_core.state import NavState
from navpose_core.testing.fixtures import fixtures_dir
from navpose_graf.camera import look_at, pixel_directions, sphere_to_state, to_sphere, uv_to_angles
from navpose_graf.generator import GrafGenerator
from navpose_graf.rendering import RenderOptions, render_rays

GRAF = fixtures_dir() / "official" / "graf"
pytestmark = pytest.mark.skipif(not (GRAF / "expected.pt").is_file(), reason="shared GRAF fixture not found")


@pytest.fixture(scope="module")
def expected():
    return torch.load(GRAF / "expected.pt", weights_only=True)


@pytest.fixture(scope="module")
def generator():
    return GrafGenerator(str(GRAF / "checkpoint.pt"), image_size=16)


def test_loads_original_layout_with_carla_camera(generator):
    c = generator.config
    assert (c.netdepth, c.netwidth, c.skips, c.dim_shape, c.dim_appearance) == (8, 256, (4,), 128, 128)
    assert (c.radius, c.near, c.far, c.fov_deg, c.n_samples, c.white_bkgd) == (10.0, 7.5, 12.5, 30.0, 64, True)
    assert generator.latent_dim == 256


def test_poses_and_rays(expected):
    theta, phi = uv_to_angles(expected["u"], expected["v"])
    loc = float(expected["radius"]) * to_sphere(theta, phi)
    poses = torch.cat([look_at(loc), loc.unsqueeze(-1)], dim=2).float()
    torch.testing.assert_close(poses, expected["poses"], atol=1e-6, rtol=0)
    h = w = int(expected["H"])
    j, i = torch.meshgrid(torch.arange(h, dtype=torch.float32), torch.arange(w, dtype=torch.float32), indexing="ij")
    dirs = pixel_directions(i.reshape(-1), j.reshape(-1), w, h, float(expected["focal"]))
    rays_d = torch.einsum("bij,nj->bni", expected["poses"][:, :, :3], dirs).reshape(-1, 3)
    rays_o = expected["poses"][:, :, 3].unsqueeze(1).expand(2, h * w, 3).reshape(-1, 3)
    torch.testing.assert_close(rays_o, expected["rays"][0], atol=1e-5, rtol=0)
    torch.testing.assert_close(rays_d, expected["rays"][1], atol=1e-5, rtol=0)


def test_raw_and_composited_outputs(generator, expected):
    opts = RenderOptions(near=7.5, far=12.5, n_samples=64, white_bkgd=True, chunk=300)
    z = expected["z"].unsqueeze(1).expand(2, 256, 256).reshape(-1, 256)
    out = render_rays(generator.nerf, expected["rays"][0], expected["rays"][1], z, opts, keep_raw=True)
    torch.testing.assert_close(out.raw.view(2, 16, 16, 64, 4), expected["raw"], atol=1e-3, rtol=0)
    torch.testing.assert_close((out.rgb * 2 - 1).view(2, 16, 16, 3).permute(0, 3, 1, 2), expected["rgb"], atol=1e-3, rtol=0)
    torch.testing.assert_close((out.acc * 2 - 1).view(2, 16, 16), expected["acc_out"], atol=1e-3, rtol=0)
    torch.testing.assert_close((out.disp * 2 - 1).view(2, 16, 16), expected["disp_out"], atol=1e-3, rtol=0)


def test_render_from_navpose_state_matches_original_image(generator, expected):
    """The full navpose path (state -> camera -> rays -> field -> identity warp) gives the original image."""
    theta, phi = uv_to_angles(expected["u"], expected["v"])
    az, el = sphere_to_state(theta, phi)
    rot = torch.stack([az, el, torch.zeros_like(az)], dim=1).float()
    trans = torch.tensor([[0.0, 0.0, 1.0]]).expand(2, 3)
    img = generator.render(NavState(rot, trans, expected["z"]))
    assert img.shape == (2, 3, 16, 16)
    torch.testing.assert_close(img, expected["rgb"], atol=1e-3, rtol=0)


def test_plain_generator_weights_differ_from_ema():
    plain = GrafGenerator(str(GRAF / "checkpoint.pt"), image_size=16, use_ema=False)
    ema = GrafGenerator(str(GRAF / "checkpoint.pt"), image_size=16)
    assert not torch.equal(plain.nerf.pts_linears[0].weight, ema.nerf.pts_linears[0].weight)
