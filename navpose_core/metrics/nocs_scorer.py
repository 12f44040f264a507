"""The NOCS pose metric (``compute_degree_cm_mAP`` in pose-only mode, as the paper evaluates REAL275).

Two modes:

* ``compat=True`` reproduces the reference scorer (vnav ``nocs/utils.py`` = NOCS + Chen et al.)
  number for number, defects included: the 3D IoU takes max/min of the (3, 8) corner array over
  axis 0, i.e. per *corner* over (x, y, z), an 8-dimensional "box" (NOCS_CVPR2019 issue #47);
  rotation errors are ``arccos`` without clipping, and NaN errors (e.g. an all-zero pose) pass the
  ``error > threshold -> skip`` test and so count as matches.
* the default mode fixes exactly those defects: the ordinary axis-aligned 3D IoU of the
  transformed corners (max/min per axis), the ``arccos`` argument clipped to [-1, 1], and NaN
  errors never match. Everything else (matching, filtering, AP) is identical.

Procedure (per image and class 1..6): predictions sorted by score; greedy 3D-IoU matching of
NOCS's own ``pred_RTs``/``pred_scales`` to GTs at IoU 0.1 (bottle/bowl/can and mug with hidden
handle: max over 20 rotations of the prediction about its y axis); only matched predictions and
GTs are kept (``use_matches_for_pose``); pose errors of the evaluated poses (``pred_RTs_ours``)
after dividing the 3x3 blocks by ``cbrt(det)``; symmetric classes and mug with hidden handle use
the angle between the object y axes; per (degree, shift) cell, each prediction in score order
takes the free GT with the smallest ``rot + shift`` error within both thresholds; VOC all-points
AP per class over the whole set (float32 recall); the last row is the mean of the six classes.

Convention: class ids 1..6 = bottle, bowl, camera, can, laptop, mug (0 = background); poses are
camera-from-object 4x4 ``[[s R, t], [0, 0, 0, 1]]`` with t in metres (OpenCV camera); rotation
errors in degrees, translation errors in cm (``100 * ||t1 - t2||``); ``pose_aps[row, d, s]`` with
rows 0 = BG (always 0), 1..6 = classes, 7 = mean; degree thresholds ``0..60`` then 360 (no limit),
shift thresholds ``0, 0.5, ..., 15`` cm then 10000 (no limit).

Intervals: the matching is per image, so the scorer keeps every image's matches and re-computes the APs on
``bootstrap_resamples`` resamples of the images (with replacement; seeded); ``ap_grid`` carries those resampled
grids, from which the report takes each AP's 95 % percentile interval.
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from navpose_core.errors import DatasetError, InvalidInputError
from navpose_core.metrics.ap import APGrid, sort_by_score, voc_ap_from_ranked
from navpose_core.safe_pickle import safe_load

SYNSET_NAMES: tuple[str, ...] = ("BG", "bottle", "bowl", "camera", "can", "laptop", "mug")
CATEGORIES: tuple[str, ...] = SYNSET_NAMES[1:]
SYMMETRIC_CATEGORIES: frozenset[str] = frozenset({"bottle", "bowl", "can"})
DEGREE_THRESHOLDS: tuple[float, ...] = tuple(float(d) for d in range(0, 61))
SHIFT_THRESHOLDS_CM: tuple[float, ...] = tuple(float(s) for s in np.linspace(0, 1, 31) * 15)
IOU_POSE_THRESHOLD = 0.1
NO_LIMIT_DEGREES = 360.0
NO_LIMIT_CM = 10000.0
_N_SYM_ROTATIONS = 20


# ---------------------------------------------------------------------------------------------
# one image's record


@dataclass
class ImageResult:
    """One image's NOCS result record (the keys of ``results_*.pkl``).

    Convention: see the module docstring; ``pred_bboxes`` (Np, 4) are (y1, x1, y2, x2) pixels.
    """

    name: str
    gt_class_ids: np.ndarray
    gt_RTs: np.ndarray
    gt_scales: np.ndarray
    gt_handle_visibility: np.ndarray
    pred_bboxes: np.ndarray
    pred_class_ids: np.ndarray
    pred_scores: np.ndarray
    pred_RTs: np.ndarray
    pred_scales: np.ndarray
    pred_RTs_ours: np.ndarray
    handle_visibility_defaulted: bool = False

    @classmethod
    def from_dict(cls, record: Mapping[str, Any], name: str, pose_key: str = "pred_RTs_ours") -> "ImageResult":
        """Validate a result dict; a missing ``gt_handle_visibility`` becomes ones (as the scorer)."""
        if not isinstance(record, Mapping):
            raise DatasetError(f"{name}: expected a dict of arrays, got {type(record).__name__}")
        required = ("gt_class_ids", "gt_RTs", "gt_scales", "pred_class_ids", "pred_scores", "pred_RTs",
                    "pred_scales", pose_key)
        missing = [k for k in required if k not in record]
        if missing:
            hint = (" (write the evaluated poses with navpose_core.nocs.export)" if pose_key in missing else "")
            raise DatasetError(f"{name}: missing keys {missing}; a NOCS result file needs {list(required)}{hint}")

        def arr(key: str, dtype: Any, tail: tuple[int, ...]) -> np.ndarray:
            a = np.asarray(record[key], dtype=dtype)
            if a.size == 0:
                a = a.reshape((0,) + tail)
            if a.shape[1:] != tail:
                raise DatasetError(f"{name}: '{key}' must have shape (N,{','.join(map(str, tail))}), got {a.shape}")
            return a

        gt_ids = arr("gt_class_ids", np.int64, ())
        ng = len(gt_ids)
        defaulted = "gt_handle_visibility" not in record
        hv = np.ones(ng, dtype=np.int64) if defaulted else arr("gt_handle_visibility", np.int64, ())
        pred_ids = arr("pred_class_ids", np.int64, ())
        npred = len(pred_ids)
        bboxes = (arr("pred_bboxes", np.float64, (4,)) if "pred_bboxes" in record
                  else np.zeros((npred, 4)))
        out = cls(
            name=name,
            gt_class_ids=gt_ids,
            gt_RTs=arr("gt_RTs", np.float64, (4, 4)),
            gt_scales=arr("gt_scales", np.float64, (3,)),
            gt_handle_visibility=hv,
            pred_bboxes=bboxes,
            pred_class_ids=pred_ids,
            pred_scores=arr("pred_scores", np.float64, ()),
            pred_RTs=arr("pred_RTs", np.float64, (4, 4)),
            pred_scales=arr("pred_scales", np.float64, (3,)),
            pred_RTs_ours=arr(pose_key, np.float64, (4, 4)),
            handle_visibility_defaulted=defaulted,
        )
        for key in ("gt_RTs", "gt_scales", "gt_handle_visibility"):
            if len(getattr(out, key)) != ng:
                raise DatasetError(f"{name}: '{key}' has {len(getattr(out, key))} rows but gt_class_ids has {ng}")
        for key in ("pred_bboxes", "pred_scores", "pred_RTs", "pred_scales", "pred_RTs_ours"):
            if len(getattr(out, key)) != npred:
                raise DatasetError(
                    f"{name}: '{key}' has {len(getattr(out, key))} rows but pred_class_ids has {npred}")
        for key, ids in (("gt_class_ids", gt_ids), ("pred_class_ids", pred_ids)):
            bad = ids[(ids < 1) | (ids >= len(SYNSET_NAMES))]
            if len(bad):
                raise DatasetError(f"{name}: '{key}' holds unknown class ids {sorted(set(bad.tolist()))}; "
                                   f"expected 1..6 = {', '.join(CATEGORIES)}")
        return out


# ---------------------------------------------------------------------------------------------
# geometry of the metric


def box_corners(rt: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """(3, 8) corners of the box ``scales`` (3,) centred at the object origin, transformed by ``rt``."""
    sx, sy, sz = np.asarray(scales, dtype=np.float64) / 2
    corners = np.array([[sx, sy, sz], [sx, sy, -sz], [-sx, sy, sz], [-sx, sy, -sz],
                        [sx, -sy, sz], [sx, -sy, -sz], [-sx, -sy, sz], [-sx, -sy, -sz]]).T
    homog = np.vstack([corners, np.ones((1, 8), dtype=np.float32)])
    out = rt @ homog
    return out[:3, :] / out[3, :]


def _box_iou(c1: np.ndarray, c2: np.ndarray, compat: bool) -> float:
    # compat: the reference's axis=0 (per corner over x, y, z); default: per axis over the corners
    axis = 0 if compat else 1
    max1, min1 = np.amax(c1, axis=axis), np.amin(c1, axis=axis)
    max2, min2 = np.amax(c2, axis=axis), np.amin(c2, axis=axis)
    lo = np.maximum(min1, min2)
    hi = np.minimum(max1, max2)
    inter = 0.0 if np.amin(hi - lo) < 0 else float(np.prod(hi - lo))
    union = np.prod(max1 - min1) + np.prod(max2 - min2) - inter
    return float(inter / union)


def _y_rotation(theta: float) -> np.ndarray:
    return np.array([[np.cos(theta), 0, np.sin(theta), 0], [0, 1, 0, 0],
                     [-np.sin(theta), 0, np.cos(theta), 0], [0, 0, 0, 1]])


def iou_3d(rt_pred: np.ndarray, rt_gt: np.ndarray, scales_pred: np.ndarray, scales_gt: np.ndarray,
           y_symmetric: bool, compat: bool = False) -> float:
    """3D IoU of two posed boxes; ``y_symmetric``: max over 20 rotations of the prediction about its y axis."""
    c2 = box_corners(rt_gt, scales_gt)
    if not y_symmetric:
        return _box_iou(box_corners(rt_pred, scales_pred), c2, compat)
    best = 0.0
    for i in range(_N_SYM_ROTATIONS):
        rotated = rt_pred @ _y_rotation(2 * math.pi * i / float(_N_SYM_ROTATIONS))
        best = max(best, _box_iou(box_corners(rotated, scales_pred), c2, compat))
    return best


def is_y_symmetric(category: str, handle_visibility: int) -> bool:
    """Whether rotation about the object y axis is free: bottle, bowl, can, and mug with hidden handle."""
    return category in SYMMETRIC_CATEGORIES or (category == "mug" and int(handle_visibility) == 0)


def pose_error(rt_pred: np.ndarray, rt_gt: np.ndarray, category: str, handle_visibility: int,
               compat: bool = False) -> tuple[float, float]:
    """(rotation error in degrees, translation error in cm) of one prediction against one GT.

    Convention: the 3x3 blocks are divided by ``cbrt(det)`` (they hold the object scale);
    y-symmetric classes use the angle between the object y axes (columns ``R[:, 1]``).
    In compat mode the ``arccos`` argument is not clipped (rounding can give NaN); in the
    default mode it is clipped to [-1, 1]; degenerate poses (det 0) give NaN in both modes.
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        r1 = rt_pred[:3, :3] / np.cbrt(np.linalg.det(rt_pred[:3, :3]))
        r2 = rt_gt[:3, :3] / np.cbrt(np.linalg.det(rt_gt[:3, :3]))
        if is_y_symmetric(category, handle_visibility):
            y = np.array([0, 1, 0])
            y1, y2 = r1 @ y, r2 @ y
            cos = y1.dot(y2) / (np.linalg.norm(y1) * np.linalg.norm(y2))
        else:
            cos = (np.trace(r1 @ r2.transpose()) - 1) / 2
        if not compat:
            cos = np.clip(cos, -1.0, 1.0)
        theta = float(np.arccos(cos) * 180 / np.pi)
    shift = float(np.linalg.norm(rt_pred[:3, 3] - rt_gt[:3, 3]) * 100)
    return theta, shift


# ---------------------------------------------------------------------------------------------
# matching


def match_by_iou(ious: np.ndarray, threshold: float = IOU_POSE_THRESHOLD) -> tuple[np.ndarray, np.ndarray]:
    """Greedy NOCS matching of score-ranked predictions to GTs of one class.

    ``ious`` (Np, Ng) with rows in score order. Returns ``pred_match`` (Np,) and ``gt_match`` (Ng,)
    (index of the partner or -1). Each prediction tries GTs by descending IoU, skips taken ones,
    stops at ``iou < threshold`` and matches when ``iou > threshold`` (strict, as the reference).
    """
    n_pred, n_gt = ious.shape
    pred_match = -np.ones(n_pred, dtype=np.int64)
    gt_match = -np.ones(n_gt, dtype=np.int64)
    for i in range(n_pred):
        for j in np.argsort(ious[i], kind="stable")[::-1]:
            if gt_match[j] > -1:
                continue
            if ious[i, j] < threshold:
                break
            if ious[i, j] > threshold:
                gt_match[j] = i
                pred_match[i] = j
                break
    return pred_match, gt_match


def match_by_pose(errors: np.ndarray, degrees: np.ndarray, shifts: np.ndarray,
                  nan_matches: bool) -> np.ndarray:
    """Per (degree, shift) cell, greedy pose matching of score-ranked predictions to GTs.

    ``errors`` (Np, Ng, 2) = (rotation deg, translation cm). Returns matched flags (D, S, Np).
    Each prediction takes the free GT with the smallest ``rot + shift`` among those with
    ``rot <= degree`` and ``shift <= shift``; ``nan_matches`` reproduces the reference, where the
    test is ``error > threshold -> skip`` and so a NaN error passes.
    """
    n_pred, n_gt = errors.shape[:2]
    n_d, n_s = len(degrees), len(shifts)
    matched = np.zeros((n_d, n_s, n_pred), dtype=bool)
    if n_pred == 0 or n_gt == 0:
        return matched
    gt_taken = np.zeros((n_d, n_s, n_gt), dtype=bool)
    for i in range(n_pred):
        total = errors[i, :, 0] + errors[i, :, 1]
        for j in np.argsort(total, kind="stable"):
            rot, shift = errors[i, j]
            if nan_matches:
                rot_ok = ~(rot > degrees)
                shift_ok = ~(shift > shifts)
            else:
                rot_ok = rot <= degrees
                shift_ok = shift <= shifts
            ok = rot_ok[:, None] & shift_ok[None, :] & ~gt_taken[:, :, j] & ~matched[:, :, i]
            gt_taken[:, :, j] |= ok
            matched[:, :, i] |= ok
    return matched


# ---------------------------------------------------------------------------------------------
# the score


@dataclass(frozen=True)
class MatchedPair:
    """A (prediction, GT) pair matched at 3D IoU 0.1, with its pose errors.

    Convention: indices into the image record's original arrays; errors in degrees and cm.
    """

    file: str
    category: str
    pred_index: int
    gt_index: int
    score: float
    iou: float
    handle_visibility: int
    rot_err_deg: float
    trans_err_cm: float


@dataclass
class NocsScore:
    """The scorer's output.

    Convention: ``pose_aps`` (8, D, S) as the reference (rows 0 = BG, 1..6 classes, 7 = mean);
    ``degree_thresholds`` (D,) and ``shift_thresholds_cm`` (S,) end with the no-limit values 360
    and 10000 as the reference writes them.
    """

    pose_aps: np.ndarray
    degree_thresholds: np.ndarray
    shift_thresholds_cm: np.ndarray
    pairs: list[MatchedPair]
    files: list[str]
    n_gt: dict[str, int]
    n_pred: dict[str, int]
    compat: bool
    dropped_files: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    pose_aps_resampled: np.ndarray | None = None  # (B, 8, D, S): the APs on B bootstrap resamples of the images

    def row(self, category: str) -> int:
        if category == "mean":
            return len(SYNSET_NAMES)
        if category not in CATEGORIES:
            raise InvalidInputError(f"unknown NOCS category {category!r}; expected one of {list(CATEGORIES)} or 'mean'")
        return SYNSET_NAMES.index(category)

    def ap_grid(self, category: str) -> APGrid:
        """The category's APs; the no-limit thresholds are written as ``inf``."""
        degrees = self.degree_thresholds.astype(np.float64).copy()
        shifts = self.shift_thresholds_cm.astype(np.float64).copy()
        degrees[-1] = np.inf
        shifts[-1] = np.inf
        samples = None if self.pose_aps_resampled is None else self.pose_aps_resampled[:, self.row(category)]
        return APGrid(degrees, shifts, self.pose_aps[self.row(category)].copy(), "cm", samples)

    def ap(self, category: str, degree: float | None = None, shift_cm: float | None = None) -> float:
        """AP of ``category`` (or 'mean') at rotation <= degree and translation <= shift_cm (None: no limit)."""
        return self.ap_grid(category).ap(degree, shift_cm)

    def category_pairs(self, category: str) -> list[MatchedPair]:
        return [p for p in self.pairs if p.category == category]


def score_results(results: Sequence[ImageResult], compat: bool = False,
                  degree_thresholds: Sequence[float] = DEGREE_THRESHOLDS,
                  shift_thresholds_cm: Sequence[float] = SHIFT_THRESHOLDS_CM,
                  iou_threshold: float = IOU_POSE_THRESHOLD, bootstrap_resamples: int = 200,
                  bootstrap_seed: int = 0) -> NocsScore:
    """Score per-image NOCS results (all six classes in one pass).

    ``compat=True`` reproduces the reference scorer including its defects (see module docstring);
    ``bootstrap_resamples`` resamples of the images give the APs' intervals (0: none).
    """
    degrees = np.array(list(degree_thresholds) + [NO_LIMIT_DEGREES], dtype=np.float64)
    shifts = np.array(list(shift_thresholds_cm) + [NO_LIMIT_CM], dtype=np.float64)
    n_cls = len(SYNSET_NAMES)
    matches: list[list[np.ndarray]] = [[] for _ in range(n_cls)]
    scores: list[list[np.ndarray]] = [[] for _ in range(n_cls)]
    n_kept_gt = [0] * n_cls
    kept_gt_per_image: list[list[int]] = [[] for _ in range(n_cls)]
    n_gt = {c: 0 for c in CATEGORIES}
    n_pred = {c: 0 for c in CATEGORIES}
    pairs: list[MatchedPair] = []
    notes: list[str] = []
    for res in results:
        if res.handle_visibility_defaulted:
            notes.append(f"{res.name}: no gt_handle_visibility, assumed 1 (handle visible) for every GT")
        for cls_id in range(1, n_cls):
            name = SYNSET_NAMES[cls_id]
            gt_idx = np.where(res.gt_class_ids == cls_id)[0]
            pr_idx = np.where(res.pred_class_ids == cls_id)[0]
            n_gt[name] += len(gt_idx)
            n_pred[name] += len(pr_idx)
            hv = res.gt_handle_visibility[gt_idx] if name == "mug" else np.ones(len(gt_idx), dtype=np.int64)
            order = pr_idx[sort_by_score(res.pred_scores[pr_idx])] if len(pr_idx) else pr_idx
            ious = np.zeros((len(order), len(gt_idx)), dtype=np.float32)
            for a, i in enumerate(order):
                for b, j in enumerate(gt_idx):
                    ious[a, b] = iou_3d(res.pred_RTs[i], res.gt_RTs[j], res.pred_scales[i], res.gt_scales[j],
                                        is_y_symmetric(name, hv[b]), compat)
            pred_match, gt_match = match_by_iou(ious, iou_threshold)
            kept_pred = order[pred_match > -1]
            kept_gt_pos = np.where(gt_match > -1)[0]
            kept_gt = gt_idx[kept_gt_pos]
            kept_hv = hv[kept_gt_pos]
            errors = np.zeros((len(kept_pred), len(kept_gt), 2))
            for a, i in enumerate(kept_pred):
                for b, j in enumerate(kept_gt):
                    errors[a, b] = pose_error(res.pred_RTs_ours[i], res.gt_RTs[j], name, kept_hv[b], compat)
            for a in np.where(pred_match > -1)[0]:
                i, b = order[a], pred_match[a]
                rot, shift = pose_error(res.pred_RTs_ours[i], res.gt_RTs[gt_idx[b]], name, hv[b], compat)
                pairs.append(MatchedPair(res.name, name, int(i), int(gt_idx[b]), float(res.pred_scores[i]),
                                         float(ious[a, b]), int(hv[b]), rot, shift))
            matches[cls_id].append(match_by_pose(errors, degrees, shifts, nan_matches=compat))
            scores[cls_id].append(res.pred_scores[kept_pred])
            n_kept_gt[cls_id] += len(kept_gt)
            kept_gt_per_image[cls_id].append(len(kept_gt))
    pose_aps = _pose_aps(matches, scores, kept_gt_per_image, np.arange(len(results)), len(degrees), len(shifts))
    resampled = None
    if bootstrap_resamples > 0 and len(results) > 0:
        rng = np.random.default_rng(bootstrap_seed)
        draws = rng.integers(0, len(results), size=(bootstrap_resamples, len(results)))
        resampled = np.stack([_pose_aps(matches, scores, kept_gt_per_image, d, len(degrees), len(shifts))
                              for d in draws]).astype(np.float32)
    return NocsScore(pose_aps, degrees, shifts, pairs, [r.name for r in results], n_gt, n_pred, compat,
                     notes=notes, pose_aps_resampled=resampled)


def _pose_aps(matches: list[list[np.ndarray]], scores: list[list[np.ndarray]], kept_gt: list[list[int]],
              images: np.ndarray, n_deg: int, n_shift: int) -> np.ndarray:
    """(8, D, S) APs over the images ``images`` (indices, repeats allowed) from their per-image matches."""
    n_cls = len(SYNSET_NAMES)
    pose_aps = np.zeros((n_cls + 1, n_deg, n_shift))
    for cls_id in range(1, n_cls):
        if not matches[cls_id]:
            continue
        m = np.concatenate([matches[cls_id][i] for i in images], axis=-1)
        s = np.concatenate([scores[cls_id][i] for i in images])
        ranked = m[:, :, sort_by_score(s)]
        pose_aps[cls_id] = voc_ap_from_ranked(ranked, int(sum(kept_gt[cls_id][i] for i in images)))
    pose_aps[-1] = np.mean(pose_aps[1:-1], axis=0)
    return pose_aps


# ---------------------------------------------------------------------------------------------
# files and folders

RESULT_PATTERN = re.compile(r"^results_.*\.pkl$")


def load_result_file(path: str | os.PathLike[str], pose_key: str = "pred_RTs_ours") -> list[ImageResult]:
    """Read one ``results_*.pkl`` (a dict, or a list of dicts as NOCS also allows) safely."""
    p = Path(path)
    obj = safe_load(p)
    records = obj if isinstance(obj, list) else [obj]
    return [ImageResult.from_dict(r, p.name if len(records) == 1 else f"{p.name}[{k}]", pose_key)
            for k, r in enumerate(records)]


def list_result_files(folder: str | os.PathLike[str]) -> list[Path]:
    d = Path(folder)
    if not d.is_dir():
        raise DatasetError(f"{d}: not a folder; pass the folder that holds the results_*.pkl files")
    files = sorted(p for p in d.iterdir() if p.is_file() and RESULT_PATTERN.match(p.name))
    if not files:
        raise DatasetError(f"{d}: no results_*.pkl files found; export predictions with navpose_core.nocs.export first")
    return files


def score_folder(folder: str | os.PathLike[str], compat: bool = False, drop_last_file: bool = False,
                 pose_key: str = "pred_RTs_ours", files: Iterable[str | os.PathLike[str]] | None = None) -> NocsScore:
    """Score every ``results_*.pkl`` of ``folder`` in sorted order.

    ``drop_last_file`` reproduces vnav/nof ``nocs/eval.py``'s ``sorted(files)[:-1]`` (the last file is
    silently skipped there); it is off by default and the dropped file is listed in the score.
    """
    paths = [Path(f) for f in files] if files is not None else list_result_files(folder)
    dropped: list[str] = []
    if drop_last_file and paths:
        dropped = [paths[-1].name]
        paths = paths[:-1]
    results: list[ImageResult] = []
    for p in paths:
        results.extend(load_result_file(p, pose_key))
    score = score_results(results, compat=compat)
    score.dropped_files = dropped
    return score
