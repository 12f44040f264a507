"""Benchmark: what limits an imitation learning curve at its last point, measured on its checkpoint.

From one ``benchmarks/learning_curve.py`` checkpoint (``runs/learning_curve/<policy>_<checkpoint>_s<seed>/last.ckpt``
or ``--ckpt``), with the checkpoint's own aggregate (no new data) and its own Adam state, this measures on the
curve's fixed simulator targets (200 goals of the policy's prior, target seed 1234, none of them training goals):

* ``as_is``: the checkpoint, evaluated as the curve evaluates it (eval-mode BatchNorm, stored running statistics);
* ``precise_bn``: the same weights with BatchNorm's running statistics recomputed as a plain average over
  ``--bn-batches`` training batches of the aggregate (train-mode forward, no gradient): are the stored
  exponential-average statistics what limits it?
* ``lr=<x>``: ``--passes`` more passes over the same aggregate (the loader order of the next round, so every arm
  sees the same batches) with the checkpoint's Adam state at learning rate x, each arm from the same weights.
  The first ``--lrs`` value is the control (the curve's own 1e-3: what another round's optimisation without new
  data gives); a lower rate that beats it says the constant learning rate (optimisation noise) limits the
  curve; equal says it does not.

Every arm: the Table 1 mean AP_rot (10/30/60 deg), AP10, AP30 with 95 % intervals, and paired differences to
``as_is`` and to the control on the same targets (paired bootstrap). CPU seconds per arm (one thread).

    OMP_NUM_THREADS=1 python benchmarks/learning_curve_probe.py --policy dagger --checkpoint mug --seed 0 \\
        --passes 3 --lrs 1e-3,1e-4 --threads 1

Writes ``benchmarks/results/probe_learning_curve_<policy>_<checkpoint>_s<seed>.{json,md}``.
"""

from __future__ import annotations

import argparse
import copy
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from _provenance import git_commit  # noqa: E402
from learning_curve import KEYS, RESULTS, FixedTargets, load_imitation_checkpoint  # noqa: E402

from experiments.common import diff_text, navigate_batches, paired, summary  # noqa: E402


def _summary(result: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in summary(result).items() if k.startswith(KEYS) or k in ("rot_err_median_deg", "n")}


def precise_bn(policy: Any, loader: Any, batches: int) -> None:
    """Replace every BatchNorm's running statistics by their plain average over ``batches`` training batches
    (the inputs the training step feeds the network: cached target and current renderings)."""
    bns = [m for m in policy.network.modules() if isinstance(m, torch.nn.modules.batchnorm._BatchNorm)]
    momenta = [m.momentum for m in bns]
    for m in bns:
        m.reset_running_stats()
        m.momentum = None  # cumulative average
    policy.network.train()
    with torch.no_grad():
        for i, batch in enumerate(loader):
            if i >= batches:
                break
            policy.network.raw_action(batch[2].float(), batch[3].float(), deterministic=True)
    for m, mom in zip(bns, momenta):
        m.momentum = mom
    policy.network.eval()


def train_passes(policy: Any, loader: Any, optimizer_state: dict[str, Any], lr: float, batches: int) -> float:
    """``batches`` optimiser steps of the training step on ``loader`` with Adam (state from the checkpoint) at
    ``lr``; returns the mean loss."""
    params = [p for p in policy.network.parameters() if p.requires_grad]
    opt = torch.optim.Adam(params, lr=lr)
    opt.load_state_dict(copy.deepcopy(optimizer_state))
    for group in opt.param_groups:
        group["lr"] = lr
    policy.train()
    total, n = 0.0, 0
    for i, batch in enumerate(loader):
        if i >= batches:
            break
        loss = policy.training_step(batch, i)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        total, n = total + float(loss.detach()), n + 1
    policy.eval()
    return total / max(1, n)


def main(argv: list[str] | None = None) -> int:
    import warnings

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--policy", choices=("dagger", "bc"), default="dagger")
    p.add_argument("--checkpoint", default="mug")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--ckpt", type=Path, default=None, help="default: the learning curve's last.ckpt")
    p.add_argument("--passes", type=float, default=3.0, help="passes over the aggregate per learning-rate arm")
    p.add_argument("--lrs", default="1e-3,1e-4", help="learning rates; the first is the control")
    p.add_argument("--bn-batches", type=int, default=64)
    p.add_argument("--eval-targets", type=int, default=200)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", type=Path, default=RESULTS)
    p.add_argument("--tag", default="", help="suffix of the results files")
    p.add_argument("--per-target", action="store_true",
                   help="store every arm's per-target rotation errors and final rotations (az, el, in-plane, deg)")
    p.add_argument("--options", default="", help="the curve's recipe variant, e.g. round_start_fraction=0.3 "
                   "(the model's hyperparameters; the arms train on the fixed aggregate, no new rounds)")
    args = p.parse_args(argv)
    commit = git_commit()
    torch.set_num_threads(args.threads)
    warnings.filterwarnings("ignore", message=".*self.log.*")


    ckpt = args.ckpt or ROOT / "runs" / "learning_curve" / f"{args.policy}_{args.checkpoint}_s{args.seed}" / "last.ckpt"
    options = {k: float(v) for k, v in (kv.split("=") for kv in args.options.split(",") if kv)}
    policy, state = load_imitation_checkpoint(args.policy, args.checkpoint, ckpt, args.seed, options)
    rounds = int(policy.aggregate.round)
    lrs = [float(x) for x in args.lrs.split(",")]
    saved_lr = float(state["optimizer_states"][0]["param_groups"][0]["lr"])
    out: dict[str, Any] = {
        "command": "OMP_NUM_THREADS=1 python benchmarks/learning_curve_probe.py "
                   + " ".join(sys.argv[1:] if argv is None else argv),
        "commit": commit, "checkpoint_file": str(ckpt.relative_to(ROOT)) if ckpt.is_relative_to(ROOT) else str(ckpt),
        "policy": args.policy, "generator": args.checkpoint, "seed": args.seed, "rounds": rounds,
        "aggregate_samples": len(policy.aggregate), "trained_lr": saved_lr, "passes": args.passes,
        "bn_batches": args.bn_batches, "threads": args.threads, "options": options,
        "load1_start": round(os.getloadavg()[0], 2),
        "arms": {}}
    c = time.process_time()
    targets = FixedTargets(policy, args.eval_targets)
    policy.aggregate.rendered()  # the cache (rendered once, shared by every arm)
    out["setup_cpu_s"] = round(time.process_time() - c, 1)
    n_batches = math.ceil(args.passes * len(policy.aggregate) / policy.aggregate.loader.batch_size)
    weights = copy.deepcopy(policy.network.state_dict())
    results: dict[str, dict[str, Any]] = {}

    def arm(name: str, fn: Any) -> None:
        policy.network.load_state_dict(weights)
        c0 = time.process_time()
        extra = fn() or {}
        train_cpu = time.process_time() - c0
        result = navigate_batches(policy, targets.images, targets.truth, batch=50)
        results[name] = result
        out["arms"][name] = {**extra, "train_cpu_s": round(train_cpu, 1), **_summary(result)}
        if args.per_target:  # final errors and rotations per target (deg): which goals fail, and in which angle
            final = torch.rad2deg(result["final"][:, :3].double())
            out["arms"][name]["rot_err_deg"] = [round(float(v), 3) for v in result["rot"]]
            out["arms"][name]["final_rotation_deg"] = [[round(float(v), 2) for v in row] for row in final]
        s = out["arms"][name]
        print(f"[probe] {name}: Table 1 mean {s['table1_mean_AP_rot']:.1f} {s['table1_mean_AP_rot_ci95']}, "
              f"AP10 {s['AP_rot10']:.1f}, train CPU {train_cpu:.0f} s", flush=True)

    arm("as_is", lambda: None)
    arm("precise_bn", lambda: (precise_bn(policy, policy.aggregate.dataloader(rounds), args.bn_batches) or
                               {"bn_samples": args.bn_batches * policy.aggregate.loader.batch_size}))
    for lr in lrs:
        arm(f"lr={lr:g}", lambda lr=lr: {"lr": lr, "optimiser_steps": n_batches, "mean_loss": round(
            train_passes(policy, policy.aggregate.dataloader(rounds), state["optimizer_states"][0], lr, n_batches), 5)})
    control = f"lr={lrs[0]:g}"
    for name in results:
        for ref in ("as_is", control):
            if name != ref:
                for key in ("table1_mean_AP_rot", "AP_rot10"):
                    d = paired(results[name], results[ref], key)
                    out["arms"][name][f"{key}_vs_{ref}"] = {"points": round(100 * d.difference, 2),
                                                            "ci95": [round(100 * d.low, 2), round(100 * d.high, 2)],
                                                            "text": diff_text(d)}
    out["load1_end"] = round(os.getloadavg()[0], 2)
    name = f"probe_learning_curve_{args.policy}_{args.checkpoint}_s{args.seed}{args.tag}"
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{name}.json").write_text(json.dumps(out, indent=2) + "\n")
    md = [f"# What limits {args.policy} on the voxel {args.checkpoint} at round {rounds} (seed {args.seed})", "",
          f"Command: `{out['command']}`; commit `{commit}`; checkpoint `{out['checkpoint_file']}` (round {rounds}, "
          f"{out['aggregate_samples']} samples in its aggregate, trained at lr {saved_lr:g}). Every arm starts from "
          f"the same weights; the learning-rate arms run {args.passes:g} passes ({n_batches} Adam steps, batch "
          f"{policy.aggregate.loader.batch_size}, the checkpoint's Adam state) over the same aggregate in the same "
          f"order, no new data. Evaluation: the curve's {args.eval_targets} fixed simulator targets (seed 1234), "
          "AP % with 95 % interval; differences are paired on those targets (bootstrap). One torch thread; the "
          f"machine was shared (load {out['load1_start']} / {out['load1_end']}), CPU s indicative.", "",
          "| arm | Table 1 mean AP_rot | AP10 | AP30 | median rot. err. deg | Table 1 mean vs as_is | "
          f"vs {control} | AP10 vs {control} | train CPU s |", "|---|---|---|---|---:|---|---|---|---:|"]
    for arm_name, s in out["arms"].items():
        def f(k: str, s: dict[str, Any] = s) -> str:
            return f"{s[k]:.1f} [{s[k + '_ci95'][0]:.1f}, {s[k + '_ci95'][1]:.1f}]"

        def d(k: str, s: dict[str, Any] = s) -> str:
            v = s.get(k)
            return f"{v['points']:+.1f} [{v['ci95'][0]:+.1f}, {v['ci95'][1]:+.1f}]" if v else "–"
        md.append(f"| {arm_name} | {f('table1_mean_AP_rot')} | {f('AP_rot10')} | {f('AP_rot30')} | "
                  f"{s['rot_err_median_deg']:.1f} | {d('table1_mean_AP_rot_vs_as_is')} | "
                  f"{d('table1_mean_AP_rot_vs_' + control)} | {d('AP_rot10_vs_' + control)} | {s['train_cpu_s']:.0f} |")
    notes = args.out / f"{name}_notes.md"
    if notes.is_file():
        md += ["", notes.read_text().rstrip()]
    (args.out / f"{name}.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
