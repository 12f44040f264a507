"""Two-view training pairs for the voxel generator, from a navpose dataset folder or Chen et al.'s hdf5.

Convention: an item is ``{"A": (3, S, S), "B": (3, S, S), "rotation_B": (3,), "instance": int}``:
two views of the same instance, images float in [-1, 1] on a white background, in the file's
colour order (navpose folders are RGB; Chen's hdf5 is BGR), ``rotation_B`` the state rotation
(azimuth, elevation, in-plane = 0) of view B in radians. View A is item ``index``; view B is drawn
uniformly among the instance's views with ``torch``'s global RNG (seed it: ``seed_everything``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Literal

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor
from torch.utils.data import Dataset
from tqdm import tqdm

from navpose_core.errors import DatasetError
from navpose_core.io import read_image
from navpose_voxel.mapping import chen_pose_to_rotation

Split = Literal["train", "val", "test"]


def to_model_images(images: np.ndarray, image_size: int) -> Tensor:
    """uint8 (N, H, W, 3|4) -> float (N, 3, S, S) in [-1, 1]; alpha 0 -> white; resized (antialiased)."""
    x = torch.from_numpy(np.ascontiguousarray(images))
    if x.ndim != 4 or x.shape[-1] not in (3, 4):
        raise DatasetError(f"images must be (N, H, W, 3|4) uint8, got {tuple(x.shape)}")
    x = x.permute(0, 3, 1, 2).float() / 255.0
    if x.shape[1] == 4:  # as Chen's loader: pixels with alpha 0 become white
        x = torch.where(x[:, 3:4] == 0, torch.ones_like(x[:, :3]), x[:, :3])
    if x.shape[-1] != image_size or x.shape[-2] != image_size:
        x = F.interpolate(x, size=(image_size, image_size), mode="bilinear", align_corners=False, antialias=True)
    return (x * 2.0 - 1.0).clamp(-1.0, 1.0)


class _PairDataset(Dataset):
    images: Tensor  # (N, 3, S, S)
    rotations: Tensor  # (N, 3)
    instances: Tensor  # (N,)
    groups: dict[int, Tensor]

    def _index_groups(self) -> None:
        self.groups = {}
        for inst in torch.unique(self.instances).tolist():
            self.groups[int(inst)] = torch.nonzero(self.instances == inst).flatten()
        if any(len(v) < 2 for v in self.groups.values()):
            raise DatasetError("every instance needs at least 2 views to form training pairs")

    def __len__(self) -> int:
        return int(self.images.shape[0])

    def __getitem__(self, index: int) -> dict[str, Tensor | int]:
        inst = int(self.instances[index])
        views = self.groups[inst]
        j = int(views[torch.randint(len(views), (1,)).item()])
        return {"A": self.images[index], "B": self.images[j], "rotation_B": self.rotations[j], "instance": inst}


class NavposePairDataset(_PairDataset):
    """Pairs from a navpose dataset folder (``docs/dataset_format.md``, version 1), one split.

    Args:
        root: the dataset folder (``meta.json``, ``records.jsonl``, ``images/``, ``COMPLETE``).
        split: which instance split to read.
        image_size: side the images are resized to (the generator's ``image_size``).
    """

    def __init__(self, root: str | Path, split: Split = "train", image_size: int = 32) -> None:
        self.root = Path(root)
        meta_path = self.root / "meta.json"
        if not meta_path.is_file():
            raise DatasetError(f"{str(self.root)!r} has no meta.json; give a navpose dataset folder "
                               "(make one with `navpose data synth` or plugins/generator_voxel/scripts/synth_data.py)")
        if not (self.root / "COMPLETE").exists():
            raise DatasetError(f"{str(self.root)!r} has no COMPLETE marker: the dataset was not finished; re-create it")
        meta = json.loads(meta_path.read_text())
        if meta.get("format") != "navpose-dataset" or meta.get("version") != 1:
            raise DatasetError(f"{str(meta_path)!r} says format {meta.get('format')!r} version {meta.get('version')!r}; "
                               "expected 'navpose-dataset' version 1")
        self.meta = meta
        self.category = str(meta.get("category", "unknown"))
        wanted = set(int(i) for i in meta.get("splits", {}).get(split, []))
        if not wanted:
            raise DatasetError(f"{str(meta_path)!r} lists no instances for split {split!r}; splits are "
                               f"{ {k: len(v) for k, v in meta.get('splits', {}).items()} }")
        records = [json.loads(line) for line in (self.root / "records.jsonl").read_text().splitlines() if line.strip()]
        records = [r for r in records if int(r["instance"]) in wanted]
        arrays, rots, insts = [], [], []
        for r in tqdm(records, desc=f"reading {self.root.name}/{split}", leave=False):
            state = [float(v) for v in r["state"]]
            if abs(state[2]) > 1e-6 or abs(state[3]) > 1e-6 or abs(state[4]) > 1e-6 or abs(state[5] - 1) > 1e-6:
                raise DatasetError(f"record {r['image']!r} has state {state}: generator training needs centred renders "
                                   "(in-plane = tx = ty = 0, s = 1)")
            rgba = read_image(self.root / r["image"], "rgba")
            if meta.get("background") == "transparent" and r.get("mask"):
                rgba[..., 3] = read_image(self.root / r["mask"], "gray")
            arrays.append(rgba)
            rots.append([state[0], state[1], 0.0])
            insts.append(int(r["instance"]))
        if not arrays:
            raise DatasetError(f"{str(self.root)!r}: no records for split {split!r}")
        self.images = torch.cat([to_model_images(np.stack(arrays[i:i + 512]), image_size)
                                 for i in range(0, len(arrays), 512)])
        self.rotations = torch.tensor(rots, dtype=torch.float32)
        self.instances = torch.tensor(insts)
        self._index_groups()


class ChenHDF5PairDataset(_PairDataset):
    """Pairs from Chen et al.'s training hdf5 (``images`` N x H x W x 3|4 uint8, ``poses`` N x 2 (elevation,
    azimuth) degrees, views of a model contiguous, ``n_views`` per model). Colour order as stored (BGR).

    Args:
        path: the ``<category>.hdf5`` file.
        n_views: views per model (2592 in Chen's data).
        image_size: side the images are resized to.
        models: which model indices to read (default all); use disjoint sets for train and test.
    """

    def __init__(self, path: str | Path, n_views: int = 2592, image_size: int = 64,
                 models: list[int] | None = None) -> None:
        import h5py

        self.path = Path(path)
        if not self.path.is_file():
            raise DatasetError(f"Chen hdf5 file not found: {str(self.path)!r}")
        with h5py.File(self.path, "r") as f:
            for key in ("images", "poses"):
                if key not in f:
                    raise DatasetError(f"{str(self.path)!r} lacks dataset {key!r} (has {list(f.keys())})")
            n = int(f["images"].shape[0])
            if n % n_views:
                raise DatasetError(f"{str(self.path)!r} has {n} images, not a multiple of n_views={n_views}; "
                                   "pass the n_views the file was written with")
            models = list(range(n // n_views)) if models is None else models
            idx = np.concatenate([np.arange(m * n_views, (m + 1) * n_views) for m in models])
            images = f["images"][np.sort(idx)]
            poses = f["poses"][np.sort(idx)]
        self.images = to_model_images(images, image_size)
        self.rotations = chen_pose_to_rotation(torch.as_tensor(poses, dtype=torch.float32))
        self.instances = torch.as_tensor(np.sort(idx) // n_views)
        self._index_groups()
