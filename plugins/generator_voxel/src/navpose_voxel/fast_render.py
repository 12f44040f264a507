"""A faster forward of :class:`navpose_voxel.networks.VoxelGeneratorNet`: same function, same weights.

The reference forward (``VoxelGeneratorNet.forward``) stays the definition; this module computes the same
image with fewer and cheaper kernels (measured in ``benchmarks/render_speed.py``):

* AdaIN + LeakyReLU as ONE ``F.batch_norm`` over a (1, B*C, ...) view plus an in-place LeakyReLU
  (``aten::var`` is ~50x slower than a sum on this CPU, and every temporary of a (64, 64, 32, 32) batch
  is a page-faulted allocation; the reference spends more time in AdaIN than in its convolutions);
* the five style MLPs as one matrix product, the learned constant normalised once (:class:`FastWeights`);
* the rotation resampling written directly in (h, w, d, c) order, so that the channel-depth merge and
  the 1x1 projection are ONE matrix product whose output is already the channels-last image;
* the 2D decoder in channels-last memory format (oneDNN's fast path) from ``CHANNELS_LAST_MIN_BATCH``
  on (at batch 1 the blocked-format reorders cost more than they save), the final 3x3 transposed conv as
  the equivalent ordinary conv.

Convention: inputs and outputs are those of ``VoxelGeneratorNet.forward`` (``networks`` module docstring):
z (B, D), angle_deg (B, 3) -> (B, 3, S, S) in [-1, 1]. The volume of a z is (B, V, V, V, C)
channels-last, axes (d, h, w, c). Gradients reach z, the angles and (when they require it) the weights.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor

from navpose_voxel.networks import VoxelGeneratorNet, euler2mat

CHANNELS_LAST_MIN_BATCH = 16


@dataclass(frozen=True)
class FastWeights:
    """Tensors derived from a ``VoxelGeneratorNet``'s weights for the fast forward.

    Convention: ``style_weight`` (sum 2C_i, D) / ``style_bias`` stack the style MLPs mlp0, mlp1, ... in
    order, ``style_sizes`` their widths 2C_i; ``code`` is the learned constant (1, C0, v, v, v) normalised
    per channel (unbiased std, eps 1e-5); ``proj_weight`` (V*C, K) is the 1x1 projection with input rows in
    (d, c) order; ``grid`` (3, V^3) the identity points in (h, w, d) order; ``last_weight`` the final
    transposed 3x3 conv as a conv2d kernel (3, C, 3, 3).
    """

    style_weight: Tensor
    style_bias: Tensor
    style_sizes: tuple[int, ...]
    code: Tensor
    proj_weight: Tensor
    grid: Tensor
    last_weight: Tensor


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
    return FastWeights(
        style_weight=torch.cat([fc.weight for fc in fcs]), style_bias=torch.cat([fc.bias for fc in fcs]),
        style_sizes=tuple(fc.out_features for fc in fcs), code=normed,
        # ConvTranspose2d 1x1 weight (C*V, K, 1, 1): input channel c * V + d -> row d * C + c
        proj_weight=proj.weight.view(c, v, k).transpose(0, 1).reshape(v * c, k),
        grid=net.grid.view(3, v, v, v).permute(0, 2, 3, 1).reshape(3, -1),
        # ConvTranspose2d(k3, s1, p1) == conv2d with the kernel flipped and in/out swapped
        last_weight=last.weight.transpose(0, 1).flip(2, 3),
    )


def adain_leaky(h: Tensor, style: Tensor, slope: float = 0.2, eps: float = 1e-5) -> Tensor:
    """``leaky_relu(networks.adain(h, style), slope)`` for (B, C, ...) ``h`` in one normalisation kernel.

    ``F.batch_norm`` in training mode over a (1, B*C, ...) view is AdaIN with the BIASED variance; with
    n values per channel ``(x - m) / sqrt(var_u + eps) = sqrt((n-1)/n) (x - m) / sqrt(var_b + eps (n-1)/n)``,
    so its weight is the style std times sqrt((n-1)/n) and its eps is eps (n-1)/n.
    """
    b, c = h.shape[:2]
    n = h[0, 0].numel()
    weight = (style[:, c:] * ((n - 1) / n) ** 0.5).reshape(-1)
    out = F.batch_norm(h.reshape(1, b * c, -1), None, None, weight, style[:, :c].reshape(-1), True, 0.0,
                       eps * (n - 1) / n)
    return F.leaky_relu_(out, slope).view(h.shape)  # batch_norm saves its input, not its output


def styles(w: FastWeights, z: Tensor) -> list[Tensor]:
    """Every style MLP's output [mean | std] for z, mlp0 first."""
    return list(F.relu_(torch.addmm(w.style_bias, z, w.style_weight.t())).split(w.style_sizes, dim=1))


def fast_volume(net: VoxelGeneratorNet, w: FastWeights, z: Tensor, style: list[Tensor] | None = None) -> Tensor:
    """The un-rotated feature volume of z, (B, V, V, V, C) channels-last (axes d, h, w, c)."""
    s = style if style is not None else styles(w, z)
    c0 = w.code.shape[1]
    shape = (z.shape[0], c0, 1, 1, 1)
    h = F.leaky_relu_(torch.addcmul(s[0][:, :c0].reshape(shape), w.code, s[0][:, c0:].reshape(shape)), 0.2)
    h = adain_leaky(net.enc_1(h), s[1])
    h = adain_leaky(net.enc_2(h), s[2])
    return h.permute(0, 2, 3, 4, 1).contiguous()


def fast_decode(net: VoxelGeneratorNet, w: FastWeights, volume: Tensor, z: Tensor, angle_deg: Tensor,
                style: list[Tensor] | None = None) -> Tensor:
    """Rotation, channel-depth merge, projection and 2D decoder of a :func:`fast_volume` -> (B, 3, S, S)."""
    s = style if style is not None else styles(w, z)
    b, d, hh, ww, c = volume.shape
    rotation = euler2mat(torch.deg2rad(angle_deg)).to(volume.dtype)
    # output points in (h, w, d) order: the resampled volume comes out as (B, C, H, W, D)
    pts = (rotation @ w.grid.to(volume.dtype).unsqueeze(0)).view(b, 3, hh, ww, d).permute(0, 2, 3, 4, 1)
    rot = F.grid_sample(volume.permute(0, 4, 1, 2, 3), pts, mode="bilinear", padding_mode="border",
                        align_corners=True)
    rows = rot.permute(0, 2, 3, 4, 1).reshape(b * hh * ww, d * c)  # rows (b, h, w), columns (d, c)
    proj = net.proj[0]
    k = proj.out_channels
    h = F.leaky_relu_(torch.addmm(proj.bias, rows, w.proj_weight), 0.2)  # addmm saves its inputs only
    h = h.view(b, hh, ww, k).permute(0, 3, 1, 2)  # (B, K, H, W) with channels-last strides
    channels_last = b >= CHANNELS_LAST_MIN_BATCH
    if not channels_last:
        h = h.contiguous()
    for i in range(net.n_up2d):
        conv = getattr(net, f"enc_{3 + i}")[0]
        if channels_last:
            h = h.contiguous(memory_format=torch.channels_last)
        h = adain_leaky(conv(h).contiguous(), s[3 + i])
    last = getattr(net, f"enc_{3 + net.n_up2d}")[0]
    return torch.tanh(F.conv2d(h, w.last_weight, last.bias, padding=1))


def fast_forward(net: VoxelGeneratorNet, z: Tensor, angle_deg: Tensor, w: FastWeights | None = None) -> Tensor:
    """``net(z, angle_deg)`` via the fast path."""
    w = w if w is not None else fast_weights(net)
    s = styles(w, z)
    return fast_decode(net, w, fast_volume(net, w, z, s), z, angle_deg, s)
