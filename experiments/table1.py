"""The paper's Table 1 shape: rotation AP 10/30/60, translation AP and their means, per policy and test set.

Policies: the direct-regression baseline (the policy network trained on the episode start only, so it regresses
the state from the target alone; the paper's uses VGG features, which cannot be downloaded here), iNeRF-style GD
(the loss on a random patch of half the image side per step), GD (50 steps), GD with 32 starts and voting (Chen et al.; on the first ``--gd32-targets`` targets only),
BC (T = 1), DAgger (T = 10) and DAgger + 10 GD steps; SAC and SAC + GD when ``--sac-env-steps`` > 0 (the SAC
plugin trained for that many environment steps). Test sets: simulator targets of the shipped voxel mug generator
(azimuth +-90 deg, the mug prior; ``--full-azimuth`` for the circle) and renders of held-out procedural mug instances (``navpose data synth --purpose navigation``
under another seed: shapes the generator never saw), read through ``NavposeDataset`` with their ground-truth states.
Translation AP thresholds are in normalised image units (the paper's are cm on REAL275 / Cars):
0.02 / 0.05 / 0.1 of the (tx, ty, s) residual.

    python experiments/table1.py --quick
    python experiments/table1.py --targets 200 --gd32-targets 20 --heldout-instances 20
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from experiments import common  # noqa: E402

QUICK = {**common.TRAIN_QUICK, "targets": 20, "gd32_targets": 2, "heldout_instances": 6, "heldout_views": 4}
FULL = {**common.TRAIN_FULL, "targets": 200, "gd32_targets": 20, "heldout_instances": 20, "heldout_views": 10}
PAPER_CARS = {"gd": {"AP10": 21.3, "AP30": 33.7, "AP60": 37.4}, "gd32 (Chen)": {"AP10": 51.8, "AP30": 85.5, "AP60": 93.7},
              "dagger": {"AP10": 47.6, "AP30": 93.5, "AP60": 98.2}, "dagger+gd10": {"AP10": 65.3, "AP30": 94.1, "AP60": 98.8},
              "sac": {"AP10": 42.4, "AP30": 92.8, "AP60": 94.2}, "sac+gd10": {"AP10": 62.9, "AP30": 93.8, "AP60": 97.7}}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    common.add_common_args(p)
    p.add_argument("--gd32-targets", type=int, default=None, help="targets (per test set) for GD-32")
    p.add_argument("--heldout-instances", type=int, default=None)
    p.add_argument("--heldout-views", type=int, default=None)
    p.add_argument("--gd-steps", type=int, default=50)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = common.resolve(build_parser().parse_args(argv), QUICK, FULL)
    common.setup(args)
    command = common.command_line("table1.py", argv)
    generator = common.load_generator(args)
    bc, m_bc = common.trained_policy(args, generator, "bc")
    dagger, m_da = common.trained_policy(args, generator, "dagger")
    regression, m_rg = common.trained_policy(args, generator, "regression")
    patch = max(8, generator.image_size // 2)
    policies: dict[str, Any] = {"regression": regression,
                                f"inerf-gd (patch {patch})": common.gd_policy(generator, steps=args.gd_steps,
                                                                            full_azimuth=args.full_azimuth,
                                                                            patch_size=patch),
                                "gd": common.gd_policy(generator, steps=args.gd_steps, full_azimuth=args.full_azimuth),
                                "gd32": common.gd_policy(generator, starts=32, steps=args.gd_steps, full_azimuth=args.full_azimuth),
                                "bc": bc, "dagger": dagger, "dagger+gd10": common.with_steps(dagger, refine_steps=10)}
    training: dict[str, Any] = {"bc": m_bc, "dagger": m_da, "regression": m_rg}
    sac = common.trained_sac(args, generator)
    if sac is not None:
        policies["sac"], training["sac"] = sac
        hybrid = common.trained_sac(args, generator, refine_steps=10)
        assert hybrid is not None
        policies["sac+gd10"] = hybrid[0]
    # the paper's column order: baselines, GD variants, RL, IL, then the hybrids
    order = ["regression", f"inerf-gd (patch {patch})", "gd32", "gd", "sac", "bc", "dagger", "sac+gd10", "dagger+gd10"]
    policies = {k: policies[k] for k in order if k in policies}
    goals = common.simulator_goals(generator, args.targets, args.seed, args.full_azimuth)
    h_images, h_states, h_info = common.heldout_dataset(args, generator, args.heldout_instances, args.heldout_views)
    sets = {"simulator targets": (common.render(generator, goals), goals.pose),
            "held-out renders": (h_images, h_states)}
    table: dict[str, dict[str, dict[str, float]]] = {s: {} for s in sets}
    t0 = time.perf_counter()
    for set_name, (images, truth) in sets.items():
        for name, policy in policies.items():
            n = min(args.gd32_targets, images.shape[0]) if name == "gd32" else images.shape[0]
            r = common.navigate_batches(policy, images[:n], truth[:n], None, args.batch)
            table[set_name][name] = common.summary(r)
            col, az_s, el_s = common.collapsed(r["final"])
            table[set_name][name].update({"collapsed": col, "final_az_spread_deg": az_s, "final_el_spread_deg": el_s})
            s = table[set_name][name]
            print(f"[table1] {set_name} {name}: AP10/30/60 {s['AP_rot10']:.0f}/{s['AP_rot30']:.0f}/"
                  f"{s['AP_rot60']:.0f}, trans AP {s['mean_AP_trans']:.0f} ({s['n']} targets)")
    eval_s = time.perf_counter() - t0
    names = list(policies)
    metrics = [("AP_rot10", "AP 10°"), ("AP_rot30", "AP 30°"), ("AP_rot60", "AP 60°"), ("AP_trans0.02", "AP t0.02"),
               ("AP_trans0.05", "AP t0.05"), ("AP_trans0.1", "AP t0.1")]
    md = [f"# Table 1 shape: {generator.category}", "", f"Command: `{command}`", "",
          f"Generator `{common.generator_tag(args, generator)}`; BC / DAgger trained {args.rounds} rounds x "
          f"{args.samples_per_round} samples (azimuth {'full circle' if args.full_azimuth else '+-90 deg'}). Test sets: {args.targets} simulator targets (seed "
          f"{args.seed}) and {int(h_images.shape[0])} renders of {args.heldout_instances} held-out {generator.category} instances "
          f"(`{h_info['command']}`). GD-32 runs on the first {args.gd32_targets} targets of each set only (its row "
          f"is noisy). Translation thresholds in normalised image units. Evaluation {eval_s:.0f} s.", ""]
    for set_name in sets:
        md += [f"## {set_name}", ""]
        rows = []
        for key, lab in metrics:
            rows.append([lab] + [table[set_name][n][key] for n in names])
        rows.append(["mean AP rot"] + [table[set_name][n]["mean_AP_rot"] for n in names])
        rows.append(["mean AP trans"] + [table[set_name][n]["mean_AP_trans"] for n in names])
        rows.append(["targets"] + [table[set_name][n]["n"] for n in names])
        rows.append(["s / image"] + [f"{table[set_name][n]['seconds_per_image']:.3f}" for n in names])
        md += common.md_table(["metric"] + names, rows) + [""]
    md += ["Paper, Cars (GRAF), rotation AP 10/30/60: " + "; ".join(
        f"{k} {v['AP10']}/{v['AP30']}/{v['AP60']}" for k, v in PAPER_CARS.items()) + ".", ""]

    findings = []
    for set_name in sets:
        t = table[set_name]
        hy, da, gd = t["dagger+gd10"]["mean_AP_rot"], t["dagger"]["mean_AP_rot"], t["gd"]["mean_AP_rot"]
        findings.append(f"[{set_name}] IL beats GD from the mean pose (paper: GD 39.7 vs IL_DA 67.2 mean rot AP): "
                        f"DAgger {da:.1f} vs GD {gd:.1f} -> **{'held' if da > gd else 'not held'}**.")
        findings.append(f"[{set_name}] the hybrid is best or tied (paper: best mean rot AP, 70.0): DAgger+GD {hy:.1f}, "
                        f"best other {max(v['mean_AP_rot'] for k, v in t.items() if k != 'dagger+gd10'):.1f} -> "
                        f"**{'held' if hy >= max(v['mean_AP_rot'] for k, v in t.items() if k != 'dagger+gd10') - 2 else 'not held'}**.")
        findings.append(f"[{set_name}] the hybrid sharpens DAgger at AP10 (paper Cars 47.6 -> 65.3): "
                        f"{t['dagger']['AP_rot10']:.0f} -> {t['dagger+gd10']['AP_rot10']:.0f} -> "
                        f"**{'held' if t['dagger+gd10']['AP_rot10'] > t['dagger']['AP_rot10'] else 'not held'}**.")
        findings.append(f"[{set_name}] DAgger beats BC (paper's IL_DA over IL_BC): {da:.1f} vs "
                        f"{t['bc']['mean_AP_rot']:.1f} -> **{'held' if da > t['bc']['mean_AP_rot'] else 'not held'}**.")
        if "sac" in t:
            sa = t["sac"]["mean_AP_rot"]
            findings.append(f"[{set_name}] IL_DA performs similar to or better than RL at less training time (paper: "
                            f"IL_DA 6 h vs RL 25 h): DAgger {da:.1f} ({training['dagger']['train_seconds']:.0f} s) vs "
                            f"SAC {sa:.1f} ({training['sac']['train_seconds']:.0f} s) -> "
                            f"**{'held' if da >= sa - 2 else 'not held'}**.")
            findings.append(f"[{set_name}] GD refinement helps RL too (paper Cars SAC 42.4 -> 62.9 AP10): "
                            f"{t['sac']['AP_rot10']:.0f} -> {t['sac+gd10']['AP_rot10']:.0f} AP10 -> "
                            f"**{'held' if t['sac+gd10']['AP_rot10'] > t['sac']['AP_rot10'] else 'not held'}**.")
    held = table["held-out renders"]
    hy, g32 = held["dagger+gd10"], held["gd32"]
    ratio = g32["seconds_per_image"] / max(hy["seconds_per_image"], 1e-9)
    findings.append(f"[held-out renders] stretch goal (beat the paper's best mean AP_rot 70.0 and GD-32 at a fraction of "
                    f"its cost): DAgger+GD {hy['mean_AP_rot']:.1f} vs GD-32 {g32['mean_AP_rot']:.1f} ({g32['n']} targets) "
                    f"at 1/{ratio:.0f} of GD-32's time -> **"
                    f"{'held' if hy['mean_AP_rot'] > 70.0 and hy['mean_AP_rot'] > g32['mean_AP_rot'] else 'not held'}**.")
    for set_name in sets:
        for name, v in table[set_name].items():
            if v["collapsed"]:
                findings.append(f"[{set_name}] {name} collapsed: the same final rotation for every target (final azimuth "
                                f"spread {v['final_az_spread_deg']:.1f} deg, elevation {v['final_el_spread_deg']:.1f} deg).")
    md += ["## Paper findings", ""] + [f"- {f}" for f in findings]
    md += ["", f"![table1](exp_{common.result_name(args, generator, 'table1')}.png)", "", "## Honest differences", ""]
    md += [f"- {n}" for n in common.honest_notes(args, generator)]
    md += ["- Baselines: `regression` is navpose's policy network trained on (target, start rendering) pairs from the "
           "episode start only (`start_fraction` 1, T = 1), a direct regressor of the state from the target image; the "
           "paper's baseline regresses from VGG features (no weights can be downloaded here). `inerf-gd` is GD whose "
           "loss sees one random square patch (GRAF's scale-annealed sampler) per step instead of iNeRF's "
           "interest-point rays.",
           "- The second test set stands in for REAL275 / Cars images: unseen procedural instances rendered by "
           "pybullet, with ground truth from the renderer; the voxel generator only approximates them (z starts at 0, "
           "the shape is never matched exactly), so absolute APs are lower than on simulator targets.",
           "- SAC / SAC+GD: " + (f"the SAC plugin (privileged state critic, hindsight relabelling, 2 of 16 episodes "
                                  f"driven by the expert) trained from scratch for {args.sac_env_steps} environment steps "
                                  f"({training['sac']['train_seconds']:.0f} s, {training['sac'].get('updates', '?')} "
                                  "updates), T = 10 at inference; the paper trains it for 25 GPU hours."
                                  if sac else "not run (`--sac-env-steps 0`).")]
    plt = common.pyplot()
    fig, axes = plt.subplots(1, len(sets), figsize=(6 * len(sets), 3.8), sharey=True)
    width = 0.8 / 3
    for ax, set_name in zip(axes, sets):
        for j, (key, lab) in enumerate(metrics[:3]):
            ax.bar([i + (j - 1) * width for i in range(len(names))], [table[set_name][n][key] for n in names],
                   width, label=lab)
        ax.set_xticks(range(len(names)))
        ax.set_xticklabels(names, rotation=15, fontsize=8)
        ax.set_title(set_name)
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel("rotation AP (%)")
    axes[-1].legend(fontsize=8)
    fig.suptitle(f"Table 1 shape ({generator.category})")
    result = {"command": command, "settings": vars(args), "table": table, "heldout": h_info, "training": training,
              "findings": findings, "paper_cars": PAPER_CARS, "eval_seconds": eval_s}
    common.write_outputs(args, common.result_name(args, generator, "table1"), result, md, fig)
    print("\n".join(findings))
    return 0


if __name__ == "__main__":
    sys.exit(main())
