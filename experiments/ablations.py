"""Design-choice ablations (the paper's Fig. 4): single- vs multi-step inference, and BC's loss on z.

(a) BC and DAgger, each evaluated with T = 1, 3 and 10 navigation steps (the same trained network);
(b) BC trained with and without the eq. (5) loss on the latent increment (``include_latent_loss=False``),
evaluated at T = 1. Rotation AP at 10/30/60 degrees on two test sets, as the paper's synthetic vs real split:
simulator targets of the shipped voxel mug generator (its prior, azimuth +-90 deg) and renders of held-out procedural mug
instances (a domain gap: the generator never saw those shapes). ``--train-seeds 0,1,2`` trains every variant per
seed and reports mean and standard deviation (the paper used 10 seeds).

    python experiments/ablations.py --quick
    python experiments/ablations.py --train-seeds 0,1,2
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from experiments import common  # noqa: E402

QUICK = {**common.TRAIN_QUICK, "targets": 48, "heldout_instances": 6, "heldout_views": 8}
FULL = {**common.TRAIN_FULL, "targets": 200, "heldout_instances": 20, "heldout_views": 10}

CONFIGS = [  # (row label, variant, inference steps)
    ("BC, T=1", "bc", 1),
    ("BC, T=3", "bc", 3),
    ("BC, T=10", "bc", 10),
    ("DAgger, T=1", "dagger", 1),
    ("DAgger, T=3", "dagger", 3),
    ("DAgger, T=10", "dagger", 10),
    ("BC w/o z loss, T=1", "bc_noz", 1),
]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    common.add_common_args(p)
    p.add_argument("--train-seeds", default=None, help="comma list of training seeds (default: --seed)")
    p.add_argument("--heldout-instances", type=int, default=None)
    p.add_argument("--heldout-views", type=int, default=None)
    return p


def mean_std(xs: list[float]) -> tuple[float, float]:
    return statistics.fmean(xs), (statistics.stdev(xs) if len(xs) > 1 else 0.0)


def main(argv: Sequence[str] | None = None) -> int:
    args = common.resolve(build_parser().parse_args(argv), QUICK, FULL)
    common.setup(args)
    command = common.command_line("ablations.py", argv)
    generator = common.load_generator(args)
    seeds = [int(s) for s in args.train_seeds.split(",")] if args.train_seeds else [args.seed]
    goals = common.simulator_goals(generator, args.targets, args.seed, args.full_azimuth)
    sets = {"simulator": (common.render(generator, goals), goals.pose)}
    h_images, h_states, h_info = common.heldout_dataset(args, generator, args.heldout_instances, args.heldout_views)
    sets["held-out renders"] = (h_images, h_states)
    # results[label][set][metric] -> list over seeds
    results: dict[str, dict[str, dict[str, list[float]]]] = {}
    # per-target Table-1 hits (N, 3) per label and set, one array per seed: every configuration sees the same targets
    hits: dict[str, dict[str, list[Any]]] = {}
    training: dict[str, Any] = {}
    collapses: list[str] = []
    t0 = time.perf_counter()  # training of the variants not in the cache included
    for seed in seeds:
        bases: dict[str, Any] = {}
        for label, variant, steps in CONFIGS:
            # with --policy-weights shipped, 'BC w/o z loss' is trained with the shipped BC's recipe, so the two
            # differ in the z loss only (as robustness trains its aug-DAgger with the shipped DAgger's)
            bc_meta = training.get(f"bc_s{seed}", {})
            v_args = (common.shipped_recipe_args(args, bc_meta)
                      if variant == "bc_noz" and bc_meta.get("source") == "shipped" else args)
            if variant not in bases:
                bases[variant] = common.trained_policy(v_args, generator, variant, seed=seed, log=True)
            base, meta = bases[variant]
            training[f"{variant}_s{seed}"] = meta
            policy = common.with_steps(base, steps=steps)
            for set_name, (images, truth) in sets.items():
                r = common.navigate_batches(policy, images, truth, None, args.batch)
                s = common.summary(r)
                col, az_s, el_s = common.collapsed(r["final"])
                if col:
                    collapses.append(f"{label} (seed {seed}) collapsed on the {set_name}: the same final rotation for "
                                     f"every target (azimuth spread {az_s:.1f} deg, elevation {el_s:.1f} deg).")
                slot = results.setdefault(label, {}).setdefault(set_name, {})
                for k in ("AP_rot10", "AP_rot30", "AP_rot60", "table1_mean_AP_rot"):
                    slot.setdefault(k, []).append(s[k])
                slot.setdefault("table1_mean_AP_rot_ci95", []).append(s["table1_mean_AP_rot_ci95"])
                hits.setdefault(label, {}).setdefault(set_name, []).append(common.per_target(r, "table1_mean_AP_rot"))
            print(f"[ablations] seed {seed} {label}: " + ", ".join(
                f"{n} AP30 {results[label][n]['AP_rot30'][-1]:.0f}" for n in sets))
    eval_s = time.perf_counter() - t0

    def m(label: str, set_name: str, key: str = "table1_mean_AP_rot") -> float:
        return mean_std(results[label][set_name][key])[0]

    def versus(a: str, b: str, set_name: str) -> str:
        """a - b of the Table 1 mean rot AP on the same targets (per target averaged over the seeds), paired."""
        va = sum(hits[a][set_name]) / len(hits[a][set_name])
        vb = sum(hits[b][set_name]) / len(hits[b][set_name])
        d = common.paired(va, vb)
        return f"{a} - {b} {common.diff_text(d)} -> **{common.verdict(d)}**"

    findings = []
    for set_name in sets:
        bc1, bc10 = m("BC, T=1", set_name), m("BC, T=10", set_name)
        da1, da10 = m("DAgger, T=1", set_name), m("DAgger, T=10", set_name)
        z, noz = bc1, m("BC w/o z loss, T=1", set_name)
        findings.append(f"[{set_name}] BC degrades with steps: mean rot AP {bc1:.1f} (T=1) -> {bc10:.1f} (T=10); "
                        f"{versus('BC, T=1', 'BC, T=10', set_name)}.")
        findings.append(f"[{set_name}] DAgger improves with steps: {da1:.1f} (T=1) -> {da10:.1f} (T=10); "
                        f"{versus('DAgger, T=10', 'DAgger, T=1', set_name)} (T=3: {m('DAgger, T=3', set_name):.1f}; "
                        f"BC T=3: {m('BC, T=3', set_name):.1f}).")
        findings.append(f"[{set_name}] BC and DAgger similar at T=1 (paper): {bc1:.1f} vs {da1:.1f}; "
                        f"{versus('BC, T=1', 'DAgger, T=1', set_name).split(' -> ')[0]} (similar when the interval "
                        "covers 0).")
        findings.append(f"[{set_name}] the z loss helps BC: {z:.1f} with vs {noz:.1f} without; "
                        f"{versus('BC, T=1', 'BC w/o z loss, T=1', set_name)}.")
    findings += collapses
    n_sim, n_held = args.targets, int(h_images.shape[0])
    findings.append(f"Scale of noise: {n_sim} simulator / {n_held} held-out targets, {len(seeds)} training seed(s); "
                    "each finding is the paired difference on the same targets (per target averaged over the seeds) "
                    "with its paired-bootstrap 95 % interval over targets (training-seed variation is not in it): "
                    "**held** only when the interval lies above 0, **not held** when below, **not resolved** "
                    "otherwise.")

    # ---- plot: grouped bars of mean rotation AP (and AP30) per configuration and test set
    plt = common.pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8), sharey=True)
    labels = [c[0] for c in CONFIGS]
    width = 0.38
    for ax, key, title in zip(axes, ("AP_rot30", "table1_mean_AP_rot"), ("rotation AP30", "mean rotation AP (10/30/60)")):
        for j, set_name in enumerate(sets):
            vals = [mean_std(results[lab][set_name][key]) for lab in labels]
            xs = [i + (j - 0.5) * width for i in range(len(labels))]
            ax.bar(xs, [v[0] for v in vals], width, yerr=[v[1] for v in vals], label=set_name, capsize=3)
        ax.set_xticks(range(len(labels)))
        ax.set_xticklabels(labels, rotation=20, ha="right", fontsize=8)
        ax.set_title(title)
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel("AP (%)")
    axes[1].legend(fontsize=8)
    fig.suptitle(f"Ablations ({generator.category}): steps T and the z loss")

    header = ["configuration"] + [f"{s} AP10 / AP30 / AP60 / mean" for s in sets]
    rows = []
    for lab in labels:
        row: list[Any] = [lab]
        for set_name in sets:
            vals = [mean_std(results[lab][set_name][k]) for k in ("AP_rot10", "AP_rot30", "AP_rot60", "table1_mean_AP_rot")]
            txt = " / ".join(f"{v[0]:.0f}" for v in vals[:3]) + f" / {vals[3][0]:.1f}"
            if len(seeds) > 1:
                txt += f" ± {vals[3][1]:.1f} (seeds)"
            else:
                lo, hi = results[lab][set_name]["table1_mean_AP_rot_ci95"][0]
                txt += f" [{lo:.1f}, {hi:.1f}]"
            row.append(txt)
        rows.append(row)
    md = [f"# Ablations (paper Fig. 4): {generator.category}", "", f"Command: `{command}`", "",
          (f"BC and DAgger: the shipped policies (`--policy-weights shipped`: {common.shipped_recipe_text(training)}); "
           "'BC w/o z loss' trained here with the shipped BC's recipe" if common.shipped_weights(args) else
           f"Trained policies: {args.rounds} rounds x {args.samples_per_round} samples")
          + f", azimuth {'full circle' if args.full_azimuth else 'the generator prior (+-90 deg)'}, training "
          f"seed(s) {seeds}. Test sets: {n_sim} simulator targets of `{common.generator_tag(args, generator)}` "
          f"(seed {args.seed}) and {n_held} renders of {args.heldout_instances} held-out procedural {generator.category} instances "
          f"(`{h_info['command']}`). Each row uses the same trained network as its T=1/T=10 twin; 'BC w/o z loss' "
          f"is a separate BC trained with `include_latent_loss=False`. Training (what was not cached) and evaluation {eval_s:.0f} s.", "",
          "Rotation AP (%); the mean is the paper's Table 1 mean over 10/30/60° with its 95 % bootstrap interval over "
          "targets (one seed) or ± the standard deviation over training seeds:", ""]
    md += common.md_table(header, rows)
    md += ["", f"![ablations](exp_{common.result_name(args, generator, 'ablations')}.png)", "", "## Paper findings", ""] + [f"- {f}" for f in findings]
    md += ["", "## Honest differences", ""] + [f"- {n}" for n in common.honest_notes(args, generator)]
    md += ["- The paper's 'real' side is REAL275 photographs; here it is renders of unseen procedural instances "
           "(pybullet, other lighting), a much smaller gap."]
    result = {"command": command, "settings": vars(args), "seeds": seeds, "results": results, "findings": findings,
              "heldout": h_info, "training": training, "eval_seconds": eval_s}
    common.write_outputs(args, common.result_name(args, generator, "ablations"), result, md, fig)
    print("\n".join(findings))
    return 0


if __name__ == "__main__":
    sys.exit(main())
