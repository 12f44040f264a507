"""Reading navpose datasets for training: a torch Dataset per split and a Lightning DataModule.

Convention: each item is a dict ``{"image": (3, S, S) float32 RGB in [-1, 1] on white,
"mask": (1, S, S) float32 in {0, 1}, "state": (6,) float32 (az, el, ip, tx, ty, s),
"R": (3, 3) float32, "t": (3,) float32, "instance": int, "category": str, "index": int}``; ``index`` is the
item's position in its split (the target's identity: records of ``navpose test`` are keyed and ordered by it,
on one process or several, and two policies' records match by it). Splits are by instance
as listed in ``meta.json``: test instances never appear in training. With ``image_size`` set, S is that
size: images are resized with area averaging (bilinear when enlarged), masks with nearest neighbours;
the state is unchanged (its translation is in normalised image units, independent of the pixel size).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import lightning as L
import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader, Dataset

from navpose_core.data.format import SPLITS, Record, read_dataset, split_instances
from navpose_core.data.sharding import evaluation_sampler
from navpose_core.errors import ImageError, InvalidInputError
from navpose_core.io import image_to_tensor, read_image


DATASET_HINT = "is the dataset complete? re-create it or replace the file"


class NavposeDataset(Dataset[dict[str, Any]]):
    """One split of a complete navpose dataset folder."""

    def __init__(self, root: str | Path, split: str = "train", image_size: int | None = None) -> None:
        if image_size is not None and image_size < 8:
            raise InvalidInputError(f"image_size must be >= 8 pixels (or None to keep the dataset's), got {image_size}")
        self.root = Path(root)
        self.meta, records = read_dataset(self.root)
        self.split = split
        ids = set(split_instances(self.meta, split))
        self.records: list[Record] = [r for r in records if r.instance in ids]
        self.category = str(self.meta.get("category", ""))
        self.size = int(self.meta["image_size"])
        self.image_size = int(image_size) if image_size is not None else self.size

    def __len__(self) -> int:
        return len(self.records)

    @property
    def instances(self) -> list[int]:
        return sorted({r.instance for r in self.records})

    def __getitem__(self, index: int) -> dict[str, Any]:
        r = self.records[index]
        image = read_image(self.root / r.image, hint=DATASET_HINT)
        mask = read_image(self.root / r.mask, hint=DATASET_HINT)
        if image.ndim != 3 or image.shape[:2] != (self.size, self.size):
            raise ImageError(f"{self.root / r.image} has shape {image.shape}, meta says {self.size}x{self.size} RGB")
        if mask.ndim != 2 or mask.shape != (self.size, self.size):
            raise ImageError(f"{self.root / r.mask} must be a single-channel {self.size}x{self.size} mask, got {mask.shape}")
        if self.image_size != self.size:
            import cv2

            side = (self.image_size, self.image_size)
            shrink = self.image_size < self.size
            image = cv2.resize(image, side, interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
            mask = cv2.resize(mask, side, interpolation=cv2.INTER_NEAREST)
        return {
            "image": image_to_tensor(image),
            "mask": torch.from_numpy((mask > 127).astype(np.float32))[None],
            "state": torch.tensor(r.state, dtype=torch.float32),
            "R": torch.tensor(r.R, dtype=torch.float32),
            "t": torch.tensor(r.t, dtype=torch.float32),
            "instance": r.instance,
            "category": self.category,
            "index": int(index),
        }


class NavposeDataModule(L.LightningDataModule):
    """Train / val / test loaders of a navpose dataset folder (split by instance).

    Args:
        root: the dataset folder (written by ``navpose data synth`` or ``navpose data convert``).
        batch_size, num_workers, seed, drop_last: the loaders' settings.
        augment: e.g. :func:`navpose_core.data.augment.make_augmentation`, applied to the training
            batches' images after they reach the device; val/test are never augmented.
        image_size: resize images and masks to this side as they are read (give the generator's size,
            e.g. 32, for a 64 px dataset); None keeps the dataset's size.
    """

    def __init__(self, root: str | Path, batch_size: int = 64, num_workers: int = 0, augment: nn.Module | None = None,
                 seed: int = 0, drop_last: bool = False, image_size: int | None = None) -> None:
        super().__init__()
        if batch_size < 1 or num_workers < 0:
            raise InvalidInputError(f"batch_size ({batch_size}) must be >= 1 and num_workers ({num_workers}) >= 0")
        self.root = Path(root)
        self.batch_size = batch_size
        self.num_workers = num_workers
        self.augment = augment
        self.seed = seed
        self.drop_last = drop_last
        if image_size is not None and image_size < 8:
            raise InvalidInputError(f"image_size must be >= 8 pixels (or None to keep the dataset's), got {image_size}")
        self.image_size = image_size
        self.datasets: dict[str, NavposeDataset] = {}

    def dataset_image_size(self) -> int:
        """The side of the images stored in the folder (``meta.json``), before any resizing."""
        meta, _ = read_dataset(self.root)
        return int(meta["image_size"])

    def setup(self, stage: str | None = None) -> None:
        for split in SPLITS:
            if split not in self.datasets:
                self.datasets[split] = NavposeDataset(self.root, split, self.image_size)

    def _loader(self, split: str, shuffle: bool) -> DataLoader:
        """Training: shuffled; val/test: in order, each DDP process its batches (:mod:`navpose_core.data.sharding`)."""
        self.setup()
        ds = self.datasets[split]
        gen = torch.Generator().manual_seed(self.seed) if shuffle else None
        sampler = None if shuffle else evaluation_sampler(ds, self.trainer, self.batch_size,
                                                          f"{split} images")
        return DataLoader(ds, batch_size=self.batch_size, shuffle=shuffle, num_workers=self.num_workers, generator=gen,
                          sampler=sampler, drop_last=self.drop_last and shuffle,
                          persistent_workers=self.num_workers > 0)

    def train_dataloader(self) -> DataLoader:
        return self._loader("train", shuffle=True)

    def val_dataloader(self) -> DataLoader:
        return self._loader("val", shuffle=False)

    def test_dataloader(self) -> DataLoader:
        return self._loader("test", shuffle=False)

    def on_after_batch_transfer(self, batch: dict[str, Any], dataloader_idx: int) -> dict[str, Any]:
        trainer = self.trainer  # a LightningDataModule's trainer (it has no ``_trainer``)
        if self.augment is not None and trainer is not None and trainer.training:
            batch = dict(batch, image=self.augment(batch["image"]))
        return batch
