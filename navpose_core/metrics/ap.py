"""Average precision as the NOCS scorer computes it, and a grid of APs over error thresholds.

Convention: VOC all-points AP of score-ranked predictions (highest score first). ``recall`` is
rounded to float32 exactly as NOCS's ``compute_ap_from_matches_scores``; precision is made
monotone from the right. An :class:`APGrid` holds ``values[d, s]`` = AP when a prediction counts
only if rotation error <= ``degrees[d]`` AND translation error <= ``shifts[s]``; ``inf`` in a
threshold list means "no constraint" (NOCS writes 360 degrees / 10000 cm for it); ``samples``, when
present, holds (B, D, S) bootstrap resamples of ``values`` (the NOCS scorer re-run on resampled images) from
which the report takes the 95 % intervals.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from navpose_core.errors import InvalidInputError


def sort_by_score(scores: np.ndarray) -> np.ndarray:
    """Indices that rank ``scores`` from high to low, as NOCS does (``argsort(...)[::-1]``).

    Convention: a stable ascending sort reversed, so tied scores keep reverse input order.
    """
    return np.argsort(np.asarray(scores), kind="stable")[::-1]


def voc_ap_from_ranked(matched_ranked: np.ndarray, n_gt: int) -> np.ndarray:
    """AP of predictions already ranked by score, vectorised over leading axes.

    ``matched_ranked`` (..., N) bool: whether the k-th ranked prediction is a true positive.
    Returns (...) float64; 0 where ``n_gt == 0`` or there are no predictions.
    """
    m = np.asarray(matched_ranked, dtype=bool)
    lead = m.shape[:-1]
    n = m.shape[-1]
    if n == 0 or n_gt == 0:
        return np.zeros(lead, dtype=np.float64)
    tp = np.cumsum(m, axis=-1)
    precisions = tp / (np.arange(n) + 1)
    recalls = tp.astype(np.float32) / n_gt
    zeros = np.zeros(lead + (1,))
    precisions = np.concatenate([zeros, precisions, zeros], axis=-1)
    recalls = np.concatenate([zeros, recalls.astype(np.float64), np.ones(lead + (1,))], axis=-1)
    precisions = np.flip(np.maximum.accumulate(np.flip(precisions, -1), axis=-1), -1)
    # sum over the recall changes of (r[i] - r[i-1]) * p[i]; where recall does not change the term is exactly 0
    steps = np.diff(recalls, axis=-1)
    return np.sum(np.where(steps != 0, steps * precisions[..., 1:], 0.0), axis=-1)


def voc_ap(matched: np.ndarray, scores: np.ndarray, n_gt: int) -> float:
    """AP of predictions with ``matched`` (N,) bool flags and ``scores`` (N,), against ``n_gt`` GTs."""
    matched = np.asarray(matched, dtype=bool)
    scores = np.asarray(scores)
    if matched.shape != scores.shape or matched.ndim != 1:
        raise InvalidInputError(
            f"matched and scores must be 1-D of equal length, got {matched.shape} and {scores.shape}"
        )
    order = sort_by_score(scores)
    return float(voc_ap_from_ranked(matched[order], n_gt))


def _threshold_index(values: np.ndarray, wanted: float | None, what: str) -> int:
    if wanted is None or math.isinf(wanted):
        hits = np.where(np.isinf(values))[0]
        if len(hits) == 0:
            raise InvalidInputError(f"this AP grid has no unconstrained {what} threshold; pass a finite one")
        return int(hits[0])
    hits = np.where(np.isclose(values, wanted, rtol=0, atol=1e-9))[0]
    if len(hits) == 0:
        finite = [float(v) for v in values if np.isfinite(v)]
        raise InvalidInputError(
            f"{what} threshold {wanted} is not in this AP grid; available: {finite} (or None for no limit)"
        )
    return int(hits[0])


@dataclass(frozen=True)
class APGrid:
    """APs over a grid of (rotation, translation) thresholds for one category.

    Convention: ``degrees`` (D,) rotation thresholds in degrees, ``shifts`` (S,) translation
    thresholds in ``shift_unit``; ``inf`` = no constraint; ``values`` (D, S) in [0, 1].
    """

    degrees: np.ndarray
    shifts: np.ndarray
    values: np.ndarray
    shift_unit: str = "cm"
    samples: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.values.shape != (len(self.degrees), len(self.shifts)):
            raise InvalidInputError(
                f"APGrid values must be (len(degrees), len(shifts)) = ({len(self.degrees)}, {len(self.shifts)}), "
                f"got {self.values.shape}"
            )
        if self.samples is not None and self.samples.shape[1:] != self.values.shape:
            raise InvalidInputError(f"APGrid samples must be (B,) + {self.values.shape}, got {self.samples.shape}")

    def index(self, degree: float | None = None, shift: float | None = None) -> tuple[int, int]:
        """The (degree, shift) cell of a threshold pair (None: no limit)."""
        return _threshold_index(self.degrees, degree, "rotation"), _threshold_index(self.shifts, shift, "translation")

    def ap(self, degree: float | None = None, shift: float | None = None) -> float:
        """AP at rotation <= ``degree`` and translation <= ``shift`` (None: no limit on that error)."""
        d = _threshold_index(self.degrees, degree, "rotation")
        s = _threshold_index(self.shifts, shift, "translation")
        return float(self.values[d, s])

    def has(self, degree: float | None = None, shift: float | None = None) -> bool:
        try:
            self.ap(degree, shift)
        except InvalidInputError:
            return False
        return True
