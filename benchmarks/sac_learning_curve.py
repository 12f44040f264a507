"""Benchmark: the SAC plugin's learning curve on a shipped voxel generator, for one or more settings.

Trains :class:`navpose_sac.SACPolicy` from scratch (T = 10 at evaluation, the experiments' setting) and evaluates
its deterministic policy every ``--eval-every`` environment steps on ``--eval-goals`` fixed goals of the
generator's prior: eq. (3) return over the evaluation horizon and rotation AP10 / AP30 (fraction of final rotation
errors under the threshold). Each ``--setting`` is a JSON dict of ``SACPolicy`` keyword arguments.

    python benchmarks/sac_learning_curve.py --checkpoint mug --steps 24000 --eval-every 6000 \\
        --setting '{"gamma": 0.8}' --setting '{"gamma": 0.5}'

writes ``benchmarks/results/sac_learning_curve_<checkpoint>.{json,md,png}``.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path
from typing import Any

import torch

from _provenance import git_commit  # HEAD of this checkout, +dirty; read once per run

BASE = {"num_envs": 16, "updates_per_step": 4, "horizon": 5}  # the experiments' SAC settings (experiments/common.py)


def run(checkpoint: str, setting: dict[str, Any], steps: int, every: int, goals: int, seed: int) -> list[dict]:
    from navpose_core.registry import load_plugin
    from navpose_voxel.generator import VoxelGenerator

    torch.manual_seed(seed)
    generator = VoxelGenerator(checkpoint)
    sac = load_plugin("policy", "sac")(generator, steps=10, seed=seed, **{**BASE, **setting})
    curve = [{"env_steps": 0, "train_seconds": 0.0, **sac.evaluate(num_goals=goals, horizon=10)}]
    seconds = 0.0
    while sac.env_steps < steps:
        t0 = time.perf_counter()
        sac.train()
        sac.fit_steps(min(every, steps - sac.env_steps))
        seconds += time.perf_counter() - t0
        sac.eval()
        last = sac.history[-1] if sac.history else {}
        curve.append({"env_steps": sac.env_steps, "train_seconds": seconds, "updates": sac.updates,
                      "alpha": last.get("alpha"), "loss_qvalue": last.get("loss_qvalue"),
                      **sac.evaluate(num_goals=goals, horizon=10)})
        c = curve[-1]
        print(f"[sac] {setting} {c['env_steps']} steps ({seconds:.0f} s): AP10 {c['AP_rot10']:.1f} "
              f"AP30 {c['AP_rot30']:.1f}, return {c['return']:.2f}", flush=True)
    return curve


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", default="mug")
    p.add_argument("--steps", type=int, default=24000)
    p.add_argument("--eval-every", type=int, default=6000)
    p.add_argument("--eval-goals", type=int, default=64)
    p.add_argument("--setting", action="append", default=None, help="JSON dict of SACPolicy options (repeatable)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results")
    args = p.parse_args(argv)
    commit = git_commit()  # the code this run imported (read at start)
    torch.set_num_threads(args.threads)
    settings = [json.loads(s) for s in (args.setting or ["{}"])]
    curves = {json.dumps(s, sort_keys=True): run(args.checkpoint, s, args.steps, args.eval_every, args.eval_goals,
                                                  args.seed) for s in settings}
    command = "python benchmarks/sac_learning_curve.py " + " ".join(
        [f"--checkpoint {args.checkpoint}", f"--steps {args.steps}", f"--eval-every {args.eval_every}",
         f"--eval-goals {args.eval_goals}", f"--seed {args.seed}", f"--threads {args.threads}"]
        + [f"--setting '{json.dumps(s)}'" for s in settings])
    name = f"sac_learning_curve_{args.checkpoint}"
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{name}.json").write_text(json.dumps(
        {"command": command, "commit": commit, "ap_unit": "percent", "base": BASE, "curves": curves,
         "machine": {"platform": platform.platform(), "torch": torch.__version__, "threads": args.threads}},
        indent=2) + "\n")
    md = [f"# SAC learning curve: voxel {args.checkpoint}", "", f"Command: `{command}`", "", f"Commit: `{commit}`.", "",
          f"SAC plugin from scratch, base settings {BASE} plus each row's; evaluation: deterministic policy, T = 10, "
          f"{args.eval_goals} fixed goals of the generator's prior; AP = % of final rotation errors under the "
          "threshold, [95 % Wilson interval]. One seed per setting; the CPU was shared with other jobs (seconds are "
          "indicative).", "",
          "| setting | env steps | train s | AP10 | AP30 | mean rot. error (deg) | return (T=10) |",
          "|---|---:|---:|---:|---:|---:|---:|"]

    def ap(c: dict[str, Any], key: str) -> str:
        lo, hi = c[f"{key}_ci95"]
        return f"{c[key]:.1f} [{lo:.1f}, {hi:.1f}]"

    for key, curve in curves.items():
        for c in curve:
            md.append(f"| `{key}` | {c['env_steps']} | {c['train_seconds']:.0f} | {ap(c, 'AP_rot10')} | "
                      f"{ap(c, 'AP_rot30')} | {c['rotation_error_mean_deg']:.1f} | {c['return']:.2f} |")
    md += ["", f"![curve]({name}.png)"]
    (args.out / f"{name}.md").write_text("\n".join(md) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6))
    for key, curve in curves.items():
        xs = [c["env_steps"] for c in curve]
        ax.plot(xs, [c["AP_rot30"] for c in curve], marker="o", label=f"AP30 {key}")
        ax.plot(xs, [c["AP_rot10"] for c in curve], marker=".", linestyle="--", label=f"AP10 {key}")
    ax.set_xlabel("environment steps")
    ax.set_ylabel("rotation AP (%)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title(f"SAC on the voxel {args.checkpoint}")
    fig.savefig(args.out / f"{name}.png", dpi=110, bbox_inches="tight")
    print(f"wrote {args.out / name}.{{json,md,png}}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
