"""Step-0 benchmark of the imitation label: the expert residual clipped to one action's range vs unclipped.

Trains the paper's policy network (navpose's ANGLE_ACTION_SCALE, +-90 deg per step) on ``--samples`` cached
(target, mean-pose rendering) pairs of the shipped voxel mug over the full azimuth circle, with eq. (5) against the
clipped label (``clip_expert`` on, navpose's default) and against the unclipped residual, and reports the rotation
AP after the single step on held-out targets, each AP with its 95 % Wilson interval, and the paired difference
clipped - unclipped on the same held-out targets with its paired-bootstrap interval
(:mod:`navpose_core.metrics.intervals`). Results: ``benchmarks/results/label_clipping.{json,md}`` (per-target
rotation errors in the json).

    OMP_NUM_THREADS=1 python benchmarks/label_clipping.py --samples 8192 --steps 3000 --threads 1
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

from _provenance import git_commit
from navpose_core.expert import LossWeights, expert_action, imitation_loss
from navpose_core.geometry import state_rotation_error
from navpose_core.metrics.intervals import paired_difference, wilson_interval
from navpose_core.policies.imitation import DAggerPolicy, recalibrate_batchnorm
from navpose_core.registry import load_plugin
from navpose_core.state import NavState


THRESHOLDS_DEG = (10, 30)


def train_and_evaluate(generator, targets: torch.Tensor, goals: NavState, n_train: int, steps: int, clip: bool,
                       seed: int) -> dict[str, object]:
    torch.manual_seed(seed)
    policy = DAggerPolicy(generator, full_azimuth=True, clip_expert=clip)
    prior, net = policy.prior, policy.network
    start_image = generator.render(prior.initial_state(1, generator.latent_dim))
    opt = torch.optim.Adam([p for p in net.parameters() if p.requires_grad], lr=1e-3)
    order = torch.Generator().manual_seed(seed)
    t0 = time.perf_counter()
    for _ in range(steps):
        idx = torch.randint(0, n_train, (64,), generator=order)
        start = prior.initial_state(64, generator.latent_dim)
        action = net.to_action(net.raw_action(targets[idx], start_image.expand(64, -1, -1, -1), deterministic=True))
        label = expert_action(prior, goals.index(idx), start, policy.label_clip)
        loss = imitation_loss(action, label, LossWeights(), prior.symmetric, True)
        opt.zero_grad()
        loss.backward()
        opt.step()
    # eval mode must not use the momentum average of the last training batches (stale under moving weights)
    recalibrate_batchnorm(net, targets[:n_train], start_image.expand(n_train, -1, -1, -1))
    net.eval()
    test = slice(n_train, None)
    with torch.no_grad():
        n = targets[test].shape[0]
        start = prior.initial_state(n, generator.latent_dim)
        final = prior.clamp(start + net.act(targets[test], start_image.expand(n, -1, -1, -1), deterministic=True))
        err = torch.rad2deg(state_rotation_error(final.rotation, goals.index(test).rotation, prior.symmetric))
    out: dict[str, object] = {"n": n}
    for thr in THRESHOLDS_DEG:
        k = int((err <= thr).sum())
        out[f"AP{thr}"] = 100.0 * k / n
        out[f"AP{thr}_ci95"] = [100.0 * b for b in wilson_interval(k, n)]
    out["median_rot_err_deg"] = float(err.median())
    out["train_seconds"] = time.perf_counter() - t0
    out["rotation_error_deg"] = [round(float(e), 4) for e in err]  # per held-out target, in target order
    return out


def interval_text(value: float, ci: list[float]) -> str:
    return f"{value:.1f} [{ci[0]:.1f}, {ci[1]:.1f}]"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--samples", type=int, default=8192)
    p.add_argument("--test", type=int, default=200)
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--results", default="benchmarks/results")
    args = p.parse_args(argv)
    commit = git_commit()  # the code that runs, taken at the start
    torch.set_num_threads(args.threads)
    generator = load_plugin("generator", "voxel")(checkpoint="mug")
    prior = DAggerPolicy(generator, full_azimuth=True).prior
    total = args.samples + args.test
    goals = prior.sample(total, generator.latent_dim, generator=torch.Generator().manual_seed(args.seed))
    with torch.no_grad():
        targets = torch.cat([generator.render(goals.index(slice(i, i + 256))) for i in range(0, total, 256)])
    rows = {name: train_and_evaluate(generator, targets, goals, args.samples, args.steps, clip, args.seed)
            for name, clip in (("clipped label (default)", True), ("unclipped residual", False))}
    clipped, unclipped = (np.asarray(r["rotation_error_deg"]) for r in rows.values())
    paired = {f"AP{thr}": paired_difference((clipped <= thr).astype(float), (unclipped <= thr).astype(float)).as_dict(100.0)
              for thr in THRESHOLDS_DEG}
    command = "OMP_NUM_THREADS=1 python benchmarks/label_clipping.py " + " ".join(sys.argv[1:] if argv is None else argv)
    res = Path(args.results)
    res.mkdir(parents=True, exist_ok=True)
    machine = {"threads": torch.get_num_threads(), "platform": platform.platform(), "torch": torch.__version__,
               "note": "2-core CPU shared with other jobs (seconds are indicative)"}
    (res / "label_clipping.json").write_text(json.dumps(
        {"command": command, "commit": commit, "machine": machine, "settings": vars(args), "rows": rows,
         "paired_clipped_minus_unclipped": paired}, indent=2))
    lines = ["# Imitation label: clipped vs unclipped expert residual (single step from the mean pose)", "",
             f"Command: `{command}`", "", f"Commit: `{commit}` ({machine['threads']} thread, {machine['note']}).", "",
             f"Voxel mug, full azimuth circle, {args.samples} training pairs, {args.steps} Adam steps (batch 64), "
             f"{args.test} held-out targets; rotation error after one step (at most 90 deg per angle, so targets more "
             "than 90 deg away cannot be reached in this one step). APs in % with 95 % Wilson intervals; the paired "
             "difference is clipped - unclipped on the same held-out targets, percentage points with a 95 % paired "
             "bootstrap interval over targets.", "",
             "| label | AP10 | AP30 | median rot err (deg) | train s |", "|---|---|---|---:|---:|"]
    for name, r in rows.items():
        lines.append(f"| {name} | {interval_text(r['AP10'], r['AP10_ci95'])} | {interval_text(r['AP30'], r['AP30_ci95'])} "
                     f"| {r['median_rot_err_deg']:.1f} | {r['train_seconds']:.0f} |")
    d10, d30 = paired["AP10"], paired["AP30"]
    lines.append(f"| clipped - unclipped (paired, {d10['n']} targets) | {d10['difference']:+.1f} "
                 f"[{d10['ci95'][0]:+.1f}, {d10['ci95'][1]:+.1f}] | {d30['difference']:+.1f} "
                 f"[{d30['ci95'][0]:+.1f}, {d30['ci95'][1]:+.1f}] | | |")
    (res / "label_clipping.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
