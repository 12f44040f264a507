"""The markdown of a learning curve run for a shipped policy, with its matched-round comparison to another curve.

    python benchmarks/shipped_curve_report.py \\
        --curve benchmarks/results/learning_curve_dagger_laptop_s0_start0.3.json \\
        --baseline benchmarks/results/learning_curve_dagger_laptop_s0.json

Reads only stored results (nothing is trained or rendered). Writes ``<curve json stem>.md`` next to the curve: its
points (Table 1 mean AP_rot, AP10, AP30 with 95 % intervals on the curve's fixed simulator targets), its gain
between consecutive points paired per target (where both store per-target errors), and, at every round both curves
evaluated on the same targets (same ``target_seed`` and ``eval_targets``), curve minus baseline: paired per target
where both points store per-target errors, else the two values with their intervals (unpaired: only disjoint
intervals decide).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _hits(point: dict[str, Any]) -> Any:
    import torch

    from experiments.common import per_target

    rot = torch.tensor(point["rot_err_deg"], dtype=torch.float64)
    return per_target({"rot": rot, "trans": torch.zeros_like(rot), "n": int(rot.numel())}, "table1_mean_AP_rot")


def _paired(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    from navpose_core.metrics.intervals import paired_difference

    d = paired_difference(_hits(a), _hits(b))
    return {"difference": round(100 * d.difference, 2), "ci95": [round(100 * d.low, 2), round(100 * d.high, 2)],
            "n": d.n}


def _v(p: dict[str, Any], key: str) -> str:
    lo, hi = p[f"{key}_ci95"]
    return f"{p[key]:.1f} [{lo:.1f}, {hi:.1f}]"


def _verdict(d: dict[str, Any]) -> str:
    lo, hi = d["ci95"]
    return "held (> 0)" if lo > 0 else ("held (< 0)" if hi < 0 else "not resolved")


def report(curve: dict[str, Any], baseline: dict[str, Any] | None, curve_name: str,
           baseline_name: str | None) -> tuple[list[str], dict[str, Any]]:
    pts = curve["points"]
    lines = [f"# Learning curve: {curve['policy']} {curve['checkpoint']} seed {curve['seed']}, "
             f"variant {curve.get('variant') or 'default'}", "",
             f"Command: `{curve['command']}`", "",
             f"Commit: `{curve['commit']}` (commits {', '.join(c[:7] for c in curve.get('commits', []))}). Settings: "
             f"{json.dumps(curve['settings'])}; {curve['eval_targets']} fixed simulator targets (target seed "
             f"{curve['target_seed']}), Table 1 mean AP_rot (10/30/60 deg), AP %, [95 %]. CPU s: training only "
             f"(evaluation excluded), one thread on the shared 2-core machine ({curve['machine'].get('shared')}).", "",
             "| round | labelled samples | training CPU s | wall s | load | Table 1 mean AP_rot | AP10 | AP30 | "
             "gain since the previous point (paired) |", "|---:|---:|---:|---:|---:|---|---|---|---|"]
    out: dict[str, Any] = {"curve": curve_name, "baseline": baseline_name, "gains": [], "vs_baseline": []}
    for i, p in enumerate(pts):
        gain = ""
        if i and "rot_err_deg" in p and "rot_err_deg" in pts[i - 1]:
            d = _paired(p, pts[i - 1])
            out["gains"].append({"from": pts[i - 1]["rounds"], "to": p["rounds"], **d})
            gain = f"{d['difference']:+.1f} [{d['ci95'][0]:+.1f}, {d['ci95'][1]:+.1f}] ({_verdict(d)})"
        lines.append(f"| {p['rounds']} | {p['labelled_samples']} | {p['cpu_s']:.0f} | {p['wall_s']:.0f} | "
                     f"{p['load1']:.1f} | {_v(p, 'table1_mean_AP_rot')} | {_v(p, 'AP_rot10')} | {_v(p, 'AP_rot30')} | "
                     f"{gain} |")
    if baseline is not None:
        same = (baseline["target_seed"], baseline["eval_targets"]) == (curve["target_seed"], curve["eval_targets"])
        lines += ["", f"Against `{baseline_name}` (`{baseline['command']}` at `{baseline['commit'][:7]}`; settings "
                  f"{json.dumps(baseline['settings'])}) at the rounds both evaluated"
                  + (" on the same targets:" if same else ": other targets, not a comparison."), ""]
        if same:
            lines += ["| round | this curve | baseline | this - baseline |", "|---:|---|---|---|"]
            base = {p["rounds"]: p for p in baseline["points"]}
            for p in pts:
                b = base.get(p["rounds"])
                if b is None or not p["rounds"]:
                    continue
                if "rot_err_deg" in p and "rot_err_deg" in b:
                    d = _paired(p, b)
                    text = f"{d['difference']:+.1f} [{d['ci95'][0]:+.1f}, {d['ci95'][1]:+.1f}] paired ({_verdict(d)})"
                    entry = {"rounds": p["rounds"], "paired": True, **d}
                else:
                    (lo, hi), (blo, bhi) = p["table1_mean_AP_rot_ci95"], b["table1_mean_AP_rot_ci95"]
                    disjoint = ("intervals disjoint, higher" if lo > bhi else
                                ("intervals disjoint, lower" if hi < blo else "intervals overlap"))
                    diff = p["table1_mean_AP_rot"] - b["table1_mean_AP_rot"]
                    text = f"{diff:+.1f}, unpaired (the baseline stores no per-target errors): {disjoint}"
                    entry = {"rounds": p["rounds"], "paired": False, "difference": round(diff, 2),
                             "verdict": disjoint}
                out["vs_baseline"].append(entry)
                lines.append(f"| {p['rounds']} | {_v(p, 'table1_mean_AP_rot')} | {_v(b, 'table1_mean_AP_rot')} | "
                             f"{text} |")
    return lines, out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--curve", type=Path, required=True)
    ap.add_argument("--baseline", type=Path, default=None)
    args = ap.parse_args(argv)
    from experiments.common import git_commit

    def rel(path: Path) -> str:
        try:
            return str(path.resolve().relative_to(ROOT))
        except ValueError:
            return str(path)

    curve = json.loads(args.curve.read_text())
    baseline = json.loads(args.baseline.read_text()) if args.baseline else None
    lines, out = report(curve, baseline, rel(args.curve), rel(args.baseline) if args.baseline else None)
    command = "python benchmarks/shipped_curve_report.py " + " ".join(sys.argv[1:] if argv is None else argv)
    lines[1:1] = ["", f"Report: `{command}` at `{git_commit()}`."]
    args.curve.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
