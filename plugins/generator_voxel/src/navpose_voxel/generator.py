"""``VoxelGenerator``: Chen et al.'s voxel generator as a navpose ``Generator`` (and ``LatentEncoder``).

Convention: ``render`` returns (B, 3, S, S) RGB in [-1, 1] (white background) with S = config.image_size;
the state maps onto the original inputs in :mod:`navpose_voxel.mapping` only; ``encode`` takes RGB
(B, 3, H, W) in [-1, 1] (resized to S, bilinear with antialias, when H != S) and returns the encoder
mean (deterministic). Weights are frozen (``requires_grad=False``, eval mode); gradients reach the state.
"""

from __future__ import annotations

import os

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from navpose_core.errors import ImageError, InvalidInputError
from navpose_core.protocols import Generator, LatentEncoder
from navpose_core.state import NavState, StatePrior
from navpose_core.warp import similarity_warp
from navpose_voxel.checkpoint import VoxelCheckpoint, check_expectations, load_into, read_checkpoint
from navpose_voxel.config import VoxelConfig
from navpose_voxel.mapping import (ChannelOrder, check_channel_order, from_generator_colours, state_to_original,
                                   to_generator_colours)
from navpose_voxel.networks import VoxelEncoder, VoxelGeneratorNet
from navpose_voxel.priors import category_prior


class VoxelGenerator(nn.Module, Generator, LatentEncoder):
    """Chen et al. (ECCV 2020) voxel generator, frozen, as the navigation simulator.

    Args:
        checkpoint: a shipped name (``mug``, ``laptop``, ``bottle``) or a path to a navpose-voxel
            checkpoint or an original Chen et al. ``model_latest.pth`` (auto-detected).
        channel_order: ``"rgb"`` for navpose-trained checkpoints; ``"bgr"`` for original Chen et al.
            checkpoints (trained on BGR data): flips output and encoder-input channels.
        category: expected category; a checkpoint for another category is refused. Required to name the
            category of an original-layout file outside ``<category>/fitting/``.
        latent_dim: expected latent size (refused when the checkpoint's differs).
        config: expected architecture (refused when the checkpoint's differs).
    """

    def __init__(self, checkpoint: str = "mug", channel_order: str = "rgb", category: str | None = None,
                 latent_dim: int | None = None, config: VoxelConfig | None = None) -> None:
        super().__init__()
        source = f"voxel checkpoint {str(checkpoint)!r}"
        ckpt = read_checkpoint(checkpoint if not isinstance(checkpoint, os.PathLike) else str(checkpoint))
        check_expectations(ckpt, source, config=config, category=category, latent_dim=latent_dim)
        self._setup(ckpt, check_channel_order(channel_order), category, source)

    @classmethod
    def untrained(cls, config: VoxelConfig | None = None, category: str = "mug", channel_order: str = "rgb",
                  seed: int = 0) -> "VoxelGenerator":
        """A randomly initialised generator of ``config`` (tests, throughput benchmarks)."""
        config = config or VoxelConfig()
        torch.manual_seed(seed)
        g, e = VoxelGeneratorNet(config), VoxelEncoder(config)
        ckpt = VoxelCheckpoint(config=config, generator_state=g.state_dict(), encoder_state=e.state_dict(),
                               layout="untrained", category=category)
        self = cls.__new__(cls)
        nn.Module.__init__(self)
        self._setup(ckpt, check_channel_order(channel_order), category, "untrained voxel generator")
        return self

    def _setup(self, ckpt: VoxelCheckpoint, channel_order: ChannelOrder, category: str | None, source: str) -> None:
        self.config = ckpt.config
        self.latent_dim = ckpt.config.latent_dim
        self.image_size = ckpt.config.image_size
        self.category = ckpt.category or category or "unknown"
        self.channel_order: ChannelOrder = channel_order
        self.checkpoint_layout = ckpt.layout
        self.provenance = ckpt.provenance
        self.net_g = VoxelGeneratorNet(ckpt.config)
        self.net_e = VoxelEncoder(ckpt.config)
        load_into(self.net_g, ckpt.generator_state, "generator (netG)", source)
        load_into(self.net_e, ckpt.encoder_state, "encoder (netE)", source)
        self.requires_grad_(False)
        self.eval()

    def train(self, mode: bool = True) -> "VoxelGenerator":
        """The simulator stays in eval mode (no spectral-norm power iteration) whatever the caller asks."""
        return super().train(False)

    # ---------------------------------------------------------------------------------------------
    def prior(self) -> StatePrior:
        return category_prior(self.category)

    def render_centred(self, state: NavState) -> Tensor:
        """The generator's image before the 2D warp (RGB, [-1, 1])."""
        self._check_state(state)
        inputs = state_to_original(state)
        dtype = self.net_g.shape_code.dtype
        raw = self.net_g(inputs.latent.to(dtype), inputs.angle_deg.to(dtype))
        return from_generator_colours(raw, self.channel_order)

    def render(self, state: NavState) -> Tensor:
        self._check_state(state)
        inputs = state_to_original(state)
        dtype = self.net_g.shape_code.dtype
        raw = self.net_g(inputs.latent.to(dtype), inputs.angle_deg.to(dtype))
        warped = similarity_warp(raw, inputs.inplane.to(dtype), inputs.translation.to(dtype), fill=1.0)
        return from_generator_colours(warped, self.channel_order)

    def encode(self, image: Tensor) -> Tensor:
        """Encoder mean mu (B, latent_dim) of RGB images in [-1, 1]."""
        return self.encode_stats(image)[0]

    def encode_stats(self, image: Tensor) -> tuple[Tensor, Tensor]:
        """(mu, logvar), each (B, latent_dim), of RGB images (B, 3, H, W) in [-1, 1]."""
        if not isinstance(image, Tensor) or image.ndim != 4 or image.shape[1] != 3:
            shape = tuple(image.shape) if isinstance(image, Tensor) else type(image).__name__
            raise ImageError(f"VoxelGenerator.encode expects images (B, 3, H, W) RGB in [-1, 1], got {shape}")
        if not bool(torch.isfinite(image).all()):
            raise ImageError("VoxelGenerator.encode got NaN or inf pixels; pass finite images in [-1, 1]")
        x = image.to(self.net_g.shape_code.dtype)
        if x.shape[-2:] != (self.image_size, self.image_size):
            x = F.interpolate(x, size=(self.image_size, self.image_size), mode="bilinear", align_corners=False,
                              antialias=True)
        out = self.net_e(to_generator_colours(x, self.channel_order))
        d = self.latent_dim
        return out[:, :d], out[:, d:]

    def _check_state(self, state: NavState) -> None:
        if not isinstance(state, NavState):
            raise InvalidInputError(f"VoxelGenerator.render expects a NavState, got {type(state).__name__}")
        if state.latent_dim != self.latent_dim:
            raise InvalidInputError(
                f"VoxelGenerator ({self.category}) expects z of length {self.latent_dim}, got {state.latent_dim}; "
                "start from generator.prior().initial_state(batch, generator.latent_dim)"
            )
        state.check_finite("VoxelGenerator.render state")

    def extra_repr(self) -> str:
        return (f"category={self.category!r}, image_size={self.image_size}, latent_dim={self.latent_dim}, "
                f"volume={self.config.volume_size}^3, channel_order={self.channel_order!r}, layout={self.checkpoint_layout!r}")
