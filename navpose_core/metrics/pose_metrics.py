"""torchmetrics metrics for navpose's own evaluation: per-sample pose errors -> APs and statistics.

The states are lists concatenated across processes (``dist_reduce_fx="cat"``), so under DDP every
rank computes the numbers of the whole set, the same as one process would.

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
from navpose_core.metrics.pose_summary import summarize

ROTATION_THRESHOLDS_DEG: tuple[float, ...] = (5.0, 10.0, 15.0, 30.0, 60.0)
TRANSLATION_THRESHOLDS_CM: tuple[float, ...] = (5.0, 10.0, 15.0)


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
