"""Latent-prior benchmark (issue 16 item 1): which z-prior weight belongs next to GD's SSIM+L1 loss?

For each weight w of ``mean(z^2)`` it measures, on the same full-circle simulator targets of one generator:

* GD started at the exact goal (10 steps): image loss (ssim_l1 and L1) before / after and mean z^2 — a weight
  that makes the image worse from the goal fights the image term. The image loss after the first step is recorded
  too: at the exact goal the gradient is numerical noise (~1e-8), and Adam's first update, ``lr * m / (sqrt(v) +
  eps)`` with ``m = g``, ``v = g^2`` after bias correction, moves every coordinate by up to its learning rate
  whatever the gradient's size, so every target is worse after step 1 at any weight and the later steps walk back;
* the GD policy (50 steps from the mean pose): rotation AP10 / AP30 and mean translation AP (0.02 / 0.05 / 0.1)
  with 95 % intervals (Wilson for one threshold, bootstrap over targets for means);
* optionally the hybrid (a DAgger policy trained here, then 10 GD steps with weight w): the same APs and the
  image loss before / after the refinement, and on how many targets the refinement made the image worse.

    OMP_NUM_THREADS=1 python benchmarks/latent_prior.py --checkpoint mug --targets 40 --weights 0,0.001,0.01,0.1,1
    OMP_NUM_THREADS=1 python benchmarks/latent_prior.py ... --no-return-best --tag last   # GD's old return

Results: ``benchmarks/results/latent_prior.{json,md}``.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import lightning as L
import numpy as np
import torch

from _provenance import git_commit
from navpose_core.data.simulator import SimulatorTargets
from navpose_core.descent import GDConfig, gradient_descent
from navpose_core.geometry import state_rotation_error
from navpose_core.losses import L1Loss
from navpose_core.metrics.intervals import bootstrap_interval, wilson_interval
from navpose_core.policies.gd import GDPolicy
from navpose_core.policies.imitation import DAggerPolicy
from navpose_core.registry import load_plugin
from navpose_core.state import NavState

TRANS_THRESHOLDS = (0.02, 0.05, 0.1)


def wilson(k: int, n: int) -> list[float]:
    return [100.0 * b for b in wilson_interval(k, n)]


def bootstrap_mean_ap(trans: np.ndarray, thresholds: tuple[float, ...]) -> list[float]:
    """The bootstrap interval over targets of the mean AP over ``thresholds`` (percent)."""
    hits = np.stack([(trans <= t) for t in thresholds], axis=1).astype(np.float64)  # (N, K)
    return [100.0 * b for b in bootstrap_interval(hits)]


def scores(final: NavState, goal: NavState, symmetric: bool) -> dict[str, object]:
    rot = torch.rad2deg(state_rotation_error(final.rotation, goal.rotation, symmetric)).cpu().numpy()
    trans = (final.translation - goal.translation).norm(dim=1).cpu().numpy()
    n = len(rot)
    out: dict[str, object] = {"n": n}
    for thr in (10, 30):
        k = int((rot <= thr).sum())
        out[f"AP_rot{thr}"] = 100.0 * k / n
        out[f"AP_rot{thr}_ci95"] = wilson(k, n)
    out["mean_AP_trans"] = float(np.mean([(trans <= t).mean() for t in TRANS_THRESHOLDS]) * 100.0)
    out["mean_AP_trans_ci95"] = bootstrap_mean_ap(trans, TRANS_THRESHOLDS)
    out["rotation_error_median_deg"] = float(np.median(rot))
    out["rotation_error_deg"] = [round(float(e), 4) for e in rot]  # per target, in target order
    out["translation_error"] = [round(float(e), 5) for e in trans]
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", default="mug")
    p.add_argument("--targets", type=int, default=40)
    p.add_argument("--weights", default="0,0.001,0.01,0.1,1")
    p.add_argument("--goal-steps", type=int, default=10)
    p.add_argument("--gd-steps", type=int, default=50)
    p.add_argument("--hybrid", action=argparse.BooleanOptionalAction, default=True)
    p.add_argument("--rounds", type=int, default=4, help="DAgger rounds after round 0")
    p.add_argument("--initial-samples", type=int, default=4096)
    p.add_argument("--samples-per-round", type=int, default=1024)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--return-best", action=argparse.BooleanOptionalAction, default=True,
                   help="GD returns its best state (GDConfig.return_best, the default) or the state after the last update")
    p.add_argument("--tag", default="", help="results file suffix: latent_prior[_TAG].{json,md}")
    p.add_argument("--out", default="runs/latent_prior")
    p.add_argument("--results", default="benchmarks/results")
    args = p.parse_args(argv)
    commit = git_commit()  # the code that runs, taken at the start
    torch.set_num_threads(1)
    L.seed_everything(args.seed, verbose=False)
    weights = [float(w) for w in args.weights.split(",")]
    generator = load_plugin("generator", "voxel")(checkpoint=args.checkpoint)
    prior = generator.prior().with_full_azimuth()
    goal = prior.sample(args.targets, generator.latent_dim, generator=torch.Generator().manual_seed(10_000 + args.seed))
    with torch.no_grad():
        target = generator.render(goal)
    l1 = L1Loss()
    rows: dict[str, dict[str, object]] = {}
    for w in weights:
        t0 = time.perf_counter()
        cfg = GDConfig(steps=args.goal_steps, latent_reg=w, return_best=args.return_best)
        first = gradient_descent(generator, target, goal, cfg.replace(steps=1, return_best=False), prior,
                                 final_image_loss=True)  # the state after Adam's first update, whatever --return-best
        res = gradient_descent(generator, target, goal, cfg, prior, final_image_loss=True)
        with torch.no_grad():
            after = generator.render(res.state)
        row: dict[str, object] = {
            "from_goal": {"ssim_l1_after_first_step_mean": float(first.final_image_loss.mean()),
                          "worse_targets_after_first_step": int((first.final_image_loss > first.start_image_loss
                                                                 + 1e-6).sum()),
                          "ssim_l1_after_mean": float(res.final_image_loss.mean()),
                          "l1_after_mean": float(l1(after, target).mean()),
                          "worse_targets": int((res.final_image_loss > res.start_image_loss + 1e-6).sum()),
                          "z2_before": float((goal.latent ** 2).mean()), "z2_after": float((res.state.latent ** 2).mean())}}
        gd = GDPolicy(generator, steps=args.gd_steps, latent_reg=w, full_azimuth=True,
                      return_best=args.return_best).eval()
        with torch.no_grad():
            final = gd.navigate(target).final
        row["gd"] = scores(final, goal, prior.symmetric)
        row["seconds"] = time.perf_counter() - t0
        rows[str(w)] = row
        print(f"w={w}: {json.dumps(row)}", flush=True)
    hybrid: dict[str, object] = {}
    if args.hybrid:
        out = Path(args.out)
        t0 = time.perf_counter()
        dagger = DAggerPolicy(generator, steps=10, samples_per_round=args.samples_per_round,
                              initial_samples=args.initial_samples, full_azimuth=True, seed=args.seed)
        trainer = L.Trainer(max_epochs=args.rounds + 1, reload_dataloaders_every_n_epochs=1, inference_mode=False,
                            default_root_dir=str(out), enable_progress_bar=False, devices=1, logger=False,
                            enable_checkpointing=False, limit_val_batches=0, accelerator="cpu")
        trainer.fit(dagger, datamodule=SimulatorTargets(num_targets=8, num_val_targets=0))
        dagger.eval()
        hybrid["train_seconds"] = time.perf_counter() - t0
        with torch.no_grad():
            dagger_final = dagger.navigate(target).final
        hybrid["dagger"] = scores(dagger_final, goal, prior.symmetric)
        for w in weights:
            res = gradient_descent(generator, target, dagger_final, GDConfig(steps=10, latent_reg=w, return_best=args.return_best), prior,
                                   final_image_loss=True)
            entry = scores(res.state, goal, prior.symmetric)
            entry["ssim_l1_before_mean"] = float(res.start_image_loss.mean())
            entry["ssim_l1_after_mean"] = float(res.final_image_loss.mean())
            entry["worse_targets"] = int((res.final_image_loss > res.start_image_loss).sum())
            hybrid[str(w)] = entry
            print(f"hybrid w={w}: {json.dumps(entry)}", flush=True)
    command = "OMP_NUM_THREADS=1 python benchmarks/latent_prior.py " + " ".join(sys.argv[1:] if argv is None else argv)
    result = {"command": command, "commit": commit,
              "machine": {"threads": 1, "platform": platform.platform(), "torch": torch.__version__,
                          "note": "2-core CPU shared with other jobs"},
              "settings": vars(args), "weights": rows, "hybrid": hybrid}
    res_dir = Path(args.results)
    res_dir.mkdir(parents=True, exist_ok=True)
    stem = "latent_prior" + (f"_{args.tag}" if args.tag else "")
    (res_dir / f"{stem}.json").write_text(json.dumps(result, indent=2))
    lines = [f"# GD's z-prior weight next to SSIM+L1 ({args.checkpoint}, {args.targets} full-circle simulator targets)",
             "", f"Command: `{command}`", "", f"Commit: `{result['commit']}` (1 thread, 2-core CPU shared with other jobs: "
             "seconds are indicative).", "",
             f"GD from the exact goal ({args.goal_steps} steps): image loss after (it is 0 before), mean z^2 "
             f"(before: {rows[str(weights[0])]['from_goal']['z2_before']:.3f}); GD policy ({args.gd_steps} steps "
             "from the mean pose): APs with 95 % intervals (Wilson; bootstrap for the mean translation AP). "
             "'after step 1': the image loss after GD's first step from the goal (Adam's first update moves every "
             "coordinate by up to its learning rate whatever the size of the gradient, here numerical noise at the "
             "exact goal), so 'targets worse' counts targets whose later steps did not walk all the way back "
             f"(GD returns {'its best state, so none can be worse at weight 0' if args.return_best else 'the state after its last update'}).", "",
             "| weight | ssim_l1 after step 1 | ssim_l1 after (from goal) | L1 after | targets worse | z^2 after "
             "| GD AP10 | GD AP30 | GD mean AP trans |",
             "|---:|---:|---:|---:|---:|---:|---|---|---|"]
    for w, r in rows.items():
        fg, g = r["from_goal"], r["gd"]
        lines.append(f"| {w} | {fg['ssim_l1_after_first_step_mean']:.4f} | {fg['ssim_l1_after_mean']:.4f} | "
                     f"{fg['l1_after_mean']:.4f} | {fg['worse_targets']} | "
                     f"{fg['z2_after']:.3f} | {g['AP_rot10']:.1f} [{g['AP_rot10_ci95'][0]:.0f}, {g['AP_rot10_ci95'][1]:.0f}] | "
                     f"{g['AP_rot30']:.1f} [{g['AP_rot30_ci95'][0]:.0f}, {g['AP_rot30_ci95'][1]:.0f}] | "
                     f"{g['mean_AP_trans']:.1f} [{g['mean_AP_trans_ci95'][0]:.0f}, {g['mean_AP_trans_ci95'][1]:.0f}] |")
    if hybrid:
        d = hybrid["dagger"]
        lines += ["", f"Hybrid: DAgger ({args.initial_samples} + {args.rounds} x {args.samples_per_round} samples, "
                  f"{hybrid['train_seconds']:.0f} s) alone: AP10 {d['AP_rot10']:.1f} [{d['AP_rot10_ci95'][0]:.0f}, "
                  f"{d['AP_rot10_ci95'][1]:.0f}], AP30 {d['AP_rot30']:.1f}; then 10 GD steps with each weight.", "",
                  "| weight | ssim_l1 before | ssim_l1 after | targets made worse | AP10 | AP30 | mean AP trans |",
                  "|---:|---:|---:|---:|---|---|---|"]
        for w in rows:
            h = hybrid[w]
            lines.append(f"| {w} | {h['ssim_l1_before_mean']:.4f} | {h['ssim_l1_after_mean']:.4f} | {h['worse_targets']} | "
                         f"{h['AP_rot10']:.1f} [{h['AP_rot10_ci95'][0]:.0f}, {h['AP_rot10_ci95'][1]:.0f}] | "
                         f"{h['AP_rot30']:.1f} [{h['AP_rot30_ci95'][0]:.0f}, {h['AP_rot30_ci95'][1]:.0f}] | "
                         f"{h['mean_AP_trans']:.1f} [{h['mean_AP_trans_ci95'][0]:.0f}, {h['mean_AP_trans_ci95'][1]:.0f}] |")
    lines.append("")
    (res_dir / f"{stem}.md").write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
