"""Policy benchmark (issue 3): train BC and DAgger, compare with GD, GD-32 and DAgger+GD.

Measures, on ONE set of simulator targets over the full azimuth range, rotation AP at 10 and 30 degrees
(95 % Wilson intervals), the translation error and the seconds per image of every policy, plus the
inference-cost ratios the paper reports, and the training time. GD-32 (costly) runs on the first
``--gd32-targets`` of the targets; every policy is tabled on those matched targets (with the paired
difference of each policy against GD-32), and the others also on all targets. Results go to
``benchmarks/results/policies_<category>.{json,md}``.

    python benchmarks/policy_benchmark.py --generator voxel --checkpoint mug --rounds 10 --targets 200
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import lightning as L
import numpy as np
import torch

from _provenance import git_commit
from navpose_core.data.simulator import SimulatorTargets
from navpose_core.evaluate import evaluate_policies
from navpose_core.metrics.intervals import paired_difference
from navpose_core.metrics.pose_metrics import summarize_records
from navpose_core.metrics.pose_summary import match_grid
from navpose_core.policies.base import TRANSLATION_UNIT
from navpose_core.report import PolicyEvaluation
from navpose_core.policies.gd import GDPolicy
from navpose_core.policies.imitation import BCPolicy, DAggerPolicy
from navpose_core.registry import load_plugin

PAPER_CARS = {"dagger+gd10": {"AP10": 65.0, "AP30": 94.0}, "dagger": {"AP30": 93.0}}


def train(policy: L.LightningModule, rounds: int, out: Path, name: str) -> float:
    start = time.perf_counter()
    trainer = L.Trainer(max_epochs=rounds, reload_dataloaders_every_n_epochs=1, inference_mode=False,
                        default_root_dir=str(out), enable_progress_bar=True, devices=1, logger=False,
                        enable_checkpointing=False, limit_val_batches=0)
    trainer.fit(policy, datamodule=SimulatorTargets(num_targets=8, num_val_targets=0))
    trainer.save_checkpoint(out / f"{name}.ckpt")
    return time.perf_counter() - start


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--generator", default="voxel")
    p.add_argument("--checkpoint", default="mug", help="generator checkpoint (voxel: shipped name or path)")
    p.add_argument("--rounds", type=int, default=10)
    p.add_argument("--samples-per-round", type=int, default=2048)
    p.add_argument("--initial-samples", type=int, default=16384, help="round-0 off-policy samples")
    p.add_argument("--passes", type=int, default=4, help="passes over the aggregate per round")
    p.add_argument("--start-fraction", type=float, default=0.5, help="off-policy states at the episode start")
    p.add_argument("--step-decay", type=float, default=0.6, help="damping of the k-th DAgger step")
    p.add_argument("--bc-rounds", type=int, default=None, help="BC rounds (default: --rounds)")
    p.add_argument("--targets", type=int, default=200)
    p.add_argument("--gd32-targets", type=int, default=40)
    p.add_argument("--full-azimuth", action=argparse.BooleanOptionalAction, default=True)
    p.add_argument("--batchnorm-samples", type=int, default=4096,
                   help="aggregate samples each round's BatchNorm recalibration uses (0: the training's running "
                        "average, under which BC's eval-mode azimuth sign came out wrong in session 7)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--out", default="runs/policy_benchmark")
    p.add_argument("--results", default="benchmarks/results")
    args = p.parse_args(argv)
    commit = git_commit()  # the code this run imported, not what is committed by the time it ends
    torch.set_num_threads(args.threads)
    L.seed_everything(args.seed, verbose=False)
    kwargs = {"checkpoint": args.checkpoint} if args.checkpoint else {}
    generator = load_plugin("generator", args.generator)(**kwargs)
    out = Path(args.out)
    common = dict(samples_per_round=args.samples_per_round, full_azimuth=args.full_azimuth, seed=args.seed,
                  initial_samples=args.initial_samples, passes_per_round=args.passes,
                  start_fraction=args.start_fraction, step_decay=args.step_decay,
                  batchnorm_samples=args.batchnorm_samples)
    bc = BCPolicy(generator, steps=1, **common)
    dagger = DAggerPolicy(generator, steps=10, **common)
    train_s = {"bc": train(bc, args.bc_rounds or args.rounds, out, "bc"),
               "dagger": train(dagger, args.rounds, out, "dagger")}
    hybrid = DAggerPolicy(generator, steps=10, refine_steps=10, **common)
    hybrid.load_state_dict(dagger.state_dict())
    policies = [GDPolicy(generator, steps=50, full_azimuth=args.full_azimuth),
                GDPolicy(generator, steps=50, starts=32, full_azimuth=args.full_azimuth), bc, dagger, hybrid]
    data = SimulatorTargets(num_targets=args.targets, seed=args.seed + 1, full_azimuth=args.full_azimuth)
    gd32 = policies[1].display_name
    comparison = evaluate_policies(policies, data, out / "report", title=f"policy benchmark: {generator.category}",
                                   limits={gd32: min(args.targets, args.gd32_targets)})

    def row(ev: PolicyEvaluation) -> dict:
        s = summarize_records(ev.records, TRANSLATION_UNIT)
        return {"AP10_pct": 100 * s.ap_rot[10.0], "AP10_ci95_pct": [100 * v for v in s.ap_rot_ci[10.0]],
                "AP30_pct": 100 * s.ap_rot[30.0], "AP30_ci95_pct": [100 * v for v in s.ap_rot_ci[30.0]],
                "rotation_error_median_deg": s.median_rot_err_deg, "translation_error_mean": s.mean_trans_err,
                "seconds_per_image": ev.seconds_per_image, "targets": ev.n}

    matched = {ev.policy: row(ev) for ev in comparison.evaluations}
    full = {ev.policy: row(ev) for ev in (comparison.full_evaluations or [])}
    rows = {name: full.get(name, r) for name, r in matched.items()}  # timing: each policy on all its targets
    versus_gd32 = {}
    for ev in comparison.evaluations:
        if ev.policy != gd32:
            g = next(e for e in comparison.evaluations if e.policy == gd32)
            ha, hb = (match_grid(e.records.rotation_error_deg, e.records.translation_error, [10.0, 30.0], [np.inf])
                      for e in (ev, g))  # (2, 1, N) per-target hits at AP10 / AP30 (the metric module's)
            d10, d30 = paired_difference(ha[0, 0], hb[0, 0]), paired_difference(ha[1, 0], hb[1, 0])
            versus_gd32[ev.policy] = {"AP10": d10.as_dict(100.0), "AP30": d30.as_dict(100.0)}
    spi = {k: v["seconds_per_image"] for k, v in rows.items()}
    ratios = {"dagger/gd": spi["dagger"] / spi["gd"], "dagger/gd32": spi["dagger"] / spi["gd32"],
              "dagger+gd10/gd32": spi["dagger+gd10"] / spi["gd32"]}
    targets = {"dagger/gd": 1 / 20, "dagger/gd32": 1 / 500, "dagger+gd10/gd32": 1 / 100}
    result = {
        "command": "python benchmarks/" + Path(__file__).name + " " + " ".join(sys.argv[1:] if argv is None else argv),
        "machine": {"cpu_threads": args.threads, "platform": platform.platform(), "torch": torch.__version__},
        "generator": {"name": args.generator, "checkpoint": args.checkpoint, "category": generator.category},
        "commit": commit,
        "settings": vars(args), "training_seconds": train_s, "ap_unit": "percent",
        "matched_targets": comparison.matched_targets, "policies_on_matched_targets": matched,
        "policies_on_all_targets": full, "paired_difference_vs_gd32_pct_points": versus_gd32,
        "report": str(comparison.paths.json), "cost_ratios": ratios,
        "cost_ratio_targets": targets, "paper_cars_targets": PAPER_CARS,
    }
    res = Path(args.results)
    res.mkdir(parents=True, exist_ok=True)
    stem = f"policies_{generator.category}"
    (res / f"{stem}.json").write_text(json.dumps(result, indent=2))
    lines = [f"# Policy benchmark: {generator.category} ({args.generator})", "",
             f"Command: `{result['command']}`", "",
             f"Training: bc {train_s['bc']:.0f} s ({args.bc_rounds or args.rounds} rounds), dagger "
             f"{train_s['dagger']:.0f} s ({args.rounds} rounds); round 0 {args.initial_samples} samples, then "
             f"{args.samples_per_round} per round, {args.passes} passes per round, start fraction "
             f"{args.start_fraction}, step decay {args.step_decay}, BatchNorm statistics recalibrated on "
             f"{args.batchnorm_samples} aggregate samples at the end of every round (0: none); {args.threads} CPU "
             "threads.", "",
             f"Commit: `{result['commit']}`. APs in %, [95 % Wilson interval]; paired differences in percentage "
             "points, [paired-bootstrap 95 % interval].", ""]

    def ap(r: dict, k: str) -> str:
        lo, hi = r[f"{k}_ci95_pct"]
        return f"{r[f'{k}_pct']:.1f} [{lo:.1f}, {hi:.1f}]"

    def diff(d: dict) -> str:
        return f"{d['difference']:+.1f} [{d['ci95'][0]:+.1f}, {d['ci95'][1]:+.1f}]"

    for heading, table in ((f"Every policy on the {comparison.matched_targets} matched targets (the first "
                            f"{comparison.matched_targets}, where {gd32} ran)", matched),
                           (f"The other policies on all {args.targets} targets", full)):
        if not table:
            continue
        lines += [f"## {heading}", "", "| policy | AP10 | AP30 | median rot err (deg) | mean trans err | s / image | "
                  "targets |", "|---|---:|---:|---:|---:|---:|---:|"]
        for name, r in table.items():
            lines.append(f"| {name} | {ap(r, 'AP10')} | {ap(r, 'AP30')} | {r['rotation_error_median_deg']:.1f} | "
                         f"{r['translation_error_mean']:.3f} | {r['seconds_per_image']:.4f} | {r['targets']} |")
        lines.append("")
    lines += [f"## Paired difference to {gd32} (matched targets)", "", "| policy - gd32 | AP10 | AP30 |",
              "|---|---:|---:|"]
    for name, d in versus_gd32.items():
        lines.append(f"| {name} | {diff(d['AP10'])} | {diff(d['AP30'])} |")
    lines += ["", "| cost ratio | measured | target |", "|---|---:|---:|"]
    for k, v in ratios.items():
        lines.append(f"| {k} | 1/{1 / v:.0f} | 1/{1 / targets[k]:.0f} |")
    lines += ["", "Paper (Cars, GPU): dagger+gd AP10 >= 65, AP30 >= 94; dagger AP30 >= 93.", ""]
    (res / f"{stem}.md").write_text("\n".join(lines))
    print("\n".join(lines))
    print(comparison.table)
    if comparison.full_table:
        print(comparison.full_table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
