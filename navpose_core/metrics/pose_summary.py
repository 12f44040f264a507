"""Per-sample pose errors -> APs, fractions under thresholds and error statistics (numpy).

Each sample is one prediction paired with its own ground truth (navpose's simulator and synthetic
evaluations know the pairing), so no matching is needed: a sample counts at (d, s) when its
rotation error <= d AND translation error <= s; a NaN error never counts.

Convention: rotation errors in degrees; translation errors in the caller's unit; ``inf`` = no
constraint. With ``scores`` the AP is the NOCS scorer's VOC all-points AP of the score-ranked
samples (float32 recall, :mod:`navpose_core.metrics.ap`) against ``n_gt = N``. Without scores
there is no ranking, and the AP is the fraction of samples under the threshold, as the official
synthetic evaluation computes it (vnav ``utils.calc_ap``); the report says which.

Every AP carries a 95 % interval (:mod:`navpose_core.metrics.intervals`): the Wilson interval for a fraction
under a threshold, the percentile bootstrap over samples for a mean over thresholds and for score-ranked APs;
none when the APs come from a precomputed grid (the NOCS scorer's within-image matching), which the summary
states in ``interval_kind``. APs and intervals are fractions in [0, 1].
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from navpose_core.errors import InvalidInputError
from navpose_core.metrics.ap import APGrid, sort_by_score, voc_ap_from_ranked
from navpose_core.metrics.intervals import BOOTSTRAP_SEED, bootstrap_interval, wilson_interval
from navpose_core.metrics.thresholds import TABLE1_ROTATION_THRESHOLDS_DEG

Interval = tuple[float, float]
NO_INTERVAL: Interval = (float("nan"), float("nan"))
SCORED_RESAMPLES = 500  # a score-ranked AP is recomputed per resample: fewer resamples than for fractions


def _vector(x: np.ndarray, what: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 1:
        raise InvalidInputError(f"{what} must be 1-D (one value per sample), got shape {a.shape}")
    return a


def match_grid(rot_err_deg: np.ndarray, trans_err: np.ndarray, degrees: np.ndarray, shifts: np.ndarray) -> np.ndarray:
    """(D, S, N) bool: sample n within degrees[d] and shifts[s] (NaN never within)."""
    rot = _vector(rot_err_deg, "rotation errors")
    trans = _vector(trans_err, "translation errors")
    if rot.shape != trans.shape:
        raise InvalidInputError(f"rotation and translation errors must have the same length, got {rot.shape} and {trans.shape}")
    d = np.asarray(degrees, dtype=np.float64)[:, None, None]
    s = np.asarray(shifts, dtype=np.float64)[None, :, None]
    return (rot[None, None, :] <= d) & (trans[None, None, :] <= s)


def ap_grid(rot_err_deg: np.ndarray, trans_err: np.ndarray, scores: np.ndarray | None,
            degrees: np.ndarray, shifts: np.ndarray, shift_unit: str = "cm") -> APGrid:
    """APs of per-sample errors on the (degrees x shifts) grid (see module docstring)."""
    degrees = np.asarray(degrees, dtype=np.float64)
    shifts = np.asarray(shifts, dtype=np.float64)
    m = match_grid(rot_err_deg, trans_err, degrees, shifts)
    n = m.shape[-1]
    if n == 0:
        return APGrid(degrees, shifts, np.zeros((len(degrees), len(shifts))), shift_unit)
    if scores is None:
        values = m.mean(axis=-1)
    else:
        sc = _vector(scores, "scores")
        if sc.shape != (n,):
            raise InvalidInputError(f"scores must have one value per sample ({n}), got {sc.shape}")
        if not np.isfinite(sc).all():
            raise InvalidInputError("scores must be finite; pass scores=None when there are no confidences")
        values = voc_ap_from_ranked(m[:, :, sort_by_score(sc)], n)
    return APGrid(degrees, shifts, values, shift_unit)


@dataclass
class PoseSummary:
    """Everything the report needs for one (policy, category).

    Convention: dict keys are the thresholds (degrees, or the translation unit); ``joint_ap`` is
    keyed by (degree, shift); ``ap_rot[d]`` has no translation limit and ``ap_trans[s]`` no
    rotation limit; ``mean_ap_rot``/``mean_ap_trans`` average them over the given thresholds (the
    *report* mean), ``table1_mean_ap_rot`` over the paper's Table 1 thresholds 10/30/60 degrees (NaN
    when they are not all among the rotation thresholds); ``*_ci`` are the 95 % intervals (fractions).
    """

    n: int
    ap_rot: dict[float, float]
    ap_trans: dict[float, float]
    joint_ap: dict[tuple[float, float], float]
    fraction_rot: dict[float, float]
    fraction_trans: dict[float, float]
    fraction_joint: dict[tuple[float, float], float]
    mean_ap_rot: float
    mean_ap_trans: float
    mean_rot_err_deg: float
    median_rot_err_deg: float
    mean_trans_err: float
    median_trans_err: float
    n_nan: int
    ap_kind: str
    extra: dict[str, float] = field(default_factory=dict)
    table1_mean_ap_rot: float = float("nan")
    ap_rot_ci: dict[float, Interval] = field(default_factory=dict)
    ap_trans_ci: dict[float, Interval] = field(default_factory=dict)
    joint_ap_ci: dict[tuple[float, float], Interval] = field(default_factory=dict)
    mean_ap_rot_ci: Interval = NO_INTERVAL
    mean_ap_trans_ci: Interval = NO_INTERVAL
    table1_mean_ap_rot_ci: Interval = NO_INTERVAL
    interval_kind: str = "none"


def _nan_stat(fn, x: np.ndarray) -> float:
    finite = x[np.isfinite(x)]
    return float(fn(finite)) if len(finite) else float("nan")


def summarize(rot_err_deg: np.ndarray, trans_err: np.ndarray, scores: np.ndarray | None,
              rotation_thresholds: tuple[float, ...], translation_thresholds: tuple[float, ...],
              grid: APGrid | None = None, shift_unit: str = "cm") -> PoseSummary:
    """APs, fractions and error statistics of per-sample errors.

    ``grid``: precomputed APs (e.g. from the NOCS scorer, which matches within images) to read the
    APs from instead of computing them from the per-sample errors; fractions and statistics
    always come from the samples.
    """
    rot = _vector(rot_err_deg, "rotation errors")
    trans = _vector(trans_err, "translation errors")
    rts = tuple(float(d) for d in rotation_thresholds)
    tts = tuple(float(s) for s in translation_thresholds)
    degrees = np.array(rts + (np.inf,))
    shifts = np.array(tts + (np.inf,))
    if grid is None:
        grid = ap_grid(rot, trans, scores, degrees, shifts, shift_unit)
        kind = "fraction (no scores)" if scores is None else "voc_all_points"
    else:
        kind = "nocs_scorer"
    hits = match_grid(rot, trans, degrees, shifts)
    frac = hits.mean(axis=-1) if len(rot) else np.zeros((len(degrees), len(shifts)))
    ap_rot = {d: grid.ap(d, None) for d in rts}
    ap_trans = {s: grid.ap(None, s) for s in tts}
    t1 = [d for d in TABLE1_ROTATION_THRESHOLDS_DEG if d in rts]
    t1_complete = len(t1) == len(TABLE1_ROTATION_THRESHOLDS_DEG)
    table1_mean = float(np.mean([ap_rot[d] for d in t1])) if t1_complete else float("nan")
    if kind == "nocs_scorer" and grid.samples is not None:
        ci = grid_intervals(grid, rts, tts, t1 if t1_complete else [])
    else:
        ci = _intervals(hits, scores if kind == "voc_all_points" else None, kind, rts, tts, t1 if t1_complete else [])
    return PoseSummary(
        n=len(rot),
        ap_rot=ap_rot,
        ap_trans=ap_trans,
        joint_ap={(d, s): grid.ap(d, s) for d in rts for s in tts},
        fraction_rot={d: float(frac[i, -1]) for i, d in enumerate(rts)},
        fraction_trans={s: float(frac[-1, j]) for j, s in enumerate(tts)},
        fraction_joint={(d, s): float(frac[i, j]) for i, d in enumerate(rts) for j, s in enumerate(tts)},
        mean_ap_rot=float(np.mean(list(ap_rot.values()))) if rts else float("nan"),
        mean_ap_trans=float(np.mean(list(ap_trans.values()))) if tts else float("nan"),
        mean_rot_err_deg=_nan_stat(np.mean, rot),
        median_rot_err_deg=_nan_stat(np.median, rot),
        mean_trans_err=_nan_stat(np.mean, trans),
        median_trans_err=_nan_stat(np.median, trans),
        n_nan=int((~np.isfinite(rot) | ~np.isfinite(trans)).sum()),
        ap_kind=kind,
        table1_mean_ap_rot=table1_mean,
        **ci,
    )


def grid_intervals(grid: APGrid, rts: tuple[float, ...], tts: tuple[float, ...], table1: list[float]) -> dict:
    """Intervals from a grid's bootstrap resamples (the NOCS scorer re-run on resampled images)."""
    assert grid.samples is not None
    b = grid.samples.astype(np.float64)

    def cell(d: float | None, t: float | None) -> np.ndarray:
        i, j = grid.index(d, t)
        return b[:, i, j]

    def pct(values: np.ndarray) -> Interval:
        lo, hi = np.quantile(values, [0.025, 0.975])
        return float(lo), float(hi)

    return {
        "ap_rot_ci": {d: pct(cell(d, None)) for d in rts},
        "ap_trans_ci": {t: pct(cell(None, t)) for t in tts},
        "joint_ap_ci": {(d, t): pct(cell(d, t)) for d in rts for t in tts},
        "mean_ap_rot_ci": pct(np.mean([cell(d, None) for d in rts], axis=0)) if rts else NO_INTERVAL,
        "mean_ap_trans_ci": pct(np.mean([cell(None, t) for t in tts], axis=0)) if tts else NO_INTERVAL,
        "table1_mean_ap_rot_ci": pct(np.mean([cell(d, None) for d in table1], axis=0)) if table1 else NO_INTERVAL,
        "interval_kind": f"bootstrap over images ({b.shape[0]} resamples, the NOCS scorer's APs recomputed)",
    }


def _intervals(hits: np.ndarray, scores: np.ndarray | None, kind: str, rts: tuple[float, ...],
               tts: tuple[float, ...], table1: list[float]) -> dict:
    """The 95 % intervals of every AP of :func:`summarize` (see the module docstring).

    ``hits`` (D + 1, S + 1, N): per-sample matches on the (rts + inf) x (tts + inf) grid.
    """
    n = hits.shape[-1]
    d_index = {d: i for i, d in enumerate(rts)}
    s_index = {t: j for j, t in enumerate(tts)}
    t1_rows = [d_index[d] for d in table1]
    if kind == "nocs_scorer" or n == 0:
        empty = {d: NO_INTERVAL for d in rts}
        return {"ap_rot_ci": empty, "ap_trans_ci": {t: NO_INTERVAL for t in tts},
                "joint_ap_ci": {(d, t): NO_INTERVAL for d in rts for t in tts}, "mean_ap_rot_ci": NO_INTERVAL,
                "mean_ap_trans_ci": NO_INTERVAL, "table1_mean_ap_rot_ci": NO_INTERVAL,
                "interval_kind": "none (APs from the NOCS scorer's matching)" if n else "none (no samples)"}
    if scores is None:
        def wil(i: int, j: int) -> Interval:
            return wilson_interval(int(hits[i, j].sum()), n)

        per_target_rot = hits[: len(rts), -1, :].T  # (N, D): the mean over thresholds, per target
        per_target_trans = hits[-1, : len(tts), :].T
        return {
            "ap_rot_ci": {d: wil(i, -1) for d, i in d_index.items()},
            "ap_trans_ci": {t: wil(-1, j) for t, j in s_index.items()},
            "joint_ap_ci": {(d, t): wil(i, j) for d, i in d_index.items() for t, j in s_index.items()},
            "mean_ap_rot_ci": bootstrap_interval(per_target_rot) if rts else NO_INTERVAL,
            "mean_ap_trans_ci": bootstrap_interval(per_target_trans) if tts else NO_INTERVAL,
            "table1_mean_ap_rot_ci": bootstrap_interval(hits[t1_rows, -1, :].T) if t1_rows else NO_INTERVAL,
            "interval_kind": "wilson (single APs), bootstrap over samples (means over thresholds)",
        }
    sc = np.asarray(scores, dtype=np.float64)
    idx_all = np.random.default_rng(BOOTSTRAP_SEED).integers(0, n, size=(SCORED_RESAMPLES, n))
    grids = np.stack([voc_ap_from_ranked(hits[..., idx][..., sort_by_score(sc[idx])], n) for idx in idx_all])

    def pct(values: np.ndarray) -> Interval:
        lo, hi = np.quantile(values, [0.025, 0.975])
        return float(lo), float(hi)

    return {
        "ap_rot_ci": {d: pct(grids[:, i, -1]) for d, i in d_index.items()},
        "ap_trans_ci": {t: pct(grids[:, -1, j]) for t, j in s_index.items()},
        "joint_ap_ci": {(d, t): pct(grids[:, i, j]) for d, i in d_index.items() for t, j in s_index.items()},
        "mean_ap_rot_ci": pct(grids[:, : len(rts), -1].mean(axis=1)) if rts else NO_INTERVAL,
        "mean_ap_trans_ci": pct(grids[:, -1, : len(tts)].mean(axis=1)) if tts else NO_INTERVAL,
        "table1_mean_ap_rot_ci": pct(grids[:, t1_rows, -1].mean(axis=1)) if t1_rows else NO_INTERVAL,
        "interval_kind": f"bootstrap over samples ({SCORED_RESAMPLES} resamples, score-ranked APs recomputed)",
    }
