"""A faster forward of :class:`navpose_voxel.networks.VoxelGeneratorNet`: same function, same weights.

The reference forward (``VoxelGeneratorNet.forward``) stays the definition; this module computes the same
image with fewer and cheaper kernels (measured in ``benchmarks/render_speed.py``):

* every activation stays channels-last, (B, spatial..., C) contiguous, from the learned constant to the
  final 3x3 conv: no layout copies between the convolutions and the normalisations;
* AdaIN + LeakyReLU as one autograd function on that layout (:class:`AdaINLeaky`): the statistics are two
  vectorised sums, of x and of x * x (``aten::var_mean`` over the position axis, ``linalg.vector_norm`` and
  ``batch_norm`` over an NCHW (1, B*C, N) view are 2-35x slower here), the backward is the closed-form instance-norm gradient;
* the stride-2 4x4 transposed convolutions: for float32 CPU weights without grad, oneDNN's kernels with weights
  blocked once (:class:`PackedConvTranspose`; forward and input gradient), at every batch size; otherwise oneDNN's
  channels-last kernel for large outputs and, for small ones (batch x output voxels <= ``PHASE_MAX_OUTPUTS``), the
  exact sub-pixel (phase) decomposition, 2^n dense 2^n-tap convolutions of the un-upsampled input as GEMMs plus an
  interleave (:class:`PhaseConvTranspose`);
* float32 CPU matrix products (projection, phase GEMMs, last conv) through oneDNN (:func:`linear`): the BLAS call
  ATen makes (MKL) runs its AVX2 code on this AMD CPU at about half oneDNN's speed;
* the five style MLPs as one matrix product, the learned constant normalised once (:class:`FastWeights`);
* the rotation resampling as one ``embedding_bag`` over channels-last corner rows (:class:`Trilinear`),
  its points ordered (h, w, d) so that each pixel's resampled rows are its (d, c) merge vector, and the
  channel-depth merge + 1x1 projection ONE matrix product straight to the channels-last (B, H, W, K) image;
* the final 3x3 transposed conv as one GEMM (each pixel's 27 contributions) + col2im (``F.fold``), its input
  gradient one oneDNN 3x3 conv (:class:`LastConv`).

Convention: inputs and outputs are those of ``VoxelGeneratorNet.forward`` (``networks`` module docstring):
z (B, D), angle_deg (B, 3) -> (B, 3, S, S) in [-1, 1]. The volume of a z is (B, V, V, V, C)
channels-last, axes (d, h, w, c); 2D activations are (B, H, W, C). Gradients reach z, the angles and
(when they require it) the weights; the custom autograd functions are once differentiable.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import torch
import torch.nn.functional as F
from torch import Tensor
from torch.autograd.function import once_differentiable

from navpose_voxel.networks import VoxelGeneratorNet

_MALLOC_SET = False


def keep_freed_memory(mmap_threshold: int = 32 << 20, trim_threshold: int = 512 << 20) -> bool:
    """Let glibc serve tensors up to ``mmap_threshold`` bytes from the heap and keep freed heap memory.

    With glibc's defaults every large activation of a batch-64 render is a fresh ``mmap`` (or heap memory
    given back and taken again), whose first touch costs a page fault per 4 KiB: ~30,000 minor faults and
    ~40 ms of kernel time per batch-64 render+backward here (12 % of it; 1 thread: 5.49 -> 4.80 ms/img).
    Process-wide and once (later calls are no-ops); memory use is bounded by the peak a render needs plus
    ``trim_threshold``. Returns whether the setting took effect (False off glibc, or with the environment
    variable ``NAVPOSE_KEEP_FREED_MEMORY=0``, which leaves glibc's defaults).
    """
    global _MALLOC_SET
    if _MALLOC_SET:
        return True
    if os.environ.get("NAVPOSE_KEEP_FREED_MEMORY", "1") == "0":
        return False
    try:
        import ctypes
        import ctypes.util

        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    m_trim_threshold, m_mmap_threshold = -1, -3  # glibc's malloc.h
    _MALLOC_SET = bool(mallopt(m_mmap_threshold, int(mmap_threshold))) and bool(mallopt(m_trim_threshold, int(trim_threshold)))
    return _MALLOC_SET


PHASE_MAX_OUTPUTS = 512  # batch x output voxels up to which the phase GEMM beats oneDNN (measured, 1 thread)
_TAPS = ((3, 1), (2, 0))  # phase p, padded offset a -> kernel tap of a stride-2, pad-1, size-4 transposed conv

#: Whether float32 CPU GEMMs go to oneDNN (``torch.ops.mkldnn._linear_pointwise``) instead of ATen's BLAS call.
#: Measured on this machine's AMD EPYC (1 thread): MKL's sgemm runs its AVX2 code off Intel CPUs, ~100 GFLOP/s
#: for the (4096 x 512) @ (512 x 256) projection at batch 64 against oneDNN's AVX-512 ~220 (10.3 -> 4.7 ms).
ONEDNN_LINEAR = bool(torch.backends.mkldnn.is_available()) and hasattr(torch.ops.mkldnn, "_linear_pointwise")


def linear(x: Tensor, weight: Tensor, bias: Tensor | None = None, slope: float | None = None) -> Tensor:
    """``x @ weight.T + bias`` for x (M, K), weight (N, K) -> (M, N), then ``leaky_relu(., slope)`` unless slope is None.

    oneDNN (the LeakyReLU as its post-op) for CPU float32 when :data:`ONEDNN_LINEAR`, else ATen. No autograd:
    the callers are autograd functions (or no-grad code) with their own backward.
    """
    if ONEDNN_LINEAR and x.device.type == "cpu" and x.dtype == torch.float32 and weight.dtype == torch.float32:
        attr, scalars = ("none", []) if slope is None else ("leaky_relu", [slope])
        return torch.ops.mkldnn._linear_pointwise(x.contiguous(), weight.contiguous(), bias, attr, scalars, "")
    y = F.linear(x, weight, bias)
    return y if slope is None else F.leaky_relu_(y, slope)


class _Packed:
    """Holder of oneDNN's blocked weights (opaque tensors, which cannot be copied or pickled): made lazily, and a copy
    or an unpickled object starts empty (it blocks them again when first used)."""

    __slots__ = ("value",)

    def __init__(self) -> None:
        self.value: tuple[Tensor, Tensor] | None = None

    def __reduce__(self) -> tuple:
        return (_Packed, ())

    def __deepcopy__(self, memo: dict) -> "_Packed":
        return _Packed()


@dataclass(frozen=True)
class UpWeights:
    """One stride-2 4x4 transposed conv (2D or 3D) in the forms the fast path uses.

    Convention: ``weight`` (Cin, Cout, 4, ...) and ``bias`` (Cout,) are the layer's own tensors;
    ``phase`` (2^n, 2^n * Cin, Cout): phase (p1..pn)'s kernel over its 2^n input taps, rows (a1..an, ci),
    tap a of phase p reads padded input index m + p + a with kernel index ``_TAPS[p][a]`` (``phase_t`` the same,
    (2^n, Cout, 2^n * Cin), the :func:`linear` layout); ``taps``
    (Cin, 4^n * Cout) the kernel with columns (k1..kn, co) (the backward's im2col GEMM).
    """

    weight: Tensor
    bias: Tensor
    phase: Tensor
    taps: Tensor
    phase_t: Tensor
    packed: "_Packed" = field(default_factory=lambda: _Packed(), compare=False, repr=False)  # oneDNN weights, lazily


def up_weights(weight: Tensor, bias: Tensor) -> UpWeights:
    """Derive :class:`UpWeights` from a ConvTranspose{2,3}d(k=4, s=2, p=1) weight (differentiable)."""
    n = weight.ndim - 2
    cin, cout = weight.shape[:2]
    idx = torch.tensor(_TAPS, device=weight.device).reshape(-1)
    k = weight
    for d in range(n):  # kernel dim -> (phase, offset)
        k = k.index_select(2 + 2 * d, idx).unflatten(2 + 2 * d, (2, 2))
    perm = [2 + 2 * d for d in range(n)] + [3 + 2 * d for d in range(n)] + [0, 1]
    phase = k.permute(*perm).reshape(2 ** n, 2 ** n * cin, cout).contiguous()
    taps = weight.permute(0, *range(2, 2 + n), 1).reshape(cin, -1).contiguous()
    return UpWeights(weight=weight, bias=bias, phase=phase, taps=taps, phase_t=phase.transpose(1, 2).contiguous())


def _phase_gather(x: Tensor) -> Tensor:
    """(B, s1..sn, Cin) -> (2^n, B*s1*..*sn, 2^n*Cin): every phase's 2^n input taps (zero padding)."""
    n = x.ndim - 2
    xp = F.pad(x, [0, 0] + [1, 1] * n)
    st = xp.stride()
    sp = [st[1 + d] for d in range(n)]
    sizes = [2] * n + list(x.shape[:-1]) + [2] * n + [x.shape[-1]]
    strides = sp + [st[0]] + sp + sp + [1]
    return xp.as_strided(sizes, strides).reshape(2 ** n, x.shape[:-1].numel(), -1)


def _interleave(y: Tensor, shape: torch.Size) -> Tensor:
    """(2^n, B*s1*..*sn, C) phase outputs -> (B, 2s1..2sn, C)."""
    n = len(shape) - 2
    t = y.view(*([2] * n), *shape[:-1], y.shape[-1])
    perm = [n] + [i for d in range(n) for i in (n + 1 + d, d)] + [2 * n + 1]
    return t.permute(*perm).reshape(shape[0], *[2 * s for s in shape[1:-1]], y.shape[-1])


def _deinterleave(g: Tensor) -> Tensor:
    """The adjoint of :func:`_interleave`: (B, 2s1..2sn, C) -> (2^n, B*s1*..*sn, C)."""
    n = g.ndim - 2
    b, c = g.shape[0], g.shape[-1]
    t = g.reshape(b, *[x for s in g.shape[1:-1] for x in (s // 2, 2)], c)
    perm = [2 + 2 * d for d in range(n)] + [0] + [1 + 2 * d for d in range(n)] + [2 * n + 1]
    return t.permute(*perm).reshape(2 ** n, -1, c)


def _im2col(g: Tensor) -> Tensor:
    """(B, 2s1..2sn, C) output gradient -> (B*s1*..*sn, 4^n*C): the gradient of every input voxel's taps."""
    n = g.ndim - 2
    gp = F.pad(g, [0, 0] + [1, 1] * n)
    st = gp.stride()
    s = [x // 2 for x in g.shape[1:-1]]
    sizes = [g.shape[0], *s, *([4] * n), g.shape[-1]]
    strides = [st[0], *[2 * st[1 + d] for d in range(n)], *[st[1 + d] for d in range(n)], 1]
    return gp.as_strided(sizes, strides).reshape(g.shape[0] * torch.Size(s).numel(), -1)


class PhaseConvTranspose(torch.autograd.Function):
    """ConvTranspose{2,3}d(k=4, s=2, p=1) on channels-last (B, s.., Cin) -> (B, 2s.., Cout), exactly.

    Forward: the 2^n output phases as GEMMs over gathered taps (one :func:`linear` per phase with ``phase_t``,
    else one batched GEMM with ``phase``); backward: the input gradient as one GEMM over the output gradient's
    im2col (the stride-2 conv), weight gradients per phase (to ``phase``; ``phase_t`` gets none: it is the
    same tensor transposed).
    """

    @staticmethod
    def forward(ctx, x: Tensor, phase: Tensor, taps: Tensor, bias: Tensor,  # type: ignore[override]
                phase_t: Tensor | None = None) -> Tensor:
        taps_in = _phase_gather(x)
        if phase_t is not None and ONEDNN_LINEAR and x.device.type == "cpu" and x.dtype == torch.float32:
            y = torch.stack([linear(taps_in[i], phase_t[i], bias) for i in range(phase_t.shape[0])])
        else:
            y = torch.baddbmm(bias, taps_in, phase)
        ctx.save_for_backward(x, taps)
        return _interleave(y, x.shape)

    @staticmethod
    @once_differentiable
    def backward(ctx, g: Tensor):  # type: ignore[override]
        x, taps = ctx.saved_tensors
        g = g.contiguous()
        gx = gphase = gbias = None
        if ctx.needs_input_grad[0]:
            gx = linear(_im2col(g), taps).view(x.shape)
        if ctx.needs_input_grad[1]:
            gphase = torch.bmm(_phase_gather(x).transpose(1, 2), _deinterleave(g))
        if ctx.needs_input_grad[3]:
            gbias = g.reshape(-1, g.shape[-1]).sum(0)
        return gx, gphase, None, gbias, None


def _packed_weights(w: UpWeights, x: Tensor) -> tuple[Tensor, Tensor]:
    """oneDNN's blocked copies of ``w.weight`` for the transposed conv and for its input gradient (the stride-2 conv),
    made once per :class:`UpWeights` (the format chosen for batch 1 serves every batch size: measured equal at 64)."""
    if w.packed.value is None:
        n = x.ndim - 2
        ops = torch.ops.mkldnn
        with torch.inference_mode(False), torch.no_grad():
            spatial = list(x.shape[1:-1])
            fwd = ops._reorder_convolution_transpose_weight(w.weight.detach(), [1] * n, [0] * n, [2] * n, [1] * n, 1,
                                                            [1, x.shape[-1], *spatial])
            bwd = ops._reorder_convolution_weight(w.weight.detach(), [1] * n, [2] * n, [1] * n, 1,
                                                  [1, w.weight.shape[1], *[2 * s for s in spatial]])
        w.packed.value = (fwd, bwd)
    return w.packed.value


class PackedConvTranspose(torch.autograd.Function):
    """ConvTranspose{2,3}d(k=4, s=2, p=1) of channels-last x (B, s.., Cin) -> contiguous (B, 2s.., Cout) with oneDNN's
    pre-blocked weights (:func:`_packed_weights`): forward ``mkldnn._convolution_transpose_pointwise``, input gradient
    the stride-2 conv ``mkldnn._convolution_pointwise``. ATen's ``conv_transpose`` re-blocks the weight on every call:
    batch 1, 1 thread, forward / input gradient, enc_3 0.88 / 0.94 -> 0.51 / 0.41 ms, enc_2 0.38 / 0.42 -> 0.25 / 0.20
    (the phase GEMM it replaces there: enc_3 0.70 forward). No weight gradient: used only for weights without one.
    """

    @staticmethod
    def forward(ctx, x: Tensor, bias: Tensor, fwd: Tensor, bwd: Tensor) -> Tensor:  # type: ignore[override]
        n = x.ndim - 2
        y = torch.ops.mkldnn._convolution_transpose_pointwise(x.movedim(-1, 1), fwd, bias, [1] * n, [0] * n, [2] * n,
                                                              [1] * n, 1, "none", [], "")
        ctx.bwd = bwd
        return y.movedim(1, -1).contiguous()

    @staticmethod
    @once_differentiable
    def backward(ctx, g: Tensor):  # type: ignore[override]
        n = g.ndim - 2
        gx = gbias = None
        if ctx.needs_input_grad[0]:
            gx = torch.ops.mkldnn._convolution_pointwise(g.contiguous().movedim(-1, 1), ctx.bwd, None, [1] * n, [2] * n,
                                                         [1] * n, 1, "none", [], "").movedim(1, -1).contiguous()
        if ctx.needs_input_grad[1]:
            gbias = g.reshape(-1, g.shape[-1]).sum(0)
        return gx, gbias, None, None


def conv_transpose_up(x: Tensor, w: UpWeights) -> Tensor:
    """Stride-2 4x4 transposed conv of channels-last (B, s.., Cin) -> contiguous (B, 2s.., Cout)."""
    n = x.ndim - 2
    if (ONEDNN_LINEAR and x.device.type == "cpu" and x.dtype == torch.float32 and w.weight.dtype == torch.float32
            and not (torch.is_grad_enabled() and w.weight.requires_grad)):
        return PackedConvTranspose.apply(x.contiguous(), w.bias, *_packed_weights(w, x))
    if x.shape[:-1].numel() * 2 ** n <= PHASE_MAX_OUTPUTS:
        return PhaseConvTranspose.apply(x, w.phase, w.taps, w.bias, w.phase_t)
    conv = F.conv_transpose2d if n == 2 else F.conv_transpose3d
    out = conv(x.movedim(-1, 1), w.weight, w.bias, 2, 1)  # oneDNN: channels-last in, channels-last out
    return out.movedim(1, -1).contiguous()


class AdaINLeaky(torch.autograd.Function):
    """``leaky_relu(networks.adain(h, style), slope)`` for channels-last h (B, N, C), style (B, 2C) = [mean | std].

    Per (b, c) over the N positions, unbiased variance. On the CPU the statistics come from the sum and the
    sum of squares (``(x * x).sum(1)``: 2.5-10x faster here than ``linalg.vector_norm`` over the position axis,
    e.g. 1.4 vs 3.0 ms at (64, 1024, 64)); where the mean is large against the spread (mean^2 > ``RECENTRE`` *
    var, so that sum(x^2) - N mean^2 would lose digits), and on other devices, from centred values.
    """

    RECENTRE = 1e3

    @staticmethod
    def forward(ctx, x: Tensor, style: Tensor, slope: float, eps: float) -> Tensor:  # type: ignore[override]
        n, c = x.shape[1], x.shape[2]
        mean = x.sum(1) / n
        var = None
        if x.device.type == "cpu":  # elsewhere the check below would be a device sync per layer
            var = ((x * x).sum(1) - n * mean * mean).clamp_min_(0.0) / (n - 1)
            if bool((mean * mean > AdaINLeaky.RECENTRE * var).any()):
                var = None
        if var is None:
            d = x - mean.unsqueeze(1)
            var = (d * d).sum(1) / (n - 1)
        inv = (var + eps).rsqrt_()  # (B, C)
        s_std = style[:, c:]
        a = s_std * inv
        y = torch.addcmul(torch.addcmul(style[:, :c], mean, a, value=-1.0).unsqueeze(1), x, a.unsqueeze(1))
        F.leaky_relu_(y, slope)
        ctx.save_for_backward(x, y, mean, inv, s_std)
        ctx.slope = slope
        return y

    @staticmethod
    @once_differentiable
    def backward(ctx, g: Tensor):  # type: ignore[override]
        x, y, mean, inv, s_std = ctx.saved_tensors
        n = x.shape[1]
        dy = torch.ops.aten.leaky_relu_backward(g, y, ctx.slope, True)  # y > 0 exactly where the input was
        sum_dy = dy.sum(1)
        sum_dy_xhat = ((dy * x).sum(1) - mean * sum_dy) * inv  # sum dy * (x - mean) * inv
        k = s_std * inv
        c1 = -k * inv * sum_dy_xhat / (n - 1)
        c0 = -k * sum_dy / n - c1 * mean
        gx = torch.addcmul(torch.addcmul(c0.unsqueeze(1), x, c1.unsqueeze(1)), dy, k.unsqueeze(1))
        return gx, torch.cat([sum_dy, sum_dy_xhat], 1), None, None


_CORNERS = ((0, 0, 0), (0, 0, 1), (0, 1, 0), (0, 1, 1), (1, 0, 0), (1, 0, 1), (1, 1, 0), (1, 1, 1))  # (dz, dy, dx)


def _axes(points: Tensor, sizes: tuple[int, int, int]) -> tuple[Tensor, Tensor, Tensor]:
    """The three axes of ``grid_sample(bilinear, border, align_corners=True)`` at once: normalised points (..., 3)
    (x=w, y=h, z=d), ``sizes`` (w, h, d) -> (lower index (..., 3) long, fraction (..., 3), gradient mask (..., 3)).

    Same arithmetic as ATen's CPU kernel (unnormalise ``((x + 1) / 2) * (size - 1)``, clip to [0, size - 1]),
    so floor() picks the same cell; the lower index is at most size - 2 (a point on the last plane is the
    upper corner's with fraction 1). The mask is ATen's ``clip_coordinates_set_grad``: the coordinate's
    gradient is 0 on and beyond the border planes (0 < u < size - 1 passes it).
    """
    top, last = _consts(sizes, points.dtype, points.device)[:2]
    u = ((points + 1) / 2) * top
    inside = (u > 0) & (u < top)
    c = torch.clamp(u, torch.zeros_like(top), top)
    lo = torch.minimum(c.floor(), last)
    return lo.long(), c - lo, inside


_SIGN = (-1.0, 1.0)  # d(1 - t)/dt, dt/dt
_CONSTS: dict[tuple, tuple[Tensor, ...]] = {}


def _consts(sizes: tuple[int, int, int], dtype: torch.dtype, device: torch.device) -> tuple[Tensor, ...]:
    """Per (sizes, dtype, device): (size - 1, size - 2, (size - 1) / 2) as (3,) float tensors, the corner offsets (8,)
    and index strides (3,) (long), the corner-weight derivative signs (2,). Kept: the same few every call."""
    key = (sizes, dtype, device)
    if key not in _CONSTS:
        w, h, d = sizes
        with torch.inference_mode(False), torch.no_grad():
            _CONSTS[key] = (torch.tensor([w - 1, h - 1, d - 1], dtype=dtype, device=device),
                            torch.tensor([w - 2, h - 2, d - 2], dtype=dtype, device=device),
                            torch.tensor([(n - 1) / 2 for n in sizes], dtype=dtype, device=device),
                            torch.tensor([dz * h * w + dy * w + dx for dz, dy, dx in _CORNERS], device=device),
                            torch.tensor([1, w, h * w], device=device),
                            torch.tensor(_SIGN, dtype=dtype, device=device))
    return _CONSTS[key]


class Trilinear(torch.autograd.Function):
    """``F.grid_sample(volume, points, "bilinear", "border", align_corners=True)`` for a channels-last volume.

    volume (B, D, H, W, C) contiguous, points (B, P, 3) normalised (x=w, y=h, z=d) -> (B, P, C) contiguous.
    Forward: each output row is ONE weighted sum of its 8 corner rows (``F.embedding_bag`` over contiguous
    C-vectors; ATen's 3D CPU kernel walks strided channels point by point: 0.45 -> 0.26 ms/img at batch 64).
    Backward (replacing ATen's scalar ``grid_sampler_3d_backward``, 0.67-0.77 ms/img at batch 1-128, by
    0.26-0.43): the volume gradient is the transposed interpolation, one sparse (COO, 8 entries per point)
    x dense product; the points' gradient needs each corner row's dot product with the output gradient
    (``_embedding_bag_per_sample_weights_backward``: 8 dots per point in one kernel), combined with the
    derivatives of the corner weights, the unnormalisation's (size - 1) / 2 and ATen's border rule
    (:func:`_axes`, the three axes in one set of kernels). Tests compare both gradients with ATen's, border and
    voxel planes included.
    """

    @staticmethod
    def forward(ctx, volume: Tensor, points: Tensor) -> Tensor:  # type: ignore[override]
        out, index, weight, a, inside = trilinear_forward(volume, points)
        ctx.save_for_backward(volume, index, weight, a, inside)
        return out

    @staticmethod
    @once_differentiable
    def backward(ctx, g: Tensor):  # type: ignore[override]
        volume, index, weight, a, inside = ctx.saved_tensors
        return trilinear_backward(g, volume, index, weight, a, inside, ctx.needs_input_grad[0], ctx.needs_input_grad[1])


def trilinear_corners(volume: Tensor, points: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """:class:`Trilinear`'s corner rows and weights: (index (B*P, 8) long into ``volume.reshape(-1, C)``, weight
    (B*P, 8), per-axis weights a (B*P, 3, 2) = (1 - t, t) for (x, y, z), gradient mask (B*P, 3))."""
    b, d, h, w, c = volume.shape
    consts = _consts((w, h, d), points.dtype, points.device)
    off, strides = consts[3], consts[4]
    lo, t, inside = _axes(points, (w, h, d))  # (B, P, 3) each
    base = (lo * strides).sum(-1) + torch.arange(0, b * d * h * w, d * h * w, device=volume.device).view(b, 1)
    a = torch.stack([1 - t, t], -1).view(-1, 3, 2)  # (B*P, axis (x, y, z), (1 - t, t))
    ax, ay, az = a[:, 0].view(-1, 1, 1, 2), a[:, 1].view(-1, 1, 2, 1), a[:, 2].view(-1, 2, 1, 1)
    weight = (az * ay * ax).view(-1, 8)  # corner order of _CORNERS
    index = base.view(-1, 1) + off  # (B*P, 8)
    return index, weight, a, inside.reshape(-1, 3)


def trilinear_forward(volume: Tensor, points: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
    """:class:`Trilinear`'s forward without autograd: (out (B, P, C), then :func:`trilinear_corners`'s four)."""
    b, p, c = points.shape[0], points.shape[1], volume.shape[-1]
    index, weight, a, inside = trilinear_corners(volume, points)
    out = F.embedding_bag(index, volume.reshape(-1, c), per_sample_weights=weight, mode="sum")
    return out.view(b, p, c), index, weight, a, inside


def trilinear_backward(g: Tensor, volume: Tensor, index: Tensor, weight: Tensor, a: Tensor, inside: Tensor,
                       need_volume: bool = True, need_points: bool = True) -> tuple[Tensor | None, Tensor | None]:
    """:class:`Trilinear`'s backward without autograd: (volume gradient or None, points gradient or None)."""
    b, p, c = g.shape
    n = b * p
    gf = g.reshape(n, c)
    gvol = gpts = None
    d, h, w = volume.shape[1:4]
    bags = torch.arange(n, device=g.device).repeat_interleave(8)
    if need_volume:
        scatter = torch.sparse_coo_tensor(torch.stack([index.view(-1), bags]), weight.view(-1),
                                          (volume[..., 0].numel(), n), check_invariants=False)
        gvol = torch.sparse.mm(scatter, gf).view(volume.shape)
    if need_points:
        offsets = torch.arange(0, 8 * n, 8, device=g.device)
        dots = torch.ops.aten._embedding_bag_per_sample_weights_backward(
            gf, volume.reshape(-1, c), index.view(-1), offsets, bags, 0, -1).view(n, 8, 1)  # mode sum
        consts = _consts((w, h, d), g.dtype, g.device)
        scale, sign = consts[2], consts[5]
        ax, ay, az = a[:, 0].view(-1, 1, 1, 2), a[:, 1].view(-1, 1, 2, 1), a[:, 2].view(-1, 2, 1, 1)
        dw = torch.stack([(az * ay * sign.view(1, 1, 1, 2)).view(n, 8), (az * sign.view(1, 1, 2, 1) * ax).view(n, 8),
                          (sign.view(1, 2, 1, 1) * ay * ax).view(n, 8)], 1)  # d weight / d (tx, ty, tz)
        gpts = (torch.bmm(dw, dots).view(n, 3) * scale * inside).view(b, p, 3)
    return gvol, gpts


class LastConv(torch.autograd.Function):
    """The final 3x3 transposed conv (stride 1, pad 1, no bias) of channels-last h (B, H, W, C) -> (B, K, H, W).

    ``cols_weight`` (C, K*9) is the layer's (C, K, 3, 3) kernel, columns (k, ky, kx). Forward as it is defined:
    every pixel's K*9 kernel contributions by one GEMM, summed into place by col2im (``F.fold``); oneDNN's
    K=3-output-channel transposed conv is slower here. Backward: the input gradient is the plain 3x3
    convolution of the output gradient with the same kernel, oneDNN's small-input-channel conv straight to
    channels-last (0.18 -> 0.03 ms/img at batch 64 against the GEMM's and fold's own backward); the kernel's
    gradient, when asked, by im2col of the output gradient.
    """

    @staticmethod
    def forward(ctx, h: Tensor, cols_weight: Tensor, cols_weight_t: Tensor | None = None) -> Tensor:  # type: ignore[override]
        b, hh, ww, c = h.shape
        if cols_weight_t is not None:  # (K*9, C): oneDNN's GEMM (see linear); no gradient of its own
            cols = linear(h.reshape(b * hh * ww, c), cols_weight_t).view(b, hh * ww, -1).transpose(1, 2)
        else:
            cols = torch.matmul(h.reshape(b, hh * ww, c), cols_weight).transpose(1, 2)  # (B, K*9, H*W)
        ctx.save_for_backward(h, cols_weight)
        return F.fold(cols, (hh, ww), 3, padding=1)

    @staticmethod
    @once_differentiable
    def backward(ctx, g: Tensor):  # type: ignore[override]
        h, cols_weight = ctx.saved_tensors
        c, k = h.shape[-1], cols_weight.shape[1] // 9
        gh = gcols = None
        if ctx.needs_input_grad[0]:
            gh = last_conv_input_grad(g, cols_weight)
        if ctx.needs_input_grad[1]:
            gcols = h.reshape(-1, c).t() @ F.unfold(g, 3, padding=1).transpose(1, 2).reshape(-1, k * 9)
        return gh, gcols, None


def last_conv_input_grad(g: Tensor, cols_weight: Tensor) -> Tensor:
    """:class:`LastConv`'s input gradient: output gradient (B, K, H, W) -> (B, H, W, C) (a channels-last view)."""
    c, k = cols_weight.shape[0], cols_weight.shape[1] // 9
    g_cl = g.contiguous(memory_format=torch.channels_last)
    if ONEDNN_LINEAR and g.device.type == "cpu" and g.dtype == torch.float32:  # F.conv2d takes ATen's slow conv at batch 1
        gh = torch.ops.mkldnn._convolution_pointwise(g_cl, cols_weight.view(c, k, 3, 3), None, [1, 1], [1, 1], [1, 1],
                                                     1, "none", [], "")
    else:
        gh = F.conv2d(g_cl, cols_weight.view(c, k, 3, 3), None, 1, 1)
    return gh.permute(0, 2, 3, 1)


class ProjLeaky(torch.autograd.Function):
    """``leaky_relu(x @ weight + bias, slope)`` for x (M, K), weight (K, N), with ``weight_t`` = weight.T contiguous
    (N, K): forward and input gradient by :func:`linear` (oneDNN on the CPU), the LeakyReLU the forward GEMM's post-op.

    Gradients reach x, ``weight`` (as dy.T x, transposed) and bias; ``weight_t`` gets none (the same tensor).
    """

    @staticmethod
    def forward(ctx, x: Tensor, weight: Tensor, weight_t: Tensor, bias: Tensor, slope: float) -> Tensor:  # type: ignore[override]
        y = linear(x, weight_t, bias, slope)
        ctx.save_for_backward(x, weight, y)
        ctx.slope = slope
        return y

    @staticmethod
    @once_differentiable
    def backward(ctx, g: Tensor):  # type: ignore[override]
        x, weight, y = ctx.saved_tensors
        dy = torch.ops.aten.leaky_relu_backward(g, y, ctx.slope, True)  # y > 0 exactly where the input was
        gx = linear(dy, weight) if ctx.needs_input_grad[0] else None
        gw = (dy.t() @ x).t() if ctx.needs_input_grad[1] else None
        gb = dy.sum(0) if ctx.needs_input_grad[3] else None
        return gx, gw, None, gb, None


def adain_leaky(h: Tensor, style: Tensor, slope: float = 0.2, eps: float = 1e-5) -> Tensor:
    """AdaIN + LeakyReLU of channels-last (B, spatial..., C) ``h``; same shape out."""
    b, c = h.shape[0], h.shape[-1]
    return AdaINLeaky.apply(h.reshape(b, -1, c), style, slope, eps).view(h.shape)


@dataclass(frozen=True)
class FastWeights:
    """Tensors derived from a ``VoxelGeneratorNet``'s weights for the fast forward.

    Convention: ``style_weight`` (sum 2C_i, D) / ``style_bias`` stack the style MLPs mlp0, mlp1, ... in
    order, ``style_sizes`` their widths 2C_i; ``code`` is the learned constant normalised per channel
    (unbiased std, eps 1e-5), channels-last (1, v, v, v, C0); ``up3d`` / ``up2d`` the transposed convs
    enc_1, enc_2 / enc_3, ... (:class:`UpWeights`); ``proj_weight`` (V*C, K) is the 1x1 projection with
    input rows in (d, c) order (the network's merge channel c * V + d, reordered); ``grid`` (3, V^3) the
    identity points (x=w, y=h, z=d) in (h, w, d) order, so the resampled rows of one pixel (h, w) are its
    (d, c) merge vector; ``last_weight`` the final transposed 3x3 conv's kernel (C, 3 * 9), columns (o, ky, kx);
    ``proj_weight_t`` / ``last_weight_t`` the same two transposed, contiguous (the :func:`linear` layout).
    """

    style_weight: Tensor
    style_bias: Tensor
    style_sizes: tuple[int, ...]
    code: Tensor
    up3d: tuple[UpWeights, ...]
    up2d: tuple[UpWeights, ...]
    proj_weight: Tensor
    grid: Tensor
    last_weight: Tensor
    proj_weight_t: Tensor
    last_weight_t: Tensor


def fast_weights(net: VoxelGeneratorNet) -> FastWeights:
    """Derive :class:`FastWeights` from ``net`` (differentiable: gradients reach the weights)."""
    n_style = 3 + net.n_up2d
    fcs = [getattr(net, f"mlp{i}").fc for i in range(n_style)]
    code = net.shape_code
    c0 = code.shape[1]
    flat = code.reshape(c0, -1)
    normed = (code - flat.mean(-1).view(1, c0, 1, 1, 1)) / (flat.var(-1, unbiased=True) + 1e-5).sqrt().view(1, c0, 1, 1, 1)
    proj = net.proj[0]
    v, k = net.config.volume_size, proj.out_channels
    c = proj.in_channels // v
    last = getattr(net, f"enc_{3 + net.n_up2d}")[0]
    ups = [net.enc_1[0], net.enc_2[0]] + [getattr(net, f"enc_{3 + i}")[0] for i in range(net.n_up2d)]
    up = [up_weights(m.weight, m.bias) for m in ups]
    return FastWeights(
        style_weight=torch.cat([fc.weight for fc in fcs]), style_bias=torch.cat([fc.bias for fc in fcs]),
        style_sizes=tuple(fc.out_features for fc in fcs), code=normed.permute(0, 2, 3, 4, 1).contiguous(),
        up3d=tuple(up[:2]), up2d=tuple(up[2:]),
        # ConvTranspose2d 1x1 weight (C*V, K, 1, 1), rows c * V + d -> rows d * C + c
        proj_weight=proj.weight.view(c, v, k).transpose(0, 1).reshape(v * c, k),
        grid=net.grid.view(3, v, v, v).permute(0, 2, 3, 1).reshape(3, -1),  # (d, h, w) -> (h, w, d) order
        last_weight=last.weight.reshape(last.weight.shape[0], -1),  # ConvTranspose2d (C, 3, 3, 3) -> (C, 27)
        proj_weight_t=proj.weight.view(c, v, k).permute(2, 1, 0).reshape(k, v * c).contiguous(),
        last_weight_t=last.weight.reshape(last.weight.shape[0], -1).t().contiguous(),
    )


def rotation_matrix(angle_deg: Tensor) -> Tensor:
    """``networks.euler2mat(deg2rad(angle_deg))`` = Rz(z) Ry(y) Rx(x), (B, 3) degrees -> (B, 3, 3), in closed form."""
    cx, cy, cz = torch.deg2rad(angle_deg).cos().unbind(1)
    sx, sy, sz = torch.deg2rad(angle_deg).sin().unbind(1)
    sysx, sycx = sy * sx, sy * cx
    return torch.stack([cz * cy, cz * sysx - sz * cx, cz * sycx + sz * sx,
                        sz * cy, sz * sysx + cz * cx, sz * sycx - cz * sx,
                        -sy, cy * sx, cy * cx], 1).view(-1, 3, 3)


def styles(w: FastWeights, z: Tensor) -> list[Tensor]:
    """Every style MLP's output [mean | std] for z, mlp0 first."""
    return list(F.relu_(torch.addmm(w.style_bias, z, w.style_weight.t())).split(w.style_sizes, dim=1))


def fast_volume(net: VoxelGeneratorNet, w: FastWeights, z: Tensor, style: list[Tensor] | None = None) -> Tensor:
    """The un-rotated feature volume of z, (B, V, V, V, C) channels-last (axes d, h, w, c)."""
    s = style if style is not None else styles(w, z)
    c0 = w.code.shape[-1]
    shape = (z.shape[0], 1, 1, 1, c0)
    h = F.leaky_relu_(torch.addcmul(s[0][:, :c0].reshape(shape), w.code, s[0][:, c0:].reshape(shape)), 0.2)
    for i, up in enumerate(w.up3d):
        h = adain_leaky(conv_transpose_up(h, up), s[1 + i])
    return h


def fast_decode(net: VoxelGeneratorNet, w: FastWeights, volume: Tensor, z: Tensor, angle_deg: Tensor,
                style: list[Tensor] | None = None) -> Tensor:
    """Rotation, channel-depth merge, projection and 2D decoder of a :func:`fast_volume` -> (B, 3, S, S)."""
    s = style if style is not None else styles(w, z)
    b, d, hh, ww, c = volume.shape
    rotation = rotation_matrix(angle_deg.to(volume.dtype))
    pts = (rotation @ w.grid.to(volume.dtype).unsqueeze(0)).transpose(1, 2)  # (B, H*W*D, 3), rows (h, w, d)
    rot = Trilinear.apply(volume, pts)  # (B, H*W*D, C): row (h, w) holds the pixel's (d, c) merge vector
    proj = net.proj[0]
    # channel-depth merge + 1x1 projection as one GEMM, straight to channels-last (B*H*W, K)
    h = ProjLeaky.apply(rot.reshape(b * hh * ww, d * c), w.proj_weight, w.proj_weight_t, proj.bias, 0.2)
    h = h.view(b, hh, ww, proj.out_channels)
    for i, up in enumerate(w.up2d):
        h = adain_leaky(conv_transpose_up(h, up), s[3 + i])
    last = getattr(net, f"enc_{3 + net.n_up2d}")[0]
    out = LastConv.apply(h, w.last_weight, w.last_weight_t)
    return torch.tanh_(out.add_(last.bias.view(1, -1, 1, 1)))


def fast_forward(net: VoxelGeneratorNet, z: Tensor, angle_deg: Tensor, w: FastWeights | None = None) -> Tensor:
    """``net(z, angle_deg)`` via the fast path."""
    w = w if w is not None else fast_weights(net)
    s = styles(w, z)
    return fast_decode(net, w, fast_volume(net, w, z, s), z, angle_deg, s)
