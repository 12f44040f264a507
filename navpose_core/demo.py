"""``navpose demo``: the README's main job, end to end on the shipped default.

Trains DAgger on the shipped voxel mug generator (no download, no generator training), then
evaluates DAgger, DAgger + 10 GD steps, GD (T = 50) and GD with 32 starts on the same seeded
simulator targets (GD-32, the costly one, on the first ``--gd32-targets`` of them), and prints the
paper's Table 1-shaped comparison of every policy on the matched targets (with 95 % intervals and
paired differences), the other policies on all targets, and the paths of the reports and plots. Every size is an option, so the same command scales from a quick CPU check to a full run.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from navpose_core.errors import NavposeError


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="navpose demo", description=__doc__.split("\n\n")[0])
    p.add_argument("--generator", default="voxel", help="generator plugin (default: voxel)")
    p.add_argument("--generator-option", action="append", default=None, metavar="KEY=VALUE",
                   help="generator option (default for voxel: checkpoint=mug)")
    p.add_argument("--rounds", type=int, default=6, help="DAgger rounds (epochs)")
    p.add_argument("--initial-samples", type=int, default=4096, help="round-0 (off-policy) samples")
    p.add_argument("--samples-per-round", type=int, default=1024, help="labelled samples added per round")
    p.add_argument("--passes", type=int, default=3, help="passes over the aggregate per round")
    p.add_argument("--targets", type=int, default=60, help="simulator test targets")
    p.add_argument("--gd32-targets", type=int, default=6,
                   help="GD with 32 starts (costly) runs on the first this many of the --targets targets")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="runs/demo", help="output folder (checkpoint, reports, plots)")
    p.add_argument("--no-progress", action="store_true", help="hide progress bars")
    return p


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    try:
        return run(args)
    except NavposeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


def run(args: argparse.Namespace) -> int:
    import lightning as L
    import torch

    from navpose_core.data.simulator import SimulatorTargets
    from navpose_core.evaluate import evaluate_policies
    from navpose_core.policies.gd import GDPolicy
    from navpose_core.policies.imitation import DAggerPolicy
    from navpose_core.predict import _options
    from navpose_core.registry import load_plugin

    L.seed_everything(args.seed, verbose=False)
    out = Path(args.out)
    options = args.generator_option
    if options is None:
        options = ["checkpoint=mug"] if args.generator == "voxel" else []
    gen_cls = load_plugin("generator", args.generator)
    generator: Any = gen_cls(**_options(options))
    print(f"[demo] generator {args.generator} ({generator.category}, z={generator.latent_dim}, "
          f"{generator.image_size}px); training DAgger: {args.initial_samples} samples, then {args.rounds} rounds x "
          f"{args.samples_per_round} samples, {args.passes} passes per round")
    start = time.perf_counter()
    dagger = DAggerPolicy(generator, steps=10, samples_per_round=args.samples_per_round,
                          initial_samples=args.initial_samples, passes_per_round=args.passes, seed=args.seed)
    trainer = L.Trainer(max_epochs=args.rounds, reload_dataloaders_every_n_epochs=1, inference_mode=False,
                        default_root_dir=str(out), enable_progress_bar=not args.no_progress, devices=1,
                        logger=L.pytorch.loggers.CSVLogger(str(out), name="dagger"), log_every_n_steps=5)
    trainer.fit(dagger, datamodule=SimulatorTargets(num_targets=args.targets, num_val_targets=32, seed=args.seed))
    train_s = time.perf_counter() - start
    ckpt = out / "dagger.ckpt"
    trainer.save_checkpoint(ckpt)
    print(f"[demo] DAgger trained in {train_s:.0f} s, checkpoint {ckpt}")
    hybrid = DAggerPolicy(generator, steps=10, refine_steps=10, samples_per_round=args.samples_per_round)
    hybrid.load_state_dict(dagger.state_dict())
    policies = [dagger, hybrid, GDPolicy(generator, steps=50), GDPolicy(generator, steps=50, starts=32)]
    data = SimulatorTargets(num_targets=args.targets, seed=args.seed + 1)
    gd32 = policies[-1].display_name
    torch.set_grad_enabled(True)
    comparison = evaluate_policies(policies, data, out / "report", title=f"navpose demo: {generator.category}",
                                   progress=not args.no_progress, limits={gd32: min(args.gd32_targets, args.targets)})
    print(f"\n[demo] every policy on the {comparison.matched_targets} matched targets ({gd32} runs on the first "
          f"{comparison.matched_targets} of {args.targets}):\n")
    print(comparison.table)
    if comparison.full_table is not None:
        print(f"[demo] the other policies on all {args.targets} targets:\n")
        print(comparison.full_table)
    print(f"\n[demo] total {time.perf_counter() - start:.0f} s (training {train_s:.0f} s)")
    print(f"[demo] report: {comparison.paths.json}\n               {comparison.paths.markdown}")
    if comparison.full_paths is not None:
        print(f"               {comparison.full_paths.json}")
    for plot in (comparison.paths.rotation_plot, comparison.paths.translation_plot,
                 comparison.paths.trajectories_plot):
        if plot is not None:
            print(f"               {plot}")
    return 0
