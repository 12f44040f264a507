"""``VoxelGenerator``: Chen et al.'s voxel generator as a navpose ``Generator`` (and ``LatentEncoder``).

Convention: ``render`` returns (B, 3, S, S) RGB in [-1, 1] (white background) with S = config.image_size;
the state maps onto the original inputs in :mod:`navpose_voxel.mapping` only; ``encode`` takes RGB
(B, 3, H, W) in [-1, 1] (resized to S, bilinear with antialias, when H != S) and returns the encoder
mean (deterministic). Weights are frozen (``requires_grad=False``, eval mode); gradients reach the state.

Rendering runs :mod:`navpose_voxel.fast_render` (the same function as ``VoxelGeneratorNet.forward``
within float rounding, measured in ``benchmarks/render_speed.py``); ``fast_render=False`` selects the
reference forward. The decoded volume of the last z is kept (one entry, :class:`VolumeCache`) and
reused while z is unchanged and no gradient has to reach z or the weights. A fast render without grad runs in
inference mode and returns a normal tensor (a clone). ``compile=True`` (or ``NAVPOSE_VOXEL_COMPILE=1``) renders through
:mod:`navpose_voxel.compiled` (``torch.compile`` of the whole state -> image function; opt-in: tens of seconds of
compiling per batch size; on the CPU in float32 only; any failure warns once and renders eagerly).
"""

from __future__ import annotations

import os
import warnings
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from navpose_core.data.pose_ranges import prior_from_meta
from navpose_core.errors import ImageError, InvalidInputError
from navpose_core.protocols import Generator, LatentEncoder
from navpose_core.state import NavState, StatePrior
from navpose_core.warp import similarity_warp
from navpose_voxel.checkpoint import VoxelCheckpoint, check_expectations, load_into, read_checkpoint
from navpose_voxel.config import VoxelConfig
from navpose_voxel.fast_render import FastWeights, fast_decode, fast_volume, fast_weights, keep_freed_memory
from navpose_voxel.mapping import (ChannelOrder, OriginalInputs, check_channel_order, from_generator_colours, state_to_original,
                                   to_generator_colours)
from navpose_voxel.networks import VoxelEncoder, VoxelGeneratorNet
from navpose_voxel.priors import category_prior


def compile_requested(compile: bool | None) -> bool:
    """``compile`` as given, or (None) whether the environment variable ``NAVPOSE_VOXEL_COMPILE`` is ``1``."""
    if compile is None:
        return os.environ.get("NAVPOSE_VOXEL_COMPILE", "0").strip() == "1"
    return bool(compile)


#: Batches of at least twice this size render in chunks of this size (None: never). Measured on one thread
#: (render+backward ms/img, shipped mug, same run): b32 5.03, b64 5.09, b128 5.58; forward b32 2.28, b64 2.32, b128 2.45;
#: b128 render+backward in chunks of 64: 5.70 -> 5.49, b256 5.64 -> 5.41, forward b128 2.85 -> 2.74.
RENDER_CHUNK: int | None = 64


@dataclass(frozen=True)
class VolumeCache:
    """The decoded volume of one z (no autograd history) and what it is valid for.

    Convention: ``key`` = (z shape, device, dtype, (data_ptr, version) of every generator
    weight); a hit also needs ``torch.equal(z, latent)``. One entry: memory is bounded by one volume.
    """

    key: tuple
    latent: Tensor
    volume: Tensor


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
        fast_render: render with :mod:`navpose_voxel.fast_render` and the volume cache (default); False
            runs the reference ``VoxelGeneratorNet.forward`` (benchmarks, checks).
        compile: render through :mod:`navpose_voxel.compiled` (``torch.compile``; fast path only); None (default)
            reads the environment variable ``NAVPOSE_VOXEL_COMPILE`` (``1``: on). Off by default: each batch size's
            first render compiles (~30-70 s here, a few seconds from inductor's disk cache).
    """

    def __init__(self, checkpoint: str = "mug", channel_order: str = "rgb", category: str | None = None,
                 latent_dim: int | None = None, config: VoxelConfig | None = None, fast_render: bool = True,
                 compile: bool | None = None) -> None:
        super().__init__()
        source = f"voxel checkpoint {str(checkpoint)!r}"
        ckpt = read_checkpoint(checkpoint if not isinstance(checkpoint, os.PathLike) else str(checkpoint))
        check_expectations(ckpt, source, config=config, category=category, latent_dim=latent_dim)
        self._setup(ckpt, check_channel_order(channel_order), category, source)
        self.fast_render = bool(fast_render)
        self.compile_render = compile_requested(compile)
        if self.fast_render:
            keep_freed_memory()  # process-wide: no page faults for every large activation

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
        self.fast_render = True
        self.compile_render = compile_requested(None)
        keep_freed_memory()
        return self

    def _setup(self, ckpt: VoxelCheckpoint, channel_order: ChannelOrder, category: str | None, source: str) -> None:
        self.config = ckpt.config
        self.latent_dim = ckpt.config.latent_dim
        self.image_size = ckpt.config.image_size
        self.category = ckpt.category or category or "unknown"
        self.channel_order: ChannelOrder = channel_order
        self.checkpoint_layout = ckpt.layout
        self.provenance = ckpt.provenance
        self.category_facts = ckpt.category_facts
        self.image_offset: tuple[float, float] = tuple(ckpt.image_offset)  # type: ignore[assignment]
        self.net_g = VoxelGeneratorNet(ckpt.config)
        self.net_e = VoxelEncoder(ckpt.config)
        load_into(self.net_g, ckpt.generator_state, "generator (netG)", source)
        load_into(self.net_e, ckpt.encoder_state, "encoder (netE)", source)
        self.requires_grad_(False)
        self.eval()
        self._volume_cache: VolumeCache | None = None
        self._weights_cache: tuple[tuple, FastWeights] | None = None
        self._compiled: tuple[tuple, object] | None = None
        self._params: list[Tensor] | None = None

    def train(self, mode: bool = True) -> "VoxelGenerator":
        """The simulator stays in eval mode (no spectral-norm power iteration) whatever the caller asks."""
        return super().train(False)

    def _apply(self, fn, *args, **kwargs):  # type: ignore[no-untyped-def]
        self.clear_cache()  # a device or dtype move must not keep the old volume alive
        return super()._apply(fn, *args, **kwargs)

    def clear_cache(self) -> None:
        """Drop the cached volume, derived weights and compiled render (any change of z, weights, device or dtype also
        invalidates them)."""
        self._volume_cache = None
        self._weights_cache = None
        self._compiled = None
        self._params = None

    def __getstate__(self) -> dict:
        state = super().__getstate__()  # type: ignore[misc]
        return {**state, "_compiled": None}  # a compiled function neither pickles nor needs copying

    def clear_volume_cache(self) -> None:
        """Drop the cached volume only (the next render decodes z again; the derived weights stay)."""
        self._volume_cache = None

    def _fast_weights(self, key: tuple | None) -> FastWeights:
        """The fast path's derived weights, kept while no weight changed (``key`` None: weights need grad)."""
        if key is None:
            return fast_weights(self.net_g)
        if self._weights_cache is None or self._weights_cache[0] != key:
            with torch.inference_mode(False), torch.no_grad():  # normal tensors: usable in any later graph
                self._weights_cache = (key, fast_weights(self.net_g))
        return self._weights_cache[1]

    def _volume(self, weights: FastWeights, z: Tensor, key: tuple | None) -> Tensor:
        """The volume of z, from the cache when z and the weights are unchanged and no gradient must reach them."""
        if key is None or (torch.is_grad_enabled() and z.requires_grad):
            return fast_volume(self.net_g, weights, z)
        vkey = (tuple(z.shape), z.device, z.dtype, key)
        cached = self._volume_cache
        if cached is not None and cached.key == vkey and torch.equal(cached.latent, z):
            return cached.volume
        with torch.inference_mode(False), torch.no_grad():  # a normal tensor without history
            latent = z.clone()
            volume = fast_volume(self.net_g, weights, latent)
        self._volume_cache = VolumeCache(vkey, latent, volume)
        return volume

    def _weights_key(self) -> tuple | None:
        """What the derived weights depend on (every generator weight's and the grid's data pointer and version: an
        in-place change bumps the version, a move or ``.data`` swap the pointer); None while the weights need grad
        (nothing derived may be kept). The tensor list is collected once (``_apply`` collects it again)."""
        params = self._params
        if params is None:
            params = self._params = list(self.net_g.parameters()) + [self.net_g.grid]
        if torch.is_grad_enabled() and any(p.requires_grad for p in params):
            return None
        return tuple((p.data_ptr(), p._version) for p in params)

    def _raw(self, inputs: OriginalInputs) -> Tensor:
        """The centred image in the generator's colour order (fast path or reference)."""
        dtype = self.net_g.shape_code.dtype
        z, angle = inputs.latent.to(dtype), inputs.angle_deg.to(dtype)
        if not self.fast_render:
            return self.net_g(z, angle)
        key = self._weights_key()
        weights = self._fast_weights(key)
        n = z.shape[0]
        if RENDER_CHUNK is None or n < 2 * RENDER_CHUNK:
            return fast_decode(self.net_g, weights, self._volume(weights, z, key), z, angle)
        # large batches in chunks: each chunk's activations (and their backward) stay in the core's cache
        parts = [slice(i, min(i + RENDER_CHUNK, n)) for i in range(0, n, RENDER_CHUNK)]
        if key is None or (torch.is_grad_enabled() and z.requires_grad):
            vols = [fast_volume(self.net_g, weights, z[p]) for p in parts]
        else:
            volume = self._volume(weights, z, key)  # the whole batch's, cached
            vols = [volume[p] for p in parts]
        return torch.cat([fast_decode(self.net_g, weights, v, z[p], angle[p]) for v, p in zip(vols, parts)])

    # ---------------------------------------------------------------------------------------------
    def prior(self) -> StatePrior:
        """The checkpoint's own category facts (a category made from meshes) or the category table's prior."""
        return prior_from_meta(self.category_facts or {}) or category_prior(self.category)

    def render_centred(self, state: NavState) -> Tensor:
        """The generator's image before the 2D warp (RGB, [-1, 1]): the network's own, with the principal point at
        ``image_offset`` (``render`` undoes it)."""
        self._check_state(state)
        return from_generator_colours(self._raw(state_to_original(state)), self.channel_order)

    def render(self, state: NavState) -> Tensor:
        self._check_state(state)
        if self.compile_render and self.fast_render:
            image = self._render_compiled(state)
            if image is not None:
                return image
        if self.fast_render and not torch.is_grad_enabled() and not torch.is_inference_mode_enabled():
            # no gradient asked: inference mode skips autograd's per-operator bookkeeping (batch 1, 1 thread: 2.57 ->
            # 2.46 ms); the image is cloned out of it, so the caller gets a normal tensor (usable in any later graph)
            with torch.inference_mode():
                image = self._render(state)
            return image.clone()
        return self._render(state)

    def _render_compiled(self, state: NavState) -> Tensor | None:
        """The image from :mod:`navpose_voxel.compiled`, or None where it does not apply (not CPU float32, weights that
        need grad, inference mode) or failed (then it warns once and stays off for this generator)."""
        from navpose_voxel import compiled

        code = self.net_g.shape_code
        if code.dtype != torch.float32 or code.device.type != "cpu" or torch.is_inference_mode_enabled():
            return None
        key = self._weights_key()
        if key is None:
            return None
        try:
            if self._compiled is None or self._compiled[0] != key:
                fn = compiled.compile_render(self.net_g, self._fast_weights(key), self.image_offset, self.channel_order)
                if fn is None:
                    self.compile_render = False
                    return None
                self._compiled = (key, fn)
            fn = self._compiled[1]
            rot, tr, lat = (t.to(torch.float32) for t in (state.rotation, state.translation, state.latent))
            n = rot.shape[0]
            if RENDER_CHUNK is None or n < 2 * RENDER_CHUNK:
                return fn(rot, tr, lat)  # type: ignore[operator]
            parts = [slice(i, min(i + RENDER_CHUNK, n)) for i in range(0, n, RENDER_CHUNK)]
            return torch.cat([fn(rot[p], tr[p], lat[p]) for p in parts])  # type: ignore[operator]
        except Exception as err:  # noqa: BLE001 - any compiler failure: render eagerly
            first = str(err).strip().splitlines()[0][:300] if str(err).strip() else ""
            warnings.warn(f"VoxelGenerator: torch.compile of the render failed ({type(err).__name__}: {first}); "
                          "rendering eagerly (the fast path) from now on", RuntimeWarning, stacklevel=3)
            self.compile_render = False
            self._compiled = None
            return None

    def _render(self, state: NavState) -> Tensor:
        inputs = state_to_original(state, self.image_offset)
        dtype = self.net_g.shape_code.dtype
        raw = self._raw(inputs)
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
