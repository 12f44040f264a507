"""Reading and writing GRAF checkpoints: the original GAN_stability layout and navpose's own.

Convention (original, ``GAN_stability/gan_training/checkpoints.py``): one ``torch.save`` dict with module
state dicts ``generator`` (NeRF), ``generator_test`` (its EMA, used for rendering), optionally
``discriminator``, ``g_optimizer``, ``d_optimizer`` and scalars ``it``, ``epoch_idx``, ``fid_best``,
``kid_best``; no config (the architecture is read from the weights, the scene from a preset).
navpose's layout adds ``format = "navpose-graf"``, ``version``, ``config`` (a :class:`GrafConfig` dict),
and optionally ``encoder`` + ``encoder_config`` (the z encoder), the training state and ``image_offset``.

``image_offset`` [dx, dy] is where the field draws the camera's principal point in its image, learned from its
training renders (normalised units of the image at ``config.image_size``, x right, y down, ``align_corners=True``);
the generator undoes it by casting each pixel's ray through the point moved by it. Until navpose_core.data.synth v2
the pybullet renderer drew everything +0.5 raster px right and 0.5 px up (2x supersampling: 1/4 px at the data's
size): every navpose-graf checkpoint written before then (the shipped ``car``, trained on 32 px renders) lacks the
key and gets :func:`legacy_image_offset`, the vertical part of that shift only: a field seen from all around its
vertical axis can absorb a constant vertical image shift (as a vertical shift of the object) but not a horizontal
one (measured on the car, ``benchmarks/results/graf_principal_offset.md``: it learned all of the vertical quarter
pixel and under a third of the horizontal one, which it keeps). Checkpoints written since record [0, 0]; original GRAF
files get (0, 0).
Files are written atomically (:func:`navpose_core.io.atomic_torch_save`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from navpose_core.errors import CheckpointError
from navpose_core.io import atomic_torch_save as atomic_save  # noqa: F401  (the core's one atomic write)
from navpose_graf.config import ARCHITECTURE_FIELDS, SCENE_FIELDS, GrafConfig, preset
from navpose_graf.nerf import infer_architecture

FORMAT = "navpose-graf"
VERSION = 1


@dataclass
class ParsedCheckpoint:
    """What a generator needs from a checkpoint file."""

    config: GrafConfig
    nerf_state: dict[str, Tensor]
    layout: str  # "original" or "navpose"
    encoder_state: dict[str, Tensor] | None = None
    encoder_config: dict[str, Any] | None = None
    category_facts: dict[str, Any] | None = None  # pose ranges + symmetry of a user's (mesh) category
    image_offset: tuple[float, float] = (0.0, 0.0)  # see the module docstring


LEGACY_SUPERSAMPLE = 2
"""``PyBulletRenderer``'s default supersampling, with which the pre-v2 training data was rendered."""


def legacy_render_offset(image_size: int) -> tuple[float, float]:
    """(dx, dy) where the pre-v2 renderer drew the principal point in renders made at ``image_size`` (2x supersampled).

    Convention: (+0.5, -0.5) px of its (S * 2)-px raster, i.e. 1/(4 S) of the image width = 1/4 px at side S,
    which is 1 / (2 (S - 1)) normalised units (``align_corners=True``); +x right, +y down.
    """
    d = 2.0 * (0.5 / (image_size * LEGACY_SUPERSAMPLE)) * image_size / (image_size - 1)
    return (d, -d)


def legacy_image_offset(image_size: int) -> tuple[float, float]:
    """(dx, dy) of a field trained on pre-v2 renders made at its own ``image_size``: the vertical part of
    :func:`legacy_render_offset` (module docstring)."""
    return (0.0, legacy_render_offset(image_size)[1])


def _offset(value: Any, source: str) -> tuple[float, float]:
    try:
        dx, dy = (float(v) for v in value)
    except (TypeError, ValueError):
        raise CheckpointError(f"{source}: image_offset must be two numbers [dx, dy], got {value!r}") from None
    return (dx, dy)


def read_checkpoint(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Load a checkpoint dict with ``weights_only=True``; clear errors for missing or broken files."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"GRAF checkpoint {str(path)!r} does not exist; give the path of a .pt file "
                              "written by navpose-graf-train or by the original GRAF code")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - re-raised with context
        raise CheckpointError(f"cannot read GRAF checkpoint {str(path)!r}: {exc}; the file is truncated, not a "
                              "torch file, or holds objects other than tensors and plain containers") from exc
    if not isinstance(data, dict):
        raise CheckpointError(f"GRAF checkpoint {str(path)!r} holds a {type(data).__name__}, expected a dict")
    return data


def _is_nerf_state(sd: Any) -> bool:
    return isinstance(sd, dict) and "pts_linears.0.weight" in sd


def parse_checkpoint(data: dict[str, Any], requested: GrafConfig | None = None, use_ema: bool = True,
                     source: str = "checkpoint") -> ParsedCheckpoint:
    """Pick the weights and the configuration out of a checkpoint dict.

    ``requested``: a configuration the caller insists on; its architecture and scene fields must equal the
    stored ones (render fields such as ``image_size`` are free), else :class:`CheckpointError` lists them.
    ``use_ema``: take ``generator_test`` (the EMA weights GRAF's eval.py renders with) rather than ``generator``.
    """
    key = "generator_test" if use_ema else "generator"
    other = "generator" if use_ema else "generator_test"
    if not (_is_nerf_state(data.get(key)) or _is_nerf_state(data.get(other))):
        raise CheckpointError(
            f"{source} is not a GRAF checkpoint: found keys {sorted(data)[:12]}; expected 'generator_test' and/or "
            "'generator' holding a NeRF state dict (keys 'pts_linears.0.weight', ...)"
        )
    if not _is_nerf_state(data.get(key)):
        raise CheckpointError(f"{source} has no '{key}' weights (it has '{other}'); pass use_ema={not use_ema} to use them")
    state = data[key]
    if data.get("format") == FORMAT:
        if int(data.get("version", -1)) > VERSION:
            raise CheckpointError(f"{source} is navpose-graf format version {data.get('version')}; this plugin reads "
                                  f"up to {VERSION}: upgrade navpose-generator-graf")
        try:
            stored = GrafConfig.from_dict(data["config"])
        except Exception as exc:  # noqa: BLE001
            raise CheckpointError(f"{source} embeds an invalid GRAF config: {exc}") from exc
        layout = "navpose"
    else:
        arch = infer_architecture(state)
        base = requested or preset("carla")
        stored = replace(base, **arch)  # type: ignore[arg-type]
        layout = "original"
    if requested is not None:
        bad = stored.mismatches(requested, ARCHITECTURE_FIELDS + (SCENE_FIELDS if layout == "navpose" else ()))
        if bad:
            raise CheckpointError(f"{source} does not match the requested GRAF config: " + "; ".join(bad)
                                  + ". Load it without a config (the stored one is used) or retrain.")
    enc_state = data.get("encoder") if isinstance(data.get("encoder"), dict) else None
    enc_cfg = data.get("encoder_config") if enc_state is not None else None
    facts = data.get("category_facts") if isinstance(data.get("category_facts"), dict) else None
    if layout == "original":
        offset = (0.0, 0.0)
    elif data.get("image_offset") is None:
        offset = legacy_image_offset(stored.image_size)
    else:
        offset = _offset(data["image_offset"], source)
    return ParsedCheckpoint(config=stored, nerf_state=state, layout=layout, encoder_state=enc_state,
                            encoder_config=enc_cfg, category_facts=facts, image_offset=offset)
