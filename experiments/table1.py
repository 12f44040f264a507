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

import numpy as np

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
    p.add_argument("--skip", default="", help="comma list of columns to leave out (regression, inerf-gd, gd32, bc), "
                   "when their training or evaluation cost does not fit; the results say which")
    p.add_argument("--name", default=None,
                   help="results name (exp_<name>.*; default table1[_<category>]); a run of other size beside the "
                        "category's Table 1 file (a name not starting with table1 stays out of experiments/summary.py)")
    p.add_argument("--gd32-sets", default="both", choices=("both", "held-out", "simulator"),
                   help="test sets GD-32 runs on (held-out / simulator: that set only, when its cost rules out both)")
    p.add_argument("--target-seed", type=int, default=None,
                   help="seed of the simulator targets (default: --seed); another one keeps the targets apart from "
                        "those a shipped policy was chosen on")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args = common.resolve(build_parser().parse_args(argv), QUICK, FULL)
    common.setup(args)
    command = common.command_line("table1.py", argv)
    generator = common.load_generator(args)
    skip = {c.strip() for c in args.skip.split(",") if c.strip()}
    unknown = skip - {"regression", "inerf-gd", "gd32", "bc"}
    if unknown:
        raise SystemExit(f"--skip: unknown column(s) {', '.join(sorted(unknown))}; choose from regression, inerf-gd, gd32, bc")
    training: dict[str, Any] = {}
    policies: dict[str, Any] = {}
    if "bc" not in skip:
        policies["bc"], training["bc"] = common.trained_policy(args, generator, "bc")
    dagger, training["dagger"] = common.trained_policy(args, generator, "dagger")
    if "regression" not in skip:
        policies["regression"], training["regression"] = common.trained_policy(args, generator, "regression")
    patch = max(8, generator.image_size // 2)
    if "inerf-gd" not in skip:
        policies[f"inerf-gd (patch {patch})"] = common.gd_policy(generator, steps=args.gd_steps,
                                                                 full_azimuth=args.full_azimuth, patch_size=patch)
    policies["gd"] = common.gd_policy(generator, steps=args.gd_steps, full_azimuth=args.full_azimuth)
    if "gd32" not in skip:
        policies["gd32"] = common.gd_policy(generator, starts=32, steps=args.gd_steps, full_azimuth=args.full_azimuth)
    policies.update({"dagger": dagger, "dagger+gd10": common.with_steps(dagger, refine_steps=10)})
    sac = common.trained_sac(args, generator)
    if sac is not None:
        policies["sac"], training["sac"] = sac
        hybrid = common.trained_sac(args, generator, refine_steps=10)
        assert hybrid is not None
        policies["sac+gd10"] = hybrid[0]
    # the paper's column order: baselines, GD variants, RL, IL, then the hybrids
    order = ["regression", f"inerf-gd (patch {patch})", "gd32", "gd", "sac", "bc", "dagger", "sac+gd10", "dagger+gd10"]
    policies = {k: policies[k] for k in order if k in policies}
    target_seed = args.seed if args.target_seed is None else args.target_seed
    goals = common.simulator_goals(generator, args.targets, target_seed, args.full_azimuth)
    h_images, h_states, h_info = common.heldout_dataset(args, generator, args.heldout_instances, args.heldout_views)
    sets = {"simulator targets": (common.render(generator, goals), goals.pose),
            "held-out renders": (h_images, h_states)}
    # ONE goal tensor per test set: every policy navigates all of it, GD-32 (costly) its first k targets; the
    # table of all targets leaves GD-32 out (when k < N), the matched table holds every policy on the first k
    raw: dict[str, dict[str, dict[str, Any]]] = {s: {} for s in sets}
    table: dict[str, dict[str, dict[str, Any]]] = {s: {} for s in sets}
    matched: dict[str, dict[str, dict[str, Any]]] = {s: {} for s in sets}
    k_of: dict[str, int] = {}
    t0 = time.perf_counter()
    gd32_on = {s: "gd32" in policies and (args.gd32_sets == "both" or s == {"held-out": "held-out renders",
                                                                            "simulator": "simulator targets"}[args.gd32_sets])
               for s in sets}
    for set_name, (images, truth) in sets.items():
        k = min(args.gd32_targets, images.shape[0]) if gd32_on[set_name] else images.shape[0]
        k_of[set_name] = k
        for name, policy in policies.items():
            if name == "gd32" and not gd32_on[set_name]:
                continue
            n = k if name == "gd32" else images.shape[0]
            r = common.navigate_batches(policy, images[:n], truth[:n], None, args.batch)
            raw[set_name][name] = r
            col, az_s, el_s = common.collapsed(r["final"])
            extra = {"collapsed": col, "final_az_spread_deg": az_s, "final_el_spread_deg": el_s}
            if n == images.shape[0]:
                table[set_name][name] = {**common.summary(r), **extra}
            matched[set_name][name] = {**common.summary(common.head(r, k)), **extra}
            s = matched[set_name][name] if name == "gd32" else table[set_name][name]
            print(f"[table1] {set_name} {name}: AP10/30/60 {s['AP_rot10']:.0f}/{s['AP_rot30']:.0f}/"
                  f"{s['AP_rot60']:.0f}, trans AP {s['mean_AP_trans']:.0f} ({s['n']} targets)")
    eval_s = time.perf_counter() - t0
    names = list(policies)
    metrics = [("AP_rot10", "AP 10°"), ("AP_rot30", "AP 30°"), ("AP_rot60", "AP 60°"), ("AP_trans0.02", "AP t0.02"),
               ("AP_trans0.05", "AP t0.05"), ("AP_trans0.1", "AP t0.1")]
    trained_here = sorted(n for n, m in training.items() if m.get("source") != "shipped")
    md = [f"# Table 1 shape: {generator.category}", "", f"Command: `{command}`", "",
          f"Commit: `{common.git_commit()}`.", "",
          f"Generator `{common.generator_tag(args, generator)}`; "
          + (f"the shipped policies (`--policy-weights shipped`; their recipe, not the quick "
             f"preset's): {common.shipped_recipe_text(training)}; trained here ({', '.join(trained_here)}): "
             f"{args.rounds} rounds x {args.samples_per_round} samples (+ {args.initial_samples} at round 0)"
             if common.shipped_weights(args) else
             f"BC / DAgger trained {args.rounds} rounds x {args.samples_per_round} samples")
          + f" (azimuth {'full circle' if args.full_azimuth else '+-90 deg'}). Test sets: {args.targets} simulator targets (seed "
          f"{target_seed}) and {int(h_images.shape[0])} renders of {args.heldout_instances} held-out {generator.category} instances "
          f"(`{h_info['command']}`). "
          + (f"GD-32 runs on the first {args.gd32_targets} targets of "
             f"{ {'both': 'each set', 'held-out': 'the held-out renders only (not on the simulator targets: its cost)', 'simulator': 'the simulator targets only (not on the held-out renders: its cost)'}[args.gd32_sets]}"
             ", so it is compared with the others on those matched targets only (second table of each set). "
             if "gd32" in policies else "GD-32 is not run (`--skip gd32`). ")
          + "APs in %, "
          "[95 % interval: Wilson for one threshold, bootstrap over targets for the means]; \"mean AP rot\" is the "
          "paper's Table 1 mean over 10/30/60°. Translation thresholds in normalised image units. "
          f"Evaluation {eval_s:.0f} s.", ""]

    def section(title: str, tab: dict[str, dict[str, Any]], cols: list[str]) -> list[str]:
        rows = []
        for key, lab in metrics:
            rows.append([lab] + [common.fmt_ap(tab[n], key) for n in cols])
        rows.append(["mean AP rot (10/30/60)"] + [common.fmt_ap(tab[n], "table1_mean_AP_rot") for n in cols])
        rows.append(["mean AP trans"] + [common.fmt_ap(tab[n], "mean_AP_trans") for n in cols])
        rows.append(["targets"] + [tab[n]["n"] for n in cols])
        rows.append(["s / image"] + [f"{tab[n]['seconds_per_image']:.3f}" for n in cols])
        rows.append(["CPU s / image"] + [f"{tab[n].get('cpu_seconds_per_image', float('nan')):.3f}" for n in cols])
        return [f"### {title}", ""] + common.md_table(["metric"] + cols, rows) + [""]

    for set_name in sets:
        md += [f"## {set_name}", ""]
        full_cols = [n for n in names if n in table[set_name]]
        set_cols = [n for n in names if n in matched[set_name]]
        if not gd32_on[set_name]:
            md += section(f"all {k_of[set_name]} targets, every policy but GD-32 (not run on this set)",
                          matched[set_name], set_cols)
            continue
        if len(full_cols) < len(names):
            md += section(f"all {sets[set_name][0].shape[0]} targets (GD-32 left out: it ran on the first "
                          f"{k_of[set_name]} only)", table[set_name], full_cols)
        md += section(f"the first {k_of[set_name]} targets, every policy (matched with GD-32)", matched[set_name], names)
    md += ["Paper, Cars (GRAF), rotation AP 10/30/60: " + "; ".join(
        f"{k} {v['AP10']}/{v['AP30']}/{v['AP60']}" for k, v in PAPER_CARS.items()) + ".", ""]

    out_name = args.name or common.result_name(args, generator, "table1")
    findings = []
    mean_key = "table1_mean_AP_rot"

    def claim(text: str, a: str, b: str, set_name: str, key: str = mean_key, margin: float = 0.0) -> str:
        d = common.paired(raw[set_name][a], raw[set_name][b], key)
        return f"{text}: {a} - {b} {common.diff_text(d)} -> **{common.verdict(d, margin)}**."

    for set_name in sets:
        t = raw[set_name]
        findings.append(f"[{set_name}] " + claim("IL beats GD from the mean pose (paper: GD 39.7 vs IL_DA 67.2 mean "
                                                 "rot AP)", "dagger", "gd", set_name))
        others = {n: common.summary(t[n])[mean_key] for n in t if n != "dagger+gd10"}
        best = max(others, key=others.get)
        findings.append(f"[{set_name}] " + claim("the hybrid is best or tied within 2 points (paper: best mean rot AP, "
                                                 f"70.0), against the best other ({best}, on their matched targets)",
                                                 "dagger+gd10", best, set_name, margin=2.0))
        findings.append(f"[{set_name}] " + claim("the hybrid sharpens DAgger at AP10 (paper Cars 47.6 -> 65.3)",
                                                 "dagger+gd10", "dagger", set_name, "AP_rot10"))
        if "bc" in t:
            findings.append(f"[{set_name}] " + claim("DAgger beats BC (paper's IL_DA over IL_BC)", "dagger", "bc", set_name))
        if "sac" in t:
            findings.append(f"[{set_name}] " + claim(
                "IL_DA performs similar to (within 2 points) or better than RL at less training time (paper: IL_DA "
                f"6 h vs RL 25 h; here DAgger {training['dagger']['train_seconds']:.0f} s, SAC "
                f"{training['sac']['train_seconds']:.0f} s"
                + (", the shipped files' recorded wall times" if common.shipped_weights(args) else "") + ")",
                "dagger", "sac", set_name, margin=2.0))
            findings.append(f"[{set_name}] " + claim("GD refinement helps RL too (paper Cars SAC 42.4 -> 62.9 AP10)",
                                                     "sac+gd10", "sac", set_name, "AP_rot10"))
    for set_name in sets:  # the hybrid against GD-32 on the targets GD-32 saw, and the time ratio (CPU and wall)
        if "gd32" not in raw[set_name]:
            continue
        hy, g32 = matched[set_name]["dagger+gd10"], matched[set_name]["gd32"]
        r_hy, r_32 = raw[set_name]["dagger+gd10"], raw[set_name]["gd32"]
        cpu = r_32["cpu_seconds_per_image"] / max(r_hy["cpu_seconds_per_image"], 1e-9)
        wall = r_32["seconds_per_image"] / max(r_hy["seconds_per_image"], 1e-9)
        d = common.paired(r_hy, r_32, "AP_rot30")
        findings.append(f"[{set_name}] DAgger+GD vs GD-32 on the {hy['n']} targets GD-32 saw: AP30 "
                        f"{common.fmt_ap(hy, 'AP_rot30')} vs {common.fmt_ap(g32, 'AP_rot30')}, hybrid - GD-32 "
                        f"{common.diff_text(d)} ({common.verdict(d)} that the hybrid is better; "
                        f"{'held' if common.verdict(d, 2.0) == 'held' else 'not held'} that it is within 2 points or "
                        f"better); CPU time per image {r_hy['cpu_seconds_per_image']:.2f} s vs "
                        f"{r_32['cpu_seconds_per_image']:.1f} s: 1/{cpu:.0f} of GD-32's (wall 1/{wall:.0f}).")
    findings += issue20_findings(raw)
    held = "held-out renders"
    if "gd32" in raw[held]:
        hy, g32 = matched[held]["dagger+gd10"], matched[held]["gd32"]
        ratio = g32["seconds_per_image"] / max(table[held]["dagger+gd10"]["seconds_per_image"], 1e-9)
        d = common.paired(raw[held]["dagger+gd10"], raw[held]["gd32"], mean_key)
        above70 = hy[f"{mean_key}_ci95"][0] > 70.0
        beats = common.verdict(d) == "held"
        findings.append(f"[{held}] stretch goal (beat the paper's best mean AP_rot 70.0 and GD-32 at a fraction of "
                        f"its cost): DAgger+GD {common.fmt_ap(hy, mean_key)} on the {hy['n']} targets GD-32 saw, vs "
                        f"GD-32 {common.fmt_ap(g32, mean_key)}; hybrid - GD-32 {common.diff_text(d)}, at 1/{ratio:.0f} "
                        f"of GD-32's time -> **{'held' if above70 and beats else 'not held'}** (held needs the "
                        "hybrid's interval above 70 and its paired difference to GD-32 above 0).")
    for set_name in sets:
        for name, v in matched[set_name].items():
            v = table[set_name].get(name, v)
            if v["collapsed"]:
                findings.append(f"[{set_name}] {name} collapsed: the same final rotation for every target (final azimuth "
                                f"spread {v['final_az_spread_deg']:.1f} deg, elevation {v['final_el_spread_deg']:.1f} deg).")
    md += ["## Paper findings", "", "Each finding states the paired difference (percentage points, paired-bootstrap "
           "95 % interval over the matched targets): **held** when the interval lies above 0 (above -2 for a "
           "'tied within 2 points' claim), **not held** when it lies below, **not resolved** when it straddles "
           f"or fewer than {common.MIN_MATCHED_TARGETS} matched targets back it.", ""]
    md += [f"- {f}" for f in findings]
    md += ["", f"![table1](exp_{out_name}.png)", "", "## Honest differences", ""]
    if skip:
        md += [f"- Columns left out (`--skip {args.skip}`): {', '.join(sorted(skip))}: their training or evaluation "
               "cost did not fit this run's CPU budget; no finding involving them is stated."]
    md += [f"- {n}" for n in common.honest_notes(args, generator)]
    md += ["- Baselines: `regression` is navpose's policy network trained on (target, start rendering) pairs from the "
           "episode start only (`start_fraction` 1, T = 1), a direct regressor of the state from the target image; the "
           "paper's baseline regresses from VGG features (no weights can be downloaded here). `inerf-gd` is GD whose "
           "loss sees one random square patch (GRAF's scale-annealed sampler) per step instead of iNeRF's "
           "interest-point rays.",
           "- The second test set stands in for REAL275 / Cars images: unseen procedural instances rendered by "
           "pybullet, with ground truth from the renderer; the generator only approximates them (z starts at 0, "
           "the shape is never matched exactly), so absolute APs are lower than on simulator targets.",
           "- SAC / SAC+GD: " + (f"the SAC plugin (privileged state critic, hindsight relabelling, 2 of 16 episodes "
                                  f"driven by the expert) trained from scratch for "
                                  f"{training['sac'].get('env_steps') or args.sac_env_steps} environment steps "
                                  f"({training['sac']['train_seconds']:.0f} s, {training['sac'].get('updates', '?')} "
                                  "updates"
                                  + ("; the shipped file, its recorded wall time" if common.shipped_weights(args) else "")
                                  + "), T = 10 at inference; the paper trains it for 25 GPU hours."
                                  if sac else "not run (`--sac-env-steps 0`).")]
    plt = common.pyplot()
    fig, axes = plt.subplots(1, len(sets), figsize=(6 * len(sets), 3.8), sharey=True)
    width = 0.8 / 3
    for ax, set_name in zip(axes, sets):
        cols = [n for n in names if n in matched[set_name]]
        for j, (key, lab) in enumerate(metrics[:3]):
            vals = [matched[set_name][n] for n in cols]
            ax.bar([i + (j - 1) * width for i in range(len(cols))], [v[key] for v in vals], width, label=lab,
                   yerr=[[v[key] - v[f"{key}_ci95"][0] for v in vals], [v[f"{key}_ci95"][1] - v[key] for v in vals]],
                   capsize=2)
        ax.set_xticks(range(len(cols)))
        ax.set_xticklabels(cols, rotation=15, fontsize=8)
        ax.set_title(set_name)
        ax.grid(axis="y", alpha=0.3)
    axes[0].set_ylabel("rotation AP (%)")
    axes[-1].legend(fontsize=8)
    fig.suptitle(f"Table 1 shape ({generator.category}; matched targets, 95 % intervals)")
    per_target = {set_name: {name: {"rot_err_deg": r["rot"], "trans_err": r["trans"], "final": r["final"]}
                             for name, r in raw[set_name].items()} for set_name in sets}
    result = {"command": command, "commit": common.git_commit(), "settings": vars(args), "ap_unit": "percent",
              "table": table, "table_matched": matched, "matched_targets": k_of, "per_target": per_target,
              "heldout": h_info, "training": training, "policy_weights": args.policy_weights, "target_seed": target_seed,
              "findings": findings, "paper_cars": PAPER_CARS, "eval_seconds": eval_s}
    common.write_outputs(args, out_name, result, md, fig)
    print("\n".join(findings))
    return 0


ISSUE20_TARGETS = {  # test set -> (policy, margin in points): "policy - GD-32 > -margin" on GD-32's targets
    "simulator targets": (("dagger", 3.0),),
    "held-out renders": (("dagger", 5.0), ("dagger+gd10", 0.0)),
}


def issue20_findings(raw: dict[str, dict[str, dict[str, Any]]]) -> list[str]:
    """Issue 20's targets against GD-32, paired on the targets GD-32 saw: DAgger alone within 3 points of GD-32's
    Table 1 mean AP_rot at <= 1/100 of its CPU time (simulator targets); DAgger alone >= GD-32 - 5 and DAgger+GD
    >= GD-32 (held-out renders). **held** only when the paired interval lies above -margin (:func:`common.verdict`)."""
    out = []
    for set_name, goals in ISSUE20_TARGETS.items():
        r = raw.get(set_name, {})
        if "gd32" not in r:
            continue
        for name, margin in goals:
            if name not in r:
                continue
            d = common.paired(r[name], r["gd32"], "table1_mean_AP_rot")
            a = 100 * float(np.mean(common.per_target(common.head(r[name], d.n), "table1_mean_AP_rot")))
            g = 100 * float(np.mean(common.per_target(r["gd32"], "table1_mean_AP_rot")))
            text = (f"[{set_name}] issue 20 target, {name} >= GD-32 - {margin:g} points (Table 1 mean AP_rot): "
                    f"{a:.1f} vs {g:.1f}, {name} - gd32 {common.diff_text(d)} -> **{common.verdict(d, margin)}**")
            if set_name == "simulator targets":
                ratio = r["gd32"]["cpu_seconds_per_image"] / max(r[name]["cpu_seconds_per_image"], 1e-9)
                text += (f"; CPU time per image {r[name]['cpu_seconds_per_image']:.3f} s vs "
                         f"{r['gd32']['cpu_seconds_per_image']:.1f} s: 1/{ratio:.0f} of GD-32's "
                         f"(<= 1/100: {'met' if ratio >= 100 else 'not met'})")
            out.append(text + ".")
    return out


if __name__ == "__main__":
    sys.exit(main())
