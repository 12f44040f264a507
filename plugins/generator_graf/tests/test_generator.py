"""GrafGenerator: contract conformance, chunking, point rendering, resolution-free loading and clear errors."""

from __future__ import annotations

import math

import pytest
import torch

from navpose_core.errors import CheckpointError, ConfigError, InvalidInputError
from navpose_core.protocols import Generator, LatentEncoder, PointRenderer
from navpose_core.state import NavState
from navpose_graf.config import GrafConfig
from navpose_graf.encoder import ConvEncoder, EncoderConfig
from navpose_graf.generator import GrafGenerator, pixel_grid_points


def _states(gen: GrafGenerator, b: int = 2, seed: int = 0) -> NavState:
    return gen.prior().sample(b, gen.latent_dim, generator=torch.Generator().manual_seed(seed))


def test_conforms_to_the_generator_contract(tiny_checkpoint):
    from navpose_core.testing.conformance import check_generator

    gen = GrafGenerator(str(tiny_checkpoint))
    assert isinstance(gen, Generator) and isinstance(gen, PointRenderer)
    check_generator(gen)


def test_prior_is_carla_like():
    gen = GrafGenerator("random", preset="cpu")
    p = gen.prior()
    assert p.periodic_azimuth and p.limits.azimuth == (-math.pi, math.pi)
    assert p.limits.elevation[0] == pytest.approx(math.radians(5.0), abs=1e-4)
    assert p.limits.elevation[1] == pytest.approx(math.pi / 2)
    assert p.limits.inplane == pytest.approx((-math.radians(50), math.radians(50)))
    assert p.limits.scale == (0.9, 1.2) and p.limits.tx == (-0.2, 0.2) and p.latent_limit == 3.0
    assert GrafGenerator("random").latent_dim == 256  # the original size: 128 shape + 128 appearance


def test_chunked_render_equals_unchunked(tiny_checkpoint):
    small = GrafGenerator(str(tiny_checkpoint), chunk=7, grad_checkpoint=False)
    big = GrafGenerator(str(tiny_checkpoint), chunk=100000)
    s = _states(small)
    with torch.no_grad():
        torch.testing.assert_close(small.render(s), big.render(s), atol=1e-6, rtol=0)
    # gradients agree too (chunks recomputed in backward with grad_checkpoint)
    ckpt = GrafGenerator(str(tiny_checkpoint), chunk=7, grad_checkpoint=True)
    grads = []
    for g in (ckpt, big):
        z = s.latent.clone().requires_grad_(True)
        g.render(NavState(s.rotation, s.translation, z)).square().sum().backward()
        grads.append(z.grad)
    torch.testing.assert_close(grads[0], grads[1], atol=1e-5, rtol=1e-4)


def test_render_points_equals_full_render_at_those_pixels(tiny_checkpoint):
    gen = GrafGenerator(str(tiny_checkpoint))
    s = _states(gen, 2)
    size = gen.image_size
    # warps that map pixel centres onto pixel centres: a quarter turn and a shift of two pixels, scale 1
    rot = s.rotation.clone()
    rot[:, 2] = torch.tensor([math.pi / 2, 0.0])
    trans = torch.tensor([[0.0, 0.0, 1.0], [4.0 / (size - 1), 0.0, 1.0]])
    state = NavState(rot, trans, s.latent)
    full = gen.render(state)  # (B, 3, S, S)
    idx = torch.tensor([[0, 9, 27, 63, 40], [1, 5, 30, 62, 7]])
    pts = pixel_grid_points(size, 2, torch.float32, torch.device("cpu"))
    pts = torch.stack([pts[b, idx[b]] for b in range(2)])
    out = gen.render_points(state, pts)
    expected = torch.stack([full[b].reshape(3, -1)[:, idx[b]] for b in range(2)])
    torch.testing.assert_close(out, expected, atol=1e-4, rtol=0)
    # the shifted image has white where its source leaves the rendering (last columns)
    assert torch.all(out[1, :, 2] > -2)  # finite
    edge = torch.tensor([[[1.0, 0.0]]]).expand(2, 1, 2)
    assert torch.allclose(gen.render_points(state, edge)[1], torch.ones(3, 1))


def test_render_points_backward_reaches_the_state(tiny_checkpoint):
    gen = GrafGenerator(str(tiny_checkpoint))
    s = _states(gen, 1)
    leaf = [t.clone().requires_grad_(True) for t in (s.rotation, s.translation, s.latent)]
    pts = torch.rand(1, 6, 2) * 1.2 - 0.6
    gen.render_points(NavState(*leaf), pts).sum().backward()
    assert all(t.grad is not None and t.grad.abs().sum() > 0 for t in leaf)


def test_resolution_free_loading(tiny_checkpoint):
    lo = GrafGenerator(str(tiny_checkpoint), image_size=8)
    hi = GrafGenerator(str(tiny_checkpoint), image_size=15)
    s0 = _states(lo, 1)
    s = NavState(s0.rotation * torch.tensor([1.0, 1.0, 0.0]), torch.tensor([[0.0, 0.0, 1.0]]), s0.latent)  # no warp
    with torch.no_grad():
        a, b = lo.render(s), hi.render(s)
    assert a.shape == (1, 3, 8, 8) and b.shape == (1, 3, 15, 15)
    # the same field: the ray along the optical axis (GRAF: pixel (S/2, S/2), i.e. normalised 1 / (S - 1)) and a
    # ray at the same angle off-axis give the same colour at both resolutions
    for off in (0.0, 2.0):  # pixels off-axis at 8 px = 2 * 14/7 pixels at 15 px
        p8 = torch.full((1, 1, 2), (4.0 + off) / 7.0 * 2 - 1)
        p15 = torch.full((1, 1, 2), (7.5 + off * 15 / 8) / 14.0 * 2 - 1)
        torch.testing.assert_close(lo.render_points(s, p8), hi.render_points(s, p15), atol=1e-4, rtol=0)


def test_wrong_latent_length_is_a_clear_error(tiny_checkpoint):
    gen = GrafGenerator(str(tiny_checkpoint))
    s = _states(gen, 1)
    with pytest.raises(InvalidInputError, match="z of length 8"):
        gen.render(NavState(s.rotation, s.translation, torch.zeros(1, 5)))


def test_near_not_before_far_is_refused():
    with pytest.raises(ConfigError, match="near < far"):
        GrafConfig(near=5.0, far=5.0)
    with pytest.raises(ConfigError, match="near < far"):
        GrafConfig(near=6.0, far=2.0)


def test_untrained_generator_is_refused_and_random_must_be_asked_for():
    with pytest.raises(CheckpointError, match="untrained"):
        GrafGenerator(None)
    gen = GrafGenerator("random", preset="cpu")
    assert gen.latent_dim == 64 and gen.image_size == 32


def test_wrong_checkpoint_layout_is_refused(tmp_path, tiny_checkpoint):
    bad = tmp_path / "bad.pt"
    torch.save({"netG": {"shape_code": torch.zeros(1)}, "netE": {}}, bad)
    with pytest.raises(CheckpointError, match="not a GRAF checkpoint"):
        GrafGenerator(str(bad))
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a torch file")
    with pytest.raises(CheckpointError, match="cannot read"):
        GrafGenerator(str(junk))
    with pytest.raises(CheckpointError, match="does not exist"):
        GrafGenerator(str(tmp_path / "missing.pt"))
    # an explicit preset that disagrees with the embedded config is refused, naming the fields
    with pytest.raises(CheckpointError, match="netwidth: checkpoint has 32, requested 128"):
        GrafGenerator(str(tiny_checkpoint), preset="cpu")


def test_encode_exists_only_with_an_encoder(tiny_checkpoint):
    gen = GrafGenerator(str(tiny_checkpoint))
    assert not hasattr(gen, "encode") and not isinstance(gen, LatentEncoder)
    gen.set_encoder(ConvEncoder(EncoderConfig(image_size=8, latent_dim=gen.latent_dim, width=4)))
    assert isinstance(gen, LatentEncoder)
    z = gen.encode(torch.zeros(3, 3, 20, 20))
    assert z.shape == (3, gen.latent_dim)
    with pytest.raises(ConfigError, match="z of length 3"):
        gen.set_encoder(ConvEncoder(EncoderConfig(image_size=8, latent_dim=3, width=4)))


def test_shipped_car_loads_by_default_renders_and_conforms():
    """`GrafGenerator()` is the shipped car (package data, read with weights_only=True), with its z encoder."""
    from navpose_core.testing.conformance import check_generator
    from navpose_graf.checkpoint import read_checkpoint
    from navpose_graf.generator import shipped_checkpoint

    data = read_checkpoint(shipped_checkpoint("car"))  # torch.load(weights_only=True)
    assert data["objective"] == "posed" and "encoder" in data and data["config"]["category"] == "car"
    gen = GrafGenerator(image_size=16, n_samples=8)
    assert gen.config.radius == 1.25 and gen.config.bound_radius == 0.5 and gen.latent_dim == 32
    check_generator(gen)
    state = gen.prior().sample(2, gen.latent_dim, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        img = gen.render(state)
        z = gen.encode(img)
    assert img.shape == (2, 3, 16, 16) and torch.isfinite(img).all() and img.min() >= -1 and img.max() <= 1
    assert img.std() > 0.05  # not a blank image: a car on white
    assert z.shape == (2, 32) and torch.isfinite(z).all()
