"""Opt-in ``torch.compile`` of the voxel render (issue 21): state -> image as ONE inductor graph.

The eager fast path (:mod:`navpose_voxel.fast_render`) makes ~700 operator calls per render and ~1,500 with the
backward; at batch 1 the interpreter, the dispatcher and the autograd engine cost about as much CPU time as the
kernels (``benchmarks/results/render_profile.md``). Compiled, the state mapping, the style MLPs, AdaIN + LeakyReLU
(:func:`adain_leaky`), the rotation points, the trilinear resampling (:func:`trilinear`: index arithmetic, 8-corner
gather and its scatter-add backward), the col2im of the last conv, the final tanh and the 2D similarity warp become
a few fused C++ loops, forward and backward (AOTAutograd). What inductor would do worse stays the fast path's own:
three operators (``torch.library``, no autograd kernel; their derivatives are the autograd functions :class:`ConvUp`
and :class:`LinearLeaky`, which dynamo traces): ``navpose_voxel::conv_up`` / ``conv_up_input_grad``, the stride-2
transposed convs with oneDNN's pre-blocked weights (:func:`_packed`), and ``navpose_voxel::linear``, oneDNN's GEMM
with the LeakyReLU as its post-op (projection, last conv's columns).

Scope and safety: used only on the CPU in float32 with oneDNN, outside inference mode, for weights without grad
(the shipped simulator); anything else renders eagerly. Compiling takes tens of seconds per batch size and grad
mode on this 2-core machine (inductor's on-disk cache makes a later process's compile a few seconds), so it is
opt-in: ``VoxelGenerator(compile=True)`` or ``NAVPOSE_VOXEL_COMPILE=1``. ``dynamic=False``: one graph per batch size
(dynamo's cache limit bounds them; beyond it dynamo itself runs eagerly). If compiling fails (no C++ compiler, an
unsupported torch) :func:`compile_render` returns None or the first call raises; the generator then warns once and
renders eagerly. Images and gradients agree with the reference within float rounding (``tests/test_compiled.py``).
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


def _packed(weight: Tensor, in_shape: tuple[int, ...]) -> tuple[Tensor, Tensor]:
    """oneDNN's blocked copies of a ConvTranspose(k=4, s=2, p=1) ``weight`` for inputs of shape (B, *in_shape) (see
    ``fast_render._packed_weights``), kept per (data pointer, version, shape, dtype, in_shape); the entry keeps ``weight``
    alive."""
    key = (weight.data_ptr(), weight._version, tuple(weight.shape), weight.dtype, tuple(in_shape))
    hit = _PACKED.get(key)
    if hit is None:
        n = len(in_shape) - 1
        ops = torch.ops.mkldnn
        spatial = list(in_shape[:-1])
        with torch.inference_mode(False), torch.no_grad():
            w = weight.detach()
            fwd = ops._reorder_convolution_transpose_weight(w, [1] * n, [0] * n, [2] * n, [1] * n, 1, [1, in_shape[-1], *spatial])
            bwd = ops._reorder_convolution_weight(w, [1] * n, [2] * n, [1] * n, 1, [1, w.shape[1], *[2 * s for s in spatial]])
        hit = (weight, fwd, bwd)
        _PACKED[key] = hit
        while len(_PACKED) > _PACKED_MAX:
            _PACKED.popitem(last=False)
    return hit[1], hit[2]


def _onednn(x: Tensor) -> bool:
    return fr.ONEDNN_LINEAR and x.device.type == "cpu" and x.dtype == torch.float32


_LIB: "torch.library.Library | None" = None


def _conv_up(x: Tensor, weight: Tensor, bias: Tensor) -> Tensor:
    """Stride-2 4x4 transposed conv, channels-last (B, s.., Cin) -> contiguous (B, 2s.., Cout)."""
    n = x.ndim - 2
    if not _onednn(x):
        conv = F.conv_transpose2d if n == 2 else F.conv_transpose3d
        return conv(x.movedim(-1, 1), weight, bias, 2, 1).movedim(1, -1).contiguous()
    fwd, _ = _packed(weight, x.shape[1:])
    y = torch.ops.mkldnn._convolution_transpose_pointwise(x.contiguous().movedim(-1, 1), fwd, bias, [1] * n, [0] * n,
                                                          [2] * n, [1] * n, 1, "none", [], "")
    return y.movedim(1, -1).contiguous()


def _conv_up_fake(x: Tensor, weight: Tensor, bias: Tensor) -> Tensor:
    return x.new_empty((x.shape[0], *[2 * s for s in x.shape[1:-1]], weight.shape[1]))


def _conv_up_input_grad(g: Tensor, weight: Tensor) -> Tensor:
    """The input gradient of :func:`_conv_up`: the stride-2 conv of g (B, 2s.., Cout) -> (B, s.., Cin)."""
    n = g.ndim - 2
    if not _onednn(g):
        conv = F.conv2d if n == 2 else F.conv3d
        return conv(g.movedim(-1, 1), weight, None, 2, 1).movedim(1, -1).contiguous()
    _, bwd = _packed(weight, (*[s // 2 for s in g.shape[1:-1]], weight.shape[0]))
    gx = torch.ops.mkldnn._convolution_pointwise(g.contiguous().movedim(-1, 1), bwd, None, [1] * n, [2] * n, [1] * n,
                                                 1, "none", [], "")
    return gx.movedim(1, -1).contiguous()


def _conv_up_input_grad_fake(g: Tensor, weight: Tensor) -> Tensor:
    return g.new_empty((g.shape[0], *[s // 2 for s in g.shape[1:-1]], weight.shape[0]))


def _linear(x: Tensor, weight_t: Tensor, bias: Tensor | None, slope: float) -> Tensor:
    """``fast_render.linear``: x (M, K) @ weight_t.T (+ bias), then LeakyReLU(slope) unless slope < 0 (oneDNN post-op)."""
    return fr.linear(x, weight_t, bias, None if slope < 0 else slope)


def _linear_fake(x: Tensor, weight_t: Tensor, bias: Tensor | None, slope: float) -> Tensor:
    return x.new_empty((x.shape[0], weight_t.shape[0]))


def ops() -> "torch.library.Library":
    """Register the operators (once per process): ``navpose_voxel::conv_up``, ``conv_up_input_grad`` and ``linear``,
    plain (no autograd kernel: their derivatives are the autograd functions below, which dynamo traces)."""
    global _LIB
    if _LIB is None:
        lib = torch.library.Library("navpose_voxel", "DEF")
        for name, schema, impl, fake in (
                ("conv_up", "conv_up(Tensor x, Tensor weight, Tensor bias) -> Tensor", _conv_up, _conv_up_fake),
                ("conv_up_input_grad", "conv_up_input_grad(Tensor g, Tensor weight) -> Tensor", _conv_up_input_grad,
                 _conv_up_input_grad_fake),
                ("linear", "linear(Tensor x, Tensor weight_t, Tensor? bias, float slope) -> Tensor", _linear, _linear_fake)):
            lib.define(schema)
            lib.impl(name, impl, "CompositeExplicitAutograd")
            torch.library.register_fake(f"navpose_voxel::{name}", fake, lib=lib)
        _LIB = lib
    return _LIB


class ConvUp(torch.autograd.Function):
    """``navpose_voxel::conv_up`` with its input gradient (weights without grad)."""

    @staticmethod
    def forward(ctx, x: Tensor, weight: Tensor, bias: Tensor) -> Tensor:  # type: ignore[override]
        ctx.save_for_backward(weight)
        return torch.ops.navpose_voxel.conv_up(x, weight, bias)

    @staticmethod
    def backward(ctx, g: Tensor):  # type: ignore[override]
        (weight,) = ctx.saved_tensors
        return torch.ops.navpose_voxel.conv_up_input_grad(g.contiguous(), weight), None, None


class LinearLeaky(torch.autograd.Function):
    """``leaky_relu(x @ weight + bias, slope)`` (slope < 0: no LeakyReLU) by ``navpose_voxel::linear``: weight (K, N)
    and ``weight_t`` its transpose (N, K), both contiguous; gradient to x only."""

    @staticmethod
    def forward(ctx, x: Tensor, weight: Tensor, weight_t: Tensor, bias: Tensor | None, slope: float) -> Tensor:  # type: ignore[override]
        y = torch.ops.navpose_voxel.linear(x, weight_t, bias, slope)
        ctx.save_for_backward(weight, y)
        ctx.slope = slope
        return y

    @staticmethod
    def backward(ctx, g: Tensor):  # type: ignore[override]
        weight, y = ctx.saved_tensors
        dy = g if ctx.slope < 0 else torch.ops.aten.leaky_relu_backward(g, y, ctx.slope, True)
        return torch.ops.navpose_voxel.linear(dy.contiguous(), weight, None, -1.0), None, None, None, None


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


def decode(w: fr.FastWeights, proj_bias: Tensor, last_bias: Tensor, z: Tensor, angle_deg: Tensor) -> Tensor:
    """``fast_render.fast_forward`` for the compiler: z (B, D), angle_deg (B, 3) -> (B, 3, S, S). Plain tensors only
    (no ``nn.Module``: a module's parameters would be collected on every call of the compiled function)."""
    s = fr.styles(w, z)
    c0 = w.code.shape[-1]
    shape = (z.shape[0], 1, 1, 1, c0)
    h = F.leaky_relu(s[0][:, :c0].reshape(shape) + w.code * s[0][:, c0:].reshape(shape), 0.2)
    for i, up in enumerate(w.up3d):
        h = adain_leaky(ConvUp.apply(h, up.weight, up.bias), s[1 + i])
    b, d, hh, ww, c = h.shape
    pts = (fr.rotation_matrix(angle_deg) @ w.grid.unsqueeze(0)).transpose(1, 2)  # (B, H*W*D, 3), rows (h, w, d)
    rot = trilinear(h, pts)
    # channel-depth merge + 1x1 projection + LeakyReLU: one oneDNN GEMM with its post-op
    h = LinearLeaky.apply(rot.reshape(b * hh * ww, d * c), w.proj_weight, w.proj_weight_t, proj_bias, 0.2)
    h = h.view(b, hh, ww, proj_bias.shape[0])
    for i, up in enumerate(w.up2d):
        h = adain_leaky(ConvUp.apply(h, up.weight, up.bias), s[3 + i])
    b, hh, ww, c = h.shape  # the last 3x3 transposed conv: every pixel's 27 contributions (one GEMM) + col2im
    cols = LinearLeaky.apply(h.reshape(b * hh * ww, c), w.last_weight, w.last_weight_t, None, -1.0)
    out = F.fold(cols.view(b, hh * ww, -1).transpose(1, 2), (hh, ww), 3, padding=1)
    return torch.tanh(out + last_bias.view(1, -1, 1, 1))


def render_function(net: VoxelGeneratorNet, w: fr.FastWeights, image_offset: tuple[float, float],
                    channel_order: ChannelOrder) -> Callable[[Tensor, Tensor, Tensor], Tensor]:
    """The uncompiled function (rotation, translation, latent) -> image that :func:`compile_render` compiles:
    ``VoxelGenerator._render`` of the fast path, for float32 state tensors."""
    ops()
    proj_bias = net.proj[0].bias.detach()
    last_bias = getattr(net, f"enc_{3 + net.n_up2d}")[0].bias.detach()

    def render(rotation: Tensor, translation: Tensor, latent: Tensor) -> Tensor:
        inputs = state_to_original(NavState(rotation, translation, latent), image_offset)
        raw = decode(w, proj_bias, last_bias, inputs.latent, inputs.angle_deg)
        return from_generator_colours(similarity_warp(raw, inputs.inplane, inputs.translation, fill=1.0), channel_order)

    return render


#: inductor options of :func:`compile_render`. ``cpp_wrapper``: the generated code that calls the kernels is C++ instead
#: of Python (batch 1, paired in-process ratios compiled / eager over two process pairs: render+backward 0.654, 0.643
#: vs 0.678, 0.695 with the Python wrapper, render 0.642, 0.637 vs 0.639, 0.688; its cold compile is longer).
OPTIONS: dict[str, object] = {"cpp_wrapper": True}


def available() -> bool:
    """Whether this torch can try: ``torch.compile`` and ``torch.library.register_fake`` exist and oneDNN is there."""
    return hasattr(torch, "compile") and hasattr(torch.library, "register_fake") and fr.ONEDNN_LINEAR


def compile_render(net: VoxelGeneratorNet, w: fr.FastWeights, image_offset: tuple[float, float],
                   channel_order: ChannelOrder) -> Callable[[Tensor, Tensor, Tensor], Tensor] | None:
    """``torch.compile`` (inductor, ``dynamic=False``, one graph) of :func:`render_function`; None when unavailable.
    Compiling happens on each new batch size's first call (which may raise: the caller falls back)."""
    if not available():
        return None
    ops()
    return torch.compile(render_function(net, w, image_offset, channel_order), dynamic=False, fullgraph=True,
                         options=dict(OPTIONS))
