"""torchmetrics metrics for navpose's own evaluation: per-sample pose errors -> APs and statistics.

This is navpose's one metric path: :class:`NavigationMetric` collects the per-target records of ``navpose
test`` (the policies' test and validation loops), SAC's evaluation, the demo and the experiments;
:func:`summarize_records` turns them into the APs (with their 95 % intervals) that the console, the logs,
``report.json`` and ``report.md`` all show. :class:`PoseErrorMetric` / :class:`PoseAPMetric` do the same for
bare errors (with class ids and detection scores).

The states are lists concatenated across processes (``dist_reduce_fx="cat"``), so under DDP every
rank computes the numbers of the whole set, the same as one process would. Records are keyed by the target's
index: a target that reaches the metric twice (a sampler that pads the last shard by repeating samples, as
``torch``'s ``DistributedSampler`` does) counts once, in index order. :class:`IndexedStates` gathers the final
states of REAL275 detections the same way.

Convention: rotation errors in degrees, translation errors in the caller's unit; AP definitions
as :mod:`navpose_core.metrics.pose_summary` (VOC all-points on scores, or the fraction under the
threshold when no scores are given); ``mean_ap_rot``/``mean_ap_trans`` average over thresholds
(the paper's Table 1); with class ids, APs are per class and then averaged over the classes seen
(the NOCS mean row).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch
from torch import Tensor
from torchmetrics import Metric
from torchmetrics.utilities import dim_zero_cat

from navpose_core.errors import InvalidInputError
from navpose_core.metrics.pose_summary import PoseSummary, summarize
from navpose_core.metrics.records import TargetRecords
from navpose_core.metrics.thresholds import ROTATION_THRESHOLDS_DEG, TRANSLATION_THRESHOLDS

TRANSLATION_THRESHOLDS_CM: tuple[float, ...] = TRANSLATION_THRESHOLDS["cm"]


def _flat(x: Tensor | Sequence[float], what: str) -> Tensor:
    t = torch.as_tensor(x).detach().to(torch.float64).reshape(-1)
    return t


class PoseErrorMetric(Metric):
    """Mean/median rotation and translation errors and the fraction under each threshold."""

    is_differentiable = False
    higher_is_better = None
    full_state_update = False

    def __init__(self, rotation_thresholds: Sequence[float] = ROTATION_THRESHOLDS_DEG,
                 translation_thresholds: Sequence[float] = TRANSLATION_THRESHOLDS_CM, **kwargs) -> None:
        super().__init__(**kwargs)
        self.rotation_thresholds = tuple(float(d) for d in rotation_thresholds)
        self.translation_thresholds = tuple(float(s) for s in translation_thresholds)
        self.add_state("rot_err", default=[], dist_reduce_fx="cat")
        self.add_state("trans_err", default=[], dist_reduce_fx="cat")

    def update(self, rotation_error_deg: Tensor, translation_error: Tensor) -> None:  # type: ignore[override]
        rot = _flat(rotation_error_deg, "rotation_error_deg")
        trans = _flat(translation_error, "translation_error")
        if rot.shape != trans.shape:
            raise InvalidInputError(
                f"rotation and translation errors must have one value per sample each, got {tuple(rot.shape)} and {tuple(trans.shape)}")
        self.rot_err.append(rot)
        self.trans_err.append(trans)

    def _arrays(self) -> tuple[np.ndarray, np.ndarray]:
        if isinstance(self.rot_err, list) and not self.rot_err:
            return np.zeros(0), np.zeros(0)
        return dim_zero_cat(self.rot_err).cpu().numpy(), dim_zero_cat(self.trans_err).cpu().numpy()

    def compute(self) -> dict[str, Tensor]:
        rot, trans = self._arrays()
        s = summarize(rot, trans, None, self.rotation_thresholds, self.translation_thresholds)
        out = {"n": float(s.n), "mean_rot_err_deg": s.mean_rot_err_deg, "median_rot_err_deg": s.median_rot_err_deg,
               "mean_trans_err": s.mean_trans_err, "median_trans_err": s.median_trans_err, "n_nan": float(s.n_nan)}
        out.update({f"frac_rot@{d:g}": v for d, v in s.fraction_rot.items()})
        out.update({f"frac_trans@{t:g}": v for t, v in s.fraction_trans.items()})
        return {k: torch.tensor(v, dtype=torch.float64) for k, v in out.items()}


class PoseAPMetric(PoseErrorMetric):
    """Rotation, translation and joint AP (plus everything of :class:`PoseErrorMetric`).

    ``update(rotation_error_deg, translation_error, class_id=None, score=None)``; give scores for
    every sample or for none.
    """

    def __init__(self, rotation_thresholds: Sequence[float] = ROTATION_THRESHOLDS_DEG,
                 translation_thresholds: Sequence[float] = TRANSLATION_THRESHOLDS_CM, **kwargs) -> None:
        super().__init__(rotation_thresholds, translation_thresholds, **kwargs)
        self.add_state("class_id", default=[], dist_reduce_fx="cat")
        self.add_state("score", default=[], dist_reduce_fx="cat")

    def update(self, rotation_error_deg: Tensor, translation_error: Tensor,  # type: ignore[override]
               class_id: Tensor | None = None, score: Tensor | None = None) -> None:
        super().update(rotation_error_deg, translation_error)
        n = self.rot_err[-1].numel()
        cls = torch.zeros(n, dtype=torch.float64) if class_id is None else _flat(class_id, "class_id")
        sc = torch.full((n,), float("nan"), dtype=torch.float64) if score is None else _flat(score, "score")
        if cls.numel() != n or sc.numel() != n:
            raise InvalidInputError(f"class_id and score must have one value per sample ({n}), got {cls.numel()} and {sc.numel()}")
        if score is not None and not bool(torch.isfinite(sc).all()):
            raise InvalidInputError("scores must be finite; leave score=None when there are no confidences")
        self.class_id.append(cls.to(self.rot_err[-1].device))
        self.score.append(sc.to(self.rot_err[-1].device))

    def compute(self) -> dict[str, Tensor]:
        out = super().compute()
        rot, trans = self._arrays()
        if len(rot) == 0:
            return out
        cls = dim_zero_cat(self.class_id).cpu().numpy()
        sc = dim_zero_cat(self.score).cpu().numpy()
        has = np.isfinite(sc)
        if has.any() and not has.all():
            raise InvalidInputError(
                f"{int(has.sum())} of {len(sc)} samples have scores: give a score for every sample or for none")
        per_class = []
        for c in np.unique(cls):
            sel = cls == c
            per_class.append(summarize(rot[sel], trans[sel], sc[sel] if has.all() else None,
                                       self.rotation_thresholds, self.translation_thresholds))
        avg = {}
        for d in self.rotation_thresholds:
            avg[f"ap_rot@{d:g}"] = np.mean([s.ap_rot[d] for s in per_class])
        for t in self.translation_thresholds:
            avg[f"ap_trans@{t:g}"] = np.mean([s.ap_trans[t] for s in per_class])
        for d in self.rotation_thresholds:
            for t in self.translation_thresholds:
                avg[f"ap_joint@{d:g}_{t:g}"] = np.mean([s.joint_ap[(d, t)] for s in per_class])
        avg["mean_ap_rot"] = np.mean([s.mean_ap_rot for s in per_class])
        avg["mean_ap_trans"] = np.mean([s.mean_ap_trans for s in per_class])
        avg["n_classes"] = float(len(per_class))
        out.update({k: torch.tensor(float(v), dtype=torch.float64) for k, v in avg.items()})
        return out


def _column(x: Tensor | Sequence[float] | None, n: int, what: str, device: torch.device) -> Tensor:
    if x is None:
        return torch.full((n,), float("nan"), dtype=torch.float64, device=device)
    t = torch.as_tensor(x).detach().to(device=device, dtype=torch.float64).reshape(-1)
    if t.numel() == 1 and n != 1:
        t = t.expand(n).clone()
    if t.numel() != n:
        raise InvalidInputError(f"{what} must have one value per target ({n}), got {t.numel()}")
    return t


class NavigationMetric(Metric):
    """Per-target records of a policy's evaluation (:class:`~navpose_core.metrics.records.TargetRecords`).

    ``update(index, rotation_error_deg, translation_error, seconds, goal, final, image_loss,
    image_loss_before_refinement)`` once per batch; ``compute()`` returns the records of every target seen by
    every process, sorted by index (DDP: the states are concatenated across ranks, so each rank gets the whole
    set, the same as one process).

    Convention: ``index`` (B,) the targets' positions in the comparison's goal tensor / dataset; errors and
    states as :mod:`navpose_core.metrics.records`; ``seconds`` the batch's wall time per target (a scalar is
    broadcast).
    """

    is_differentiable = False
    higher_is_better = None
    full_state_update = False

    def __init__(self, image_loss_name: str = "", **kwargs) -> None:
        super().__init__(**kwargs)
        self.image_loss_name = image_loss_name
        for name in ("index", "rot_err", "trans_err", "seconds", "goal", "final", "image_loss", "image_loss_before"):
            self.add_state(name, default=[], dist_reduce_fx="cat")

    def update(self, index: Tensor, rotation_error_deg: Tensor, translation_error: Tensor,  # type: ignore[override]
               seconds: Tensor | float, goal: Tensor, final: Tensor, image_loss: Tensor | None = None,
               image_loss_before_refinement: Tensor | None = None) -> None:
        dev = self.device
        idx = torch.as_tensor(index).detach().to(dev, torch.float64).reshape(-1)
        n = idx.numel()
        goal = torch.as_tensor(goal).detach().to(dev, torch.float64).reshape(n, -1)
        final = torch.as_tensor(final).detach().to(dev, torch.float64).reshape(n, -1)
        self.index.append(idx)
        self.rot_err.append(_column(rotation_error_deg, n, "rotation_error_deg", dev))
        self.trans_err.append(_column(translation_error, n, "translation_error", dev))
        self.seconds.append(_column(torch.as_tensor(float(seconds)) if isinstance(seconds, (int, float)) else seconds,
                                    n, "seconds", dev))
        self.goal.append(goal)
        self.final.append(final)
        self.image_loss.append(_column(image_loss, n, "image_loss", dev))
        self.image_loss_before.append(_column(image_loss_before_refinement, n, "image_loss_before_refinement", dev))

    def _cat(self, name: str) -> np.ndarray:
        value = getattr(self, name)
        if isinstance(value, list):
            if not value:
                return np.zeros(0)
            value = dim_zero_cat(value)
        return value.cpu().numpy()

    def compute(self) -> TargetRecords:  # type: ignore[override]
        index = self._cat("index").astype(np.int64)
        n = len(index)
        goal, final = self._cat("goal"), self._cat("final")
        rows = first_occurrences(index)  # sorted by index, each target once
        goal = goal.reshape(n, -1) if n else np.zeros((0, 0))
        final = final.reshape(n, -1) if n else np.zeros((0, 0))
        columns = [self._cat(k) for k in ("rot_err", "trans_err", "image_loss", "image_loss_before", "seconds")]
        return TargetRecords(index[rows], goal[rows], final[rows], *(c[rows] for c in columns),
                             image_loss_name=self.image_loss_name)


def first_occurrences(index: np.ndarray) -> np.ndarray:
    """Rows of ``index`` that sort it by value, keeping each value's first row only (duplicates dropped).

    Under DDP the rows come in rank order (rank 0's, then rank 1's, ...): a padded repeat is dropped, the
    target's own row kept."""
    index = np.asarray(index).reshape(-1)
    if index.size == 0:
        return np.zeros(0, dtype=np.int64)
    _, rows = np.unique(index, return_index=True)
    return rows.astype(np.int64)


class IndexedStates(Metric):
    """Final state vectors keyed by an item index, gathered over DDP processes (REAL275 detections).

    ``update(index (B,), states (B, F))``; ``compute()`` returns ``(index (N,) int64 ascending, states (N, F)
    float64)`` of every item seen by every process, each index once (a repeated index keeps its first row).
    """

    is_differentiable = False
    higher_is_better = None
    full_state_update = False

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self.add_state("index", default=[], dist_reduce_fx="cat")
        self.add_state("states", default=[], dist_reduce_fx="cat")

    def update(self, index: Tensor, states: Tensor) -> None:  # type: ignore[override]
        idx = torch.as_tensor(index).detach().to(self.device, torch.float64).reshape(-1)
        vec = torch.as_tensor(states).detach().to(self.device, torch.float64)
        if vec.ndim != 2 or vec.shape[0] != idx.numel():
            raise InvalidInputError(f"states must be (B, F) with one row per index ({idx.numel()}), got "
                                    f"{tuple(vec.shape)}")
        self.index.append(idx)
        self.states.append(vec)

    def compute(self) -> tuple[np.ndarray, np.ndarray]:  # type: ignore[override]
        if isinstance(self.index, list) and not self.index:
            return np.zeros(0, dtype=np.int64), np.zeros((0, 0))
        index = dim_zero_cat(self.index).cpu().numpy().astype(np.int64)
        states = dim_zero_cat(self.states).cpu().numpy().reshape(len(index), -1)
        rows = first_occurrences(index)
        return index[rows], states[rows]


def summarize_records(records: TargetRecords, translation_unit: str,
                      rotation_thresholds: Sequence[float] = ROTATION_THRESHOLDS_DEG,
                      translation_thresholds: Sequence[float] | None = None) -> PoseSummary:
    """APs (fractions, with 95 % intervals), fractions and error statistics of per-target records.

    The same function feeds the console, the logged ``test/*`` values and the report.
    """
    tts = TRANSLATION_THRESHOLDS[translation_unit] if translation_thresholds is None else translation_thresholds
    return summarize(records.rotation_error_deg, records.translation_error, None,
                     tuple(float(d) for d in rotation_thresholds), tuple(float(t) for t in tts),
                     shift_unit=translation_unit)


def logged_values(summary: PoseSummary, translation_unit: str) -> dict[str, float]:
    """The scalars ``navpose test`` logs (``test/<key>``): APs in percent (``*_pct``), errors, counts.

    Convention: ``AP_rot<d>_pct`` / ``AP_trans<t>_pct`` in percent; ``mean_AP_rot_pct`` the report mean (every
    rotation threshold), ``table1_mean_AP_rot_pct`` the paper's Table 1 mean (10/30/60 degrees); the median is
    numpy's (the mean of the two middle values for an even count), the same number as report.md's.
    """
    out: dict[str, float] = {}
    for d, v in summary.ap_rot.items():
        out[f"AP_rot{d:g}_pct"] = 100.0 * v
    for t, v in summary.ap_trans.items():
        out[f"AP_trans{t:g}_pct"] = 100.0 * v
    out["mean_AP_rot_pct"] = 100.0 * summary.mean_ap_rot
    out["table1_mean_AP_rot_pct"] = 100.0 * summary.table1_mean_ap_rot
    out["mean_AP_trans_pct"] = 100.0 * summary.mean_ap_trans
    out["rotation_error_mean_deg"] = summary.mean_rot_err_deg
    out["rotation_error_median_deg"] = summary.median_rot_err_deg
    out[f"translation_error_mean_{translation_unit}"] = summary.mean_trans_err
    out[f"translation_error_median_{translation_unit}"] = summary.median_trans_err
    out["num_targets"] = float(summary.n)
    return out
