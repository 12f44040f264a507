"""GD-32 on the first K of the learning curve's fixed simulator targets, paired with every curve point there.

    OMP_NUM_THREADS=1 python benchmarks/learning_curve_gd32.py --checkpoint mug --targets 80 --threads 1

The learning curves (``benchmarks/learning_curve.py``) evaluate on 200 fixed simulator targets (the policy's prior,
here the mug's DAgger/BC prior without the full azimuth circle, target seed 1234) and store every point's
per-target rotation errors. GD-32 (32 starts x 50 Adam steps, the lowest-loss cluster voted; ``common.gd_policy(
generator, starts=32, full_azimuth=False)``, the policy ``experiments/table1.py`` builds for the mug) costs several
CPU seconds per target, so it runs here on the first ``--targets`` of the same goal tensor, one target at a time,
each cached under ``--cache`` (resumable: the same command continues; a larger ``--targets`` extends it). Then
every curve json of the checkpoint (``learning_curve_*_<checkpoint>_s*.json``) is paired with GD-32 on those
targets at every point that holds per-target errors: Table 1 mean AP_rot (10/30/60 deg) of the policy minus
GD-32's, paired bootstrap over the targets. ``--report-only`` re-pairs without running GD-32.

Writes ``learning_curve_gd32_<checkpoint>.{json,md}`` under ``--results``.

One difference from a GD-32 column inside table1.py: there GD-32 navigates its targets as one batch, and each
target's 32 starts get the latent noise of its place in the batch; here each target is its own batch.
"""

from __future__ import annotations

import argparse
import json
import sys
import types
from pathlib import Path
from typing import Any

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from experiments import common  # noqa: E402
from experiments.common import git_commit  # noqa: E402

import learning_curve as lc  # noqa: E402

GD_STEPS = 50


def run_gd32(checkpoint: str, k: int, cache: Path, commit: str, n_curve: int = 200) -> list[dict[str, Any]]:
    from navpose_core.registry import build_plugin

    gen = build_plugin("generator", "voxel", [f"checkpoint={checkpoint}"])
    holder = types.SimpleNamespace(generator=gen, full_azimuth=False)  # the curve's imitation policies' prior
    # the curve's n_curve goals (one seeded draw; a draw of k goals is not its prefix), of which the first k
    targets = lc.FixedTargets(holder, n_curve)
    gd32 = common.gd_policy(gen, starts=32, steps=GD_STEPS, full_azimuth=False)
    return common.navigate_each_cached(gd32, targets.images[:k], targets.truth[:k], cache, commit)


def pair_curves(rows: list[dict[str, Any]], checkpoint: str, results: Path) -> list[dict[str, Any]]:
    """Every curve point with per-target errors minus GD-32 (Table 1 mean AP_rot, points) on GD-32's targets."""
    from navpose_core.metrics.intervals import paired_difference

    k = len(rows)
    gd_hits = lc.table1_hits([r["rot_err_deg"] for r in rows])
    out = []
    for path in sorted(results.glob(f"learning_curve_*_{checkpoint}_s*.json")):
        run = json.loads(path.read_text())
        if not (isinstance(run, dict) and "points" in run and "policy" in run):
            continue
        for p in run["points"]:
            if "rot_err_deg" not in p or len(p["rot_err_deg"]) < k:
                continue
            hits = lc.table1_hits(p["rot_err_deg"][:k])
            d = paired_difference(hits, gd_hits)
            out.append({"curve": path.name, "policy": run["policy"], "seed": run["seed"],
                        "variant": run.get("variant", ""), "rounds": p.get("rounds"),
                        "labelled_samples": p.get("labelled_samples"), "value_on_k": 100 * float(hits.mean()),
                        "difference": 100 * d.difference, "ci95": [100 * d.low, 100 * d.high], "n": d.n,
                        "within_3": bool(100 * d.low > -3.0)})
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", default="mug")
    ap.add_argument("--targets", type=int, default=80, help="the first K of the curve's fixed targets")
    ap.add_argument("--eval-targets", type=int, default=200, help="the curve's number of fixed targets")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--cache", type=Path, default=None, help="default runs/learning_curve/gd32_<checkpoint>")
    ap.add_argument("--results", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--report-only", action="store_true", help="pair the cached GD-32 targets; run nothing")
    args = ap.parse_args(argv)
    if args.targets <= 0:
        ap.error("--targets must be > 0")
    torch.set_num_threads(args.threads)
    commit = git_commit()
    if args.targets > args.eval_targets:
        ap.error("--targets must be <= --eval-targets")
    cache = args.cache or ROOT / "runs" / "learning_curve" / f"gd32_{args.checkpoint}_n{args.eval_targets}"
    if args.report_only:
        rows = []
        for i in range(args.targets):
            f = cache / f"gd32_target{i:03d}.json"
            if not f.exists():
                break
            rows.append(json.loads(f.read_text()))
        if not rows:
            ap.error(f"no cached GD-32 targets under {cache}")
    else:
        rows = run_gd32(args.checkpoint, args.targets, cache, commit, args.eval_targets)
    k = len(rows)
    rot = torch.tensor([r["rot_err_deg"] for r in rows], dtype=torch.float64)
    gd = common.summary({"rot": rot, "trans": torch.tensor([r["trans_err"] for r in rows], dtype=torch.float64),
                         "n": k, "seconds_per_image": sum(r["wall_s"] for r in rows) / k,
                         "cpu_seconds_per_image": sum(r["cpu_s"] for r in rows) / k})
    pairs = pair_curves(rows, args.checkpoint, args.results)
    command = "OMP_NUM_THREADS=1 python benchmarks/learning_curve_gd32.py " + " ".join(
        sys.argv[1:] if argv is None else argv)
    out = {"command": command, "commit": commit, "gd32_commits": sorted({r["commit"] for r in rows}),
           "checkpoint": args.checkpoint, "target_seed": lc.TARGET_SEED, "matched_targets": k,
           "gd32": {key: gd[key] for key in gd if key.startswith(("table1_mean_AP_rot", "AP_rot", "report_mean"))
                    or key in ("cpu_seconds_per_image", "seconds_per_image", "n")},
           "gd32_rows": rows, "pairs": pairs, "machine": "shared 2-core CPU, 1 torch thread"}
    args.results.mkdir(parents=True, exist_ok=True)
    lc.atomic_text(args.results / f"learning_curve_gd32_{args.checkpoint}.json",
                   json.dumps(out, indent=1, default=float) + "\n")
    md = [f"# GD-32 on the first {k} learning-curve targets ({args.checkpoint}), paired with the curves", "",
          f"Command: `{command}`", "", f"Commit: `{commit}` (GD-32 rows computed at {', '.join(out['gd32_commits'])}).",
          "",
          f"Targets: the first {k} of the learning curve's 200 fixed simulator targets (the {args.checkpoint}'s "
          f"imitation prior without the full circle, target seed {lc.TARGET_SEED}); GD-32 = 32 starts x {GD_STEPS} Adam steps, the "
          "lowest-loss cluster voted (`common.gd_policy(..., starts=32, full_azimuth=False)`, table1.py's GD-32 "
          "for a voxel category), one target per batch. Shared 2-core CPU, 1 torch thread.", "",
          f"GD-32: Table 1 mean AP_rot {common.fmt_ap(gd, 'table1_mean_AP_rot')}, AP10 "
          f"{common.fmt_ap(gd, 'AP_rot10')}, AP30 {common.fmt_ap(gd, 'AP_rot30')}, AP60 {common.fmt_ap(gd, 'AP_rot60')}; "
          f"{gd['cpu_seconds_per_image']:.2f} CPU s / target ({gd['seconds_per_image']:.2f} s wall).", "",
          "Every curve point with per-target errors, on these targets: its Table 1 mean AP_rot, and policy - GD-32 "
          "(points, paired bootstrap 95 % over the targets). 'within 3' = the interval's lower end is above -3 "
          "(the issue's target held).", "",
          "| curve | rounds | samples | Table 1 mean on these | - GD-32 [95 %] | within 3 held |",
          "|---|---:|---:|---:|---|---|"]
    for p in pairs:
        md.append(f"| {p['policy']} s{p['seed']}{' (' + p['variant'] + ')' if p['variant'] else ''} | {p['rounds']} | "
                  f"{p['labelled_samples']} | {p['value_on_k']:.1f} | {p['difference']:+.1f} [{p['ci95'][0]:+.1f}, "
                  f"{p['ci95'][1]:+.1f}] | {'yes' if p['within_3'] else 'no'} |")
    lc.atomic_text(args.results / f"learning_curve_gd32_{args.checkpoint}.md", "\n".join(md) + "\n")
    print("\n".join(md[:12]))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
