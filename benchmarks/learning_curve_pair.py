"""Benchmark: two learning-curve checkpoints on the same fixed simulator targets, with their paired difference.

The curves of ``benchmarks/learning_curve.py`` give each point an interval but keep no per-target records, so two
curves (e.g. DAgger and BC at the same labelled samples) are compared there only by their intervals. This script
loads two of their checkpoints (``runs/learning_curve/<policy>_<checkpoint>_s<seed>/last.ckpt`` or a path), lets
each navigate the curve's fixed targets (the first policy's prior, target seed 1234; each policy with its own T unless ``--steps-a``/``--steps-b`` set it),
and reports every AP with its interval and the paired difference A - B (bootstrap over the matched targets).

    OMP_NUM_THREADS=1 python benchmarks/learning_curve_pair.py --a dagger --b bc --checkpoint mug --seed 0

Writes ``benchmarks/results/pair_learning_curve_<a>_<b>_<checkpoint>_s<seed>.{json,md}``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from _provenance import git_commit  # noqa: E402
from learning_curve import KEYS, RESULTS, FixedTargets, load_imitation_checkpoint  # noqa: E402

from experiments.common import navigate_batches, paired, summary  # noqa: E402


def load(policy_name: str, checkpoint: str, path: Path) -> Any:
    return load_imitation_checkpoint(policy_name, checkpoint, path)[0]


def aggregate_stats(policy: Any) -> dict[str, Any]:
    """Where the checkpoint's training states lie: the share at the episode start (the state every evaluation
    starts from: the aggregate's most frequent pose) and the distance of the states' rotation coordinates
    (az, el, in-plane) to their goals' (median and quartiles, in the state vector's units)."""
    states, goals = policy.aggregate.states, policy.aggregate.goals
    _, counts = torch.unique(states[:, :6], dim=0, return_counts=True)
    dist = (states[:, :3] - goals[:, :3]).norm(dim=1)
    q = torch.quantile(dist, torch.tensor([0.25, 0.5, 0.75])).tolist()
    return {"start_state_samples": int(counts.max()), "start_state_pct": round(100.0 * int(counts.max()) / len(dist), 1),
            "state_goal_rot_dist_quartiles": [round(v, 3) for v in q]}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--a", choices=("dagger", "bc"), default="dagger")
    p.add_argument("--b", choices=("dagger", "bc"), default="bc")
    p.add_argument("--checkpoint", default="mug")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--ckpt-a", type=Path, default=None)
    p.add_argument("--ckpt-b", type=Path, default=None)
    p.add_argument("--steps-a", type=int, default=None, help="navigation steps T of A (default: its curve's T)")
    p.add_argument("--steps-b", type=int, default=None, help="navigation steps T of B (default: its curve's T)")
    p.add_argument("--tag", default="", help="suffix of the results files")
    p.add_argument("--eval-targets", type=int, default=200)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", type=Path, default=RESULTS)
    args = p.parse_args(argv)
    commit = git_commit()
    torch.set_num_threads(args.threads)
    runs = ROOT / "runs" / "learning_curve"
    paths = {"a": args.ckpt_a or runs / f"{args.a}_{args.checkpoint}_s{args.seed}" / "last.ckpt",
             "b": args.ckpt_b or runs / f"{args.b}_{args.checkpoint}_s{args.seed}" / "last.ckpt"}
    policies = {"a": load(args.a, args.checkpoint, paths["a"]), "b": load(args.b, args.checkpoint, paths["b"])}
    for side, steps in (("a", args.steps_a), ("b", args.steps_b)):
        if steps is not None:
            policies[side].steps = int(steps)
    targets = FixedTargets(policies["a"], args.eval_targets)
    results, out = {}, {
        "command": "OMP_NUM_THREADS=1 python benchmarks/learning_curve_pair.py "
                   + " ".join(sys.argv[1:] if argv is None else argv),
        "commit": commit, "generator": args.checkpoint, "seed": args.seed, "target_seed": 1234,
        "load1": round(os.getloadavg()[0], 2), "policies": {}}
    for side, name in (("a", args.a), ("b", args.b)):
        policy = policies[side]
        results[side] = navigate_batches(policy, targets.images, targets.truth, batch=50)
        s = {k: v for k, v in summary(results[side]).items() if k.startswith(KEYS) or k in ("rot_err_median_deg", "n")}
        out["policies"][side] = {"policy": name, "checkpoint_file": str(paths[side].relative_to(ROOT))
                                 if paths[side].is_relative_to(ROOT) else str(paths[side]),
                                 "rounds": int(policy.aggregate.round), "aggregate_samples": len(policy.aggregate),
                                 "steps": int(policy.steps), **aggregate_stats(policy), **s}
    out["a_minus_b"] = {}
    for key in ("table1_mean_AP_rot", "report_mean_AP_rot", "AP_rot10", "AP_rot30"):
        d = paired(results["a"], results["b"], key)
        out["a_minus_b"][key] = {"points": round(100 * d.difference, 2),
                                 "ci95": [round(100 * d.low, 2), round(100 * d.high, 2)], "n": d.n}
    name = f"pair_learning_curve_{args.a}_{args.b}_{args.checkpoint}_s{args.seed}{args.tag}"
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{name}.json").write_text(json.dumps(out, indent=2) + "\n")
    pa, pb = out["policies"]["a"], out["policies"]["b"]

    def f(s: dict[str, Any], k: str) -> str:
        return f"{s[k]:.1f} [{s[k + '_ci95'][0]:.1f}, {s[k + '_ci95'][1]:.1f}]"

    md = [f"# {args.a} vs {args.b} on the voxel {args.checkpoint}, paired (seed {args.seed})", "",
          f"Command: `{out['command']}`; commit `{commit}`. Both checkpoints navigate the learning curve's "
          f"{args.eval_targets} fixed simulator targets (target seed 1234), each with its own T; AP % [95 %]; "
          "A - B paired on the same targets (bootstrap).", "",
          "| | policy | checkpoint | rounds | samples in aggregate | states at the episode start | state-goal rotation "
          "distance (quartiles) | T | Table 1 mean AP_rot | report mean | AP10 | AP30 |",
          "|---|---|---|---:|---:|---:|---|---:|---|---|---|---|"]
    for side, s in (("A", pa), ("B", pb)):
        md.append(f"| {side} | {s['policy']} | `{s['checkpoint_file']}` | {s['rounds']} | {s['aggregate_samples']} | "
                  f"{s['start_state_pct']:.1f} % | {s['state_goal_rot_dist_quartiles']} | {s['steps']} | {f(s, 'table1_mean_AP_rot')} | {f(s, 'report_mean_AP_rot')} | {f(s, 'AP_rot10')} | "
                  f"{f(s, 'AP_rot30')} |")
    d = out["a_minus_b"]
    md.append("| A - B | | | | | | | | " + " | ".join(
        f"{d[k]['points']:+.1f} [{d[k]['ci95'][0]:+.1f}, {d[k]['ci95'][1]:+.1f}]"
        for k in ("table1_mean_AP_rot", "report_mean_AP_rot", "AP_rot10", "AP_rot30")) + " |")
    (args.out / f"{name}.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
