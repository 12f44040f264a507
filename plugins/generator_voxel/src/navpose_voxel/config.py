"""The size of a voxel generator: one dataclass for the original (GPU) size and the CPU default.

Convention: the network is Chen et al.'s (ECCV 2020): a learned constant of ``const_channels`` x
(volume_size/4)^3, two 3D transposed-conv upsamplings (``volume_channels``) to volume_size^3, the
rotation, a channel-depth merge to ``volume_channels[-1] * volume_size`` channels, a 1x1 projection
to ``proj_channels``, one 2D transposed-conv upsampling per entry of ``decoder_channels`` and a final
3x3 conv to 3 channels, so ``image_size = volume_size * 2 ** len(decoder_channels)``. The encoder
takes ``image_size`` images through four stride-2 convs (``encoder_channels``) and two linear
layers to 2 * latent_dim outputs (mu | logvar).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

from navpose_core.errors import ConfigError


@dataclass(frozen=True)
class VoxelConfig:
    """Architecture hyper-parameters of the voxel generator and its encoder.

    Defaults are the CPU size (8^3 x 64 volume, 256-channel projection, 32x32 images, 1.85 M parameters); :meth:`original` is Chen et al.'s size.
    """

    latent_dim: int = 16
    volume_size: int = 8
    const_channels: int = 64
    volume_channels: tuple[int, int] = (64, 64)
    proj_channels: int = 256
    decoder_channels: tuple[int, ...] = (128, 64)
    encoder_channels: tuple[int, int, int, int] = (32, 64, 128, 256)
    encoder_hidden: int = 128

    def __post_init__(self) -> None:
        # tuples may arrive as lists from JSON/YAML
        for name in ("volume_channels", "decoder_channels", "encoder_channels"):
            object.__setattr__(self, name, tuple(int(v) for v in getattr(self, name)))
        if self.latent_dim < 1:
            raise ConfigError(f"VoxelConfig.latent_dim must be >= 1, got {self.latent_dim}")
        if self.volume_size < 8 or self.volume_size % 4:
            raise ConfigError(
                f"VoxelConfig.volume_size must be a multiple of 4 and >= 8 (two 3D upsamplings from a "
                f"volume_size/4 >= 2 constant; AdaIN needs more than one voxel), got {self.volume_size}"
            )
        if len(self.volume_channels) != 2:
            raise ConfigError(f"VoxelConfig.volume_channels needs 2 values, got {self.volume_channels}")
        if len(self.decoder_channels) < 1:
            raise ConfigError("VoxelConfig.decoder_channels needs at least one value")
        if len(self.encoder_channels) != 4:
            raise ConfigError(f"VoxelConfig.encoder_channels needs 4 values, got {self.encoder_channels}")
        if self.image_size % 16 or self.image_size < 32:
            raise ConfigError(f"image_size {self.image_size} (volume_size * 2^len(decoder_channels)) must be a multiple "
                              "of 16 and >= 32 (four stride-2 encoder convs; instance norm needs 2x2 at the end)")
        for f in fields(self):
            v = getattr(self, f.name)
            vals = v if isinstance(v, tuple) else (v,)
            if any(int(x) < 1 for x in vals):
                raise ConfigError(f"VoxelConfig.{f.name} must be positive, got {v}")

    @property
    def image_size(self) -> int:
        return self.volume_size * 2 ** len(self.decoder_channels)

    @classmethod
    def original(cls, latent_dim: int = 16) -> "VoxelConfig":
        """Chen et al.'s size: 16^3 x 64 volume, 1024-channel projection, 64x64 images."""
        return cls(latent_dim=latent_dim, volume_size=16, const_channels=512, volume_channels=(128, 64),
                   proj_channels=1024, decoder_channels=(256, 64), encoder_channels=(64, 128, 256, 512),
                   encoder_hidden=128)

    @classmethod
    def cpu(cls, latent_dim: int = 16) -> "VoxelConfig":
        """The CPU default (8^3 x 64 volume, 32x32 images)."""
        return cls(latent_dim=latent_dim)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "VoxelConfig":
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f"unknown VoxelConfig key(s) {unknown}; known keys are {sorted(known)}")
        return cls(**data)
