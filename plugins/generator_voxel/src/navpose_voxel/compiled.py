"""Opt-in ``torch.compile`` of the voxel render (issue 21): state -> image as ONE inductor graph.

The eager fast path (:mod:`navpose_voxel.fast_render`) runs ~700 operator calls per render and ~1,500 with the
backward; at batch 1 the Python interpreter, the dispatcher and the autograd engine take about as much CPU time as the
kernels (``benchmarks/results/render_profile.md``). Compiled, the state mapping, the style MLPs, AdaIN + LeakyReLU,
the rotation points, the projection's bias + LeakyReLU, the final tanh and the 2D similarity warp become a few fused
C++ loops (forward and backward, AOTAutograd), while the kernels inductor cannot do as well stay the fast path's own,
called as opaque custom operators (``torch.library.custom_op``): the stride-2 transposed convolutions with oneDNN's
pre-blocked weights (forward and input gradient), the oneDNN matrix products (projection, last conv's columns), the
channels-last trilinear resampling (``fast_render.trilinear_forward`` / ``trilinear_backward``: ATen's border rule
exactly) and the last conv's fold and input gradient.

Scope and safety: used only on the CPU in float32 with oneDNN, for weights without grad (the shipped simulator);
anything else renders eagerly. Compiling takes tens of seconds per batch size and grad mode on a 2-core machine
(inductor's on-disk cache makes a later process's compile a few seconds), so it is opt-in:
``VoxelGenerator(compile=True)`` or ``NAVPOSE_VOXEL_COMPILE=1``. ``dynamic=False``: one graph per batch size
(dynamo's cache limit bounds them; beyond it dynamo itself runs eagerly). If compiling fails (no C++ compiler, an
unsupported torch), :func:`compile_render` returns None or the first call raises, the generator warns once and
renders eagerly; images and gradients agree with the eager path within float rounding (tests).
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable

import torch
import torch.nn.functional as F
from torch import Tensor

from navpose_core.state import NavState
from navpose_core.warp import similarity_warp
from navpose_voxel import fast_render as fr
from navpose_voxel.mapping import ChannelOrder, from_generator_colours, state_to_original
from navpose_voxel.networks import VoxelGeneratorNet

_PACKED: "OrderedDict[tuple, tuple[Tensor, Tensor, Tensor]]" = OrderedDict()
_PACKED_MAX = 32  # (weight, spatial size) entries kept; each holds its weight alive, so a pointer cannot be reused


def _packed(weight: Tensor, x: Tensor) -> tuple[Tensor, Tensor]:
    """oneDNN's blocked copies of a ConvTranspose(k=4, s=2, p=1) ``weight`` for input x (see ``fast_render._packed_weights``),
    kept per (data pointer, version, shape, input spatial size); the entry keeps ``weight`` alive."""
    key = (weight.data_ptr(), weight._version, tuple(weight.shape), weight.dtype, tuple(x.shape[1:]))
    hit = _PACKED.get(key)
    if hit is None:
        n = x.ndim - 2
        ops = torch.ops.mkldnn
        spatial = list(x.shape[1:-1])
        with torch.inference_mode(False), torch.no_grad():
            w = weight.detach()
            fwd = ops._reorder_convolution_transpose_weight(w, [1] * n, [0] * n, [2] * n, [1] * n, 1, [1, x.shape[-1], *spatial])
            bwd = ops._reorder_convolution_weight(w, [1] * n, [2] * n, [1] * n, 1, [1, w.shape[1], *[2 * s for s in spatial]])
        hit = (weight, fwd, bwd)
        _PACKED[key] = hit
        while len(_PACKED) > _PACKED_MAX:
            _PACKED.popitem(last=False)
    return hit[1], hit[2]


def _onednn(x: Tensor) -> bool:
    return fr.ONEDNN_LINEAR and x.device.type == "cpu" and x.dtype == torch.float32


_OPS: dict[str, Callable] | None = None


def ops() -> dict[str, Callable]:
    """The custom operators (registered once per process, on first use)."""
    global _OPS
    if _OPS is not None:
        return _OPS
    from torch.library import custom_op

    @custom_op("navpose_voxel::conv_up", mutates_args=())
    def conv_up(x: Tensor, weight: Tensor, bias: Tensor) -> Tensor:
        """Stride-2 4x4 transposed conv, channels-last (B, s.., Cin) -> contiguous (B, 2s.., Cout)."""
        n = x.ndim - 2
        if not _onednn(x):
            conv = F.conv_transpose2d if n == 2 else F.conv_transpose3d
            return conv(x.movedim(-1, 1), weight, bias, 2, 1).movedim(1, -1).contiguous()
        fwd, _ = _packed(weight, x)
        y = torch.ops.mkldnn._convolution_transpose_pointwise(x.contiguous().movedim(-1, 1), fwd, bias, [1] * n, [0] * n,
                                                              [2] * n, [1] * n, 1, "none", [], "")
        return y.movedim(1, -1).contiguous()

    @conv_up.register_fake
    def _(x: Tensor, weight: Tensor, bias: Tensor) -> Tensor:
        return x.new_empty((x.shape[0], *[2 * s for s in x.shape[1:-1]], weight.shape[1]))

    @custom_op("navpose_voxel::conv_up_input_grad", mutates_args=())
    def conv_up_input_grad(g: Tensor, weight: Tensor, x: Tensor) -> Tensor:
        """The input gradient of :func:`conv_up` (the stride-2 conv of g); x only gives the shape."""
        n = g.ndim - 2
        if not _onednn(g):
            conv = F.conv2d if n == 2 else F.conv3d
            return conv(g.movedim(-1, 1), weight, None, 2, 1).movedim(1, -1).contiguous()
        _, bwd = _packed(weight, x)
        gx = torch.ops.mkldnn._convolution_pointwise(g.contiguous().movedim(-1, 1), bwd, None, [1] * n, [2] * n, [1] * n,
                                                     1, "none", [], "")
        return gx.movedim(1, -1).contiguous()

    @conv_up_input_grad.register_fake
    def _(g: Tensor, weight: Tensor, x: Tensor) -> Tensor:
        return x.new_empty(x.shape)

    def conv_up_setup(ctx, inputs, output) -> None:  # type: ignore[no-untyped-def]
        ctx.save_for_backward(inputs[0], inputs[1])

    def conv_up_backward(ctx, g: Tensor):  # type: ignore[no-untyped-def]
        x, weight = ctx.saved_tensors
        return conv_up_input_grad(g, weight, x), None, None

    conv_up.register_autograd(conv_up_backward, setup_context=conv_up_setup)

    @custom_op("navpose_voxel::matmul_t", mutates_args=())
    def matmul_t(x: Tensor, weight_t: Tensor, weight: Tensor) -> Tensor:
        """x (M, K) @ weight (K, N), given as ``weight_t`` (N, K) contiguous and ``weight`` (its transpose, contiguous)."""
        return fr.linear(x, weight_t)

    @matmul_t.register_fake
    def _(x: Tensor, weight_t: Tensor, weight: Tensor) -> Tensor:
        return x.new_empty((x.shape[0], weight_t.shape[0]))

    def matmul_setup(ctx, inputs, output) -> None:  # type: ignore[no-untyped-def]
        ctx.save_for_backward(inputs[1], inputs[2])

    def matmul_backward(ctx, g: Tensor):  # type: ignore[no-untyped-def]
        weight_t, weight = ctx.saved_tensors
        return matmul_t(g, weight, weight_t), None, None  # g @ weight.T

    matmul_t.register_autograd(matmul_backward, setup_context=matmul_setup)

    @custom_op("navpose_voxel::trilinear", mutates_args=())
    def trilinear(volume: Tensor, points: Tensor) -> Tensor:
        """``fast_render.Trilinear``: channels-last volume (B, D, H, W, C), points (B, P, 3) -> (B, P, C)."""
        return fr.trilinear_forward(volume.contiguous(), points)[0]

    @trilinear.register_fake
    def _(volume: Tensor, points: Tensor) -> Tensor:
        return volume.new_empty((points.shape[0], points.shape[1], volume.shape[-1]))

    @custom_op("navpose_voxel::trilinear_grad", mutates_args=())
    def trilinear_grad(g: Tensor, volume: Tensor, points: Tensor) -> tuple[Tensor, Tensor]:
        """(volume gradient, points gradient) of :func:`trilinear` (``fast_render.trilinear_backward``)."""
        volume = volume.contiguous()
        index, weight, a, inside = fr.trilinear_corners(volume, points)
        gvol, gpts = fr.trilinear_backward(g.contiguous(), volume, index, weight, a, inside)
        return gvol, gpts  # type: ignore[return-value]

    @trilinear_grad.register_fake
    def _(g: Tensor, volume: Tensor, points: Tensor) -> tuple[Tensor, Tensor]:
        return volume.new_empty(volume.shape), points.new_empty(points.shape)

    def trilinear_setup(ctx, inputs, output) -> None:  # type: ignore[no-untyped-def]
        ctx.save_for_backward(inputs[0], inputs[1])

    def trilinear_backward(ctx, g: Tensor):  # type: ignore[no-untyped-def]
        volume, points = ctx.saved_tensors
        return trilinear_grad(g, volume, points)

    trilinear.register_autograd(trilinear_backward, setup_context=trilinear_setup)

    @custom_op("navpose_voxel::last_conv", mutates_args=())
    def last_conv(h: Tensor, cols_weight: Tensor, cols_weight_t: Tensor) -> Tensor:
        """``fast_render.LastConv``: channels-last h (B, H, W, C) -> (B, K, H, W), no bias."""
        b, hh, ww, c = h.shape
        cols = fr.linear(h.reshape(b * hh * ww, c), cols_weight_t).view(b, hh * ww, -1).transpose(1, 2)
        return F.fold(cols, (hh, ww), 3, padding=1)

    @last_conv.register_fake
    def _(h: Tensor, cols_weight: Tensor, cols_weight_t: Tensor) -> Tensor:
        return h.new_empty((h.shape[0], cols_weight.shape[1] // 9, h.shape[1], h.shape[2]))

    @custom_op("navpose_voxel::last_conv_input_grad", mutates_args=())
    def last_conv_input_grad(g: Tensor, cols_weight: Tensor) -> Tensor:
        return fr.last_conv_input_grad(g, cols_weight).contiguous()

    @last_conv_input_grad.register_fake
    def _(g: Tensor, cols_weight: Tensor) -> Tensor:
        return g.new_empty((g.shape[0], g.shape[2], g.shape[3], cols_weight.shape[0]))

    def last_setup(ctx, inputs, output) -> None:  # type: ignore[no-untyped-def]
        ctx.save_for_backward(inputs[1])

    def last_backward(ctx, g: Tensor):  # type: ignore[no-untyped-def]
        (cols_weight,) = ctx.saved_tensors
        return last_conv_input_grad(g, cols_weight), None, None

    last_conv.register_autograd(last_backward, setup_context=last_setup)

    _OPS = {"conv_up": conv_up, "matmul_t": matmul_t, "trilinear": trilinear, "last_conv": last_conv}
    return _OPS


def adain_leaky(h: Tensor, style: Tensor, slope: float = 0.2, eps: float = 1e-5) -> Tensor:
    """``fast_render.adain_leaky`` as plain differentiable operators (inductor fuses them; two-pass variance)."""
    b, c = h.shape[0], h.shape[-1]
    x = h.reshape(b, -1, c)
    mean = x.mean(1, keepdim=True)
    d = x - mean
    var = (d * d).sum(1, keepdim=True) / (x.shape[1] - 1)
    y = style[:, None, :c] + d * (style[:, None, c:] * torch.rsqrt(var + eps))
    return F.leaky_relu(y, slope).view(h.shape)


def trilinear(volume: Tensor, points: Tensor) -> Tensor:
    """``fast_render.Trilinear`` as plain differentiable operators (inductor fuses the index arithmetic and the 8-corner
    gather into one loop, and the backward's scatter into another): same arithmetic, same border rule (ATen's
    ``clip_coordinates_set_grad``: no coordinate gradient on or beyond the border planes)."""
    b, d, h, w, c = volume.shape
    top = points.new_tensor([w - 1, h - 1, d - 1])
    u = ((points + 1) / 2) * top
    inside = (u > 0) & (u < top)
    cl = torch.where(inside, u, torch.minimum(torch.maximum(u.detach(), torch.zeros_like(top)), top))
    lo = torch.minimum(cl.detach().floor(), top - 1)
    t = cl - lo
    lo = lo.long()
    base = lo[..., 0] + lo[..., 1] * w + lo[..., 2] * (h * w) + (torch.arange(b, device=points.device) * (d * h * w)).view(b, 1)
    flat = volume.reshape(-1, c)
    out = None
    for dz in (0, 1):
        wz = t[..., 2] if dz else 1 - t[..., 2]
        for dy in (0, 1):
            wy = t[..., 1] if dy else 1 - t[..., 1]
            for dx in (0, 1):
                wx = t[..., 0] if dx else 1 - t[..., 0]
                term = flat[base + (dz * h * w + dy * w + dx)] * (wz * wy * wx).unsqueeze(-1)
                out = term if out is None else out + term
    return out  # type: ignore[return-value]


#: Whether the resampling and the last conv's fold are inductor's (plain operators) or the fast path's kernels as
#: custom operators (measured in benchmarks/results/render_compile.md).
TRILINEAR_IN_GRAPH = True
LAST_CONV_IN_GRAPH = True


def decode(w: fr.FastWeights, proj_bias: Tensor, last_bias: Tensor, z: Tensor, angle_deg: Tensor) -> Tensor:
    """``fast_render.fast_forward`` for the compiler: z (B, D), angle_deg (B, 3) -> (B, 3, S, S). Plain tensors only
    (no ``nn.Module``: a module's parameters would be collected on every call of the compiled function)."""
    o = ops()
    s = fr.styles(w, z)
    c0 = w.code.shape[-1]
    shape = (z.shape[0], 1, 1, 1, c0)
    h = F.leaky_relu(s[0][:, :c0].reshape(shape) + w.code * s[0][:, c0:].reshape(shape), 0.2)
    for i, up in enumerate(w.up3d):
        h = adain_leaky(o["conv_up"](h, up.weight, up.bias), s[1 + i])
    b, d, hh, ww, c = h.shape
    pts = (fr.rotation_matrix(angle_deg) @ w.grid.unsqueeze(0)).transpose(1, 2)  # (B, H*W*D, 3), rows (h, w, d)
    rot = trilinear(h, pts) if TRILINEAR_IN_GRAPH else o["trilinear"](h, pts)
    h = F.leaky_relu(o["matmul_t"](rot.reshape(b * hh * ww, d * c), w.proj_weight_t, w.proj_weight) + proj_bias, 0.2)
    h = h.view(b, hh, ww, proj_bias.shape[0])
    for i, up in enumerate(w.up2d):
        h = adain_leaky(o["conv_up"](h, up.weight, up.bias), s[3 + i])
    if LAST_CONV_IN_GRAPH:
        b, hh, ww, c = h.shape
        cols = o["matmul_t"](h.reshape(b * hh * ww, c), w.last_weight_t, w.last_weight).view(b, hh * ww, -1).transpose(1, 2)
        out = F.fold(cols, (hh, ww), 3, padding=1)
    else:
        out = o["last_conv"](h.contiguous(), w.last_weight, w.last_weight_t)
    return torch.tanh(out + last_bias.view(1, -1, 1, 1))


def render_function(net: VoxelGeneratorNet, w: fr.FastWeights, image_offset: tuple[float, float],
                    channel_order: ChannelOrder) -> Callable[[Tensor, Tensor, Tensor], Tensor]:
    """The uncompiled function (rotation, translation, latent) -> image that :func:`compile_render` compiles:
    ``VoxelGenerator._render`` of the fast path, for float32 state tensors."""
    proj_bias = net.proj[0].bias.detach()
    last_bias = getattr(net, f"enc_{3 + net.n_up2d}")[0].bias.detach()

    def render(rotation: Tensor, translation: Tensor, latent: Tensor) -> Tensor:
        inputs = state_to_original(NavState(rotation, translation, latent), image_offset)
        raw = decode(w, proj_bias, last_bias, inputs.latent, inputs.angle_deg)
        return from_generator_colours(similarity_warp(raw, inputs.inplane, inputs.translation, fill=1.0), channel_order)

    return render


#: inductor options of :func:`compile_render`.
OPTIONS: dict[str, object] = {}


def available() -> bool:
    """Whether this torch can try: ``torch.compile`` and ``torch.library.custom_op`` exist and oneDNN is there."""
    return hasattr(torch, "compile") and hasattr(torch.library, "custom_op") and fr.ONEDNN_LINEAR


def compile_render(net: VoxelGeneratorNet, w: fr.FastWeights, image_offset: tuple[float, float],
                   channel_order: ChannelOrder) -> Callable[[Tensor, Tensor, Tensor], Tensor] | None:
    """``torch.compile`` (inductor, ``dynamic=False``, one graph) of :func:`render_function`; None when unavailable.
    Compiling happens on each new batch size's first call (which may raise: the caller falls back)."""
    if not available():
        return None
    ops()
    return torch.compile(render_function(net, w, image_offset, channel_order), dynamic=False, fullgraph=True,
                         options=dict(OPTIONS))
