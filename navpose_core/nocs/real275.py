"""The NOCS REAL275 test set with Chen et al.'s precomputed NOCS detections, as the reference reads it.

Layout (``prepare_datasets.sh`` of vnav/nof)::

    ROOT/nocs_det/results_real_test_scene_<k>_<xxxx>.pkl   one per image: pred_bboxes, pred_class_ids,
                                                            pred_scores, pred_RTs, pred_scales,
                                                            pred_mask (H, W, N), gt_* keys, image_path
    ROOT/real_test/scene_<k>/<xxxx>_color.png (+ _mask.png, _meta.txt, _coord.png, _depth.png)

The image of a detection file is ``image_path`` with its ``data/real/test`` prefix replaced by
``ROOT/real_test`` plus ``_color.png`` (vnav ``runner.py`` l.118); without ``image_path`` it is
derived from the file name. Files are read in sorted order, optionally every ``skip``-th (vnav's
default config uses 20; navpose's default is 1, every image). Each detection is cropped with
:func:`navpose_core.crop_camera.crop_object` (its predicted mask, its box).

Bad input: a missing or unreadable file, a corrupt pickle, an undecodable image or a mask of the
wrong size raise an error naming the file (``on_error="raise"``, the default) or, with
``on_error="skip"``, are recorded in :attr:`Real275Dataset.skipped` with the reason; per-detection
problems (empty mask, unknown class id) are handled the same way. Nothing is dropped silently.

Convention: class ids 1..6 = bottle, bowl, camera, can, laptop, mug; images RGB; boxes
(y1, x1, y2, x2) pixels; the NOCS REAL275 intrinsics apply (:data:`navpose_core.crop_camera.REAL275_INTRINSICS`).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np
from torch import Tensor

from navpose_core.crop_camera import RENDER_SIZE, CropInfo, crop_object
from navpose_core.errors import ConfigError, DatasetError, ImageError, NavposeError
from navpose_core.io import read_image
from navpose_core.metrics.nocs_scorer import CATEGORIES, SYNSET_NAMES
from navpose_core.safe_pickle import safe_load

DET_DIR = "nocs_det"
IMAGE_DIR = "real_test"
_NAME = re.compile(r"^results_real_test_(scene_\d+)_(\d+)\.pkl$")
_DET_KEYS = ("pred_bboxes", "pred_class_ids", "pred_scores", "pred_mask")


@dataclass
class ImageRecord:
    """One detection file: its path, its image and the raw record (exported with the poses).

    Convention: ``record`` is the file's dict as read (numpy arrays, ``pred_mask`` (H, W, N)).
    """

    det_file: Path
    image_path: Path
    record: dict[str, Any]

    @property
    def name(self) -> str:
        """The result file name: the detection file's name (``results_real_test_scene_k_xxxx.pkl``)."""
        return self.det_file.name


@dataclass
class Detection:
    """One detected object ready for the navigation: the target crop and what maps the pose back.

    Convention: ``crop`` (3, S, S) RGB in [-1, 1]; ``det_index`` indexes the record's pred_* arrays.
    """

    crop: Tensor
    crop_info: CropInfo
    category: str
    class_id: int
    det_index: int
    score: float
    image: ImageRecord


@dataclass
class Real275Image:
    record: ImageRecord
    detections: list[Detection]


@dataclass(frozen=True)
class SkippedItem:
    file: str
    det_index: int | None
    reason: str


@dataclass
class Real275Dataset:
    """Iterate REAL275 test images and their detections (see the module docstring).

    ``categories``: only detections of these classes (None: all six).
    """

    root: Path
    categories: Sequence[str] | None = None
    size: int = RENDER_SIZE
    skip: int = 1
    on_error: str = "raise"
    skipped: list[SkippedItem] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.root = Path(self.root)
        if self.on_error not in ("raise", "skip"):
            raise ConfigError(f"on_error must be 'raise' or 'skip', got {self.on_error!r}")
        if self.skip < 1:
            raise ConfigError(f"skip must be >= 1 (1 = every image), got {self.skip}")
        if self.categories is not None:
            unknown = [c for c in self.categories if c not in CATEGORIES]
            if unknown:
                raise ConfigError(f"unknown REAL275 categories {unknown}; choose from {list(CATEGORIES)}")
        det = self.root / DET_DIR
        if not det.is_dir():
            raise DatasetError(
                f"{det}: missing; a REAL275 root holds nocs_det/ (Chen et al.'s detections) and real_test/ "
                "(the NOCS real test images)")
        self.files = sorted(p for p in det.iterdir() if p.suffix == ".pkl" and p.is_file())[:: self.skip]
        if not self.files:
            raise DatasetError(f"{det}: no .pkl detection files found")

    def __len__(self) -> int:
        return len(self.files)

    def image_path_of(self, det_file: Path, record: dict[str, Any]) -> Path:
        base = self.root / IMAGE_DIR
        ip = record.get("image_path")
        if isinstance(ip, bytes):
            ip = ip.decode("latin1")
        if isinstance(ip, str) and ip:
            rel = ip.replace("\\", "/")
            for prefix in ("data/real/test/", "data/real/test"):
                if rel.startswith(prefix):
                    rel = rel[len(prefix):]
                    break
            return base / (rel.lstrip("/") + "_color.png")
        m = _NAME.match(det_file.name)
        if not m:
            raise DatasetError(
                f"{det_file}: no 'image_path' key and the name is not results_real_test_scene_<k>_<xxxx>.pkl; "
                "cannot find its image")
        return base / m.group(1) / f"{m.group(2)}_color.png"

    def _fail(self, exc: NavposeError, file: Path, det_index: int | None) -> None:
        if self.on_error == "raise":
            raise exc
        self.skipped.append(SkippedItem(file.name, det_index, str(exc)))

    def load(self, index: int) -> Real275Image | None:
        """The index-th image and its detections; None if the whole image was skipped."""
        det_file = self.files[index]
        try:
            record = safe_load(det_file)
            if not isinstance(record, dict):
                raise DatasetError(f"{det_file}: expected a dict, got {type(record).__name__}")
            missing = [k for k in _DET_KEYS if k not in record]
            if missing:
                raise DatasetError(f"{det_file}: missing keys {missing}; a nocs_det file needs {list(_DET_KEYS)}")
            image_path = self.image_path_of(det_file, record)
            if not image_path.is_file():
                raise DatasetError(f"{image_path}: image not found (for {det_file.name}); check ROOT/real_test")
            image = read_image(image_path, "rgb")
            masks = np.asarray(record["pred_mask"])
            ids = np.asarray(record["pred_class_ids"]).reshape(-1)
            boxes = np.asarray(record["pred_bboxes"]).reshape(-1, 4) if len(ids) else np.zeros((0, 4))
            scores = np.asarray(record["pred_scores"]).reshape(-1)
            if masks.ndim == 2 and len(ids) == 1:
                masks = masks[:, :, None]
            if len(ids) and (masks.ndim != 3 or masks.shape[:2] != image.shape[:2] or masks.shape[2] != len(ids)):
                raise DatasetError(
                    f"{det_file}: pred_mask has shape {masks.shape}, expected (H, W, N) = "
                    f"{image.shape[:2] + (len(ids),)} for the {image.shape[1]}x{image.shape[0]} image and {len(ids)} detections")
            if len(boxes) != len(ids) or len(scores) != len(ids):
                raise DatasetError(f"{det_file}: {len(ids)} class ids but {len(boxes)} boxes and {len(scores)} scores")
        except NavposeError as exc:
            self._fail(exc, det_file, None)
            return None
        rec = ImageRecord(det_file, image_path, record)
        detections: list[Detection] = []
        for i, cid in enumerate(ids.tolist()):
            try:
                if not (1 <= int(cid) < len(SYNSET_NAMES)):
                    raise DatasetError(
                        f"{det_file}: detection {i} has unknown class id {cid}; expected 1..6 = {', '.join(CATEGORIES)}")
                cat = SYNSET_NAMES[int(cid)]
                if self.categories is not None and cat not in self.categories:
                    continue
                crop, info = crop_object(image, masks[:, :, i], boxes[i], size=self.size)
            except ImageError as exc:
                self._fail(ImageError(f"{det_file}: detection {i}: {exc}"), det_file, i)
                continue
            except NavposeError as exc:
                self._fail(exc, det_file, i)
                continue
            detections.append(Detection(crop, info, cat, int(cid), i, float(scores[i]), rec))
        return Real275Image(rec, detections)

    def __iter__(self) -> Iterator[Real275Image]:
        for k in range(len(self.files)):
            item = self.load(k)
            if item is not None:
                yield item

    def iter_detections(self) -> Iterator[Detection]:
        for item in self:
            yield from item.detections
