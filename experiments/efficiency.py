"""Training and inference cost of every policy (the paper's Fig. 3b), beside the paper's GPU figures.

Inference: seconds per target image, navigating one image at a time (batch 1, as the paper's "averaged inference
time on a single image"), for GD (50 steps), GD with 16 and 32 starts, BC (T = 1), DAgger (T = 10) and the hybrids
BC + GD and DAgger + GD (10 GD steps). Training: the wall time of the BC and DAgger runs the experiments share
(measured when they were trained; ``--retrain`` trains them again inside this run). Each figure is set beside the
paper's (RTX 3090, 64 px voxel generator) as a ratio, and, since a CPU is slower across the board, the
machine-independent ratios to GD are compared too.

    python experiments/efficiency.py --quick
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from experiments import common  # noqa: E402

PAPER_INFERENCE_S = {"gd": 0.16, "gd16": 2.31, "gd32": 4.68, "rl": 0.007, "bc": 0.0008, "dagger": 0.007,
                     "bc+gd10": 0.033, "dagger+gd10": 0.033, "rl+gd10": 0.033}
PAPER_TRAINING_H = {"rl": 25.0, "bc": 2.0, "dagger": 6.0}
QUICK = {**common.TRAIN_QUICK, "targets": 12, "gd_images": 3, "multi_images": 1}
FULL = {**common.TRAIN_FULL, "targets": 50, "gd_images": 10, "multi_images": 3}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    common.add_common_args(p)
    p.add_argument("--gd-images", type=int, default=None, help="images timed for single-start GD")
    p.add_argument("--multi-images", type=int, default=None, help="images timed for GD-16 / GD-32")
    p.add_argument("--gd-steps", type=int, default=50)
    return p



def _train_times(a: dict, b: dict) -> tuple[float, float, str]:
    """Training seconds of two policy records: CPU time when both record it (the machine's load differs between
    trainings, so wall times are not comparable), else wall time."""
    if a.get("train_cpu_seconds") and b.get("train_cpu_seconds"):
        return float(a["train_cpu_seconds"]), float(b["train_cpu_seconds"]), "CPU s"
    return float(a["train_seconds"]), float(b["train_seconds"]), "s wall"


def _budget_text(m_da: dict, m_bc: dict) -> str:
    """What the two imitation policies were trained on, from their records."""
    da, bc = m_da.get("labelled_samples"), m_bc.get("labelled_samples")
    if da and bc and int(da) != int(bc):
        return f"DAgger was trained on {int(da)} labelled samples, BC on {int(bc)}: a budget difference, not only the recipe's"
    return "both trained with the same number of samples, DAgger's on-policy rollouts add T renders per episode"

def main(argv: Sequence[str] | None = None) -> int:
    args = common.resolve(build_parser().parse_args(argv), QUICK, FULL)
    common.setup(args)
    command = common.command_line("efficiency.py", argv)
    generator = common.load_generator(args)
    bc, m_bc = common.trained_policy(args, generator, "bc")
    dagger, m_da = common.trained_policy(args, generator, "dagger")
    policies: dict[str, tuple[Any, int]] = {
        "gd": (common.gd_policy(generator, steps=args.gd_steps, full_azimuth=args.full_azimuth), args.gd_images),
        "gd16": (common.gd_policy(generator, starts=16, steps=args.gd_steps, full_azimuth=args.full_azimuth), args.multi_images),
        "gd32": (common.gd_policy(generator, starts=32, steps=args.gd_steps, full_azimuth=args.full_azimuth), args.multi_images),
        "bc": (bc, args.targets),
        "dagger": (dagger, args.targets),
        "bc+gd10": (common.with_steps(bc, refine_steps=10), args.gd_images),
        "dagger+gd10": (common.with_steps(dagger, refine_steps=10), args.gd_images),
    }
    training = {"bc": m_bc, "dagger": m_da}
    sac = common.trained_sac(args, generator)
    if sac is not None:  # the paper's "RL": the SAC plugin, T = 10 like DAgger
        hybrid = common.trained_sac(args, generator, refine_steps=10)
        assert hybrid is not None
        policies["rl"], training["rl"] = (sac[0], args.targets), sac[1]
        policies["rl+gd10"] = (hybrid[0], args.gd_images)
    goals = common.simulator_goals(generator, max(n for _, n in policies.values()), args.seed, args.full_azimuth)
    images = common.render(generator, goals)
    load_before = os.getloadavg()
    inference: dict[str, dict[str, float]] = {}
    for name, (policy, n) in policies.items():
        common.navigate_batches(policy, images[:1], goals.pose[:1], None, 1)  # warm-up (allocations, kernels)
        t0 = time.perf_counter()
        r = common.navigate_batches(policy, images[:n], goals.pose[:n], None, batch=1)
        wall = time.perf_counter() - t0
        # CPU time of this process (one thread): on the shared machine the wall time mostly measures the other jobs
        inference[name] = {"seconds_per_image": r["cpu_seconds_per_image"],
                           "wall_seconds_per_image": r["seconds_per_image"], "images": n, "wall_s": wall}
        print(f"[efficiency] {name}: {r['cpu_seconds_per_image']:.4f} CPU s / image, {r['seconds_per_image']:.4f} wall "
              f"({n} images)")
    load_after = os.getloadavg()
    gd_s = inference["gd"]["seconds_per_image"]
    rows_inf = []
    for name, v in inference.items():
        s = v["seconds_per_image"]
        paper = PAPER_INFERENCE_S.get(name)
        v["paper_s"] = paper
        v["ratio_to_paper"] = s / paper if paper else None
        v["ratio_to_gd"] = s / gd_s
        v["paper_ratio_to_gd"] = paper / PAPER_INFERENCE_S["gd"] if paper else None
        rows_inf.append([name, f"{s:.4f}", f"{v['wall_seconds_per_image']:.4f}", f"{paper:g}" if paper else "–",
                         f"{s / paper:.2g}x" if paper else "–", f"{s / gd_s:.3f}",
                         f"{paper / PAPER_INFERENCE_S['gd']:.3f}" if paper else "–", v["images"]])
    if "rl" not in inference:
        rows_inf.append(["rl (sac)", "not run", "–", "0.007", "–", "–", f"{0.007 / 0.16:.3f}", 0])
    rows_tr = []
    for name, meta in training.items():
        sec = float(meta["train_seconds"])
        paper_h = PAPER_TRAINING_H[name]
        recipe = meta.get("recipe") or meta
        size = (f"{meta['env_steps']} env steps" if name == "rl"
                else f"{recipe['rounds']} x {recipe['samples_per_round']}")
        source = "shipped file" if meta.get("source") == "shipped" else ("yes" if meta.get("cached") else "no")
        rows_tr.append([name, f"{sec:.0f}", f"{sec / 3600:.3f}", f"{paper_h:g}", f"1/{paper_h * 3600 / sec:.0f}",
                        size, source])
    if "rl" not in training:
        rows_tr.append(["rl (sac)", "not run", "–", "25", "–", "–", "–"])
    da_s, bc_s, unit = _train_times(m_da, m_bc)
    tr_ratio = da_s / bc_s

    findings = [
        f"GD is slower at inference than the learned policies (paper): GD {gd_s:.3f} s vs DAgger "
        f"{inference['dagger']['seconds_per_image']:.4f} s and BC {inference['bc']['seconds_per_image']:.4f} s -> "
        f"**{'held' if gd_s > inference['dagger']['seconds_per_image'] else 'not held'}**; DAgger/GD = "
        f"{inference['dagger']['ratio_to_gd']:.3f} (paper {0.007 / 0.16:.3f}).",
        f"GD's cost grows with the number of starts (paper: 0.16 -> 2.31 -> 4.68 s, x14.4 / x29.3): here "
        f"x{inference['gd16']['ratio_to_gd']:.1f} / x{inference['gd32']['ratio_to_gd']:.1f} -> "
        f"**{'held' if inference['gd32']['seconds_per_image'] > inference['gd16']['seconds_per_image'] > gd_s else 'not held'}**.",
        f"BC is the cheapest at inference (single step; paper 0.0008 s): BC/DAgger = "
        f"{inference['bc']['seconds_per_image'] / inference['dagger']['seconds_per_image']:.2f} (paper 0.11) -> "
        f"**{'held' if inference['bc']['seconds_per_image'] == min(v['seconds_per_image'] for v in inference.values()) else 'not held'}**.",
        f"The hybrid costs a fraction of GD-32 (paper 0.033 / 4.68 = 1/142): DAgger+GD / GD-32 = "
        f"1/{inference['gd32']['seconds_per_image'] / inference['dagger+gd10']['seconds_per_image']:.0f}.",
        f"DAgger trains longer than BC (paper 6 h vs 2 h, x3): here {da_s:.0f} vs {bc_s:.0f} {unit} "
        f"(x{tr_ratio:.1f}) -> **{'held' if tr_ratio > 1 else 'not held'}**; {_budget_text(m_da, m_bc)}.",
    ]
    if "rl" in training:
        da_rl_s, rl_s, rl_unit = _train_times(m_da, training["rl"])
        findings.append(f"IL trains faster than RL thanks to direct supervision (paper: RL 25 h vs IL_DA 6 h, x4.2): "
                        f"SAC {rl_s:.0f} vs DAgger {da_rl_s:.0f} {rl_unit} (x{rl_s / da_rl_s:.1f}) "
                        f"-> **{'held' if rl_s > da_rl_s else 'not held'}** (DAgger "
                        f"{m_da.get('labelled_samples') or '?'} labelled samples, SAC "
                        f"{training['rl'].get('env_steps') or '?'} environment steps); RL and DAgger cost "
                        f"about the same at inference (paper 0.007 s each): {inference['rl']['seconds_per_image']:.4f} vs "
                        f"{inference['dagger']['seconds_per_image']:.4f} s.")
    md = [f"# Efficiency (paper Fig. 3b): {generator.category}", "", f"Command: `{command}`", "",
          f"CPU, {args.threads} thread(s), `{common.generator_tag(args, generator)}`; batch 1, one warm-up image per "
          f"policy; load average {load_before[0]:.1f} before / {load_after[0]:.1f} after. Inference times are this "
          "process's CPU time per image (`time.process_time`, one thread; every ratio uses it): the 2 cores are "
          "shared, so the wall time (its own column) mostly measures the other jobs. Paper: RTX 3090, 64 px voxel "
          "generator.", "",
          "## Inference", ""]
    md += common.md_table(["policy", "CPU s / image (here)", "wall s / image", "paper s", "here / paper", "ratio to GD (here)",
                           "ratio to GD (paper)", "images"], rows_inf)
    md += ["", "## Training", ""]
    md += common.md_table(["policy", "seconds (here)", "hours (here)", "paper hours", "here / paper", "rounds x samples",
                           "from cache"], rows_tr)
    md += ["", f"![efficiency](exp_{common.result_name(args, generator, 'efficiency')}.png)", "", "## Paper findings", ""] + [f"- {f}" for f in findings]
    md += ["", "## Honest differences", ""] + [f"- {n}" for n in common.honest_notes(args, generator)]
    md += [("- RL is the SAC plugin (`policy_sac`) trained from scratch for "
            f"{training['rl']['env_steps']} environment steps, T = 10 at inference (the paper: 25 GPU hours)."
            if "rl" in training else "- RL (SAC, plugin `policy_sac`) was not trained in this run (`--sac-env-steps 0`); "
            "the paper's figures are listed for reference."),
           ("- Training times are the wall times recorded in the shipped files' provenance (`--policy-weights "
            f"shipped`: {common.shipped_recipe_text(training)}), measured when they were trained on the shared "
            "machine at its load then; the paper trained to convergence for hours, here for minutes, so only the "
            "DAgger/BC ratio is comparable." if common.shipped_weights(args) else
            "- Training times are the wall time of the shared BC/DAgger runs (`experiments/train_policies.py`), "
            "measured when they were trained on the same shared machine (column 'from cache'); the paper trained to "
            "convergence for hours, here for minutes, so only the DAgger/BC ratio is comparable.")]

    plt = common.pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    names = list(inference)
    axes[0].bar(range(len(names)), [inference[n]["seconds_per_image"] for n in names], label="here (CPU)")
    axes[0].scatter(range(len(names)), [PAPER_INFERENCE_S.get(n, float("nan")) for n in names], color="k",
                    marker="x", zorder=3, label="paper (GPU)")
    axes[0].set_yscale("log")
    axes[0].set_xticks(range(len(names)))
    axes[0].set_xticklabels(names, rotation=20, fontsize=8)
    axes[0].set_ylabel("s / image")
    axes[0].legend(fontsize=8)
    axes[0].set_title("inference")
    axes[1].bar(range(len(names)), [inference[n]["ratio_to_gd"] for n in names], label="here")
    axes[1].scatter(range(len(names)), [inference[n]["paper_ratio_to_gd"] or float("nan") for n in names],
                    color="k", marker="x", zorder=3, label="paper")
    axes[1].set_yscale("log")
    axes[1].set_xticks(range(len(names)))
    axes[1].set_xticklabels(names, rotation=20, fontsize=8)
    axes[1].set_title("inference time relative to GD")
    axes[1].legend(fontsize=8)
    fig.suptitle(f"Efficiency ({generator.category}); training: bc {m_bc['train_seconds']:.0f} s, "
                 f"dagger {m_da['train_seconds']:.0f} s")
    result = {"command": command, "settings": vars(args), "inference": inference, "paper_inference_s": PAPER_INFERENCE_S,
              "training": training, "policy_weights": args.policy_weights, "paper_training_h": PAPER_TRAINING_H,
              "findings": findings,
              "load_average": {"before": load_before, "after": load_after}}
    common.write_outputs(args, common.result_name(args, generator, "efficiency"), result, md, fig)
    print("\n".join(findings))
    return 0


if __name__ == "__main__":
    sys.exit(main())
