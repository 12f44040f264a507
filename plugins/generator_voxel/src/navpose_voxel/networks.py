"""Chen et al.'s (ECCV 2020) voxel generator and spectral-norm VAE encoder, with the original key names.

Convention (the original's inputs, ``docs/original_code.md`` §1.1/§1.3):

* ``angle_deg`` (B, 3) degrees, columns (x, y, z) = (elevation, azimuth, 0); the rotation is
  ``R = Rz(z) Ry(y) Rx(x)`` (``euler_seq='zyx'``) with right-handed elementary matrices.
* The volume (B, C, D, H, W) is resampled at ``R @ p`` for identity-grid points p = (x=w, y=h, z=d) in
  [-1, 1] (``torch.linspace``), bilinear, border padding, ``align_corners=True`` (inverse warping: the
  content turns by R^T).
* After rotation, channels and depth merge: channel index = c * D + d.
* Output: (B, 3, S, S) in [-1, 1] (tanh), in the colour order of the training data.
* Encoder: (B, 3, S, S) in [-1, 1] -> (B, 2 * latent_dim) = [mu | logvar], both in (-1, 1) (final tanh).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from navpose_voxel.config import VoxelConfig


def euler2mat(angle: Tensor) -> Tensor:
    """(B, 3) radians, columns (x, y, z) -> (B, 3, 3) ``Rz(z) @ Ry(y) @ Rx(x)``."""
    x, y, z = angle.unbind(1)
    zeros, ones = torch.zeros_like(x), torch.ones_like(x)
    cx, sx, cy, sy, cz, sz = x.cos(), x.sin(), y.cos(), y.sin(), z.cos(), z.sin()
    rx = torch.stack([ones, zeros, zeros, zeros, cx, -sx, zeros, sx, cx], 1).view(-1, 3, 3)
    ry = torch.stack([cy, zeros, sy, zeros, ones, zeros, -sy, zeros, cy], 1).view(-1, 3, 3)
    rz = torch.stack([cz, -sz, zeros, sz, cz, zeros, zeros, zeros, ones], 1).view(-1, 3, 3)
    return rz @ ry @ rx


def identity_grid(size: int) -> Tensor:
    """(3, size^3) points (x=w, y=h, z=d) of a size^3 volume in [-1, 1], ordered (d, h, w)."""
    lin = torch.linspace(-1.0, 1.0, size)
    d, h, w = torch.meshgrid(lin, lin, lin, indexing="ij")
    return torch.stack([w, h, d], 0).reshape(3, -1)


def rotate_volume(volume: Tensor, rotation: Tensor, grid: Tensor) -> Tensor:
    """Resample (B, C, D, H, W) at ``rotation @ grid`` (see the module's convention)."""
    b, _, d, h, w = volume.shape
    pts = (rotation @ grid.unsqueeze(0)).view(b, 3, d, h, w).permute(0, 2, 3, 4, 1)
    return F.grid_sample(volume, pts, mode="bilinear", padding_mode="border", align_corners=True)


def adain(content: Tensor, style: Tensor, eps: float = 1e-5) -> Tensor:
    """Adaptive instance norm: style (B, 2C) = [mean | std]; content std uses the unbiased variance."""
    b, c = content.shape[:2]
    flat = content.reshape(b, c, -1)
    mean = flat.mean(-1)
    std = (flat.var(-1, unbiased=True) + eps).sqrt()
    style_mean, style_std = style[:, :c], style[:, c:]
    shape = (b, c) + (1,) * (content.ndim - 2)
    return (content - mean.view(shape)) / std.view(shape) * style_std.view(shape) + style_mean.view(shape)


class LinearBlock(nn.Module):
    """Linear + ReLU (the AdaIN style MLP; key ``fc``)."""

    def __init__(self, in_dim: int, out_dim: int) -> None:
        super().__init__()
        self.fc = nn.Linear(in_dim, out_dim)

    def forward(self, x: Tensor) -> Tensor:
        return F.relu(self.fc(x))


class VoxelGeneratorNet(nn.Module):
    """Chen et al.'s ``Generator``: z (B, D), angle_deg (B, 3) -> centred image (B, 3, S, S) in [-1, 1].

    Keys match the original ``netG`` state dict (``shape_code``, ``enc_1.0`` ... ``mlp0.fc`` ...).
    """

    def __init__(self, config: VoxelConfig) -> None:
        super().__init__()
        self.config = config
        c0, (c1, c2) = config.const_channels, config.volume_channels
        v0 = config.volume_size // 4
        self.shape_code = nn.Parameter(0.02 * torch.randn(1, c0, v0, v0, v0))
        self.enc_1 = nn.Sequential(nn.ConvTranspose3d(c0, c1, 4, 2, 1))
        self.enc_2 = nn.Sequential(nn.ConvTranspose3d(c1, c2, 4, 2, 1))
        self.proj = nn.Sequential(nn.ConvTranspose2d(c2 * config.volume_size, config.proj_channels, 1),
                                  nn.LeakyReLU(0.2))
        style_channels = [c0, c1, c2, *config.decoder_channels]
        for i, c in enumerate(style_channels):
            self.add_module(f"mlp{i}", LinearBlock(config.latent_dim, 2 * c))
        prev = config.proj_channels
        self.n_up2d = len(config.decoder_channels)
        for i, c in enumerate(config.decoder_channels):
            self.add_module(f"enc_{3 + i}", nn.Sequential(nn.ConvTranspose2d(prev, c, 4, 2, 1)))
            prev = c
        self.add_module(f"enc_{3 + self.n_up2d}", nn.Sequential(nn.ConvTranspose2d(prev, 3, 3, 1, 1)))
        self.register_buffer("grid", identity_grid(config.volume_size), persistent=False)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        """The original ``init_net(normal, 0.02)``: conv/linear weights N(0, 0.02), biases 0."""
        for m in self.modules():
            if isinstance(m, (nn.Conv2d, nn.Conv3d, nn.ConvTranspose2d, nn.ConvTranspose3d, nn.Linear)):
                nn.init.normal_(m.weight, 0.0, 0.02)
                nn.init.zeros_(m.bias)
        # AdaIN std half of each style MLP starts at 1 so early outputs are not ~0
        for i in range(3 + self.n_up2d):
            fc = getattr(self, f"mlp{i}").fc
            with torch.no_grad():
                fc.bias[fc.out_features // 2:] = 1.0

    def _style(self, h: Tensor, k: int, z: Tensor) -> Tensor:
        return F.leaky_relu(adain(h, getattr(self, f"mlp{k}")(z)), 0.2)

    def volume(self, z: Tensor) -> Tensor:
        """The un-rotated feature volume (B, C, V, V, V) of z."""
        h = self.shape_code.expand(z.shape[0], -1, -1, -1, -1)
        h = self._style(h, 0, z)
        h = self._style(self.enc_1(h), 1, z)
        return self._style(self.enc_2(h), 2, z)

    def forward(self, z: Tensor, angle_deg: Tensor) -> Tensor:
        h = self.volume(z)
        rotation = euler2mat(torch.deg2rad(angle_deg)).to(h.dtype)
        h = rotate_volume(h, rotation, self.grid.to(h.dtype))
        b, c, d, hh, ww = h.shape
        h = self.proj(h.reshape(b, c * d, hh, ww))
        for i in range(self.n_up2d):
            h = self._style(getattr(self, f"enc_{3 + i}")(h), 3 + i, z)
        return torch.tanh(getattr(self, f"enc_{3 + self.n_up2d}")(h))


class VoxelEncoder(nn.Module):
    """Chen et al.'s spectral-norm ``Encoder``: image (B, 3, S, S) -> (B, 2D) = [mu | logvar].

    Spectral norm is torch's (``weight_orig``/``weight_u``/``weight_v``, one power iteration in
    training mode, none in eval mode: W = weight_orig / (u . (W_mat v)) with the STORED u, v).
    Block order: Conv(k3, s2, p1) -> LeakyReLU(0.2) -> InstanceNorm2d (not after the first conv).
    """

    def __init__(self, config: VoxelConfig) -> None:
        super().__init__()
        self.config = config
        sn = nn.utils.spectral_norm
        ch = [3, *config.encoder_channels]
        layers: list[nn.Module] = []
        for i in range(4):
            layers += [sn(nn.Conv2d(ch[i], ch[i + 1], 3, 2, 1)), nn.LeakyReLU(0.2)]
            if i > 0:
                layers.append(nn.InstanceNorm2d(ch[i + 1]))
        self.model = nn.Sequential(*layers)
        flat = ch[-1] * (config.image_size // 16) ** 2
        self.enc_out = nn.Sequential(sn(nn.Linear(flat, config.encoder_hidden)), nn.LeakyReLU(0.2),
                                     sn(nn.Linear(config.encoder_hidden, 2 * config.latent_dim)), nn.Tanh())
        for m in self.modules():
            if isinstance(m, (nn.Conv2d, nn.Linear)):
                nn.init.normal_(m.weight_orig, 0.0, 0.02)
                nn.init.zeros_(m.bias)

    def forward(self, image: Tensor) -> Tensor:
        h = self.model(image)
        return self.enc_out(h.flatten(1))
