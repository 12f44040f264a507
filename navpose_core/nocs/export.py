"""Write navpose's poses as NOCS ``results_*.pkl`` files, so the community scorer runs on them unchanged.

Each file is the image's detection record (gt_*, pred_* and image_path keys as NOCS/Chen wrote
them) plus ``pred_RTs_ours`` (Np, 4, 4): the evaluated pose of each detection, zeros for
detections that were not evaluated (as vnav writes them; the fixed scorer never counts these,
the reference scorer counts their NaN errors as matches, see :mod:`navpose_core.metrics.nocs_scorer`).
``pred_mask`` is dropped by default (NOCS's own results files have none; it is large).

Convention: poses are camera-from-object ``[[R, t], [0, 0, 0, 1]]`` with a pure rotation R and t in
metres (OpenCV camera); files are pickle protocol 4 of numpy arrays and builtins only, written
atomically (:func:`navpose_core.io.atomic_path`).
"""

from __future__ import annotations

import os
import pickle
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from navpose_core.errors import DatasetError, InvalidInputError
from navpose_core.io import atomic_path

REQUIRED_KEYS = ("gt_class_ids", "gt_RTs", "gt_scales", "pred_bboxes", "pred_class_ids", "pred_scores",
                 "pred_RTs", "pred_scales")


def results_name(scene: str, image_id: str | int) -> str:
    """``results_real_test_<scene>_<xxxx>.pkl`` (NOCS ``detect_eval`` naming)."""
    idx = f"{int(image_id):04d}" if isinstance(image_id, int) or str(image_id).isdigit() else str(image_id)
    return f"results_real_test_{scene}_{idx}.pkl"


def _plain(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        if value.dtype == object:
            raise InvalidInputError("object arrays cannot be exported; NOCS result files hold numeric arrays only")
        return value
    if isinstance(value, (np.floating, np.integer, np.bool_)):
        return value.item()
    if isinstance(value, (str, bytes, int, float, bool)) or value is None:
        return value
    if isinstance(value, (list, tuple)):
        return type(value)(_plain(v) for v in value)
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    raise InvalidInputError(f"cannot export a {type(value).__name__} into a NOCS result file; use numpy arrays")


def write_result(record: Mapping[str, Any], poses: Mapping[int, np.ndarray], out_dir: str | os.PathLike[str],
                 name: str, keep_mask: bool = False) -> Path:
    """Write ``out_dir/name`` = ``record`` + ``pred_RTs_ours`` built from ``poses`` {detection index: (4, 4)}."""
    if not name.startswith("results_") or not name.endswith(".pkl"):
        raise InvalidInputError(f"result file name must be results_*.pkl (the scorer globs it), got {name!r}")
    missing = [k for k in REQUIRED_KEYS if k not in record]
    if missing:
        raise DatasetError(f"{name}: the detection record lacks {missing}; the NOCS scorer needs {list(REQUIRED_KEYS)}")
    n = len(np.asarray(record["pred_class_ids"]).reshape(-1))
    ours = np.zeros((n, 4, 4), dtype=np.float64)
    for i, rt in poses.items():
        if not 0 <= int(i) < n:
            raise InvalidInputError(f"{name}: pose for detection {i}, but the record has {n} detections")
        rt = np.asarray(rt, dtype=np.float64)
        if rt.shape != (4, 4) or not np.isfinite(rt).all():
            raise InvalidInputError(f"{name}: pose of detection {i} must be a finite (4, 4) matrix, got shape {rt.shape}")
        ours[int(i)] = rt
    out = {k: _plain(v) for k, v in record.items() if keep_mask or k != "pred_mask"}
    out["pred_RTs_ours"] = ours
    if "gt_handle_visibility" not in out:
        out["gt_handle_visibility"] = np.ones(len(np.asarray(record["gt_class_ids"]).reshape(-1)), dtype=np.int64)
    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    path = d / name
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        pickle.dump(out, f, protocol=4)
    return path
