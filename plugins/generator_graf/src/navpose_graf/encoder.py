"""A small convolutional encoder image -> z, trained in the simulator (rendered images, known z).

Convention: input (B, 3, H, W) RGB in [-1, 1], any H = W (resized bilinearly, antialiased, to
``image_size``); output (B, latent_dim), the estimate of the generator's z.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import torch.nn.functional as F
from torch import Tensor, nn

from navpose_core.errors import ConfigError, ImageError


@dataclass(frozen=True)
class EncoderConfig:
    """Encoder size. ``image_size`` must be a power of two >= 8; ``width`` = channels of the first conv."""

    image_size: int = 32
    latent_dim: int = 64
    width: int = 32

    def __post_init__(self) -> None:
        if self.image_size < 8 or self.image_size & (self.image_size - 1):
            raise ConfigError(f"EncoderConfig.image_size must be a power of two >= 8, got {self.image_size}")
        if self.latent_dim < 1 or self.width < 1:
            raise ConfigError(f"EncoderConfig latent_dim and width must be >= 1, got {self.latent_dim}, {self.width}")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "EncoderConfig":
        return cls(**data)


class ConvEncoder(nn.Module):
    """Stride-2 convs (LeakyReLU 0.2, instance norm after the first) down to 4 x 4, then two linears."""

    def __init__(self, config: EncoderConfig) -> None:
        super().__init__()
        self.config = config
        layers: list[nn.Module] = []
        ch_in, ch = 3, config.width
        n_down = int(math.log2(config.image_size // 4))
        for i in range(n_down):
            layers.append(nn.Conv2d(ch_in, ch, 4, 2, 1))
            if i > 0:
                layers.append(nn.InstanceNorm2d(ch, affine=True))
            layers.append(nn.LeakyReLU(0.2))
            ch_in, ch = ch, min(ch * 2, 256)
        self.features = nn.Sequential(*layers)
        self.head = nn.Sequential(nn.Flatten(), nn.Linear(ch_in * 16, 256), nn.LeakyReLU(0.2),
                                  nn.Linear(256, config.latent_dim))

    def forward(self, image: Tensor) -> Tensor:
        if image.ndim != 4 or image.shape[1] != 3:
            raise ImageError(f"the z encoder expects images (B, 3, H, W) in [-1, 1], got {tuple(image.shape)}")
        s = self.config.image_size
        if image.shape[-2:] != (s, s):
            image = F.interpolate(image, size=(s, s), mode="bilinear", align_corners=False, antialias=True)
        return self.head(self.features(image))
