"""The opt-in compiled render (``navpose_voxel.compiled``, issue 21): same images and gradients, clean fallback.

The function that ``torch.compile`` compiles is tested eagerly here (its operators and autograd functions run without
the compiler); a real compile takes tens of seconds per batch size and grad mode, so the compiled tests run only
with ``NAVPOSE_TEST_COMPILE=1``.
"""

from __future__ import annotations

import copy
import math
import os
import pickle
import warnings

import pytest
import torch

from navpose_core.state import NavState
from navpose_core.testing.fixtures import fixtures_dir
from navpose_voxel import compiled, fast_render
from navpose_voxel.generator import VoxelGenerator, compile_requested
from navpose_voxel.mapping import state_to_original

CHEN = fixtures_dir() / "official" / "chen_voxel"
needs_compile = pytest.mark.skipif(os.environ.get("NAVPOSE_TEST_COMPILE") != "1",
                                   reason="compiling takes tens of seconds: set NAVPOSE_TEST_COMPILE=1")
needs_onednn = pytest.mark.skipif(not compiled.available(), reason="torch.compile / oneDNN not available")


@pytest.fixture(scope="module")
def pair() -> tuple[VoxelGenerator, VoxelGenerator]:
    return VoxelGenerator("mug"), VoxelGenerator("mug", fast_render=False)


def states(gen: VoxelGenerator, batch: int, seed: int = 0) -> NavState:
    """Prior samples with the identity pose first (grid points on voxel centres and borders)."""
    st = gen.prior().sample(batch, gen.latent_dim, generator=torch.Generator().manual_seed(seed))
    rot, tr = st.rotation.clone(), st.translation.clone()
    rot[0] = 0.0
    tr[0] = torch.tensor([0.0, 0.0, 1.0])
    if batch > 1:
        rot[1] = torch.tensor([0.0, math.pi / 4, 0.0])
    return NavState(rot, tr, st.latent)


def image_and_grads(render, st: NavState) -> tuple[torch.Tensor, list[torch.Tensor]]:  # type: ignore[no-untyped-def]
    s = NavState(st.rotation.clone().requires_grad_(True), st.translation.clone().requires_grad_(True),
                 st.latent.clone().requires_grad_(True))
    image = render(s)
    weight = torch.linspace(-1.0, 1.0, image.numel()).view_as(image)
    (image * weight).sum().backward()
    return image.detach(), [s.rotation.grad, s.translation.grad, s.latent.grad]


def close(a: torch.Tensor, b: torch.Tensor, rel: float = 1e-4) -> None:
    torch.testing.assert_close(a, b, atol=rel * max(float(b.abs().max()), 1.0), rtol=0)


def uncompiled(gen: VoxelGenerator):  # type: ignore[no-untyped-def]
    """The function compile_render compiles, run eagerly, for NavStates."""
    fn = compiled.render_function(gen.net_g, gen._fast_weights(("test",)), gen.image_offset, gen.channel_order)
    return lambda s: fn(s.rotation, s.translation, s.latent)


@needs_onednn
@pytest.mark.parametrize("batch", [1, 3])
def test_uncompiled_function_matches_the_reference(pair: tuple[VoxelGenerator, VoxelGenerator], batch: int) -> None:
    fast, ref = pair
    st = states(ref, batch)
    img_c, g_c = image_and_grads(uncompiled(fast), st)
    img_r, g_r = image_and_grads(ref.render, st)
    torch.testing.assert_close(img_c, img_r, atol=1e-4, rtol=0)
    for a, r in zip(g_c, g_r):
        close(a, r)


def test_plain_trilinear_matches_the_fast_kernel_and_border_rule() -> None:
    torch.manual_seed(0)
    volume = torch.randn(2, 4, 5, 6, 3, dtype=torch.float64, requires_grad=True)
    pts = (torch.rand(2, 40, 3, dtype=torch.float64) * 2.4 - 1.2)
    pts[0, :8] = torch.tensor([-1.0, 1.0, 0.0], dtype=torch.float64)  # on the border planes
    pts[1, :8] = torch.tensor([0.5, -0.25, 1.0 / 3.0], dtype=torch.float64)  # on voxel planes
    pts.requires_grad_(True)
    out_ref = fast_render.Trilinear.apply(volume, pts)
    gy = torch.randn_like(out_ref)
    g_ref = torch.autograd.grad((out_ref * gy).sum(), (volume, pts))
    out = compiled.trilinear(volume, pts)
    g = torch.autograd.grad((out * gy).sum(), (volume, pts))
    torch.testing.assert_close(out, out_ref, atol=1e-12, rtol=0)
    for a, r in zip(g, g_ref):
        torch.testing.assert_close(a, r, atol=1e-12, rtol=0)


def test_plain_adain_matches_the_fast_function() -> None:
    torch.manual_seed(1)
    x = torch.randn(3, 4, 4, 5, dtype=torch.float64, requires_grad=True)
    style = torch.rand(3, 10, dtype=torch.float64, requires_grad=True)
    ref = fast_render.adain_leaky(x, style)
    gy = torch.randn_like(ref)
    g_ref = torch.autograd.grad((ref * gy).sum(), (x, style))
    out = compiled.adain_leaky(x, style)
    g = torch.autograd.grad((out * gy).sum(), (x, style))
    torch.testing.assert_close(out, ref, atol=1e-10, rtol=0)
    for a, r in zip(g, g_ref):
        torch.testing.assert_close(a, r, atol=1e-10, rtol=0)


def test_compile_is_opt_in(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("NAVPOSE_VOXEL_COMPILE", raising=False)
    assert compile_requested(None) is False and VoxelGenerator("mug").compile_render is False
    monkeypatch.setenv("NAVPOSE_VOXEL_COMPILE", "1")
    assert compile_requested(None) is True and compile_requested(False) is False
    assert VoxelGenerator("mug").compile_render is True


def test_a_failing_compile_warns_once_and_renders_eagerly(monkeypatch: pytest.MonkeyPatch,
                                                         pair: tuple[VoxelGenerator, VoxelGenerator]) -> None:
    calls = []

    def broken(*args, **kwargs):  # type: ignore[no-untyped-def]
        def fn(*a):  # type: ignore[no-untyped-def]
            calls.append(1)
            raise RuntimeError("no C++ compiler here\nsecond line")
        return fn

    monkeypatch.setattr(compiled, "compile_render", broken)
    gen = VoxelGenerator("mug", compile=True)
    st = states(gen, 2)
    with pytest.warns(RuntimeWarning, match="torch.compile of the render failed .RuntimeError: no C.. compiler here."):
        with torch.no_grad():
            image = gen.render(st)
    assert gen.compile_render is False and gen._compiled is None and calls == [1]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with torch.no_grad():
            again = gen.render(st)  # no second warning, no second try
    assert calls == [1]
    with torch.no_grad():
        torch.testing.assert_close(image, pair[0].render(st), atol=0, rtol=0)
    torch.testing.assert_close(again, image, atol=0, rtol=0)


def test_unavailable_or_not_applicable_renders_eagerly(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(compiled, "compile_render", lambda *a, **k: None)
    gen = VoxelGenerator("mug", compile=True)
    st = states(gen, 1)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with torch.no_grad():
            gen.render(st)
    assert gen.compile_render is False

    def never(*a, **k):  # type: ignore[no-untyped-def]
        raise AssertionError("compile_render must not be called")

    monkeypatch.setattr(compiled, "compile_render", never)
    gen = VoxelGenerator("mug", compile=True)
    with torch.inference_mode():
        gen.render(st)  # inference mode: eager
    gen.double()
    with torch.no_grad():
        gen.render(st)  # float64: eager
    assert gen.compile_render is True


def test_a_generator_with_a_compiled_render_copies_and_pickles() -> None:
    gen = VoxelGenerator("mug", compile=True)
    gen._compiled = (("key",), lambda *a: None)
    for other in (copy.deepcopy(gen), pickle.loads(pickle.dumps(gen))):
        assert other._compiled is None and other.compile_render is True
    assert gen._compiled is not None


def test_packed_weights_follow_in_place_changes() -> None:
    weight = torch.randn(8, 4, 4, 4)
    fwd1, _ = compiled._packed(weight, (3, 3, 8))
    assert compiled._packed(weight, (3, 3, 8))[0] is fwd1
    weight.mul_(2.0)
    assert compiled._packed(weight, (3, 3, 8))[0] is not fwd1


@needs_compile
@needs_onednn
def test_compiled_render_matches_the_reference(pair: tuple[VoxelGenerator, VoxelGenerator]) -> None:
    torch.set_num_threads(1)
    ref = pair[1]
    gen = VoxelGenerator("mug", compile=True)
    st = states(ref, 2)
    with torch.no_grad():
        torch.testing.assert_close(gen.render(st), ref.render(st), atol=1e-4, rtol=0)
    img_c, g_c = image_and_grads(gen.render, st)
    img_r, g_r = image_and_grads(ref.render, st)
    assert gen.compile_render is True and gen._compiled is not None  # it did compile
    torch.testing.assert_close(img_c, img_r, atol=1e-4, rtol=0)
    for a, r in zip(g_c, g_r):
        close(a, r)


@needs_compile
@needs_onednn
@pytest.mark.skipif(not (CHEN / "model_latest.pth").is_file(), reason="shared fixtures not present")
def test_compiled_render_reproduces_the_original_layout_fixture() -> None:
    torch.set_num_threads(1)
    e = torch.load(CHEN / "expected.pt", weights_only=True)
    st = NavState(torch.cat([e["ay"], e["ax"], e["az"]], dim=1) * math.pi, torch.cat([e["tx"], e["ty"], e["s"]], dim=1),
                  e["z"])
    gen = VoxelGenerator(str(CHEN / "model_latest.pth"), channel_order="bgr", category="mug", compile=True)
    with torch.no_grad():
        warped = gen.render(st).flip(1)
    assert gen.compile_render is True and gen._compiled is not None
    torch.testing.assert_close(warped, e["warped_image"], atol=1e-4, rtol=0)
    assert state_to_original(st).latent.shape[0] == warped.shape[0]
