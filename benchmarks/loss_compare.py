"""Paired comparison of GD image losses on the same held-out and simulator targets (issue 16 item 5).

Reads results of ``benchmarks/heldout_translation.py`` run with the same checkpoint, starts and sets but different
``--loss`` / ``--loss-options`` (the targets are the same: the held-out renders and the simulator goals are drawn
from fixed seeds), and writes, per start and set, each loss's mean AP trans (0.02 / 0.05 / 0.1, normalised
(tx, ty, s) units) and report-mean AP rot (5 / 10 / 15 / 30 / 60 deg) with bootstrap 95 % intervals over targets,
and each candidate minus the baseline, paired over targets, with its own interval.

    python benchmarks/loss_compare.py --baseline BASE.json --candidates A.json,B.json --out OUT.md

Convention: APs in %; a difference "holds" when its 95 % interval excludes 0.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from heldout_translation import ci, per_target_score  # noqa: E402

from navpose_core.metrics.thresholds import ROTATION_THRESHOLDS_DEG  # noqa: E402


def rot_score(rot_deg: np.ndarray) -> np.ndarray:
    """Each target's share of the report-mean AP rot (mean over 5/10/15/30/60 deg of err <= thr), in %."""
    return np.mean([(rot_deg <= t) for t in ROTATION_THRESHOLDS_DEG], axis=0) * 100.0


def label(result: dict) -> str:
    s = result["settings"]
    opts = s.get("loss_options", "{}")
    return f"{s['loss']} {opts}" if opts not in ("{}", "") else s["loss"]


def fmt(values: np.ndarray, signed: bool = False) -> str:
    c = ci(values)
    f = "{:+.1f}" if signed else "{:.1f}"
    return f"{f.format(values.mean())} [{f.format(c[0])}, {f.format(c[1])}]"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--baseline", required=True)
    p.add_argument("--candidates", required=True, help="comma-separated results JSON files")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    base = json.loads(Path(args.baseline).read_text())
    cands = [(Path(c), json.loads(Path(c).read_text())) for c in args.candidates.split(",")]
    lines = [f"# GD image losses on the same targets: {base['checkpoint']}", "",
             f"Command: `python benchmarks/loss_compare.py {shlex.join(sys.argv[1:] if argv is None else argv)}`.",
             f"Baseline: `{base['command']}` on {base['commit']}."]
    lines += [f"Candidate {label(r)}: `{r['command']}` on {r['commit']}." for _, r in cands]
    lines += ["", "Each GD run: 50 steps, 1 thread on the shared 2-core CPU (load ~4-9 during these runs). APs in % with bootstrap 95 % "
              "intervals over targets; mean AP trans over 0.02 / 0.05 / 0.1 ((tx, ty, s) residual, normalised units), "
              "mean AP rot over 5 / 10 / 15 / 30 / 60 deg; differences are candidate - baseline, paired over the same "
              "targets (a rotation-frozen start has no rotation difference by construction).", "",
              "| start | set | n | loss | mean AP trans | - baseline | AP t0.02 | mean AP rot | - baseline | AP rot30 | "
              "median t err |", "|---|---|---:|---|---|---|---:|---|---|---:|---:|"]
    for start, sets in base["records"].items():
        for name, rec in sets.items():
            bt, br = per_target_score(np.array(rec["trans"])), rot_score(np.array(rec["rot_deg"]))
            lines.append(f"| {start} | {name} | {len(bt)} | {label(base)} (baseline) | {fmt(bt)} | | "
                         f"{(np.array(rec['trans']) <= 0.02).mean() * 100:.1f} | {fmt(br)} | | "
                         f"{(np.array(rec['rot_deg']) <= 30).mean() * 100:.1f} | {np.median(rec['trans']):.4f} |")
            for _, r in cands:
                other = r["records"].get(start, {}).get(name)
                if other is None or len(other["trans"]) != len(rec["trans"]):
                    continue
                ct, cr = per_target_score(np.array(other["trans"])), rot_score(np.array(other["rot_deg"]))
                lines.append(f"| {start} | {name} | {len(ct)} | {label(r)} | {fmt(ct)} | {fmt(ct - bt, True)} | "
                             f"{(np.array(other['trans']) <= 0.02).mean() * 100:.1f} | {fmt(cr)} | {fmt(cr - br, True)} | "
                             f"{(np.array(other['rot_deg']) <= 30).mean() * 100:.1f} | {np.median(other['trans']):.4f} |")
    lines.append("")
    Path(args.out).write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
