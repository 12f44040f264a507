"""Unposed image datasets for GRAF training: CARLA folder, CelebA folder, navpose dataset format (images only).

Convention: items are float tensors (3, S, S), RGB, values in [-1, 1]; RGBA images are composited onto
white; resizing uses area interpolation (OpenCV ``INTER_AREA``). Layouts:

* ``carla``: a folder of PNG images (GRAF's ``data/carla/*.png``), any file names, searched recursively.
* ``celeba``: a folder of JPG/PNG images; each is centre-cropped to a square of side ``crop`` (GRAF: 108 for
  CelebA's 178 x 218 images; ``None`` = the shorter side), then resized.
* ``navpose``: a navpose dataset folder (``docs/dataset_format.md``): the images of the chosen split; poses
  are ignored (GRAF learns from unposed images and the known pose distribution).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import torch
from torch import Tensor
from torch.utils.data import Dataset

from navpose_core.errors import DatasetError, ImageError
from navpose_core.io import read_image, uint8_to_signed

LAYOUTS: tuple[str, ...] = ("carla", "celeba", "navpose")
_IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg"}


def centre_crop(image: np.ndarray, crop: int | None) -> np.ndarray:
    h, w = image.shape[:2]
    side = min(h, w) if crop is None else int(crop)
    if side > min(h, w):
        raise ImageError(f"centre crop {side} is larger than the image ({w} x {h}); use a smaller crop")
    y0, x0 = (h - side) // 2, (w - side) // 2
    return image[y0:y0 + side, x0:x0 + side]


def to_tensor(image: np.ndarray, size: int) -> Tensor:
    """RGB uint8 (H, W, 3) -> (3, size, size) in [-1, 1] (square images expected; area resize)."""
    if image.shape[0] != size or image.shape[1] != size:
        interp = cv2.INTER_AREA if image.shape[0] > size else cv2.INTER_LINEAR
        image = cv2.resize(image, (size, size), interpolation=interp)
    return uint8_to_signed(torch.from_numpy(np.ascontiguousarray(image)).permute(2, 0, 1))


class ImageFolderDataset(Dataset[Tensor]):
    """Unposed training images, decoded once and kept in memory at the training size.

    Args:
        root: the dataset folder.
        layout: ``carla``, ``celeba`` or ``navpose`` (see the module docstring).
        image_size: side of the returned images.
        crop: centre-crop side for ``celeba`` (``None``: the shorter side); non-square ``carla`` images are
            centre-cropped to their shorter side.
        split: the split of a ``navpose`` dataset.
        limit: use at most this many images (the first ones in sorted order).
    """

    def __init__(self, root: str | Path, layout: str = "carla", image_size: int = 64, crop: int | None = 108,
                 split: str = "train", limit: int | None = None) -> None:
        root = Path(root)
        if layout not in LAYOUTS:
            raise DatasetError(f"unknown image layout {layout!r}; choose one of {', '.join(LAYOUTS)}")
        if not root.is_dir():
            raise DatasetError(f"image folder {root} does not exist; check the path")
        self.root, self.layout, self.image_size = root, layout, int(image_size)
        paths = self._paths(root, layout, split)
        if limit is not None:
            paths = paths[: int(limit)]
        if not paths:
            raise DatasetError(f"{root} holds no training images for layout {layout!r}"
                               + (" (expected *.png files)" if layout == "carla" else ""))
        self.paths = paths
        images = []
        for p in paths:
            img = read_image(p, "rgb")
            img = centre_crop(img, crop if layout == "celeba" else None) if (layout == "celeba" or img.shape[0] != img.shape[1]) else img
            images.append(to_tensor(img, self.image_size))
        self.images = torch.stack(images)

    @staticmethod
    def _paths(root: Path, layout: str, split: str) -> list[Path]:
        if layout == "carla":
            return sorted(root.rglob("*.png"))
        if layout == "celeba":
            return sorted(p for p in root.rglob("*") if p.suffix.lower() in _IMAGE_SUFFIXES)
        from navpose_core.data.format import read_dataset, split_instances

        meta, records = read_dataset(root)
        keep = set(split_instances(meta, split))
        return [root / r.image for r in records if r.instance in keep]

    def __len__(self) -> int:
        return int(self.images.shape[0])

    def __getitem__(self, index: int) -> Tensor:
        return self.images[index]
