"""Reading and writing voxel-generator checkpoints: navpose's format and the original ``model_latest.pth``.

Convention: a navpose voxel checkpoint is ``torch.save`` of a dict::

    {"format": "navpose-voxel", "version": 1, "category": str, "channel_order": "rgb" | "bgr",
     "config": VoxelConfig.to_dict(), "netG": state_dict, "netE": state_dict, "provenance": dict,
     "category_facts": {"pose_ranges": {...}, "symmetric": bool},   # optional: a user's (mesh) category
     "image_offset": [dx, dy]}   # where the training renders drew the principal point (see below)

``image_offset`` is the normalised position (x right, y down, ``align_corners=True`` units of the generator's
image) at which the generator draws the camera's principal point in its centred image, learned from its training
renders; :mod:`navpose_voxel.mapping` moves the image back by it. Until navpose_core.data.synth v2 the pybullet
renderer drew the principal point +0.5 raster px right and 0.5 px up; every navpose-voxel checkpoint written
before then (the shipped mug, laptop and bottle: ``scripts/synth_data.py`` at 64 px with 2x supersampling,
resized) lacks the key and gets :func:`legacy_image_offset`; checkpoints written since record [0, 0]; original
Chen et al. files get (0, 0).

``category_facts`` (written when the training data's meta.json holds ``pose_ranges``, i.e. a category made with
``navpose data synth --meshes``) are the pose ranges (degrees, :mod:`navpose_core.data.pose_ranges`) and the
symmetry the generator's prior is built from; without them the prior is the category table's
(:mod:`navpose_voxel.priors`).

The original layout (Chen et al. ``BaseModel.save_networks``) is ``{"netG": ..., "netE": ...}`` with
float16-stored weights and torch ``_metadata``; its config is read from the tensor shapes. Every
load uses ``torch.load(weights_only=True)``; every write is atomic (:func:`navpose_core.io.atomic_torch_save`).
Unlike the original loader, a missing, truncated or mismatched file is an error, never random weights.
"""

from __future__ import annotations

import os
import pickle
import re
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from navpose_core.errors import CheckpointError, UnsafeFileError
from navpose_core.io import atomic_torch_save
from navpose_voxel.config import VoxelConfig

FORMAT = "navpose-voxel"
VERSION = 1
SHIPPED_DIR = Path(__file__).resolve().parent / "checkpoints"


@dataclass
class VoxelCheckpoint:
    """The content of a checkpoint, whatever its layout.

    Convention: ``layout`` is ``"navpose"`` or ``"original"``; ``category`` is None when the file does
    not say (original layout); state dicts hold float32 tensors.
    """

    config: VoxelConfig
    generator_state: dict[str, Tensor]
    encoder_state: dict[str, Tensor]
    layout: str
    category: str | None = None
    channel_order: str | None = None
    provenance: dict[str, Any] = field(default_factory=dict)
    category_facts: dict[str, Any] | None = None
    image_offset: tuple[float, float] = (0.0, 0.0)


LEGACY_RENDER_SIZE = 64
"""The render size of ``scripts/synth_data.py`` (default ``--size``) that made the shipped checkpoints' data."""
LEGACY_SUPERSAMPLE = 2
"""``PyBulletRenderer``'s default supersampling of that data."""


def legacy_image_offset(image_size: int) -> tuple[float, float]:
    """(dx, dy) of a checkpoint trained on the pre-fix renderer's 64 px, 2x-supersampled renders (the shipped ones).

    Convention: the old renderer drew the principal point (+0.5, -0.5) px of its (64 * 2)-px raster off centre,
    i.e. 1/256 of the image width, which at the generator's side S is S / 256 px = 2 S / (256 (S - 1)) normalised
    units (``align_corners=True``); +x right, +y down.
    """
    frac = 0.5 / (LEGACY_RENDER_SIZE * LEGACY_SUPERSAMPLE)
    d = 2.0 * frac * image_size / (image_size - 1)
    return (d, -d)


def shipped_names() -> list[str]:
    """Names of the checkpoints shipped inside the package (``mug``, ``laptop``, ``bottle``, ...)."""
    return sorted(p.stem for p in SHIPPED_DIR.glob("*.pt"))


GENERATOR_PATH_VARIABLE = "NAVPOSE_GENERATOR_PATH"
"""Folders (``os.pathsep``-separated) where a bare name ``NAME`` also finds ``NAME.pt``, after the shipped names:
the generators you trained yourself (``docs/own_category.md``)."""


def _user_dirs() -> list[Path]:
    return [Path(d).expanduser() for d in os.environ.get(GENERATOR_PATH_VARIABLE, "").split(os.pathsep) if d]


def user_names() -> list[str]:
    """Names found as ``NAME.pt`` in the folders of ``$NAVPOSE_GENERATOR_PATH``."""
    return sorted({p.stem for d in _user_dirs() if d.is_dir() for p in d.glob("*.pt")})


def resolve_checkpoint(checkpoint: str | os.PathLike[str]) -> Path:
    """A shipped name, a name on ``$NAVPOSE_GENERATOR_PATH`` or a path -> an existing file path (errors list the names)."""
    text = str(checkpoint)
    path = Path(text).expanduser()
    looks_like_path = os.sep in text or path.suffix != "" or path.exists()
    if not looks_like_path:
        shipped = SHIPPED_DIR / f"{text}.pt"
        if shipped.is_file():
            return shipped
        for folder in _user_dirs():
            if (folder / f"{text}.pt").is_file():
                return folder / f"{text}.pt"
        own = user_names()
        raise CheckpointError(
            f"unknown voxel checkpoint name {text!r}; shipped names are {shipped_names()}"
            + (f", names on ${GENERATOR_PATH_VARIABLE} are {own}" if own else
               f" (put your own NAME.pt in a folder listed in ${GENERATOR_PATH_VARIABLE} to use it by name)")
            + "; or give the path of a navpose or original model_latest.pth checkpoint"
        )
    if not path.is_file():
        raise CheckpointError(
            f"voxel checkpoint file not found: {str(path)!r}; give an existing file or one of the shipped names "
            f"{shipped_names()}"
        )
    return path


def _torch_load(path: Path) -> Any:
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        if "weights_only" in str(exc) or "Weights only" in str(exc):
            raise UnsafeFileError(
                f"{str(path)!r} asks to unpickle objects that are not plain tensors/containers; navpose only loads "
                "weights (weights_only=True): re-save the file as plain state dicts"
            ) from exc
        raise CheckpointError(f"{str(path)!r} is not a readable torch checkpoint ({exc}); re-download or re-export it") from exc
    except (RuntimeError, EOFError, OSError, zipfile.BadZipFile, ValueError) as exc:
        size = path.stat().st_size if path.exists() else 0
        raise CheckpointError(
            f"{str(path)!r} ({size} bytes) cannot be read as a torch checkpoint, probably truncated or not a "
            f"checkpoint ({type(exc).__name__}: {str(exc)[:160]}); re-download or re-export it"
        ) from exc


def _float_state(state: Any, what: str, path: Path) -> dict[str, Tensor]:
    if not isinstance(state, dict) or not all(isinstance(v, Tensor) for v in state.values()):
        raise CheckpointError(f"{str(path)!r}: {what} must be a state dict of tensors, got {type(state).__name__}")
    # a plain dict drops torch's ``_metadata`` (the original loader deletes it too)
    return {k: (v.float() if v.is_floating_point() else v) for k, v in state.items()}


def _need(state: dict[str, Tensor], key: str, path: Path) -> Tensor:
    if key not in state:
        raise CheckpointError(f"{str(path)!r}: key {key!r} missing from the voxel generator state dict")
    return state[key]


def infer_config(generator_state: dict[str, Tensor], encoder_state: dict[str, Tensor], path: Path) -> VoxelConfig:
    """Read a :class:`VoxelConfig` from the tensor shapes of an original-layout state dict."""
    shape_code = _need(generator_state, "shape_code", path)
    n_dec = sum(1 for k in generator_state if re.fullmatch(r"enc_\d+\.0\.weight", k)) - 3
    if n_dec < 1:
        raise CheckpointError(f"{str(path)!r}: cannot find the 2D decoder layers (enc_3.0.weight ...)")
    enc_ch = tuple(int(_need(encoder_state, f"model.{i}.weight_orig", path).shape[0]) for i in (0, 2, 5, 8))
    return VoxelConfig(
        latent_dim=int(_need(generator_state, "mlp0.fc.weight", path).shape[1]),
        volume_size=int(shape_code.shape[2]) * 4,
        const_channels=int(shape_code.shape[1]),
        volume_channels=(int(_need(generator_state, "enc_1.0.weight", path).shape[1]),
                         int(_need(generator_state, "enc_2.0.weight", path).shape[1])),
        proj_channels=int(_need(generator_state, "proj.0.weight", path).shape[1]),
        decoder_channels=tuple(int(_need(generator_state, f"enc_{3 + i}.0.weight", path).shape[1])
                               for i in range(n_dec)),
        encoder_channels=enc_ch,  # type: ignore[arg-type]
        encoder_hidden=int(_need(encoder_state, "enc_out.0.weight_orig", path).shape[0]),
    )


def read_checkpoint(checkpoint: str | os.PathLike[str]) -> VoxelCheckpoint:
    """Read a shipped name or a file in either layout (auto-detected)."""
    path = resolve_checkpoint(checkpoint)
    data = _torch_load(path)
    if not isinstance(data, dict):
        raise CheckpointError(f"{str(path)!r} holds a {type(data).__name__}, not a voxel checkpoint dict")
    if data.get("format") == FORMAT:
        if data.get("version") != VERSION:
            raise CheckpointError(f"{str(path)!r} is navpose-voxel version {data.get('version')}; this plugin reads "
                                  f"version {VERSION}: upgrade navpose-generator-voxel")
        try:
            config = VoxelConfig.from_dict(data["config"])
            offset = data.get("image_offset")
            image_offset = legacy_image_offset(config.image_size) if offset is None else _offset(offset, path)
            return VoxelCheckpoint(config=config, generator_state=_float_state(data["netG"], "netG", path),
                                   encoder_state=_float_state(data["netE"], "netE", path), layout="navpose",
                                   category=str(data["category"]), channel_order=data.get("channel_order"),
                                   provenance=dict(data.get("provenance", {})),
                                   category_facts=data.get("category_facts"), image_offset=image_offset)
        except KeyError as exc:
            raise CheckpointError(f"{str(path)!r}: navpose-voxel checkpoint lacks key {exc}") from exc
    if "netG" in data and "netE" in data:
        g = _float_state(data["netG"], "netG", path)
        e = _float_state(data["netE"], "netE", path)
        category = path.parent.parent.name if path.parent.name == "fitting" else None
        return VoxelCheckpoint(config=infer_config(g, e, path), generator_state=g, encoder_state=e,
                               layout="original", category=category, channel_order="bgr")
    raise CheckpointError(
        f"{str(path)!r} is neither a navpose-voxel checkpoint (key 'format') nor an original Chen et al. "
        f"model_latest.pth (keys 'netG', 'netE'); its keys are {sorted(map(str, data))[:10]}"
    )


def _offset(value: Any, path: Path) -> tuple[float, float]:
    try:
        dx, dy = (float(v) for v in value)
    except (TypeError, ValueError):
        raise CheckpointError(f"{str(path)!r}: image_offset must be two numbers [dx, dy], got {value!r}") from None
    return (dx, dy)


def check_expectations(ckpt: VoxelCheckpoint, source: str, config: VoxelConfig | None = None,
                       category: str | None = None, latent_dim: int | None = None) -> None:
    """Refuse a checkpoint whose config, category or latent size differs from what the caller expects."""
    if latent_dim is not None and ckpt.config.latent_dim != latent_dim:
        raise CheckpointError(f"{source}: checkpoint latent size is {ckpt.config.latent_dim}, expected {latent_dim}; "
                              "load a checkpoint trained with that latent size or drop the expectation")
    if config is not None and ckpt.config != config:
        diff = {k: (v, config.to_dict()[k]) for k, v in ckpt.config.to_dict().items() if config.to_dict()[k] != v}
        raise CheckpointError(f"{source}: checkpoint config differs from the expected one "
                              f"(key: (checkpoint, expected)) {diff}; drop the config argument or use a matching checkpoint")
    if category is not None and ckpt.category is not None and ckpt.category != category:
        raise CheckpointError(f"{source}: checkpoint is for category {ckpt.category!r}, expected {category!r}; "
                              "use that category's checkpoint")


def load_into(module: nn.Module, state: dict[str, Tensor], what: str, source: str) -> None:
    """Strict ``load_state_dict`` whose failures are :class:`CheckpointError`s."""
    try:
        module.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        raise CheckpointError(f"{source}: {what} weights do not fit the network: {str(exc)[:600]}") from exc


def save_checkpoint(path: str | os.PathLike[str], generator_state: dict[str, Tensor],
                    encoder_state: dict[str, Tensor], config: VoxelConfig, category: str,
                    channel_order: str = "rgb", provenance: dict[str, Any] | None = None,
                    half: bool = False, category_facts: dict[str, Any] | None = None,
                    image_offset: tuple[float, float] = (0.0, 0.0)) -> Path:
    """Write a navpose-voxel checkpoint atomically; ``half`` stores floats as float16 (half the size);
    ``image_offset`` is where its training renders drew the principal point ((0, 0) for navpose_core.data.synth v2)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)

    def prep(sd: dict[str, Tensor]) -> dict[str, Tensor]:
        out = {}
        for k, v in sd.items():
            v = v.detach().cpu()
            out[k] = v.half() if (half and v.is_floating_point()) else v.clone()
        return out

    data = {"format": FORMAT, "version": VERSION, "category": category, "channel_order": channel_order,
            "config": config.to_dict(), "netG": prep(generator_state), "netE": prep(encoder_state),
            "provenance": provenance or {}, "image_offset": [float(image_offset[0]), float(image_offset[1])]}
    if category_facts is not None:
        data["category_facts"] = category_facts
    atomic_torch_save(data, path)
    return path
