"""The navpose dataset format (version 1): meta, records, writer and reader (docs/dataset_format.md).

Convention: ``state`` = [azimuth, elevation, in-plane, tx, ty, s] (radians, normalised image units,
unitless; :mod:`navpose_core.state`); ``R`` (3x3) and ``t`` (3) the object's camera-frame pose in
the OpenCV camera (x right, y down, z forward), ``t`` in the unit named by ``meta["unit"]``
(``"bbox_diagonal"`` for synthetic data). Images are RGB PNG (RGBA with ``background:
"transparent"``, the RGB then still composited on white), masks single-channel PNG, 0 / 255.

Writing is resumable: ``meta.json`` first, then per instance its images and, last, its
``parts/<instance>.jsonl``; ``records.jsonl`` and the ``COMPLETE`` marker are written at the end.
A folder holding a dataset with a different meta is refused.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from navpose_core.errors import DatasetError, InvalidInputError
from navpose_core.io import atomic_write_bytes, atomic_write_json, encode_png

FORMAT_NAME = "navpose-dataset"
FORMAT_VERSION = 1
COMPLETE = "COMPLETE"
SPLITS: tuple[str, ...] = ("train", "val", "test")



def check_split(split: tuple[float, ...]) -> tuple[float, float, float]:
    if len(split) != 3 or any(not np.isfinite(f) or f < 0 for f in split) or abs(sum(split) - 1.0) > 1e-6:
        raise InvalidInputError(f"split {tuple(split)} must be three non-negative fractions (train, val, test) "
                                "summing to 1, e.g. 0.8,0.1,0.1")
    return (float(split[0]), float(split[1]), float(split[2]))


def split_ids(n: int, split: tuple[float, float, float], seed: int) -> dict[str, list[int]]:
    """Instance ids per split: a seeded permutation cut by the fractions (train takes the rounding rest)."""
    check_split(split)
    perm = np.random.default_rng(np.random.SeedSequence([seed, 0x5EED])).permutation(n)
    n_val = int(round(split[1] * n))
    n_test = int(round(split[2] * n))
    n_train = n - n_val - n_test
    if n_train < 0 or (split[0] > 0 and n_train == 0):
        raise InvalidInputError(f"{n} instances are too few for the split {split}; make more instances")
    cuts = {"train": perm[:n_train], "val": perm[n_train:n_train + n_val], "test": perm[n_train + n_val:]}
    return {k: sorted(int(i) for i in cuts[k]) for k in SPLITS}

@dataclass(frozen=True)
class Record:
    """One image of a dataset. Convention: see the module docstring."""

    image: str
    mask: str
    instance: int
    view: int
    state: list[float]
    R: list[list[float]]
    t: list[float]

    def to_json(self) -> str:
        return json.dumps(asdict(self), separators=(",", ":"))

    @classmethod
    def from_json(cls, line: str, where: str = "") -> "Record":
        try:
            d = json.loads(line)
            rec = cls(image=str(d["image"]), mask=str(d["mask"]), instance=int(d["instance"]), view=int(d["view"]),
                      state=[float(x) for x in d["state"]], R=[[float(x) for x in row] for row in d["R"]],
                      t=[float(x) for x in d["t"]])
        except (KeyError, TypeError, ValueError, json.JSONDecodeError) as exc:
            raise DatasetError(f"malformed record {where}: {exc}; each line of records.jsonl needs image, mask, "
                               "instance, view, state (6), R (3x3), t (3)") from exc
        if len(rec.state) != 6 or len(rec.t) != 3 or len(rec.R) != 3 or any(len(r) != 3 for r in rec.R):
            raise DatasetError(f"malformed record {where}: state must have 6 values, R 3x3, t 3")
        return rec


def image_name(instance: int, view: int) -> str:
    return f"{instance:05d}_{view:05d}.png"


def read_meta(root: Path) -> dict[str, Any] | None:
    path = Path(root) / "meta.json"
    if not path.exists():
        return None
    try:
        meta = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise DatasetError(f"{path} is not readable JSON ({exc}); delete the folder or pick another --out") from exc
    if not isinstance(meta, dict) or meta.get("format") != FORMAT_NAME:
        raise DatasetError(f"{path} is not a navpose dataset meta (format != {FORMAT_NAME!r}); pick another --out")
    return meta


def _meta_difference(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    keys = sorted(set(a) | set(b))
    return [k for k in keys if json.dumps(a.get(k), sort_keys=True) != json.dumps(b.get(k), sort_keys=True)]


class DatasetWriter:
    """Writes (or resumes) a navpose dataset in ``root``.

    Convention: an existing ``root`` must be empty or hold a dataset with exactly this ``meta``
    (then finished instances are kept and the rest is written again).
    """

    def __init__(self, root: Path, meta: dict[str, Any]) -> None:
        self.root = Path(root)
        self.meta = dict(meta, format=FORMAT_NAME, version=FORMAT_VERSION)
        self._open()

    def _open(self) -> None:
        root = self.root
        if root.exists() and not root.is_dir():
            raise DatasetError(f"output {root} is a file, not a folder; pick another --out")
        existing = read_meta(root) if root.exists() else None
        if existing is None and root.exists() and any(root.iterdir()):
            raise DatasetError(f"output folder {root} is not empty and holds no navpose dataset; "
                               "pick an empty or new folder for --out")
        if existing is not None:
            diff = _meta_difference(existing, json.loads(json.dumps(self.meta)))
            if diff:
                raise DatasetError(
                    f"output folder {root} already holds another dataset (meta differs in: {', '.join(diff)}); "
                    "pick another --out, or repeat the exact command that made it to resume it"
                )
        for sub in ("images", "masks", "parts"):
            try:
                (root / sub).mkdir(parents=True, exist_ok=True)
            except OSError as exc:
                raise DatasetError(f"cannot create {root / sub}: {exc.strerror or exc}; check permissions") from exc
        if existing is None:
            atomic_write_json(root / "meta.json", self.meta, DatasetError)

    @property
    def complete(self) -> bool:
        return (self.root / COMPLETE).exists()

    def finished_instances(self) -> set[int]:
        return {int(p.stem) for p in (self.root / "parts").glob("*.jsonl") if p.stem.isdigit()}

    def write_view(self, instance: int, view: int, image: np.ndarray, mask: np.ndarray) -> tuple[str, str]:
        """Write one view's image (uint8 RGB/RGBA) and mask (uint8 0/255); returns their relative paths."""
        name = image_name(instance, view)
        atomic_write_bytes(self.root / "images" / name, encode_png(image), DatasetError)
        atomic_write_bytes(self.root / "masks" / name, encode_png(mask), DatasetError)
        return f"images/{name}", f"masks/{name}"

    def finish_instance(self, instance: int, records: list[Record]) -> None:
        """Mark an instance done (its records file is written last, atomically)."""
        data = "".join(r.to_json() + "\n" for r in records).encode()
        atomic_write_bytes(self.root / "parts" / f"{instance:05d}.jsonl", data, DatasetError)

    def finalise(self, instances: list[int], before_complete: Callable[[], None] | None = None) -> None:
        """Join the per-instance records into records.jsonl, run ``before_complete`` (an export),
        and write COMPLETE last."""
        lines: list[str] = []
        for i in sorted(instances):
            path = self.root / "parts" / f"{i:05d}.jsonl"
            if not path.exists():
                raise DatasetError(f"instance {i} of {self.root} was never finished; run the same command again to resume")
            lines.append(path.read_text())
        atomic_write_bytes(self.root / "records.jsonl", "".join(lines).encode(), DatasetError)
        if before_complete is not None:
            before_complete()
        shutil.rmtree(self.root / "parts", ignore_errors=True)
        atomic_write_bytes(self.root / COMPLETE, b"", DatasetError)


def read_dataset(root: Path, require_complete: bool = True) -> tuple[dict[str, Any], list[Record]]:
    """(meta, records) of a complete dataset; an incomplete or foreign folder is a clear error."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"dataset folder {root} does not exist; check the path")
    meta = read_meta(root)
    if meta is None:
        raise DatasetError(f"{root} has no meta.json: not a navpose dataset (docs/dataset_format.md)")
    if int(meta.get("version", -1)) != FORMAT_VERSION:
        raise DatasetError(f"{root} is dataset format version {meta.get('version')}, this navpose reads "
                           f"version {FORMAT_VERSION}; convert or re-create it")
    if require_complete and not (root / COMPLETE).exists():
        raise DatasetError(f"{root} is unfinished (no {COMPLETE} marker); run the command that made it again to resume")
    path = root / "records.jsonl"
    try:
        text = path.read_text()
    except OSError as exc:
        raise DatasetError(f"cannot read {path}: {exc.strerror or exc}") from exc
    records = [Record.from_json(line, f"{path}:{k + 1}") for k, line in enumerate(text.splitlines()) if line.strip()]
    return meta, records


def split_instances(meta: dict[str, Any], split: str) -> list[int]:
    if split not in SPLITS:
        raise DatasetError(f"unknown split {split!r}; valid splits: {', '.join(SPLITS)}")
    splits = meta.get("splits")
    if not isinstance(splits, dict) or split not in splits:
        raise DatasetError(f"meta.json has no splits[{split!r}]; the dataset must list instance ids per split")
    return [int(i) for i in splits[split]]
