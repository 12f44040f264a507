"""The fast render path equals the reference forward, and its caches are correct (issue 21).

The reference is ``VoxelGeneratorNet.forward`` (the code before the fast path, unchanged), selected with
``VoxelGenerator(fast_render=False)``.
"""

from __future__ import annotations

import math

import pytest
import torch

from navpose_core.state import NavState
from navpose_core.testing.fixtures import fixtures_dir
from navpose_voxel import fast_render
from navpose_voxel.config import VoxelConfig
from navpose_voxel.generator import VoxelGenerator
from navpose_voxel.mapping import state_to_original

CHEN = fixtures_dir() / "official" / "chen_voxel" / "model_latest.pth"


@pytest.fixture(scope="module")
def pair() -> tuple[VoxelGenerator, VoxelGenerator]:
    return VoxelGenerator("mug"), VoxelGenerator("mug", fast_render=False)


def fixed_states(gen: VoxelGenerator, batch: int, seed: int = 0) -> NavState:
    """Prior samples, with the initial pose and the identity pose first (rotated grid points ON voxel centres
    and on the border, where grid_sample's gradient rules matter)."""
    st = gen.prior().sample(batch, gen.latent_dim, generator=torch.Generator().manual_seed(seed))
    rot, tr = st.rotation.clone(), st.translation.clone()
    rot[0] = torch.tensor([0.0, math.pi / 4, 0.0])
    tr[0] = torch.tensor([0.0, 0.0, 1.0])
    if batch > 1:
        rot[1] = 0.0
        tr[1] = torch.tensor([0.0, 0.0, 1.0])
    return NavState(rot, tr, st.latent)


def grads(gen: VoxelGenerator, st: NavState, latent: bool = True) -> tuple[torch.Tensor, list[torch.Tensor]]:
    s = NavState(st.rotation.clone().requires_grad_(True), st.translation.clone().requires_grad_(True),
                 st.latent.clone().requires_grad_(latent))
    image = gen.render(s)
    weight = torch.linspace(-1.0, 1.0, image.numel()).view_as(image)
    (image * weight).sum().backward()
    return image.detach(), [t.grad for t in (s.rotation, s.translation, s.latent) if t.grad is not None]


def close(a: torch.Tensor, b: torch.Tensor, rel: float = 1e-4) -> None:
    torch.testing.assert_close(a, b, atol=rel * max(float(b.abs().max()), 1.0), rtol=0)


@pytest.mark.parametrize("batch", [1, 3, 17])
def test_images_and_gradients_equal_the_reference(pair: tuple[VoxelGenerator, VoxelGenerator], batch: int) -> None:
    fast, ref = pair
    st = fixed_states(fast, batch, seed=batch)
    with torch.no_grad():
        torch.testing.assert_close(fast.render(st), ref.render(st), atol=1e-4, rtol=0)
        torch.testing.assert_close(fast.render_centred(st), ref.render_centred(st), atol=1e-4, rtol=0)
    img_f, g_f = grads(fast, st)
    img_r, g_r = grads(ref, st)
    torch.testing.assert_close(img_f, img_r, atol=1e-4, rtol=0)
    assert len(g_f) == len(g_r) == 3
    for a, b in zip(g_f, g_r):
        close(a, b)


def test_untrained_other_config_equals_the_reference() -> None:
    cfg = VoxelConfig(latent_dim=4, volume_size=8, const_channels=8, volume_channels=(8, 4), proj_channels=16,
                      decoder_channels=(8, 8), encoder_channels=(4, 4, 4, 4), encoder_hidden=8)
    fast = VoxelGenerator.untrained(cfg, seed=3)
    ref = VoxelGenerator.untrained(cfg, seed=3)
    ref.fast_render = False
    st = fixed_states(fast, 10, seed=1)
    img_f, g_f = grads(fast, st)
    img_r, g_r = grads(ref, st)
    torch.testing.assert_close(img_f, img_r, atol=1e-4, rtol=0)
    for a, b in zip(g_f, g_r):
        close(a, b)


@pytest.mark.skipif(not CHEN.is_file(), reason="shared fixtures not present")
def test_original_layout_fast_equals_reference() -> None:
    fast = VoxelGenerator(str(CHEN), channel_order="bgr", category="mug")
    ref = VoxelGenerator(str(CHEN), channel_order="bgr", category="mug", fast_render=False)
    st = fixed_states(fast, 2)
    with torch.no_grad():
        torch.testing.assert_close(fast.render(st), ref.render(st), atol=1e-4, rtol=0)


def test_volume_is_reused_only_while_z_is_unchanged(pair: tuple[VoxelGenerator, VoxelGenerator]) -> None:
    fast, ref = pair
    fast.clear_cache()
    st = fixed_states(fast, 4)
    with torch.no_grad():
        first = fast.render(st)
        volume = fast._volume_cache.volume
        moved = NavState(st.rotation + 0.1, st.translation, st.latent)
        again = fast.render(moved)  # same z, new pose: a hit
        assert fast._volume_cache.volume is volume
        torch.testing.assert_close(again, ref.render(moved), atol=1e-4, rtol=0)
        z = st.latent.clone()
        st_z = NavState(st.rotation, st.translation, z)
        fast.render(st_z)
        z.add_(0.5)  # the same tensor object, changed in place: must not hit
        torch.testing.assert_close(fast.render(st_z), ref.render(st_z), atol=1e-4, rtol=0)
        assert fast._volume_cache.volume is not volume
        other = fixed_states(fast, 2, seed=9)  # another batch size: one entry, the newest
        fast.render(other)
        assert fast._volume_cache.volume.shape[0] == 2
    assert not first.requires_grad
    fast.clear_cache()
    assert fast._volume_cache is None and fast._weights_cache is None


def test_gradients_reach_z_after_a_cached_render(pair: tuple[VoxelGenerator, VoxelGenerator]) -> None:
    """GD through z right after a no-grad (even inference-mode) render of the same z."""
    fast, ref = pair
    st = fixed_states(fast, 3, seed=4)
    with torch.inference_mode():
        fast.render(st)
    _, g_f = grads(fast, st, latent=True)
    _, g_r = grads(ref, st, latent=True)
    assert len(g_f) == 3
    for a, b in zip(g_f, g_r):
        close(a, b)
    # z fixed (GD with optimise_latent=False): the cached volume serves, pose gradients stay exact
    with torch.no_grad():
        fast.render(st)
    _, g_f = grads(fast, st, latent=False)
    _, g_r = grads(ref, st, latent=False)
    assert len(g_f) == 2
    for a, b in zip(g_f, g_r):
        close(a, b)


def test_cache_follows_weight_changes_dtype_moves_and_train_eval() -> None:
    fast, ref = VoxelGenerator("mug"), VoxelGenerator("mug", fast_render=False)
    st = fixed_states(fast, 2, seed=5)
    with torch.no_grad():
        fast.render(st)
        other = VoxelGenerator("laptop")
        fast.net_g.load_state_dict(other.net_g.state_dict())  # in-place copies: version counters move
        ref.net_g.load_state_dict(other.net_g.state_dict())
        torch.testing.assert_close(fast.render(st), ref.render(st), atol=1e-4, rtol=0)
        fast.train()
        assert not fast.training and not fast.net_g.training
        fast.double()
        assert fast._volume_cache is None
        ref.double()
        st64 = NavState(st.rotation.double(), st.translation.double(), st.latent.double())
        out = fast.render(st64)
        assert out.dtype == torch.float64
        torch.testing.assert_close(out, ref.render(st64), atol=1e-6, rtol=0)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a GPU")
def test_device_move() -> None:
    fast, ref = VoxelGenerator("mug"), VoxelGenerator("mug", fast_render=False)
    st = fixed_states(fast, 9)
    with torch.no_grad():
        fast.render(st)
        fast.cuda()
        ref.cuda()
        st_c = st.to("cuda")
        torch.testing.assert_close(fast.render(st_c), ref.render(st_c), atol=1e-4, rtol=0)


def test_weights_that_need_grad_get_the_reference_gradient() -> None:
    """Nothing derived from trainable weights is kept; gradients reach them exactly as in the reference."""
    fast, ref = VoxelGenerator("mug"), VoxelGenerator("mug", fast_render=False)
    st = fixed_states(fast, 2, seed=6)
    for gen in (fast, ref):
        gen.net_g.requires_grad_(True)
    grads(fast, st)
    grads(ref, st)
    assert fast._volume_cache is None and fast._weights_cache is None
    for (name, a), b in zip(fast.net_g.named_parameters(), ref.net_g.parameters()):
        assert a.grad is not None, name
        close(a.grad, b.grad)


def test_fast_forward_matches_the_network_forward() -> None:
    net = VoxelGenerator("mug").net_g
    st = fixed_states(VoxelGenerator("mug"), 5, seed=7)
    inputs = state_to_original(st)
    with torch.no_grad():
        torch.testing.assert_close(fast_render.fast_forward(net, inputs.latent, inputs.angle_deg),
                                   net(inputs.latent, inputs.angle_deg), atol=1e-4, rtol=0)


@pytest.mark.parametrize("dims", [2, 3])
def test_phase_conv_transpose_is_the_transposed_conv(dims: int) -> None:
    """The sub-pixel (phase) GEMM and the oneDNN branch equal ConvTranspose(k4, s2, p1), values and gradients."""
    g = torch.Generator().manual_seed(dims)
    cin, cout, size, batch = 5, 3, 3, 2
    weight = torch.randn(cin, cout, *([4] * dims), generator=g, dtype=torch.float64, requires_grad=True)
    bias = torch.randn(cout, generator=g, dtype=torch.float64, requires_grad=True)
    x = torch.randn(batch, *([size] * dims), cin, generator=g, dtype=torch.float64, requires_grad=True)
    conv = torch.nn.functional.conv_transpose2d if dims == 2 else torch.nn.functional.conv_transpose3d
    ref = conv(x.movedim(-1, 1), weight, bias, 2, 1).movedim(1, -1)

    def phase(x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
        w = fast_render.up_weights(weight, bias)
        return fast_render.PhaseConvTranspose.apply(x, w.phase, w.taps, w.bias)

    torch.testing.assert_close(phase(x, weight, bias), ref, atol=1e-12, rtol=0)
    assert torch.autograd.gradcheck(phase, (x, weight, bias))
    big = torch.randn(fast_render.PHASE_MAX_OUTPUTS, *([size] * dims), cin, dtype=torch.float64)  # oneDNN branch
    torch.testing.assert_close(fast_render.conv_transpose_up(big, fast_render.up_weights(weight, bias)),
                               conv(big.movedim(-1, 1), weight, bias, 2, 1).movedim(1, -1), atol=1e-12, rtol=0)


@pytest.mark.parametrize("offset", [0.0, 300.0])
def test_adain_leaky_is_the_reference_adain(offset: float) -> None:
    """Channels-last AdaIN + LeakyReLU equals networks.adain; a large mean takes the re-centred variance."""
    from navpose_voxel.networks import adain

    g = torch.Generator().manual_seed(1)
    x = (torch.randn(3, 4, 5, 6, generator=g, dtype=torch.float64) + offset).requires_grad_(True)
    style = torch.rand(3, 12, generator=g, dtype=torch.float64, requires_grad=True)
    ref = torch.nn.functional.leaky_relu(adain(x.movedim(-1, 1), style), 0.2).movedim(1, -1)
    torch.testing.assert_close(fast_render.adain_leaky(x, style), ref, atol=1e-10, rtol=0)
    assert torch.autograd.gradcheck(lambda a, b: fast_render.adain_leaky(a, b), (x, style))
    # float32, mean 1000 x the spread: sum(x^2) - N mean^2 would lose ~6 % of the variance; re-centred instead
    x32 = torch.randn(2, 64, 8, generator=g) * 0.05 + 50.0
    s32 = torch.rand(2, 16, generator=g)
    ref32 = torch.nn.functional.leaky_relu(adain(x32.double().movedim(-1, 1), s32.double()), 0.2).movedim(1, -1)
    torch.testing.assert_close(fast_render.adain_leaky(x32, s32).double(), ref32, atol=1e-3, rtol=0)


def test_rotation_matrix_is_euler2mat() -> None:
    from navpose_voxel.networks import euler2mat

    angle = torch.randn(7, 3, dtype=torch.float64) * 90.0
    torch.testing.assert_close(fast_render.rotation_matrix(angle), euler2mat(torch.deg2rad(angle)), atol=1e-12, rtol=0)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_trilinear_is_grid_sample(dtype: torch.dtype) -> None:
    """The embedding_bag resampling equals grid_sample(bilinear, border, align_corners): values, both gradients.

    Points inside, beyond the border (clamped, zero point gradient), exactly on the border and exactly on
    voxel planes (an unrotated identity grid: floor() must pick grid_sample's cell, whose one-sided
    gradient differs from the other side's).
    """
    g = torch.Generator().manual_seed(5)
    b, v, c = 3, 4, 5
    vol = torch.randn(b, v, v, v, c, generator=g, dtype=dtype)
    lin = torch.linspace(-1.0, 1.0, v, dtype=dtype)
    d, h, w = torch.meshgrid(lin, lin, lin, indexing="ij")
    identity = torch.stack([w, h, d], -1).view(1, -1, 3)
    pts = torch.cat([identity, torch.rand(1, v ** 3, 3, generator=g, dtype=dtype) * 2.6 - 1.3,
                     identity * torch.tensor([1.0, 0.5, 1.0], dtype=dtype)]).requires_grad_(True)
    vol.requires_grad_(True)
    ref = torch.nn.functional.grid_sample(vol.permute(0, 4, 1, 2, 3), pts.view(b, -1, 1, 1, 3), mode="bilinear",
                                          padding_mode="border", align_corners=True).view(b, c, -1).transpose(1, 2)
    out = fast_render.Trilinear.apply(vol, pts)
    tol = 1e-12 if dtype == torch.float64 else 1e-5
    torch.testing.assert_close(out, ref, atol=tol, rtol=0)
    weight = torch.randn(out.shape, generator=g, dtype=dtype)
    g_ref = torch.autograd.grad((ref * weight).sum(), (vol, pts))
    g_out = torch.autograd.grad((out * weight).sum(), (vol, pts))
    for a, r in zip(g_out, g_ref):
        torch.testing.assert_close(a, r, atol=tol * 10, rtol=0)
    assert float(g_ref[1][1].abs().max()) > 0 and bool((g_ref[1][1] == 0).any())  # both rules exercised
    # points only (the cached-volume case) and volume only: the same gradients
    only_pts = torch.autograd.grad((fast_render.Trilinear.apply(vol.detach(), pts) * weight).sum(), pts)[0]
    only_vol = torch.autograd.grad((fast_render.Trilinear.apply(vol, pts.detach()) * weight).sum(), vol)[0]
    torch.testing.assert_close(only_pts, g_ref[1], atol=tol * 10, rtol=0)
    torch.testing.assert_close(only_vol, g_ref[0], atol=tol * 10, rtol=0)
    if dtype == torch.float64:  # away from the kinks the gradient is the derivative
        inner = (torch.rand(2, 7, 3, generator=g, dtype=dtype) * 1.8 - 0.9).requires_grad_(True)
        vol2 = torch.randn(2, v, v, v, c, generator=g, dtype=dtype, requires_grad=True)
        assert torch.autograd.gradcheck(fast_render.Trilinear.apply, (vol2, inner))


def test_last_layer_fold_is_the_transposed_conv() -> None:
    """The final 3x3 transposed conv as GEMM + col2im equals ConvTranspose2d(k3, s1, p1), in the fast decode."""
    net = VoxelGenerator("mug").net_g
    last = getattr(net, f"enc_{3 + net.n_up2d}")[0]
    w = fast_render.fast_weights(net)
    h = torch.randn(2, 6, 5, last.in_channels, dtype=torch.float64)
    cols = torch.matmul(h.view(2, 30, -1), w.last_weight.double()).transpose(1, 2)
    ours = torch.nn.functional.fold(cols, (6, 5), 3, padding=1)
    ref = torch.nn.functional.conv_transpose2d(h.permute(0, 3, 1, 2), last.weight.double(), None, 1, 1)
    torch.testing.assert_close(ours, ref, atol=1e-12, rtol=0)


def test_last_conv_gradients_are_the_transposed_convs() -> None:
    """LastConv (GEMM + fold forward, oneDNN conv input gradient, im2col kernel gradient) = ConvTranspose2d(k3, s1, p1)."""
    g = torch.Generator().manual_seed(3)
    weight = (0.1 * torch.randn(6, 3, 3, 3, generator=g, dtype=torch.float64)).requires_grad_(True)
    h = torch.randn(2, 7, 5, 6, generator=g, dtype=torch.float64, requires_grad=True)
    out = fast_render.LastConv.apply(h, weight.view(6, 27))
    ref = torch.nn.functional.conv_transpose2d(h.permute(0, 3, 1, 2), weight, None, 1, 1)
    torch.testing.assert_close(out, ref, atol=1e-12, rtol=0)
    w_out = torch.randn(out.shape, generator=g, dtype=torch.float64)
    ours = torch.autograd.grad((out * w_out).sum(), (h, weight))
    theirs = torch.autograd.grad((ref * w_out).sum(), (h, weight))
    for a, r in zip(ours, theirs):
        torch.testing.assert_close(a, r, atol=1e-12, rtol=0)
    h32, w32 = h.detach().float().requires_grad_(True), weight.detach().float().view(6, 27)
    gh = torch.autograd.grad((fast_render.LastConv.apply(h32, w32) * w_out.float()).sum(), h32)[0]
    torch.testing.assert_close(gh, theirs[0].float(), atol=1e-5, rtol=0)
    assert torch.autograd.gradcheck(fast_render.LastConv.apply, (h[:1, :4, :3], weight.view(6, 27)))


def test_chunked_large_batches_equal_the_reference(pair: tuple[VoxelGenerator, VoxelGenerator],
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    """Batches of >= 2 * RENDER_CHUNK render in chunks: images and gradients as the reference, the cache still whole."""
    import navpose_voxel.generator as generator_module

    fast, ref = pair
    monkeypatch.setattr(generator_module, "RENDER_CHUNK", 2)
    st = fixed_states(fast, 5, seed=4)  # chunks 2, 2, 1
    fast.clear_cache()
    with torch.no_grad():
        torch.testing.assert_close(fast.render(st), ref.render(st), atol=1e-4, rtol=0)
        assert fast._volume_cache is not None and fast._volume_cache.volume.shape[0] == 5
        moved = NavState(st.rotation + 0.1, st.translation, st.latent)
        torch.testing.assert_close(fast.render(moved), ref.render(moved), atol=1e-4, rtol=0)  # a cache hit
    img_f, g_f = grads(fast, st)
    img_r, g_r = grads(ref, st)
    torch.testing.assert_close(img_f, img_r, atol=1e-4, rtol=0)
    assert len(g_f) == len(g_r) == 3
    for a, b in zip(g_f, g_r):
        close(a, b)
    monkeypatch.setattr(generator_module, "RENDER_CHUNK", None)
    img_u, g_u = grads(fast, st)
    torch.testing.assert_close(img_f, img_u, atol=1e-6, rtol=0)


def test_keep_freed_memory_on_glibc() -> None:
    """The allocator setting takes effect on glibc (Linux) and is idempotent; elsewhere it reports False."""
    import platform

    ok = fast_render.keep_freed_memory()
    if platform.system() == "Linux" and platform.libc_ver()[0] == "glibc":
        assert ok is True
    assert fast_render.keep_freed_memory() is ok


def test_onednn_linear_paths_equal_float64() -> None:
    """The float32 GEMMs that go to oneDNN (``linear``: projection + LeakyReLU, phase GEMMs, the last conv's
    columns) equal their float64 definitions, values and gradients (float64 takes the ATen branch)."""
    g = torch.Generator().manual_seed(11)
    x = torch.randn(37, 24, generator=g, dtype=torch.float64)
    w = 0.2 * torch.randn(24, 10, generator=g, dtype=torch.float64)
    b = torch.randn(10, generator=g, dtype=torch.float64)
    ref = torch.nn.functional.leaky_relu(x @ w + b, 0.2)
    torch.testing.assert_close(fast_render.linear(x.float(), w.t().float(), b.float(), 0.2).double(), ref, atol=1e-5, rtol=0)
    torch.testing.assert_close(fast_render.linear(x.float(), w.t().float()).double(), x @ w, atol=1e-5, rtol=0)
    args = [t.clone().requires_grad_(True) for t in (x, w, b)]

    def proj(xx: torch.Tensor, ww: torch.Tensor, bb: torch.Tensor) -> torch.Tensor:
        return fast_render.ProjLeaky.apply(xx, ww, ww.t().contiguous(), bb, 0.2)

    assert torch.autograd.gradcheck(proj, args)
    a32 = [t.detach().float().requires_grad_(True) for t in (x, w, b)]
    out = proj(*a32)
    torch.testing.assert_close(out.double(), ref, atol=1e-5, rtol=0)
    weight = torch.randn(out.shape, generator=g, dtype=torch.float64)
    for a, r in zip(torch.autograd.grad((out * weight.float()).sum(), a32),
                    torch.autograd.grad((torch.nn.functional.leaky_relu(args[0] @ args[1] + args[2], 0.2) * weight).sum(), args)):
        torch.testing.assert_close(a.double(), r, atol=1e-4, rtol=0)
    for dims in (2, 3):
        wt = 0.2 * torch.randn(6, 5, *([4] * dims), generator=g, dtype=torch.float64)
        bias = torch.randn(5, generator=g, dtype=torch.float64)
        xx = torch.randn(2, *([3] * dims), 6, generator=g, dtype=torch.float64)
        conv = torch.nn.functional.conv_transpose2d if dims == 2 else torch.nn.functional.conv_transpose3d
        up = fast_render.up_weights(wt.float(), bias.float())
        x32 = xx.float().requires_grad_(True)
        y = fast_render.PhaseConvTranspose.apply(x32, up.phase, up.taps, up.bias, up.phase_t)
        x64 = xx.clone().requires_grad_(True)
        y_ref = conv(x64.movedim(-1, 1), wt, bias, 2, 1).movedim(1, -1)
        torch.testing.assert_close(y.double(), y_ref, atol=1e-5, rtol=0)
        gw = torch.randn(y.shape, generator=g, dtype=torch.float64)
        torch.testing.assert_close(torch.autograd.grad((y * gw.float()).sum(), x32)[0].double(),
                                   torch.autograd.grad((y_ref * gw).sum(), x64)[0], atol=1e-5, rtol=0)
    kernel = 0.1 * torch.randn(6, 3, 3, 3, generator=g, dtype=torch.float64)
    h = torch.randn(2, 7, 5, 6, generator=g, dtype=torch.float64)
    cols = kernel.view(6, 27).float()
    out = fast_render.LastConv.apply(h.float(), cols, cols.t().contiguous())
    torch.testing.assert_close(out.double(), torch.nn.functional.conv_transpose2d(h.permute(0, 3, 1, 2), kernel, None, 1, 1),
                               atol=1e-5, rtol=0)


@pytest.mark.parametrize("dims", [2, 3])
@pytest.mark.parametrize("batch", [1, 3])
def test_packed_conv_transpose_equals_float64(dims: int, batch: int) -> None:
    """float32 CPU weights without grad take oneDNN's pre-blocked kernels (PackedConvTranspose): values, input and bias
    gradients equal ConvTranspose(k4, s2, p1) in float64; the blocked weights are made once and serve other batches."""
    if not fast_render.ONEDNN_LINEAR:
        pytest.skip("oneDNN not available")
    g = torch.Generator().manual_seed(20 + dims)
    weight = 0.2 * torch.randn(6, 5, *([4] * dims), generator=g, dtype=torch.float64)
    bias = torch.randn(5, generator=g, dtype=torch.float64)
    up = fast_render.up_weights(weight.float(), bias.float().requires_grad_(True))
    conv = torch.nn.functional.conv_transpose2d if dims == 2 else torch.nn.functional.conv_transpose3d
    for b in (batch, batch + 1):
        x = torch.randn(b, *([3] * dims), 6, generator=g, dtype=torch.float64)
        x32 = x.float().requires_grad_(True)
        y = fast_render.conv_transpose_up(x32, up)
        assert y.grad_fn is not None and "PackedConvTranspose" in type(y.grad_fn).__name__
        x64, b64 = x.clone().requires_grad_(True), bias.clone().requires_grad_(True)
        ref = conv(x64.movedim(-1, 1), weight, b64, 2, 1).movedim(1, -1)
        torch.testing.assert_close(y.double(), ref, atol=1e-5, rtol=0)
        gw = torch.randn(y.shape, generator=g, dtype=torch.float64)
        ours = torch.autograd.grad((y * gw.float()).sum(), (x32, up.bias))
        theirs = torch.autograd.grad((ref * gw).sum(), (x64, b64))
        for a, r in zip(ours, theirs):
            torch.testing.assert_close(a.double(), r, atol=1e-4, rtol=0)
    assert up.packed.value is not None


def test_generator_copies_and_pickles_after_a_render() -> None:
    """oneDNN's blocked weights (opaque tensors) are not copied: deepcopy, pickle and torch.save of a generator that
    rendered work, and the copy renders the same images."""
    import copy
    import io
    import pickle

    gen = VoxelGenerator("mug")
    st = fixed_states(gen, 2, seed=8)
    with torch.no_grad():
        image = gen.render(st)
    buf = io.BytesIO()
    torch.save(gen, buf)
    buf.seek(0)
    for other in (copy.deepcopy(gen), pickle.loads(pickle.dumps(gen)), torch.load(buf, weights_only=False)):
        with torch.no_grad():
            torch.testing.assert_close(other.render(st), image, atol=1e-6, rtol=0)


def test_no_grad_render_returns_a_normal_tensor(pair: tuple[VoxelGenerator, VoxelGenerator]) -> None:
    """A no-grad render runs in inference mode inside and hands back a normal tensor: it can be saved for a later
    backward (e.g. as a training image) and changed in place; under the caller's inference mode it stays one."""
    fast, ref = pair
    st = fixed_states(fast, 2, seed=9)
    with torch.no_grad():
        image = fast.render(st)
        torch.testing.assert_close(image, ref.render(st), atol=1e-4, rtol=0)
    assert not image.is_inference() and not image.requires_grad
    weight = torch.ones(1, 3, 3, 3, requires_grad=True)
    torch.nn.functional.conv2d(image, weight).sum().backward()
    assert weight.grad is not None
    image.add_(1.0)
    with torch.inference_mode():
        assert fast.render(st).is_inference()
