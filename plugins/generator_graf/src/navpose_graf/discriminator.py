"""GRAF's patch discriminator (``graf/models/discriminator.py``): spectral-norm convs with instance norm.

Convention: input patches (B, 3, P, P) RGB in [-1, 1], P a power of two >= 8 (GRAF: 32); output one
logit per patch (B, 1). For P = 32 and ndf = 64 the layers and state-dict keys are GRAF's:
``main.{0,3,6,9}.weight_{orig,u,v}`` = SN-Conv(3->128, 4, 2, 1) + IN + LReLU(0.2), SN-Conv(128->256) + IN
+ LReLU, SN-Conv(256->512) + IN + LReLU, SN-Conv(512->1, 4, 1, 0); no biases.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn
from torch.nn.utils import spectral_norm

from navpose_core.errors import ConfigError, ImageError


class PatchDiscriminator(nn.Module):
    """GRAF's 32 x 32 discriminator, generalised to any power-of-two patch size (one stride-2 conv per halving to 4)."""

    def __init__(self, patch_size: int = 32, ndf: int = 64, hflip: bool = False) -> None:
        super().__init__()
        if patch_size < 8 or patch_size & (patch_size - 1):
            raise ConfigError(f"PatchDiscriminator.patch_size must be a power of two >= 8, got {patch_size}")
        self.patch_size = patch_size
        self.hflip = hflip
        n_down = int(math.log2(patch_size // 4))
        blocks: list[nn.Module] = []
        ch_in, ch = 3, ndf * 2 ** (4 - n_down)  # 32 -> ndf*2 as GRAF; deeper stacks end at ndf*8
        for _ in range(n_down):
            blocks += [spectral_norm(nn.Conv2d(ch_in, ch, 4, 2, 1, bias=False)), nn.InstanceNorm2d(ch),
                       nn.LeakyReLU(0.2, inplace=True)]
            ch_in, ch = ch, ch * 2
        blocks.append(spectral_norm(nn.Conv2d(ch_in, 1, 4, 1, 0, bias=False)))
        self.main = nn.Sequential(*blocks)

    def forward(self, patches: Tensor) -> Tensor:
        if patches.ndim != 4 or patches.shape[1:] != (3, self.patch_size, self.patch_size):
            raise ImageError(f"the discriminator expects patches (B, 3, {self.patch_size}, {self.patch_size}), "
                             f"got {tuple(patches.shape)}")
        if self.hflip and self.training:
            flip = torch.rand(patches.shape[0], device=patches.device) < 0.5
            patches = torch.where(flip.view(-1, 1, 1, 1), patches.flip(-1), patches)
        return self.main(patches).view(-1, 1)
