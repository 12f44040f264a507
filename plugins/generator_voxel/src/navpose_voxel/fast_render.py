"""A faster forward of :class:`navpose_voxel.networks.VoxelGeneratorNet`, same function, same weights.

The reference forward (``VoxelGeneratorNet.forward``) stays the definition; this module computes the same
image with fewer and cheaper kernels on CPU (measured in ``benchmarks/render_speed.py``):

* AdaIN + LeakyReLU as two allocation-free reductions (sum, sum of squares, in float64 when the
  statistics are small) and one ``addcmul`` + in-place LeakyReLU (``aten::var`` is ~50x slower than a
  sum on this CPU, and each temporary of a (64, 64, 32, 32) batch costs a page-faulted allocation);
* the AdaIN of the learned constant is normalised once per call on one copy, not per sample;
* the rotation resampling as eight row gathers of a channels-last volume with trilinear weights
  (``F.grid_sample`` 3D on CPU is scalar code), written directly in (h, w, d, c) order so that the
  channel-depth merge and the 1x1 projection become ONE matrix product;
* the 2D decoder in channels-last memory format (oneDNN's fast path), the final 3x3 transposed conv
  as the equivalent ordinary conv.

Convention: identical inputs and outputs to ``VoxelGeneratorNet.forward`` (``networks`` module
docstring): z (B, D), angle_deg (B, 3) -> (B, 3, S, S) in [-1, 1]. The volume of a z is
(B, V, V, V, C) channels-last, axes (d, h, w, c). The resampling reproduces ``F.grid_sample``'s
bilinear / border / ``align_corners=True`` semantics including its gradient (zero gradient for a
coordinate on or beyond the border). Derived weights are recomputed from the live parameters on
every call (no stale copy after a load or a device move; gradients reach the weights too).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from navpose_voxel.networks import VoxelGeneratorNet, euler2mat


def adain_leaky(h: Tensor, style: Tensor, slope: float = 0.2, eps: float = 1e-5) -> Tensor:
    """``leaky_relu(adain(h, style), slope)`` (``networks.adain``: unbiased std) for contiguous (B, C, ...) ``h``.

    With gradients: ``F.batch_norm`` over a (1, B*C, ...) view in training mode is AdaIN with the
    biased variance; ``(x - m) / sqrt(var_u + eps) = sqrt((n-1)/n) (x - m) / sqrt(var_b + eps (n-1)/n)``,
    so the style std times sqrt((n-1)/n) is its weight and eps (n-1)/n its eps (one fused kernel each way).
    Without: two allocation-free reductions (mean, |h|^2) and one ``addcmul``.
    """
    b, c = h.shape[:2]
    n = h[0, 0].numel()
    if torch.is_grad_enabled() and (h.requires_grad or style.requires_grad):
        weight = (style[:, c:] * ((n - 1) / n) ** 0.5).reshape(-1)
        out = F.batch_norm(h.reshape(1, b * c, -1), None, None, weight, style[:, :c].reshape(-1), True, 0.0,
                           eps * (n - 1) / n).view(h.shape)
    else:
        dims = tuple(range(2, h.ndim))
        mean = h.mean(dims)
        var = ((torch.linalg.vector_norm(h, 2, dims).square() - n * mean.square()) / (n - 1)).clamp_min(0.0)
        scale = style[:, c:] / (var + eps).sqrt()
        shape = (b, c) + (1,) * len(dims)
        out = h.mul_(scale.view(shape)).add_((style[:, :c] - mean * scale).view(shape))  # h is a fresh conv output
    return F.leaky_relu_(out, slope)  # neither op saves its output for backward: in place is autograd-safe


def _style(net: VoxelGeneratorNet, k: int, z: Tensor) -> Tensor:
    return getattr(net, f"mlp{k}")(z)


def fast_volume(net: VoxelGeneratorNet, z: Tensor) -> Tensor:
    """The un-rotated feature volume of z, (B, V, V, V, C) channels-last (axes d, h, w, c)."""
    code = net.shape_code  # (1, C0, v, v, v): normalise ONE copy (every sample's statistics are the same)
    s0 = _style(net, 0, z)
    c0 = code.shape[1]
    flat = code.reshape(1, c0, -1)
    mean = flat.mean(-1)
    std = (flat.var(-1, unbiased=True) + 1e-5).sqrt()
    normed = ((code - mean.view(1, c0, 1, 1, 1)) / std.view(1, c0, 1, 1, 1))
    shape = (z.shape[0], c0, 1, 1, 1)
    h = F.leaky_relu(normed * s0[:, c0:].reshape(shape) + s0[:, :c0].reshape(shape), 0.2)
    h = adain_leaky(net.enc_1(h), _style(net, 1, z))
    h = adain_leaky(net.enc_2(h), _style(net, 2, z))
    return h.permute(0, 2, 3, 4, 1).contiguous()


def _source_index(coord: Tensor, size: int) -> Tensor:
    """Normalised coordinate -> voxel index in [0, size-1], border-clipped with grid_sample's gradient rule."""
    ix = ((coord + 1) / 2) * (size - 1)
    inside = (ix > 0) & (ix < size - 1)  # grid_sample: a coordinate ON the border has zero gradient
    return torch.where(inside, ix, ix.detach().clamp(0, size - 1))


def rotate_to_rows(volume: Tensor, rotation: Tensor, grid_hwd: Tensor) -> Tensor:
    """Trilinear resampling of ``volume`` (B, D, H, W, C) at ``rotation @ grid_hwd`` -> (B, P, C), P in (h, w, d) order.

    ``grid_hwd`` (3, P) holds the identity points (x=w, y=h, z=d) in [-1, 1] in (h, w, d) order; the
    semantics are ``F.grid_sample(volume_ncdhw, points, 'bilinear', 'border', align_corners=True)``.
    """
    b, d, h, w, c = volume.shape
    pts = rotation @ grid_hwd.unsqueeze(0)  # (B, 3, P)
    ix, iy, iz = _source_index(pts[:, 0], w), _source_index(pts[:, 1], h), _source_index(pts[:, 2], d)
    x0, y0, z0 = ix.detach().floor(), iy.detach().floor(), iz.detach().floor()
    fx, fy, fz = ix - x0, iy - y0, iz - z0
    x0, y0, z0 = x0.long(), y0.long(), z0.long()
    x1, y1, z1 = (x0 + 1).clamp_max(w - 1), (y0 + 1).clamp_max(h - 1), (z0 + 1).clamp_max(d - 1)
    base = torch.arange(b, device=volume.device).view(b, 1) * (d * h * w)
    rows = volume.reshape(b * d * h * w, c)
    gx, gy, gz = 1 - fx, 1 - fy, 1 - fz
    out: Tensor | None = None
    for zi, wz in ((z0, gz), (z1, fz)):
        for yi, wy in ((y0, gy), (y1, fy)):
            wzy = wz * wy
            row_base = base + (zi * h + yi) * w
            for xi, wx in ((x0, gx), (x1, fx)):
                weight = (wzy * wx).reshape(-1, 1)
                vals = rows.index_select(0, (row_base + xi).reshape(-1))
                out = vals * weight if out is None else torch.addcmul(out, vals, weight)
    assert out is not None
    return out.view(b, -1, c)


def hwd_grid(net: VoxelGeneratorNet) -> Tensor:
    """The network's identity grid (3, D*H*W in (d, h, w) order) reordered to (h, w, d)."""
    v = net.config.volume_size
    return net.grid.view(3, v, v, v).permute(0, 2, 3, 1).reshape(3, -1)


ROTATION = 'gather'
LAST = 'conv2d'


def fast_decode(net: VoxelGeneratorNet, volume: Tensor, z: Tensor, angle_deg: Tensor) -> Tensor:
    """Rotation, channel-depth merge, projection and 2D decoder of a :func:`fast_volume` -> (B, 3, S, S)."""
    b, d, hh, ww, c = volume.shape
    rotation = euler2mat(torch.deg2rad(angle_deg)).to(volume.dtype)
    if ROTATION == "grid_sample":
        pts = (rotation @ hwd_grid(net).to(volume.dtype).unsqueeze(0)).view(b, 3, hh, ww, d).permute(0, 2, 3, 4, 1)
        rows = F.grid_sample(volume.permute(0, 4, 1, 2, 3), pts, mode="bilinear", padding_mode="border",
                             align_corners=True).permute(0, 2, 3, 4, 1).reshape(b, -1, c)
    else:
        rows = rotate_to_rows(volume, rotation, hwd_grid(net).to(volume.dtype))  # (B, H*W*D, C)
    proj = net.proj[0]
    k = proj.out_channels
    # ConvTranspose2d 1x1 weight (C*D, K, 1, 1), input channel c * D + d -> (D*C, K) matching the rows' (d, c)
    weight = proj.weight.view(c, d, k).transpose(0, 1).reshape(d * c, k)
    # (B, K, H*W) = W^T (K, D*C) @ rows^T (B, D*C, H*W): NCHW straight out of one batched product
    h = torch.baddbmm(proj.bias.view(1, k, 1), weight.t().unsqueeze(0).expand(b, k, d * c),
                      rows.reshape(b, hh * ww, d * c).transpose(1, 2))
    h = F.leaky_relu_(h, 0.2).view(b, k, hh, ww)  # baddbmm saves its inputs, not its output
    for i in range(net.n_up2d):
        h = adain_leaky(getattr(net, f"enc_{3 + i}")(h), _style(net, 3 + i, z))
    last = getattr(net, f"enc_{3 + net.n_up2d}")[0]  # ConvTranspose2d(k3, s1, p1) == conv2d with the flipped kernel
    if LAST == "conv2d":
        out = F.conv2d(h, last.weight.transpose(0, 1).flip(2, 3), last.bias, padding=1)
    else:
        out = last(h)
    return torch.tanh(out).contiguous()


def fast_forward(net: VoxelGeneratorNet, z: Tensor, angle_deg: Tensor) -> Tensor:
    """``net(z, angle_deg)`` via the fast path."""
    return fast_decode(net, fast_volume(net, z), z, angle_deg)
