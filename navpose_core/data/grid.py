"""A picture of the synthetic data: a grid of instances of every category at a few poses (or of the user's meshes).

Convention: rows = categories (table order), columns = instances x poses; poses (azimuth,
elevation) in degrees from :data:`GRID_POSES`; centred renders on white; PNG written atomically.
The mesh grid: rows = the usable meshes (sorted, at most ``limit``), labelled by file, the same poses
plus the front view (azimuth 0, elevation 0), as ``navpose data synth --meshes`` renders them.
"""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from navpose_core.data.synth_camera import Intrinsics
from navpose_core.data.categories import CATEGORIES, category_spec
from navpose_core.errors import DatasetError, InvalidInputError
from navpose_core.io import atomic_write_bytes, encode_png
from navpose_core.data.render import PyBulletRenderer
from navpose_core.data.meshes import MeshSource
from navpose_core.data.shapes import make_instance
from navpose_core.data.synth import instance_seed

GRID_POSES: tuple[tuple[float, float], ...] = ((0.0, 20.0), (60.0, 35.0), (150.0, 60.0))


def grid_image(instances: int = 4, size: int = 64, seed: int = 0, categories: tuple[str, ...] = CATEGORIES) -> np.ndarray:
    """uint8 RGB grid image with a label column."""
    label_w = 2 * size
    rows = []
    intr = Intrinsics.chen(size)
    for cat in categories:
        tiles = []
        with PyBulletRenderer(intr, category_spec(cat).distance, supersample=2) as renderer:
            for i in range(instances):
                shape_ss, _ = instance_seed(seed, cat, i).spawn(2)
                renderer.load(make_instance(cat, shape_ss))
                for az, el in GRID_POSES:
                    rgb, _ = renderer.render_centred(math.radians(az), math.radians(el))
                    tiles.append(np.pad(rgb, ((1, 1), (1, 1), (0, 0)), constant_values=235))
        row = np.concatenate(tiles, axis=1)
        label = np.full((row.shape[0], label_w, 3), 255, np.uint8)
        cv2.putText(label, cat, (4, row.shape[0] // 2 + 5), cv2.FONT_HERSHEY_SIMPLEX, size / 128, (0, 0, 0), 1, cv2.LINE_AA)
        rows.append(np.concatenate([label, row], axis=1))
    return np.concatenate(rows, axis=0)


def save_grid(out: Path, instances: int = 4, size: int = 64, seed: int = 0) -> Path:
    out = Path(out)
    atomic_write_bytes(out, encode_png(grid_image(instances, size, seed)), DatasetError)
    return out


MESH_GRID_POSES: tuple[tuple[float, float], ...] = ((0.0, 0.0),) + GRID_POSES


def mesh_grid_image(source: MeshSource, size: int = 64, limit: int = 24) -> np.ndarray:
    """uint8 RGB grid of the user's meshes as rendered (one row per mesh, labelled by its file)."""
    if limit < 1:
        raise InvalidInputError(f"--instances {limit}: the grid needs at least one mesh")
    label_w = 3 * size
    rows = []
    with PyBulletRenderer(Intrinsics.chen(size), 1.25, supersample=2) as renderer:
        for i, info in enumerate(source.files[:limit]):
            renderer.load(source.instance("grid", i))
            tiles = []
            for az, el in MESH_GRID_POSES:
                rgb, _ = renderer.render_centred(math.radians(az), math.radians(el))
                tiles.append(np.pad(rgb, ((1, 1), (1, 1), (0, 0)), constant_values=235))
            row = np.concatenate(tiles, axis=1)
            label = np.full((row.shape[0], label_w, 3), 255, np.uint8)
            text = _label(info.file)
            cv2.putText(label, text, (4, row.shape[0] // 2 + 4), cv2.FONT_HERSHEY_SIMPLEX, size / 200, (0, 0, 0), 1,
                        cv2.LINE_AA)
            rows.append(np.concatenate([label, row], axis=1))
    return np.concatenate(rows, axis=0)


def _label(file: str) -> str:
    """A short row label: the file name, or the object's folder for ShapeNet / NOCS files (``<id>/models/...``)."""
    parts = Path(file).parts
    if Path(file).stem in ("model_normalized", "model") and len(parts) > 1:
        folders = [p for p in parts[:-1] if p != "models"]
        text = folders[-1] if folders else parts[-1]
    else:
        text = parts[-1]
    return text if len(text) <= 20 else text[:8] + ".." + text[-10:]


def save_mesh_grid(out: Path, source: MeshSource, size: int = 64, limit: int = 24) -> Path:
    out = Path(out)
    atomic_write_bytes(out, encode_png(mesh_grid_image(source, size, limit)), DatasetError)
    return out
