"""Write ``report.json``, ``report.md`` and the plots for a list of :class:`PolicyEvaluation`.

``report.json`` (format ``navpose-report/1``) holds, per policy and category (plus a ``mean``
over a policy's categories when it has several), every AP, the fractions under each threshold,
mean AP_rot / AP_trans, mean and median errors, seconds per image and skipped counts. NaN is
written as null. ``report.md`` has one table per category in the shape of the paper's Table 1
(rows = metrics, columns = policies, values in percent).

Convention: rotation thresholds in degrees; translation thresholds in each evaluation's
``translation_unit`` (defaults: 5/10/15 cm, 0.05/0.10/0.15 m; other units need explicit
thresholds); the ``mean`` category averages APs and fractions over categories (the NOCS mean row)
and pools the errors. All files are written atomically.
"""

from __future__ import annotations

import json
import math
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from navpose_core.errors import ConfigError
from navpose_core.metrics.pose_summary import PoseSummary, summarize
from navpose_core.report.evaluation import PolicyEvaluation, TrajectoryStrip

FORMAT = "navpose-report/1"
ROTATION_THRESHOLDS: tuple[float, ...] = (5.0, 10.0, 15.0, 30.0, 60.0)
DEFAULT_TRANSLATION_THRESHOLDS: dict[str, tuple[float, ...]] = {"cm": (5.0, 10.0, 15.0), "m": (0.05, 0.10, 0.15)}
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
    )
    secs = [(e.seconds_per_image, e.summary.n) for e in entries if not math.isnan(e.seconds_per_image)]
    weight = sum(n for _, n in secs)
    sec = sum(s * n for s, n in secs) / weight if weight else float("nan")
    return _Entry(summary, entries[0].unit, sum(e.skipped for e in entries), sec, None, {})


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


def _entry_json(e: _Entry) -> dict[str, Any]:
    s = e.summary
    u = e.unit
    return {
        "n": s.n,
        "skipped": e.skipped,
        "seconds_per_image": e.seconds_per_image,
        "symmetric": e.symmetric,
        "translation_unit": u,
        "ap_kind": s.ap_kind,
        "ap_rot": {f"{d:g}": v for d, v in s.ap_rot.items()},
        "ap_trans": {f"{t:g}": v for t, v in s.ap_trans.items()},
        "joint_ap": {f"{d:g}deg_{t:g}{u}": v for (d, t), v in s.joint_ap.items()},
        "fraction_rot": {f"{d:g}": v for d, v in s.fraction_rot.items()},
        "fraction_trans": {f"{t:g}": v for t, v in s.fraction_trans.items()},
        "fraction_joint": {f"{d:g}deg_{t:g}{u}": v for (d, t), v in s.fraction_joint.items()},
        "mean_ap_rot": s.mean_ap_rot,
        "mean_ap_trans": s.mean_ap_trans,
        "mean_rot_err_deg": s.mean_rot_err_deg,
        "median_rot_err_deg": s.median_rot_err_deg,
        "mean_trans_err": s.mean_trans_err,
        "median_trans_err": s.median_trans_err,
        "n_nan": s.n_nan,
        "extra": e.extra,
    }


def _pct(v: float) -> str:
    return "-" if not math.isfinite(v) else f"{100 * v:.1f}"


def _num(v: float, digits: int = 2) -> str:
    return "-" if not math.isfinite(v) else f"{v:.{digits}f}"


def _table(summaries: dict[str, dict[str, _Entry]], category: str) -> str:
    policies = [p for p in summaries if category in summaries[p]]
    entries = [summaries[p][category] for p in policies]
    s0, unit = entries[0].summary, entries[0].unit
    rows: list[tuple[str, list[str]]] = []
    for d in s0.ap_rot:
        rows.append((f"AP {d:g}°", [_pct(e.summary.ap_rot.get(d, float("nan"))) for e in entries]))
    rows.append(("mean AP rot", [_pct(e.summary.mean_ap_rot) for e in entries]))
    for t in s0.ap_trans:
        rows.append((f"AP {t:g} {unit}", [_pct(e.summary.ap_trans.get(t, float("nan"))) for e in entries]))
    rows.append(("mean AP trans", [_pct(e.summary.mean_ap_trans) for e in entries]))
    for d, t in zip(s0.ap_rot, s0.ap_trans):
        rows.append((f"AP {d:g}° {t:g} {unit}", [_pct(e.summary.joint_ap.get((d, t), float("nan"))) for e in entries]))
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
    note = f"AP: {', '.join(kinds)}; values in %."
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


def _atomic_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        umask = os.umask(0o022)  # mkstemp makes 0600 files: give the report the mode a plain open() would
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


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
    doc = {
        "format": FORMAT,
        "title": title,
        "meta": dict(meta or {}),
        "rotation_thresholds_deg": [float(d) for d in rotation_thresholds],
        "translation_thresholds": {u: list(_translation_thresholds(u, translation_thresholds)) for u in units},
        "policies": list(summaries),
        "categories": _categories(summaries),
        "results": {p: {c: _entry_json(e) for c, e in cats.items()} for p, cats in summaries.items()},
    }
    paths_json = out / "report.json"
    _atomic_text(paths_json, json.dumps(_clean(doc), indent=1, allow_nan=False) + "\n")
    md = f"# {title}\n\n" + _tables(summaries, None)
    paths_md = out / "report.md"
    _atomic_text(paths_md, md)
    max_t = max(max(_translation_thresholds(u, translation_thresholds)) for u in units)
    rot_plot = plot_ap_curves(evaluations, "rot", np.arange(0.0, 61.0), out / "ap_rotation.png", "rotation threshold (°)")
    trans_plot = plot_ap_curves(evaluations, "trans", np.linspace(0.0, max_t, 31), out / "ap_translation.png",
                                f"translation threshold ({', '.join(units)})")
    traj = plot_trajectories(trajectories, out / "trajectories.png") if trajectories else None
    return ReportPaths(paths_json, paths_md, rot_plot, trans_plot, traj)
