"""Policy benchmark (issue 3): train BC and DAgger, compare with GD, GD-32 and DAgger+GD.

Measures, on simulator targets over the full azimuth range, rotation AP at 10 and 30 degrees, the
translation error and the seconds per image of every policy, plus the inference-cost ratios the
paper reports, and the training time. Results go to ``benchmarks/results/policies_<category>.{json,md}``.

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
import torch

from navpose_core.data.simulator import SimulatorTargets
from navpose_core.evaluate import evaluate_policies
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
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--out", default="runs/policy_benchmark")
    p.add_argument("--results", default="benchmarks/results")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    L.seed_everything(args.seed, verbose=False)
    kwargs = {"checkpoint": args.checkpoint} if args.checkpoint else {}
    generator = load_plugin("generator", args.generator)(**kwargs)
    out = Path(args.out)
    common = dict(samples_per_round=args.samples_per_round, full_azimuth=args.full_azimuth, seed=args.seed,
                  initial_samples=args.initial_samples, passes_per_round=args.passes,
                  start_fraction=args.start_fraction, step_decay=args.step_decay)
    bc = BCPolicy(generator, steps=1, **common)
    dagger = DAggerPolicy(generator, steps=10, **common)
    train_s = {"bc": train(bc, args.bc_rounds or args.rounds, out, "bc"),
               "dagger": train(dagger, args.rounds, out, "dagger")}
    hybrid = DAggerPolicy(generator, steps=10, refine_steps=10, **common)
    hybrid.load_state_dict(dagger.state_dict())
    policies = [GDPolicy(generator, steps=50, full_azimuth=args.full_azimuth),
                GDPolicy(generator, steps=50, starts=32, full_azimuth=args.full_azimuth), bc, dagger, hybrid]
    data = SimulatorTargets(num_targets=args.targets, seed=args.seed + 1, full_azimuth=args.full_azimuth)
    data32 = SimulatorTargets(num_targets=min(args.targets, args.gd32_targets), seed=args.seed + 1,
                              full_azimuth=args.full_azimuth)
    comparison = evaluate_policies(policies, [data, data32, data, data, data], out / "report",
                                   title=f"policy benchmark: {generator.category}")
    rows = {}
    for ev in comparison.evaluations:
        rot, trans = ev.rotation_error_deg, ev.translation_error
        rows[ev.policy] = {"AP10": float((rot <= 10).mean() * 100), "AP30": float((rot <= 30).mean() * 100),
                           "rotation_error_median_deg": float(torch.tensor(rot).median()),
                           "translation_error_mean": float(trans.mean()), "seconds_per_image": ev.seconds_per_image,
                           "targets": ev.n}
    spi = {k: v["seconds_per_image"] for k, v in rows.items()}
    ratios = {"dagger/gd": spi["dagger"] / spi["gd"], "dagger/gd32": spi["dagger"] / spi["gd32"],
              "dagger+gd10/gd32": spi["dagger+gd10"] / spi["gd32"]}
    targets = {"dagger/gd": 1 / 20, "dagger/gd32": 1 / 500, "dagger+gd10/gd32": 1 / 100}
    result = {
        "command": "python benchmarks/" + Path(__file__).name + " " + " ".join(sys.argv[1:] if argv is None else argv),
        "machine": {"cpu_threads": args.threads, "platform": platform.platform(), "torch": torch.__version__},
        "generator": {"name": args.generator, "checkpoint": args.checkpoint, "category": generator.category},
        "settings": vars(args), "training_seconds": train_s, "policies": rows, "cost_ratios": ratios,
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
             f"{args.start_fraction}, step decay {args.step_decay}; {args.threads} CPU threads.", "",
             "| policy | AP10 | AP30 | median rot err (deg) | mean trans err | s / image | targets |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for name, r in rows.items():
        lines.append(f"| {name} | {r['AP10']:.1f} | {r['AP30']:.1f} | {r['rotation_error_median_deg']:.1f} | "
                     f"{r['translation_error_mean']:.3f} | {r['seconds_per_image']:.4f} | {r['targets']} |")
    lines += ["", "| cost ratio | measured | target |", "|---|---:|---:|"]
    for k, v in ratios.items():
        lines.append(f"| {k} | 1/{1 / v:.0f} | 1/{1 / targets[k]:.0f} |")
    lines += ["", "Paper (Cars, GPU): dagger+gd AP10 >= 65, AP30 >= 94; dagger AP30 >= 93.", ""]
    (res / f"{stem}.md").write_text("\n".join(lines))
    print("\n".join(lines))
    print(comparison.table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
