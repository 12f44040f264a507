"""Chen et al.'s generator-training hdf5 layout (``docs/original_code.md`` §1.2): writer, reader, converters.

Convention: one file ``<category>.hdf5`` with datasets ``images`` (N, H, W, 3 or 4) uint8 and
``poses`` (N, 2) float, (elevation, azimuth) in DEGREES, azimuth in [0, 360); the views of one
model are contiguous (``views_per_model`` each; Chen used 2592). Chen's images are BGR, so the
channel order is an explicit option (default ``"bgr"``); arrays in memory here are always RGB.
navpose's azimuth is the same angle in radians wrapped to [-pi, pi) (both feed
``R = Rz(-ip) Rx(el + pi) Ry(-az - pi/2)``). Only centred views (ip = tx = ty = 0, s = 1) fit the layout.
"""

from __future__ import annotations

import math
from pathlib import Path

import h5py
import numpy as np
import torch

from navpose_core.data.categories import category_spec
from navpose_core.data.format import DatasetWriter, Record, read_dataset, split_ids
from navpose_core.data.synth_camera import Intrinsics, synth_state_to_camera_pose
from navpose_core.errors import DatasetError, InvalidInputError
from navpose_core.io import atomic_path, read_image

CHANNEL_ORDERS: tuple[str, ...] = ("bgr", "rgb")


def _check_order(order: str) -> str:
    if order not in CHANNEL_ORDERS:
        raise InvalidInputError(f"unknown channel order {order!r}; valid: {', '.join(CHANNEL_ORDERS)}")
    return order


def _swap(images: np.ndarray) -> np.ndarray:
    out = images.copy()
    out[..., 0], out[..., 2] = images[..., 2], images[..., 0]
    return out


def write_chen_hdf5(path: Path, images_rgb: np.ndarray, elevation_azimuth_deg: np.ndarray, channel_order: str = "bgr") -> None:
    """Write ``images`` and ``poses`` atomically (temp file in the same folder, then os.replace)."""
    _check_order(channel_order)
    if images_rgb.dtype != np.uint8 or images_rgb.ndim != 4 or images_rgb.shape[-1] not in (3, 4):
        raise InvalidInputError(f"images must be uint8 (N, H, W, 3|4), got {images_rgb.dtype} {images_rgb.shape}")
    poses = np.asarray(elevation_azimuth_deg, dtype=np.float64)
    if poses.shape != (images_rgb.shape[0], 2):
        raise InvalidInputError(f"poses must be (N, 2) (elevation, azimuth) degrees, got {poses.shape} for {images_rgb.shape[0]} images")
    data = _swap(images_rgb) if channel_order == "bgr" else images_rgb
    with atomic_path(path, DatasetError) as tmp, h5py.File(tmp, "w") as f:
        f.create_dataset("images", data=data)
        f.create_dataset("poses", data=poses)


def read_chen_hdf5(path: Path, channel_order: str = "bgr") -> tuple[np.ndarray, np.ndarray]:
    """-> images (N, H, W, 3|4) uint8 RGB(A), poses (N, 2) (elevation, azimuth) degrees."""
    _check_order(channel_order)
    try:
        with h5py.File(path, "r") as f:
            if "images" not in f or "poses" not in f:
                raise DatasetError(f"{path} lacks the 'images' and/or 'poses' datasets of Chen et al.'s layout")
            images = np.asarray(f["images"][()])
            poses = np.asarray(f["poses"][()], dtype=np.float64)
    except OSError as exc:
        raise DatasetError(f"cannot read {path} as hdf5: {exc}") from exc
    if images.dtype != np.uint8 or images.ndim != 4 or images.shape[-1] not in (3, 4):
        raise DatasetError(f"{path}: images must be uint8 (N, H, W, 3|4), got {images.dtype} {images.shape}")
    if poses.ndim != 2 or poses.shape[0] != images.shape[0] or poses.shape[1] < 2:
        raise DatasetError(f"{path}: poses must be (N, >=2) (elevation, azimuth, ...) degrees, got {poses.shape}")
    rgb = _swap(images) if channel_order == "bgr" else images
    return rgb, poses[:, :2]


def azimuth_to_chen(azimuth_rad: float) -> float:
    """navpose azimuth (radians) -> Chen's stored azimuth (degrees in [0, 360))."""
    return float(math.degrees(azimuth_rad) % 360.0)


def azimuth_from_chen(azimuth_deg: float) -> float:
    """Chen's azimuth (degrees) -> navpose azimuth (radians in [-pi, pi))."""
    return float((math.radians(azimuth_deg) + math.pi) % (2 * math.pi) - math.pi)


def navpose_to_chen(root: Path, out: Path, channel_order: str = "bgr", require_complete: bool = True) -> Path:
    """Convert a complete centred navpose dataset to ``out`` (a .hdf5 file), instances contiguous."""
    meta, records = read_dataset(root, require_complete=require_complete)
    records = sorted(records, key=lambda r: (r.instance, r.view))
    counts = np.bincount([r.instance for r in records])
    counts = counts[counts > 0]
    if len(set(counts.tolist())) > 1:
        raise DatasetError(f"{root}: instances have different numbers of views ({sorted(set(counts.tolist()))}); "
                           "Chen's layout needs the same number per model")
    images, poses = [], []
    for r in records:
        if abs(r.state[2]) > 1e-9 or abs(r.state[3]) > 1e-9 or abs(r.state[4]) > 1e-9 or abs(r.state[5] - 1) > 1e-9:
            raise DatasetError(f"{root}: record {r.image} is not a centred view (ip, tx, ty, s = {r.state[2:]}); "
                               "Chen's layout holds centred renders only: use a --purpose generator dataset")
        img = read_image(Path(root) / r.image)
        images.append(img)
        poses.append((math.degrees(r.state[1]), azimuth_to_chen(r.state[0])))
    write_chen_hdf5(out, np.stack(images), np.asarray(poses), channel_order)
    return Path(out)


def chen_to_navpose(path: Path, out: Path, category: str, views_per_model: int, channel_order: str = "bgr",
                    split: tuple[float, float, float] = (0.8, 0.1, 0.1), seed: int = 0,
                    distance: float | None = None) -> Path:
    """Convert Chen's hdf5 to a navpose dataset (masks from alpha, else from non-white pixels)."""
    spec = category_spec(category)
    images, poses = read_chen_hdf5(path, channel_order)
    n, size = images.shape[0], images.shape[1]
    if views_per_model < 1 or n % views_per_model:
        raise InvalidInputError(f"{path} holds {n} images, not a multiple of views_per_model={views_per_model}; "
                                "give the number of contiguous views per model (Chen used 2592)")
    n_models = n // views_per_model
    d = spec.distance if distance is None else distance
    intr = Intrinsics.chen(size)
    meta = {"category": category, "image_size": size, "intrinsics": intr.matrix(), "background": "white",
            "pose_convention": "navpose-v1", "unit": "bbox_diagonal", "distance": d, "purpose": "generator",
            "instances": n_models, "views": views_per_model, "seed": seed,
            "splits": split_ids(n_models, split, seed), "generator": f"converted from Chen et al. hdf5 {Path(path).name}",
            "channel_order_source": channel_order}
    writer = DatasetWriter(out, meta)
    if writer.complete:
        return Path(out)
    state = np.zeros((n, 6))
    state[:, 0] = [azimuth_from_chen(a) for a in poses[:, 1]]
    state[:, 1] = np.radians(poses[:, 0])
    state[:, 5] = 1.0
    rot, t = synth_state_to_camera_pose(torch.from_numpy(state), intr, d)
    for m in range(n_models):
        recs = []
        for v in range(views_per_model):
            k = m * views_per_model + v
            img = images[k]
            if img.shape[-1] == 4:
                alpha = img[..., 3]
                rgb = img[..., :3].copy()
                rgb[alpha == 0] = 255
                mask = np.where(alpha > 127, 255, 0).astype(np.uint8)
            else:
                rgb = img
                mask = np.where((rgb < 250).any(-1), 255, 0).astype(np.uint8)
            ip, mp = writer.write_view(m, v, rgb, mask)
            recs.append(Record(ip, mp, m, v, state[k].tolist(), rot[k].tolist(), t[k].tolist()))
        writer.finish_instance(m, recs)
    writer.finalise(list(range(n_models)))
    return Path(out)
