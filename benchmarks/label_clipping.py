"""Step-0 benchmark of the imitation label: the expert residual clipped to one action's range vs unclipped.

Trains the paper's policy network (navpose's ANGLE_ACTION_SCALE, +-90 deg per step) on ``--samples`` cached
(target, mean-pose rendering) pairs of the shipped voxel mug over the full azimuth circle, with eq. (5) against the
clipped label (``clip_expert`` on, navpose's default) and against the unclipped residual, and reports the rotation
AP after the single step on held-out targets. Results: ``benchmarks/results/label_clipping.{json,md}``.

    python benchmarks/label_clipping.py --samples 8192 --steps 3000
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import torch

from navpose_core.expert import LossWeights, expert_action, imitation_loss
from navpose_core.geometry import state_rotation_error
from navpose_core.policies.imitation import DAggerPolicy
from navpose_core.registry import load_plugin
from navpose_core.state import NavState


def train_and_evaluate(generator, targets: torch.Tensor, goals: NavState, n_train: int, steps: int, clip: bool,
                       seed: int) -> dict[str, float]:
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
    net.eval()
    test = slice(n_train, None)
    with torch.no_grad():
        n = targets[test].shape[0]
        start = prior.initial_state(n, generator.latent_dim)
        final = prior.clamp(start + net.act(targets[test], start_image.expand(n, -1, -1, -1), deterministic=True))
        err = torch.rad2deg(state_rotation_error(final.rotation, goals.index(test).rotation, prior.symmetric))
    return {"AP10": float((err <= 10).float().mean() * 100), "AP30": float((err <= 30).float().mean() * 100),
            "median_rot_err_deg": float(err.median()), "train_seconds": time.perf_counter() - t0}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--samples", type=int, default=8192)
    p.add_argument("--test", type=int, default=200)
    p.add_argument("--steps", type=int, default=3000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--results", default="benchmarks/results")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    generator = load_plugin("generator", "voxel")(checkpoint="mug")
    prior = DAggerPolicy(generator, full_azimuth=True).prior
    total = args.samples + args.test
    goals = prior.sample(total, generator.latent_dim, generator=torch.Generator().manual_seed(args.seed))
    with torch.no_grad():
        targets = torch.cat([generator.render(goals.index(slice(i, i + 256))) for i in range(0, total, 256)])
    rows = {name: train_and_evaluate(generator, targets, goals, args.samples, args.steps, clip, args.seed)
            for name, clip in (("clipped label (default)", True), ("unclipped residual", False))}
    command = "python benchmarks/label_clipping.py " + " ".join(sys.argv[1:] if argv is None else argv)
    res = Path(args.results)
    res.mkdir(parents=True, exist_ok=True)
    (res / "label_clipping.json").write_text(json.dumps({"command": command, "settings": vars(args), "rows": rows},
                                                        indent=2))
    lines = ["# Imitation label: clipped vs unclipped expert residual (single step from the mean pose)", "",
             f"Command: `{command}`", "",
             f"Voxel mug, full azimuth circle, {args.samples} training pairs, {args.steps} Adam steps (batch 64), "
             f"{args.test} held-out targets; rotation error after one step (at most 90 deg per angle, so targets more "
             "than 90 deg away cannot be reached in this one step).", "",
             "| label | AP10 | AP30 | median rot err (deg) | train s |", "|---|---:|---:|---:|---:|"]
    for name, r in rows.items():
        lines.append(f"| {name} | {r['AP10']:.1f} | {r['AP30']:.1f} | {r['median_rot_err_deg']:.1f} | "
                     f"{r['train_seconds']:.0f} |")
    (res / "label_clipping.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
