"""Train the DAgger policy navpose ships for one voxel generator, with the quick-start demo's recipe.

Usage: ``OMP_NUM_THREADS=1 python benchmarks/train_shipped_policy.py mug [--out runs/shipped]``

Writes the full Lightning checkpoint under ``--out/<name>/`` (resumable, with the aggregate) and the
shipped file ``navpose_core/policies/checkpoints/dagger_<name>.ckpt`` (state dict, hyper-parameters,
navpose metadata, the round counter; no aggregate) with ``dagger_<name>.json`` (provenance), both written
atomically. Recipe (navpose_core/commands/demo.py): 4096 initial samples, 6 rounds x 1024, 3 passes
per round, 10 steps, seed 0, one thread.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SHIPPED = ROOT / "navpose_core" / "policies" / "checkpoints"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("name", help="voxel generator checkpoint name (mug, laptop, bottle)")
    p.add_argument("--out", default=str(ROOT / "runs" / "shipped"))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--strip-only", action="store_true",
                   help="no training: rewrite the shipped file from --out/NAME/dagger_full.ckpt (provenance kept)")
    args = p.parse_args()

    import lightning as L
    import torch

    from _provenance import git_commit
    from navpose_core.data.simulator import SimulatorTargets
    from navpose_core.policies.base import generator_identity
    from navpose_core.policies.imitation import DAggerPolicy
    from navpose_core.registry import build_plugin
    from navpose_core.policies.shipped import strip_checkpoint

    torch.set_num_threads(1)
    L.seed_everything(args.seed, verbose=False)
    out = Path(args.out) / args.name
    generator = build_plugin("generator", "voxel", [f"checkpoint={args.name}"])
    recipe = {"steps": 10, "samples_per_round": 1024, "initial_samples": 4096, "passes_per_round": 3,
              "seed": args.seed}
    rounds = 6
    if args.strip_only:
        target = SHIPPED / f"dagger_{args.name}.ckpt"
        full = torch.load(out / "dagger_full.ckpt", map_location="cpu", weights_only=True)
        torch.save(strip_checkpoint(full), target.with_suffix(".ckpt.tmp"))
        os.replace(target.with_suffix(".ckpt.tmp"), target)
        print(f"[ship] {args.name}: re-stripped -> {target} ({target.stat().st_size} bytes)")
        return 0
    policy = DAggerPolicy(generator, **recipe)
    trainer = L.Trainer(max_epochs=rounds, reload_dataloaders_every_n_epochs=1, inference_mode=False,
                        default_root_dir=str(out), enable_progress_bar=False, devices=1, accelerator="cpu",
                        logger=L.pytorch.loggers.CSVLogger(str(out), name="dagger"), log_every_n_steps=5,
                        enable_checkpointing=False)
    start = time.perf_counter()
    trainer.fit(policy, datamodule=SimulatorTargets(num_targets=60, num_val_targets=32, seed=args.seed))
    wall = time.perf_counter() - start
    full = out / "dagger_full.ckpt"
    trainer.save_checkpoint(full)  # Lightning writes atomically (temp file + rename)
    checkpoint = torch.load(full, map_location="cpu", weights_only=True)
    samples = int(checkpoint["imitation"]["goals"].shape[-2])
    SHIPPED.mkdir(parents=True, exist_ok=True)
    target = SHIPPED / f"dagger_{args.name}.ckpt"
    tmp = target.with_suffix(".ckpt.tmp")
    torch.save(strip_checkpoint(checkpoint), tmp)
    os.replace(tmp, target)
    commit = git_commit()
    provenance = {
        "policy": "dagger",
        "name": args.name,
        "command": f"OMP_NUM_THREADS=1 python benchmarks/train_shipped_policy.py {args.name} --seed {args.seed}",
        "recipe": {**recipe, "rounds": rounds},
        "labelled_samples": samples,
        "wall_time_s": round(wall, 1),
        "threads": 1,
        "machine": "shared 2-core CPU machine (other jobs running)",
        "seed": args.seed,
        "commit": commit,
        "generator": {"plugin": "voxel", "checkpoint": args.name, **generator_identity(generator)},
    }
    tmp_json = target.with_suffix(".json.tmp")
    tmp_json.write_text(json.dumps(provenance, indent=2) + "\n")
    os.replace(tmp_json, target.with_suffix(".json"))
    print(f"[ship] {args.name}: {samples} samples in {wall:.0f} s -> {target} ({target.stat().st_size} bytes)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
