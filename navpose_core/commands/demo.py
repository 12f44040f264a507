"""``navpose demo``: the README's main job, end to end on the shipped default.

Trains DAgger on the shipped voxel mug generator (no download, no generator training), then
evaluates DAgger, DAgger + 10 GD steps, GD (T = 50) and GD with 32 starts on the same seeded
simulator targets (GD-32, the costly one, on the first ``--gd32-targets`` of them), and prints the
paper's Table 1-shaped comparison of every policy on the matched targets (with 95 % intervals and
paired differences), the other policies on all targets, and the paths of the reports and plots. Every size is an
option, so the same command scales from a quick CPU check to a full run.
``--generator.KEY VALUE`` sets a generator option (default for voxel: ``--generator.checkpoint mug``),
``--policy.KEY VALUE`` an option of the trained DAgger policy (e.g. ``--policy.hidden_dim 128``);
``--policy.checkpoint mug`` (a shipped DAgger policy, or a checkpoint path) evaluates it without training.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from navpose_core.commands.common import (
    OneLineParser,
    PluginArgs,
    check_checkpoint_file,
    check_output_dir,
    plugin_help,
    quiet_lightning,
    split_plugin_args,
    take_policy_checkpoint,
)
from navpose_core.errors import ConfigError, NavposeError
from navpose_core.registry import resolve


def build_parser() -> OneLineParser:
    p = OneLineParser(prog="navpose demo", description=__doc__.split("\n\n")[0], add_help=False,
                      epilog="--generator.help NAME / --policy.help dagger list the plugins' options.")
    p.add_argument("-h", "--help", action="store_true", help="show this help and the chosen plugins' options")
    p.add_argument("--generator", default="voxel",
                   help="generator plugin (default: voxel); its options follow as --generator.KEY VALUE "
                        "(default for voxel: --generator.checkpoint mug)")
    p.add_argument("--policy", default="dagger", help="the trained policy: dagger (its options follow as "
                                                      "--policy.KEY VALUE, e.g. --policy.hidden_dim 128)")
    p.add_argument("--rounds", type=int, default=6, help="DAgger rounds (epochs)")
    p.add_argument("--initial-samples", type=int, default=4096, help="round-0 (off-policy) samples")
    p.add_argument("--samples-per-round", type=int, default=1024, help="labelled samples added per round")
    p.add_argument("--passes", type=int, default=3, help="passes over the aggregate per round")
    p.add_argument("--targets", type=int, default=60, help="simulator test targets")
    p.add_argument("--gd32-targets", type=int, default=12,
                   help="GD with 32 starts (costly) runs on the first this many of the --targets targets (12: the fewest a paired comparison resolves with; see metrics/intervals)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="runs/demo", help="output folder (checkpoint, reports, plots)")
    p.add_argument("--no-progress", action="store_true", help="hide progress bars")
    return p


def main(argv: list[str]) -> int:
    try:
        plugins = split_plugin_args(list(argv))
        if plugins.help:
            for kind, name in plugins.help.items():
                print(plugin_help(kind, name, {"generator"} if kind == "policy" else set()))
            return 0
        parser = build_parser()
        args = parser.parse_args(plugins.rest)
        args.generator = plugins.names.get("generator", args.generator)
        args.policy = plugins.names.get("policy", args.policy)
        if args.help:
            parser.print_help()
            print()
            print(plugin_help("generator", args.generator))
            print()
            print(plugin_help("policy", args.policy, {"generator"}))
            return 0
        if args.policy != "dagger":
            raise ConfigError(f"navpose demo trains DAgger (--policy dagger); for {args.policy} use `navpose fit "
                              f"--policy {args.policy}` then `navpose test`")
        for name in ("rounds", "initial_samples", "samples_per_round", "passes", "targets", "gd32_targets"):
            if getattr(args, name) < 1:
                raise ConfigError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
        check_output_dir(args.out, "--out")
        args.checkpoint = take_policy_checkpoint(plugins.options.setdefault("policy", []), "dagger", None)
        if args.checkpoint:
            check_checkpoint_file(args.checkpoint, policy_class=resolve("policy", "dagger"))
        with quiet_lightning():
            return run(args, plugins)
    except NavposeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


def run(args: argparse.Namespace, plugins: PluginArgs | None = None) -> int:
    import lightning as L
    import torch

    from navpose_core.data.simulator import SimulatorTargets
    from navpose_core.evaluate import evaluate_policies
    from navpose_core.policies.gd import GDPolicy
    from navpose_core.policies.imitation import DAggerPolicy
    from navpose_core.registry import build_plugin, plugin_options

    plugins = plugins or PluginArgs(rest=[])
    L.seed_everything(args.seed, verbose=False)
    out = Path(args.out)
    options = plugins.options.get("generator")
    if options is None:
        options = ["checkpoint=mug"] if args.generator == "voxel" else []
    generator: Any = build_plugin("generator", args.generator, options)
    dagger_options = plugin_options(DAggerPolicy, plugins.options.get("policy", []), skip={"generator"},
                                    prefix="--policy", name="dagger")
    start = time.perf_counter()
    checkpoint = getattr(args, "checkpoint", None)
    if checkpoint:
        saved = torch.load(checkpoint, map_location="cpu", weights_only=True)
        hparams = {k: v for k, v in saved.get("hyper_parameters", {}).items() if not k.startswith("_")}
        dagger_options = {**hparams, **dagger_options}
        dagger = DAggerPolicy(generator, **dagger_options)
        dagger.on_load_checkpoint(saved)  # refuses a policy trained with another generator
        dagger.load_state_dict(saved["state_dict"])
        print(f"[demo] generator {args.generator} ({generator.category}); DAgger loaded from {checkpoint} (no training)")
        train_s = 0.0
    else:
        print(f"[demo] generator {args.generator} ({generator.category}, z={generator.latent_dim}, "
              f"{generator.image_size}px); training DAgger: {args.initial_samples} samples, then {args.rounds} "
              f"rounds x {args.samples_per_round} samples, {args.passes} passes per round")
        dagger, train_s = _train(args, generator, dagger_options, out)
    hybrid = DAggerPolicy(generator, **{"steps": 10, "samples_per_round": args.samples_per_round, **dagger_options,
                                        "refine_steps": 10})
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


def _train(args: argparse.Namespace, generator: Any, dagger_options: dict[str, Any], out: Path) -> tuple[Any, float]:
    """DAgger trained with the demo's recipe; (policy, seconds); its checkpoint is ``out/dagger.ckpt``."""
    import lightning as L

    from navpose_core.data.simulator import SimulatorTargets
    from navpose_core.policies.imitation import DAggerPolicy

    start = time.perf_counter()
    dagger = DAggerPolicy(generator, **{"steps": 10, "samples_per_round": args.samples_per_round,
                                        "initial_samples": args.initial_samples, "passes_per_round": args.passes,
                                        "seed": args.seed, **dagger_options})
    trainer = L.Trainer(max_epochs=args.rounds, reload_dataloaders_every_n_epochs=1, inference_mode=False,
                        default_root_dir=str(out), enable_progress_bar=not args.no_progress, devices=1,
                        logger=L.pytorch.loggers.CSVLogger(str(out), name="dagger"), log_every_n_steps=5)
    trainer.fit(dagger, datamodule=SimulatorTargets(num_targets=args.targets, num_val_targets=32, seed=args.seed))
    train_s = time.perf_counter() - start
    ckpt = out / "dagger.ckpt"
    trainer.save_checkpoint(ckpt, weights_only=False)  # the full state (loops, callbacks), said explicitly
    print(f"[demo] DAgger trained in {train_s:.0f} s, checkpoint {ckpt}")
    return dagger, train_s
