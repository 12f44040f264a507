"""Train a policy navpose ships for one voxel generator: DAgger or BC (the quick-start recipe) or SAC.

Usage: ``OMP_NUM_THREADS=1 python benchmarks/train_shipped_policy.py mug [--policy dagger|bc|sac] [--out runs/shipped]``

DAgger and BC: the quick-start demo's recipe (navpose_core/commands/demo.py): 4096 initial samples, 6 rounds x
1024, 3 passes per round, seed 0, one thread; T = 10 for DAgger, T = 1 for BC (the paper's IL_BC; its rounds are
off-policy samples). Writes the full Lightning checkpoint under ``--out/<name>/`` (DAgger) or
``--out/bc_<name>/`` (BC), with the aggregate, and the shipped file
``navpose_core/policies/checkpoints/<policy>_<name>.ckpt`` (state dict, hyper-parameters, navpose metadata, the
round counter; no aggregate).

SAC: the SAC plugin with the experiments' settings (``experiments/common.py`` ``SAC_KWARGS``: 16 parallel episodes
of horizon 5, 4 updates per step, gamma 0.5; T = 10 at inference) for ``--env-steps`` (12000) environment steps
(``SACPolicy.fit_steps``); the shipped file goes into the plugin's package data,
``plugins/policy_sac/src/navpose_sac/checkpoints/sac_<name>.ckpt`` (weights of actor and critics, counters; no
replay buffer).

Next to each shipped file, ``<policy>_<name>.json``: provenance (command, samples or env steps, wall and CPU
seconds, seed, commit, generator identity). Both files are written atomically.

Not every shipped file comes from here: a DAgger file exported from a learning curve (session 10's start-sample
mug, ``--round-start-fraction 0.3``, 53 rounds) was made by ``benchmarks/learning_curve.py`` and
``benchmarks/learning_curve_export.py``; its JSON names both commands (``command``, ``export.command``) and holds
the record of the file it replaced (``replaces``). This script refuses to overwrite such a file (its recipe is not
this script's) unless ``--replace`` is given; ``reproduce_commands`` lists the commands that remake it.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "navpose_core" / "policies" / "checkpoints"
SAC_SHIPPED = ROOT / "plugins" / "policy_sac" / "src" / "navpose_sac" / "checkpoints"
ROUNDS = 6
sys.path.insert(0, str(ROOT))


def _write(target: Path, checkpoint: dict[str, Any], provenance: dict[str, Any]) -> None:
    import torch

    from navpose_core.policies.shipped import strip_checkpoint

    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_suffix(".ckpt.tmp")
    torch.save(strip_checkpoint(checkpoint), tmp)
    os.replace(tmp, target)
    tmp_json = target.with_suffix(".json.tmp")
    tmp_json.write_text(json.dumps(provenance, indent=2) + "\n")
    os.replace(tmp_json, target.with_suffix(".json"))


def reproduce_commands(provenance: dict[str, Any]) -> list[str]:
    """The commands that made a shipped file: this script's, or a learning curve's and its export's."""
    export = provenance.get("export") or {}
    return [provenance["command"], *([export["command"]] if export.get("command") else [])]


def _full_dir(args: argparse.Namespace) -> Path:
    return Path(args.out) / (args.name if args.policy == "dagger" else f"{args.policy}_{args.name}")


def train_imitation(args: argparse.Namespace, generator: Any) -> tuple[dict[str, Any], dict[str, Any]]:
    import lightning as L
    import torch

    from navpose_core.data.simulator import SimulatorTargets
    from navpose_core.policies.imitation import BCPolicy, DAggerPolicy

    out = _full_dir(args)
    recipe = {"steps": 10 if args.policy == "dagger" else 1, "samples_per_round": 1024, "initial_samples": 4096,
              "passes_per_round": 3, "seed": args.seed}
    cls = DAggerPolicy if args.policy == "dagger" else BCPolicy
    L.seed_everything(args.seed, verbose=False)
    policy = cls(generator, **recipe)
    trainer = L.Trainer(max_epochs=ROUNDS, reload_dataloaders_every_n_epochs=1, inference_mode=False,
                        default_root_dir=str(out), enable_progress_bar=False, devices=1, accelerator="cpu",
                        logger=L.pytorch.loggers.CSVLogger(str(out), name=args.policy), log_every_n_steps=5,
                        enable_checkpointing=False)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    trainer.fit(policy, datamodule=SimulatorTargets(num_targets=60, num_val_targets=32, seed=args.seed))
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    full = out / f"{args.policy}_full.ckpt"
    tmp = full.with_name(full.name + ".tmp")
    trainer.save_checkpoint(tmp, weights_only=False)
    os.replace(tmp, full)
    checkpoint = torch.load(full, map_location="cpu", weights_only=True)
    collected = int(checkpoint["imitation"]["goals"].shape[-2])
    provenance = {"labelled_samples": collected, "trained_on_samples": collected - recipe["samples_per_round"],
                  "recipe": {**recipe, "rounds": ROUNDS}, "wall_time_s": round(wall, 1), "cpu_time_s": round(cpu, 1)}
    return checkpoint, provenance


def train_sac(args: argparse.Namespace, generator: Any) -> tuple[dict[str, Any], dict[str, Any]]:
    import lightning as L
    import torch

    from experiments.common import SAC_KWARGS, SAC_STEPS
    from navpose_core.registry import load_plugin

    torch.manual_seed(args.seed)
    sac = load_plugin("policy", "sac")(generator, steps=SAC_STEPS, seed=args.seed, **SAC_KWARGS)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    sac.fit_steps(args.env_steps)
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    sac.eval()
    checkpoint: dict[str, Any] = {"state_dict": sac.state_dict(), "hyper_parameters": dict(sac.hparams), "epoch": 0,
                                  "global_step": int(sac.updates), "pytorch-lightning_version": L.__version__}
    sac.on_save_checkpoint(checkpoint)
    last = sac.history[-1] if sac.history else {}
    provenance = {"env_steps": int(sac.env_steps), "updates": int(sac.updates), "episodes": int(sac.episodes),
                  "recipe": {**SAC_KWARGS, "steps": SAC_STEPS, "env_steps": args.env_steps, "seed": args.seed},
                  "last_training_return": last.get("return"), "wall_time_s": round(wall, 1),
                  "cpu_time_s": round(cpu, 1)}
    return checkpoint, provenance


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("name", help="voxel generator checkpoint name (mug, laptop, bottle)")
    p.add_argument("--policy", choices=("dagger", "bc", "sac"), default="dagger")
    p.add_argument("--out", default=str(ROOT / "runs" / "shipped"))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--env-steps", type=int, default=12000, help="SAC: environment steps")
    p.add_argument("--replace", action="store_true",
                   help="overwrite a shipped file that another recipe made (a learning curve's export)")
    p.add_argument("--strip-only", action="store_true",
                   help="dagger/bc, no training: rewrite the shipped file from --out's full checkpoint "
                        "(provenance kept)")
    args = p.parse_args()

    import torch

    from experiments.common import git_commit
    from navpose_core.policies.base import generator_identity
    from navpose_core.policies.shipped import strip_checkpoint
    from navpose_core.registry import build_plugin

    torch.set_num_threads(1)
    commit = git_commit()  # the code this run imported (read at start)
    folder = SAC_SHIPPED if args.policy == "sac" else SHIPPED
    target = folder / f"{args.policy}_{args.name}.ckpt"
    if target.with_suffix(".json").is_file() and not args.replace:
        existing = json.loads(target.with_suffix(".json").read_text())
        if existing.get("export"):
            p.error(f"{target} was made by another recipe ({existing.get('recipe')}): "
                    + " then ".join(f"`{c}`" for c in reproduce_commands(existing))
                    + "; --replace overwrites it with this script's recipe")
    if args.strip_only:
        if args.policy == "sac":
            p.error("--strip-only is for dagger/bc (a SAC run keeps no full checkpoint)")
        full = torch.load(_full_dir(args) / f"{args.policy}_full.ckpt", map_location="cpu", weights_only=True)
        tmp = target.with_suffix(".ckpt.tmp")
        torch.save(strip_checkpoint(full), tmp)
        os.replace(tmp, target)
        print(f"[ship] {args.policy} {args.name}: re-stripped -> {target} ({target.stat().st_size} bytes)")
        return 0
    torch.manual_seed(args.seed)
    generator = build_plugin("generator", "voxel", [f"checkpoint={args.name}"])
    train = train_sac if args.policy == "sac" else train_imitation
    checkpoint, measured = train(args, generator)
    command = (f"OMP_NUM_THREADS=1 python benchmarks/train_shipped_policy.py {args.name} --policy {args.policy} "
               f"--seed {args.seed}" + (f" --env-steps {args.env_steps}" if args.policy == "sac" else ""))
    provenance = {"policy": args.policy, "name": args.name, "command": command, **measured, "threads": 1,
                  "machine": "shared 2-core CPU machine (other jobs running)", "load_avg_1min_at_end":
                  round(os.getloadavg()[0], 2), "seed": args.seed, "commit": commit,
                  "generator": {"plugin": "voxel", "checkpoint": args.name, **generator_identity(generator)}}
    _write(target, checkpoint, provenance)
    print(f"[ship] {args.policy} {args.name}: {measured} -> {target} ({target.stat().st_size} bytes)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
