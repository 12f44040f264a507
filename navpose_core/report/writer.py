"""Write ``report.json``, ``report.md`` and the plots for a list of :class:`PolicyEvaluation`.

``report.json`` (format ``navpose-report/2``) holds, per policy and category (plus a ``mean``
over a policy's categories when it has several), every AP with its 95 % interval, the fractions
under each threshold, the two rotation means (``mean_ap_rot_pct``: over every rotation threshold;
``table1_mean_ap_rot_pct``: over the paper's Table 1 thresholds 10/30/60 degrees), mean AP_trans,
mean and median errors, seconds per image, skipped counts and, where the test loop kept them, the
per-target records (``targets``: goal and final state, errors, image losses, seconds). Under
``comparisons``, every pair of policies with per-target records gets its paired differences
(paired bootstrap over their matched targets). NaN is written as null. ``report.md`` has one table
per category in the shape of the paper's Table 1 (rows = metrics, columns = policies).

Convention: every AP, fraction and interval in report.json and report.md is in **percent**
(keys end in ``_pct``; ``ap_unit`` says so); intervals are ``[low, high]`` 95 % bounds; rotation
thresholds in degrees; translation thresholds in each evaluation's ``translation_unit`` (defaults
in :mod:`navpose_core.metrics.thresholds`; other units need explicit thresholds); the ``mean``
category averages APs and fractions over categories (the NOCS mean row) and pools the errors. All
files are written atomically.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from navpose_core.errors import ConfigError
from navpose_core.io import atomic_write_text
from navpose_core.metrics.intervals import paired_difference, stratified_bootstrap_interval
from navpose_core.metrics.ap import APGrid
from navpose_core.metrics.pose_summary import NO_INTERVAL, PoseSummary, grid_intervals, match_grid, summarize
from navpose_core.metrics.records import shared_indices
from navpose_core.metrics.thresholds import (ROTATION_THRESHOLDS_DEG, TABLE1_ROTATION_THRESHOLDS_DEG,
                                             TRANSLATION_THRESHOLDS)
from navpose_core.report.evaluation import PolicyEvaluation, TrajectoryStrip

FORMAT = "navpose-report/2"
AP_UNIT = "percent"
ROTATION_THRESHOLDS: tuple[float, ...] = ROTATION_THRESHOLDS_DEG
DEFAULT_TRANSLATION_THRESHOLDS: dict[str, tuple[float, ...]] = TRANSLATION_THRESHOLDS
MEAN = "mean"


@dataclass(frozen=True)
class ReportPaths:
    """Where the report went."""

    json: Path
    markdown: Path
    rotation_plot: Path
    translation_plot: Path
    trajectories_plot: Path | None


TranslationThresholds = Sequence[float] | Mapping[str, Sequence[float]] | None


def _translation_thresholds(unit: str, given: TranslationThresholds) -> tuple[float, ...]:
    if isinstance(given, Mapping):
        if unit in given:
            return tuple(float(s) for s in given[unit])
        given = None
    if given is not None:
        return tuple(float(s) for s in given)
    if unit not in DEFAULT_TRANSLATION_THRESHOLDS:
        raise ConfigError(
            f"no default translation thresholds for unit {unit!r} (known: {sorted(DEFAULT_TRANSLATION_THRESHOLDS)}); "
            f"pass translation_thresholds={{'{unit}': (...)}}")
    return DEFAULT_TRANSLATION_THRESHOLDS[unit]


def _check(evaluations: Sequence[PolicyEvaluation]) -> None:
    if not evaluations:
        raise ConfigError("no evaluations to report; the test loop produced nothing (check the dataset and --limit)")
    seen: set[tuple[str, str]] = set()
    for ev in evaluations:
        if not isinstance(ev, PolicyEvaluation):
            raise ConfigError(f"expected PolicyEvaluation objects, got {type(ev).__name__}")
        key = (ev.policy, ev.category)
        if key in seen:
            raise ConfigError(f"two evaluations for policy {ev.policy!r} on category {ev.category!r}; give each pair once")
        if ev.category == MEAN:
            raise ConfigError(f"category name {MEAN!r} is reserved for the average over categories")
        seen.add(key)


@dataclass
class _Entry:
    summary: PoseSummary
    unit: str
    skipped: int
    seconds_per_image: float
    symmetric: bool | None
    extra: dict[str, Any]


def _mean_entry(entries: list[_Entry], evs: list[PolicyEvaluation], rts: tuple[float, ...],
                tts: tuple[float, ...]) -> _Entry:
    def avg(get) -> Any:
        return float(np.mean([get(e.summary) for e in entries]))

    s0 = entries[0].summary
    rot = np.concatenate([ev.rotation_error_deg for ev in evs])
    trans = np.concatenate([ev.translation_error for ev in evs])
    pooled = summarize(rot, trans, None, rts, tts)
    summary = PoseSummary(
        n=sum(e.summary.n for e in entries),
        ap_rot={d: avg(lambda s, d=d: s.ap_rot[d]) for d in s0.ap_rot},
        ap_trans={t: avg(lambda s, t=t: s.ap_trans[t]) for t in s0.ap_trans},
        joint_ap={k: avg(lambda s, k=k: s.joint_ap[k]) for k in s0.joint_ap},
        fraction_rot={d: avg(lambda s, d=d: s.fraction_rot[d]) for d in s0.fraction_rot},
        fraction_trans={t: avg(lambda s, t=t: s.fraction_trans[t]) for t in s0.fraction_trans},
        fraction_joint={k: avg(lambda s, k=k: s.fraction_joint[k]) for k in s0.fraction_joint},
        mean_ap_rot=avg(lambda s: s.mean_ap_rot),
        mean_ap_trans=avg(lambda s: s.mean_ap_trans),
        mean_rot_err_deg=pooled.mean_rot_err_deg,
        median_rot_err_deg=pooled.median_rot_err_deg,
        mean_trans_err=pooled.mean_trans_err,
        median_trans_err=pooled.median_trans_err,
        n_nan=pooled.n_nan,
        ap_kind=",".join(sorted({e.summary.ap_kind for e in entries})),
        table1_mean_ap_rot=avg(lambda s: s.table1_mean_ap_rot),
        **_mean_intervals(evs, rts, tts),
    )
    secs = [(e.seconds_per_image, e.summary.n) for e in entries if not math.isnan(e.seconds_per_image)]
    weight = sum(n for _, n in secs)
    sec = sum(s * n for s, n in secs) / weight if weight else float("nan")
    return _Entry(summary, entries[0].unit, sum(e.skipped for e in entries), sec, None, {})


def _mean_intervals(evs: list[PolicyEvaluation], rts: tuple[float, ...], tts: tuple[float, ...]) -> dict[str, Any]:
    """Intervals of the average over categories: a bootstrap within each category (fraction APs), or the average
    of the categories' resampled scorer grids (the same image resamples for every category of one scorer run)."""
    grids = [ev.ap_grid for ev in evs]
    if all(g is not None and g.samples is not None for g in grids):
        g0 = grids[0]
        same = all(g.samples.shape == g0.samples.shape and np.array_equal(g.degrees, g0.degrees)  # type: ignore
                   and np.array_equal(g.shifts, g0.shifts) for g in grids)  # type: ignore[union-attr]
        if same:
            avg = APGrid(g0.degrees, g0.shifts, np.mean([g.values for g in grids], axis=0), g0.shift_unit,  # type: ignore
                         np.mean([g.samples for g in grids], axis=0))  # type: ignore[union-attr]
            t1 = [d for d in rts if d in TABLE1_ROTATION_THRESHOLDS_DEG]
            return grid_intervals(avg, rts, tts, t1 if len(t1) == len(TABLE1_ROTATION_THRESHOLDS_DEG) else [])
    if any(ev.scores is not None or ev.ap_grid is not None for ev in evs):
        return {"interval_kind": "none (average of score-ranked or scorer APs over categories)"}
    degrees = np.array(rts + (np.inf,))
    shifts = np.array(tts + (np.inf,))
    hits = [match_grid(ev.rotation_error_deg, ev.translation_error, degrees, shifts) for ev in evs]

    def ci(select) -> tuple[float, float]:
        return stratified_bootstrap_interval([np.asarray(select(h), dtype=np.float64).T for h in hits])

    t1 = [i for i, d in enumerate(rts) if d in TABLE1_ROTATION_THRESHOLDS_DEG]
    return {
        "ap_rot_ci": {d: ci(lambda h, i=i: h[i, -1]) for i, d in enumerate(rts)},
        "ap_trans_ci": {t: ci(lambda h, j=j: h[-1, j]) for j, t in enumerate(tts)},
        "joint_ap_ci": {(d, t): ci(lambda h, i=i, j=j: h[i, j]) for i, d in enumerate(rts) for j, t in enumerate(tts)},
        "mean_ap_rot_ci": ci(lambda h: h[: len(rts), -1]) if rts else NO_INTERVAL,
        "mean_ap_trans_ci": ci(lambda h: h[-1, : len(tts)]) if tts else NO_INTERVAL,
        "table1_mean_ap_rot_ci": (ci(lambda h: h[t1, -1]) if len(t1) == len(TABLE1_ROTATION_THRESHOLDS_DEG)
                                  else NO_INTERVAL),
        "interval_kind": "bootstrap within each category (average over categories)",
    }


def summarize_evaluations(evaluations: Sequence[PolicyEvaluation],
                          rotation_thresholds: Sequence[float] = ROTATION_THRESHOLDS,
                          translation_thresholds: TranslationThresholds = None) -> dict[str, dict[str, _Entry]]:
    """policy -> category (plus 'mean' where a policy has several categories of one unit) -> entry."""
    _check(evaluations)
    rts = tuple(float(d) for d in rotation_thresholds)
    out: dict[str, dict[str, _Entry]] = {}
    groups: dict[str, list[PolicyEvaluation]] = {}
    for ev in evaluations:
        tts = _translation_thresholds(ev.translation_unit, translation_thresholds)
        s = summarize(ev.rotation_error_deg, ev.translation_error, ev.scores, rts, tts, grid=ev.ap_grid,
                      shift_unit=ev.translation_unit)
        out.setdefault(ev.policy, {})[ev.category] = _Entry(s, ev.translation_unit, ev.skipped, ev.seconds_per_image,
                                                            ev.symmetric, dict(ev.extra))
        groups.setdefault(ev.policy, []).append(ev)
    for policy, evs in groups.items():
        units = {ev.translation_unit for ev in evs}
        if len(evs) > 1 and len(units) == 1:
            tts = _translation_thresholds(evs[0].translation_unit, translation_thresholds)
            out[policy][MEAN] = _mean_entry([out[policy][ev.category] for ev in evs], evs, rts, tts)
    return out


def _clean(x: Any) -> Any:
    if isinstance(x, float):
        return None if not math.isfinite(x) else x
    if isinstance(x, (np.floating, np.integer)):
        return _clean(x.item())
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    if isinstance(x, np.ndarray):
        return _clean(x.tolist())
    if isinstance(x, Path):
        return str(x)
    return x


def _key(k: Any, unit: str) -> str:
    """A threshold's JSON key: "10" (degrees or the translation unit), "10deg_5cm" for a joint threshold."""
    if isinstance(k, tuple):
        return f"{k[0]:g}deg_{k[1]:g}{unit}"
    return f"{k:g}"


def _pct_map(values: Mapping[Any, float], unit: str) -> dict[str, float]:
    return {_key(k, unit): 100.0 * v for k, v in values.items()}


def _ci_map(values: Mapping[Any, tuple[float, float]], unit: str) -> dict[str, list[float]]:
    return {_key(k, unit): [100.0 * values[k][0], 100.0 * values[k][1]] for k in values}


def _ci(pair: tuple[float, float]) -> list[float]:
    return [100.0 * pair[0], 100.0 * pair[1]]


def _entry_json(e: _Entry, evaluation: PolicyEvaluation | None = None) -> dict[str, Any]:
    s = e.summary
    u = e.unit
    out = {
        "n": s.n,
        "skipped": e.skipped,
        "seconds_per_image": e.seconds_per_image,
        "symmetric": e.symmetric,
        "translation_unit": u,
        "ap_kind": s.ap_kind,
        "ap_unit": AP_UNIT,
        "interval_kind": s.interval_kind,
        "ap_rot_pct": _pct_map(s.ap_rot, u),
        "ap_rot_ci95_pct": _ci_map(s.ap_rot_ci, u),
        "ap_trans_pct": _pct_map(s.ap_trans, u),
        "ap_trans_ci95_pct": _ci_map(s.ap_trans_ci, u),
        "joint_ap_pct": _pct_map(s.joint_ap, u),
        "joint_ap_ci95_pct": _ci_map(s.joint_ap_ci, u),
        "fraction_rot_pct": _pct_map(s.fraction_rot, u),
        "fraction_trans_pct": _pct_map(s.fraction_trans, u),
        "fraction_joint_pct": _pct_map(s.fraction_joint, u),
        "mean_ap_rot_pct": 100.0 * s.mean_ap_rot,
        "mean_ap_rot_ci95_pct": _ci(s.mean_ap_rot_ci),
        "mean_ap_rot_thresholds_deg": [float(d) for d in s.ap_rot],
        "table1_mean_ap_rot_pct": 100.0 * s.table1_mean_ap_rot,
        "table1_mean_ap_rot_ci95_pct": _ci(s.table1_mean_ap_rot_ci),
        "table1_rotation_thresholds_deg": list(TABLE1_ROTATION_THRESHOLDS_DEG),
        "mean_ap_trans_pct": 100.0 * s.mean_ap_trans,
        "mean_ap_trans_ci95_pct": _ci(s.mean_ap_trans_ci),
        "mean_rot_err_deg": s.mean_rot_err_deg,
        "median_rot_err_deg": s.median_rot_err_deg,
        "mean_trans_err": s.mean_trans_err,
        "median_trans_err": s.median_trans_err,
        "n_nan": s.n_nan,
        "extra": e.extra,
    }
    rec = evaluation.records if evaluation is not None else None
    if rec is not None:
        out["image_loss"] = rec.image_loss_name
        out["image_loss_mean"] = float(np.mean(rec.image_loss)) if rec.n else float("nan")
        before = rec.image_loss_before_refinement
        out["image_loss_before_refinement_mean"] = (float(np.mean(before)) if rec.n and np.isfinite(before).any()
                                                    else float("nan"))
        out["targets"] = rec.to_json()
    return out


def _hits(ev: PolicyEvaluation, indices: np.ndarray, rts: tuple[float, ...], tts: tuple[float, ...]) -> np.ndarray:
    """(D + 1, S + 1, N) per-target matches of ``ev`` on the targets ``indices`` (needs records)."""
    assert ev.records is not None
    sub = ev.records.subset(indices)
    return match_grid(sub.rotation_error_deg, sub.translation_error, np.array(rts + (np.inf,)),
                      np.array(tts + (np.inf,)))


def paired_comparisons(evaluations: Sequence[PolicyEvaluation],
                       rotation_thresholds: Sequence[float] = ROTATION_THRESHOLDS,
                       translation_thresholds: TranslationThresholds = None) -> dict[str, list[dict[str, Any]]]:
    """Per category, every pair (a, b) of policies with per-target records: ``a - b`` on their shared targets.

    Each entry: the matched targets' count and, per AP (every rotation threshold, both rotation means, the
    translation mean), the paired difference in percentage points with its paired-bootstrap 95 % interval.
    """
    rts = tuple(float(d) for d in rotation_thresholds)
    t1 = [i for i, d in enumerate(rts) if d in TABLE1_ROTATION_THRESHOLDS_DEG]
    out: dict[str, list[dict[str, Any]]] = {}
    by_cat: dict[str, list[PolicyEvaluation]] = {}
    for ev in evaluations:
        if ev.records is not None and ev.scores is None and ev.ap_grid is None:
            by_cat.setdefault(ev.category, []).append(ev)
    for cat, evs in by_cat.items():
        for i, a in enumerate(evs):
            for b in evs[i + 1:]:
                if a.translation_unit != b.translation_unit:
                    continue
                tts = _translation_thresholds(a.translation_unit, translation_thresholds)
                shared = shared_indices(a.records, b.records)  # type: ignore[arg-type]
                if len(shared) == 0:
                    continue
                ha, hb = _hits(a, shared, rts, tts), _hits(b, shared, rts, tts)
                diffs: dict[str, Any] = {}
                for k, d in enumerate(rts):
                    diffs[f"ap_rot{d:g}"] = paired_difference(ha[k, -1], hb[k, -1]).as_dict(100.0)
                diffs["mean_ap_rot"] = paired_difference(ha[: len(rts), -1].T, hb[: len(rts), -1].T).as_dict(100.0)
                if len(t1) == len(TABLE1_ROTATION_THRESHOLDS_DEG):
                    diffs["table1_mean_ap_rot"] = paired_difference(ha[t1, -1].T, hb[t1, -1].T).as_dict(100.0)
                diffs["mean_ap_trans"] = paired_difference(ha[-1, : len(tts)].T, hb[-1, : len(tts)].T).as_dict(100.0)
                out.setdefault(cat, []).append({"a": a.policy, "b": b.policy, "n": int(len(shared)),
                                                "unit": "percentage points (a - b)", "differences": diffs})
    return out


def _pct(v: float, ci: tuple[float, float] = NO_INTERVAL) -> str:
    if not math.isfinite(v):
        return "-"
    if not (math.isfinite(ci[0]) and math.isfinite(ci[1])):
        return f"{100 * v:.1f}"
    return f"{100 * v:.1f} [{100 * ci[0]:.1f}, {100 * ci[1]:.1f}]"


def _num(v: float, digits: int = 2) -> str:
    return "-" if not math.isfinite(v) else f"{v:.{digits}f}"


def _table(summaries: dict[str, dict[str, _Entry]], category: str) -> str:
    policies = [p for p in summaries if category in summaries[p]]
    entries = [summaries[p][category] for p in policies]
    s0, unit = entries[0].summary, entries[0].unit
    rows: list[tuple[str, list[str]]] = []
    nan = float("nan")
    for d in s0.ap_rot:
        rows.append((f"AP {d:g}°", [_pct(e.summary.ap_rot.get(d, nan), e.summary.ap_rot_ci.get(d, NO_INTERVAL))
                                    for e in entries]))
    rows.append((f"mean AP rot ({'/'.join(f'{d:g}' for d in s0.ap_rot)}°)",
                 [_pct(e.summary.mean_ap_rot, e.summary.mean_ap_rot_ci) for e in entries]))
    if math.isfinite(s0.table1_mean_ap_rot):
        rows.append((f"Table 1 mean AP rot ({'/'.join(f'{d:g}' for d in TABLE1_ROTATION_THRESHOLDS_DEG)}°)",
                     [_pct(e.summary.table1_mean_ap_rot, e.summary.table1_mean_ap_rot_ci) for e in entries]))
    for t in s0.ap_trans:
        rows.append((f"AP {t:g} {unit}", [_pct(e.summary.ap_trans.get(t, nan), e.summary.ap_trans_ci.get(t, NO_INTERVAL))
                                          for e in entries]))
    rows.append(("mean AP trans", [_pct(e.summary.mean_ap_trans, e.summary.mean_ap_trans_ci) for e in entries]))
    for d, t in zip(s0.ap_rot, s0.ap_trans):
        rows.append((f"AP {d:g}° {t:g} {unit}", [_pct(e.summary.joint_ap.get((d, t), nan),
                                                      e.summary.joint_ap_ci.get((d, t), NO_INTERVAL)) for e in entries]))
    for d in s0.fraction_rot:
        rows.append((f"fraction < {d:g}°", [_pct(e.summary.fraction_rot.get(d, float("nan"))) for e in entries]))
    for t in s0.fraction_trans:
        rows.append((f"fraction < {t:g} {unit}", [_pct(e.summary.fraction_trans.get(t, float("nan"))) for e in entries]))
    rows.append(("mean rot err (°)", [_num(e.summary.mean_rot_err_deg) for e in entries]))
    rows.append(("median rot err (°)", [_num(e.summary.median_rot_err_deg) for e in entries]))
    rows.append((f"mean trans err ({unit})", [_num(e.summary.mean_trans_err) for e in entries]))
    rows.append((f"median trans err ({unit})", [_num(e.summary.median_trans_err) for e in entries]))
    rows.append(("s / image", [_num(e.seconds_per_image, 3) for e in entries]))
    rows.append(("samples", [str(e.summary.n) for e in entries]))
    rows.append(("skipped", [str(e.skipped) for e in entries]))
    head = "| metric | " + " | ".join(policies) + " |"
    sep = "|---|" + "---:|" * len(policies)
    lines = [head, sep] + ["| " + name + " | " + " | ".join(vals) + " |" for name, vals in rows]
    kinds = sorted({e.summary.ap_kind for e in entries})
    intervals = sorted({e.summary.interval_kind for e in entries})
    note = f"AP: {', '.join(kinds)}; values in %, [95 % interval]: {'; '.join(intervals)}."
    return "\n".join(lines) + "\n\n" + note + "\n"


def format_table(evaluations: Sequence[PolicyEvaluation],
                 rotation_thresholds: Sequence[float] = ROTATION_THRESHOLDS,
                 translation_thresholds: TranslationThresholds = None,
                 category: str | None = None) -> str:
    """Markdown tables (Table 1 shape: rows = metrics, columns = policies), one per category
    (and the mean over categories), or only ``category``'s."""
    summaries = summarize_evaluations(evaluations, rotation_thresholds, translation_thresholds)
    return _tables(summaries, category)


def _categories(summaries: dict[str, dict[str, _Entry]]) -> list[str]:
    cats = list(dict.fromkeys(c for p in summaries.values() for c in p))
    return [c for c in cats if c != MEAN] + ([MEAN] if MEAN in cats else [])


def _tables(summaries: dict[str, dict[str, _Entry]], category: str | None) -> str:
    cats = _categories(summaries)
    if category is not None:
        if category not in cats:
            raise ConfigError(f"category {category!r} is not in this report; it has {cats}")
        cats = [category]
    return "\n".join(f"### {c}\n\n{_table(summaries, c)}" for c in cats)


def _comparisons_md(comparisons: dict[str, list[dict[str, Any]]]) -> str:
    lines: list[str] = []
    for cat, pairs in comparisons.items():
        lines += [f"### paired differences ({cat}, matched targets)", "",
                  "| a - b | targets | mean AP rot | Table 1 mean AP rot | mean AP trans |", "|---|---:|---:|---:|---:|"]
        for c in pairs:
            def cell(key: str) -> str:
                d = c["differences"].get(key)
                if d is None or not math.isfinite(d["difference"]):
                    return "-"
                return f"{d['difference']:+.1f} [{d['ci95'][0]:+.1f}, {d['ci95'][1]:+.1f}]"
            lines.append(f"| {c['a']} - {c['b']} | {c['n']} | {cell('mean_ap_rot')} | {cell('table1_mean_ap_rot')} | "
                         f"{cell('mean_ap_trans')} |")
        lines += ["", "Percentage points, paired bootstrap 95 % interval over the matched targets.", ""]
    return ("\n" + "\n".join(lines)) if lines else ""


def write_report(evaluations: Sequence[PolicyEvaluation], out_dir: str | os.PathLike[str],
                 rotation_thresholds: Sequence[float] = ROTATION_THRESHOLDS,
                 translation_thresholds: TranslationThresholds = None,
                 trajectories: Sequence[TrajectoryStrip] | None = None,
                 title: str = "navpose evaluation", meta: Mapping[str, Any] | None = None) -> ReportPaths:
    """Write report.json, report.md, ap_rotation.png, ap_translation.png (and trajectories.png)."""
    from navpose_core.report.plots import plot_ap_curves, plot_trajectories

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summaries = summarize_evaluations(evaluations, rotation_thresholds, translation_thresholds)
    units = sorted({ev.translation_unit for ev in evaluations})
    by_key = {(ev.policy, ev.category): ev for ev in evaluations}
    comparisons = paired_comparisons(evaluations, rotation_thresholds, translation_thresholds)
    doc = {
        "format": FORMAT,
        "title": title,
        "meta": dict(meta or {}),
        "rotation_thresholds_deg": [float(d) for d in rotation_thresholds],
        "translation_thresholds": {u: list(_translation_thresholds(u, translation_thresholds)) for u in units},
        "policies": list(summaries),
        "categories": _categories(summaries),
        "ap_unit": AP_UNIT,
        "results": {p: {c: _entry_json(e, by_key.get((p, c))) for c, e in cats.items()} for p, cats in summaries.items()},
        "comparisons": comparisons,
    }
    paths_json = out / "report.json"
    atomic_write_text(paths_json, json.dumps(_clean(doc), indent=1, allow_nan=False) + "\n")
    md = f"# {title}\n\n" + _tables(summaries, None) + _comparisons_md(comparisons)
    paths_md = out / "report.md"
    atomic_write_text(paths_md, md)
    max_t = max(max(_translation_thresholds(u, translation_thresholds)) for u in units)
    rot_plot = plot_ap_curves(evaluations, "rot", np.arange(0.0, 61.0), out / "ap_rotation.png", "rotation threshold (°)")
    trans_plot = plot_ap_curves(evaluations, "trans", np.linspace(0.0, max_t, 31), out / "ap_translation.png",
                                f"translation threshold ({', '.join(units)})")
    traj = plot_trajectories(trajectories, out / "trajectories.png") if trajectories else None
    return ReportPaths(paths_json, paths_md, rot_plot, trans_plot, traj)
