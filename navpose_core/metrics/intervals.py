"""95 % intervals for APs over targets, and for the paired difference of two policies on matched targets.

* :func:`wilson_interval`: the Wilson score interval of a binomial proportion (an AP that is the fraction of
  targets under a threshold: k hits of n targets);
* :func:`bootstrap_interval`: the percentile bootstrap over targets of any per-target statistic (a mean AP over
  several thresholds, a score-ranked VOC AP);
* :func:`paired_difference`: the percentile paired bootstrap of ``mean(a) - mean(b)`` where ``a[i]`` and ``b[i]``
  belong to the same target ``i`` (the same resampled targets for both policies).

Convention: proportions and intervals as fractions in [0, 1] (callers scale to percent); ``confidence`` 0.95
unless given; bootstrap resamples are drawn by a seeded ``numpy`` generator (default seed 0, 2000 resamples), so
the same inputs give the same interval on every machine; an empty sample gives NaN bounds.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from statistics import NormalDist

import numpy as np

from navpose_core.errors import InvalidInputError

CONFIDENCE = 0.95
BOOTSTRAP_RESAMPLES = 2000
BOOTSTRAP_SEED = 0


def _z(confidence: float) -> float:
    if not 0.0 < confidence < 1.0:
        raise InvalidInputError(f"confidence must lie in (0, 1), got {confidence}")
    return NormalDist().inv_cdf(0.5 + confidence / 2.0)


def wilson_interval(successes: int, n: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Wilson score interval of ``successes`` of ``n`` (fractions); (nan, nan) for n = 0.

    Convention: 0/n gives a lower bound of exactly 0 and n/n an upper bound of exactly 1.
    """
    if n < 0 or successes < 0 or successes > n:
        raise InvalidInputError(f"need 0 <= successes <= n, got {successes} of {n}")
    if n == 0:
        return float("nan"), float("nan")
    z = _z(confidence)
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    lo = 0.0 if successes == 0 else max(0.0, centre - half)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return lo, hi


def _indices(n: int, resamples: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, n, size=(resamples, n))


def _percentile(values: np.ndarray, confidence: float) -> tuple[float, float]:
    alpha = (1.0 - confidence) / 2.0
    lo, hi = np.quantile(values, [alpha, 1.0 - alpha])
    return float(lo), float(hi)


def bootstrap_interval(per_target: np.ndarray, statistic: Callable[[np.ndarray], float] | None = None,
                       confidence: float = CONFIDENCE, resamples: int = BOOTSTRAP_RESAMPLES,
                       seed: int = BOOTSTRAP_SEED) -> tuple[float, float]:
    """Percentile bootstrap over targets (axis 0 of ``per_target``) of ``statistic`` (default: the mean)."""
    data = np.asarray(per_target, dtype=np.float64)
    n = data.shape[0] if data.ndim else 0
    if n == 0:
        return float("nan"), float("nan")
    _z(confidence)
    idx = _indices(n, resamples, seed)
    if statistic is None:
        stats = data[idx].mean(axis=1) if data.ndim == 1 else data[idx].mean(axis=1).mean(axis=-1)
    else:
        stats = np.array([statistic(data[i]) for i in idx])
    return _percentile(stats, confidence)


@dataclass(frozen=True)
class PairedDifference:
    """``mean(a) - mean(b)`` on ``n`` matched targets with its paired-bootstrap interval.

    Convention: fractions (an AP difference of 0.1 is 10 points); ``verdict`` is "a better" when the whole
    interval lies above ``margin``, "b better" when it lies below ``-margin``, else "not resolved".
    """

    difference: float
    low: float
    high: float
    n: int
    confidence: float = CONFIDENCE

    def above(self, margin: float = 0.0) -> bool:
        """Whether the interval says ``a`` exceeds ``b`` by more than ``margin``."""
        return bool(self.n) and self.low > margin

    def below(self, margin: float = 0.0) -> bool:
        """Whether the interval says ``a`` falls short of ``b`` by more than ``margin``."""
        return bool(self.n) and self.high < -margin

    def as_dict(self, scale: float = 1.0) -> dict[str, float | int]:
        return {"difference": self.difference * scale, "ci95": [self.low * scale, self.high * scale], "n": self.n}


def paired_difference(a: np.ndarray, b: np.ndarray, confidence: float = CONFIDENCE,
                      resamples: int = BOOTSTRAP_RESAMPLES, seed: int = BOOTSTRAP_SEED) -> PairedDifference:
    """Paired bootstrap of ``mean(a) - mean(b)``: ``a[i]``, ``b[i]`` are two policies' values on target ``i``.

    ``a`` and ``b`` (N,) or (N, K) (K per-target values, e.g. hits at K thresholds, averaged); NaN counts as 0
    (a failed target is a miss).
    """
    x = np.nan_to_num(np.asarray(a, dtype=np.float64), nan=0.0)
    y = np.nan_to_num(np.asarray(b, dtype=np.float64), nan=0.0)
    if x.shape != y.shape or x.ndim not in (1, 2):
        raise InvalidInputError(
            f"a paired difference needs the two policies' values on the same targets: shapes {x.shape} and {y.shape}")
    d = x - y if x.ndim == 1 else (x - y).mean(axis=1)
    n = int(d.shape[0])
    if n == 0:
        return PairedDifference(float("nan"), float("nan"), float("nan"), 0, confidence)
    lo, hi = bootstrap_interval(d, None, confidence, resamples, seed)
    return PairedDifference(float(d.mean()), lo, hi, n, confidence)


def stratified_bootstrap_interval(groups: list[np.ndarray], confidence: float = CONFIDENCE,
                                  resamples: int = BOOTSTRAP_RESAMPLES, seed: int = BOOTSTRAP_SEED) -> tuple[float, float]:
    """Percentile bootstrap of the mean over groups of each group's mean, resampling within each group.

    ``groups``: per-target values of each group (e.g. one category's hits); the average AP over categories.
    """
    arrays = [np.asarray(g, dtype=np.float64) for g in groups]
    if not arrays or any(a.shape[0] == 0 for a in arrays):
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    stats = np.zeros(resamples)
    for a in arrays:
        idx = rng.integers(0, a.shape[0], size=(resamples, a.shape[0]))
        means = a[idx].mean(axis=1)
        stats += means if means.ndim == 1 else means.mean(axis=-1)
    return _percentile(stats / len(arrays), confidence)
