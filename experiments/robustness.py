"""Robustness to perturbed targets (the paper's Fig. 3c), and DAgger trained with augmentation.

The target images (simulator targets of the shipped voxel mug generator, azimuth +-90 deg: its prior) are perturbed by one of
navpose's kornia augmentations (``navpose_core.data.augment``) at three strengths: brightness (additive delta
U(-s, s) in the [-1, 1] range), occlusion (one white rectangle of area 2 %..2 + 40 s %) and shift (content moved by
up to 0.2 s normalised units; the ground-truth rotation is unchanged). The perturbation of every image is seeded,
so all policies see identical images. Rotation AP30 (and AP10) of GD (50 steps), DAgger (T = 10), DAgger + 10 GD
steps, and a DAgger trained with the same three augmentations (``augment=True``, strength 0.5) vs without.

    python experiments/robustness.py --quick
    python experiments/robustness.py --targets 100
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from experiments import common  # noqa: E402

QUICK = {**common.TRAIN_QUICK, "targets": 12, "strengths": "0.33,0.67,1.0"}
FULL = {**common.TRAIN_FULL, "targets": 100, "strengths": "0.33,0.67,1.0"}
KINDS = ("brightness", "occlusion", "shift")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    common.add_common_args(p)
    p.add_argument("--strengths", default=None, help="comma list of perturbation strengths in (0, 1]")
    p.add_argument("--gd-steps", type=int, default=50)
    return p


def perturb(images: torch.Tensor, kind: str, strength: float, seed: int) -> torch.Tensor:
    from navpose_core.data.augment import make_augmentation

    aug = make_augmentation(**{kind: strength}, seed=seed)
    with torch.no_grad():
        return aug(images.clone())


def main(argv: Sequence[str] | None = None) -> int:
    args = common.resolve(build_parser().parse_args(argv), QUICK, FULL)
    common.setup(args)
    command = common.command_line("robustness.py", argv)
    generator = common.load_generator(args)
    strengths = [float(s) for s in args.strengths.split(",")]
    dagger, m_d = common.trained_policy(args, generator, "dagger")
    # the aug-trained DAgger is trained with the DAgger it is compared with's sizes (the shipped recipe with
    # --policy-weights shipped), so the two differ in the augmentation only
    aug_args = common.shipped_recipe_args(args, m_d) if m_d.get("source") == "shipped" else args
    dagger_aug, m_a = common.trained_policy(aug_args, generator, "dagger_aug")
    policies: dict[str, Any] = {
        "gd": common.gd_policy(generator, steps=args.gd_steps, full_azimuth=args.full_azimuth),
        "dagger": dagger,
        "dagger+gd": common.with_steps(dagger, refine_steps=10),
        "dagger (aug-trained)": common.with_steps(dagger_aug),
    }
    training: dict[str, Any] = {"dagger": m_d, "dagger_aug": m_a}
    sac = common.trained_sac(args, generator)
    if sac is not None:  # the paper's RL, trained without augmentation like DAgger
        policies["rl (sac)"], training["sac"] = sac
    goals = common.simulator_goals(generator, args.targets, args.seed, args.full_azimuth)
    clean = common.render(generator, goals)
    conditions: list[tuple[str, float]] = [("clean", 0.0)] + [(k, s) for k in KINDS for s in strengths]
    table: dict[str, dict[str, dict[str, Any]]] = {n: {} for n in policies}
    hits30: dict[str, dict[str, Any]] = {n: {} for n in policies}  # per-target AP30 hits (same targets everywhere)
    examples = []
    t0 = time.perf_counter()
    for ci, (kind, s) in enumerate(conditions):
        images = clean if kind == "clean" else perturb(clean, kind, s, seed=1000 * args.seed + ci)
        examples.append(images[0])
        key = "clean" if kind == "clean" else f"{kind} {s:g}"
        for name, policy in policies.items():
            r = common.navigate_batches(policy, images, goals.pose, None, args.batch)
            (ap10, ci10), (ap30, ci30) = common.rotation_ap(r["rot"], 10), common.rotation_ap(r["rot"], 30)
            table[name][key] = {"AP10": ap10, "AP10_ci95": ci10, "AP30": ap30, "AP30_ci95": ci30,
                                "median_deg": common.summary(r)["rot_err_median_deg"],
                                "collapsed": common.collapsed(r["final"])[0]}
            hits30[name][key] = common.per_target(r, "AP_rot30")
        print(f"[robustness] {key}: " + ", ".join(f"{n} {table[n][key]['AP30']:.0f}" for n in policies))
    eval_s = time.perf_counter() - t0
    keys = list(table["gd"])

    # ---- findings: every condition perturbs the same targets, so drops are compared target by target
    def drop(name: str, kind: str) -> float:
        ks = [k for k in keys if k.startswith(kind)]
        return table[name]["clean"]["AP30"] - sum(table[name][k]["AP30"] for k in ks) / len(ks)

    def drop_per_target(name: str, kind: str) -> Any:
        ks = [k for k in keys if k.startswith(kind)]
        return hits30[name]["clean"] - sum(hits30[name][k] for k in ks) / len(ks)

    def less_drop(a: str, b: str, kind: str) -> str:
        """"a's AP30 drops less than b's under kind": paired difference drop(b) - drop(a) on the same targets."""
        d = common.paired(drop_per_target(b, kind), drop_per_target(a, kind), "")
        return f"drop({b}) - drop({a}) {common.diff_text(d)} -> **{common.verdict(d)}**"

    findings = []
    for kind in ("brightness", "shift"):
        g, d = drop("gd", kind), drop("dagger", kind)
        findings.append(f"GD more robust than DAgger to {kind} (paper): mean AP30 drop from clean GD {g:.0f} vs "
                        f"DAgger {d:.0f} points; {less_drop('gd', 'dagger', kind)}.")
        if "rl (sac)" in policies:
            r = drop("rl (sac)", kind)
            findings.append(f"GD more robust than RL to {kind} (paper): drop GD {g:.0f} vs SAC {r:.0f} points; "
                            f"{less_drop('gd', 'rl (sac)', kind)}.")
    occ = {n: common.paired(hits30[n]["clean"], sum(hits30[n][k] for k in keys if k.startswith("occlusion"))
                            / len([k for k in keys if k.startswith("occlusion")]), "") for n in policies}
    occ_verdicts = {n: common.verdict(d).split(" (")[0] for n, d in occ.items()}
    findings.append("All policies suffer from occlusion (paper): AP30 drop " +
                    ", ".join(f"{n} {common.diff_text(d)}" for n, d in occ.items()) +
                    f" -> **{'held' if all(v == 'held' for v in occ_verdicts.values()) else 'not held' if any(v == 'not held' for v in occ_verdicts.values()) else 'not resolved'}**.")
    gains = {k: common.paired(drop_per_target("dagger", k), drop_per_target("dagger (aug-trained)", k), "")
             for k in KINDS}
    total = common.paired(sum(drop_per_target("dagger", k) for k in KINDS),
                          sum(drop_per_target("dagger (aug-trained)", k) for k in KINDS), "")
    findings.append("Augmented training helps DAgger (paper's expectation, not measured there): the drop is smaller by " +
                    ", ".join(f"{k} {common.diff_text(v)}" for k, v in gains.items()) +
                    f"; summed over the kinds {common.diff_text(total)} -> **{common.verdict(total)}**; clean AP30 "
                    f"{table['dagger (aug-trained)']['clean']['AP30']:.0f} (aug) vs {table['dagger']['clean']['AP30']:.0f}.")
    for n in policies:
        if table[n]["clean"]["collapsed"]:
            findings.append(f"{n} collapsed (the same final rotation for every clean target): its robustness numbers "
                            "are meaningless.")
    findings.append(f"Noise: {args.targets} targets per condition; every comparison above is the paired difference on "
                    "the same targets with its paired-bootstrap 95 % interval: **held** only when the interval lies "
                    "above 0, **not held** when below, **not resolved** when it straddles 0.")

    # ---- plot
    plt = common.pyplot()
    fig, axes = plt.subplots(1, 4, figsize=(15, 3.6), gridspec_kw={"width_ratios": [3, 3, 3, 2.2]})
    for ax, kind in zip(axes[:3], KINDS):
        xs = [0.0] + strengths
        for name in policies:
            ys = [table[name]["clean"]["AP30"]] + [table[name][f"{kind} {s:g}"]["AP30"] for s in strengths]
            ax.plot(xs, ys, marker="o", label=name)
        ax.set_title(f"{kind}")
        ax.set_xlabel("strength")
        ax.set_ylim(-3, 103)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("rotation AP30 (%)")
    axes[2].legend(fontsize=8)
    k = len(strengths)
    ex = torch.stack([examples[0]] + [examples[1 + k * i + k - 1] for i in range(3)])  # clean + strongest of each
    grid = ((ex.permute(0, 2, 3, 1).clamp(-1, 1) + 1) / 2).numpy()
    axes[3].imshow(__import__("numpy").concatenate(list(grid), axis=1))
    axes[3].set_title("clean | bright | occl | shift (s=max)", fontsize=8)
    axes[3].axis("off")
    fig.suptitle(f"Robustness ({generator.category}, {args.targets} targets per condition)")

    def cell(e: dict[str, Any]) -> str:
        return f"{e['AP30']:.0f} [{e['AP30_ci95'][0]:.0f}, {e['AP30_ci95'][1]:.0f}] ({e['AP10']:.0f})"

    rows = [[k] + [cell(table[n][k]) for n in policies] for k in keys]
    md = [f"# Robustness to perturbed targets (paper Fig. 3c): {generator.category}", "", f"Command: `{command}`", "",
          f"{args.targets} simulator targets of `{common.generator_tag(args, generator)}` (azimuth "
          f"{'full circle' if args.full_azimuth else '+-90 deg'}, seed {args.seed}), perturbed with `navpose_core.data.augment.make_augmentation(<kind>=s, seed=...)`. "
          + (f"DAgger and SAC: the shipped policies (`--policy-weights shipped`: {common.shipped_recipe_text(training)}); "
             f"the aug-trained DAgger trained here with the shipped DAgger's recipe ({aug_args.initial_samples} + "
             f"{aug_args.rounds} x {aug_args.samples_per_round} samples, {aug_args.passes} passes, seed {args.seed})"
             if common.shipped_weights(args) else
             f"Policies trained {args.rounds} rounds x {args.samples_per_round} samples")
          + "; the aug-trained DAgger saw "
          f"brightness + occlusion + shift at strength {common.AUGMENT_STRENGTH} on every training target. "
          f"Evaluation {eval_s:.0f} s.", "", "Rotation AP30 [95 % Wilson interval] (AP10), %:", ""]
    md += common.md_table(["condition"] + list(policies), rows)
    md += ["", f"![robustness](exp_{common.result_name(args, generator, 'robustness')}.png)", "", "## Paper findings", ""] + [f"- {f}" for f in findings]
    md += ["", "## Honest differences", ""] + [f"- {n}" for n in common.honest_notes(args, generator)]
    md += ["- The paper evaluates laptop renders and a VGG perceptual loss for GD (it attributes GD's robustness to "
           f"VGG's ImageNet features); here {generator.category} simulator targets and SSIM+L1. The paper's IL/RL had "
           "no augmentation; "
           "the aug-trained column is the experiment the paper proposes but did not run."]
    result = {"command": command, "settings": vars(args), "table": table, "findings": findings,
              "training": training, "policy_weights": args.policy_weights, "eval_seconds": eval_s}
    common.write_outputs(args, common.result_name(args, generator, "robustness"), result, md, fig)
    print("\n".join(findings))
    return 0


if __name__ == "__main__":
    sys.exit(main())
