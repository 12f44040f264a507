"""Convergence w.r.t. initialisation (the paper's Fig. 3a).

For every relative azimuth between the start state and the target (10 to 180 degrees in 10-degree steps; with
``--quick`` every 30 degrees) each target's start is its own ground-truth pose with the azimuth turned by that
angle (sign alternating over the targets), the same elevation, in-plane rotation and translation (relative
translation fixed at zero) and the mean latent z = 0. Rotation AP at 10 and 30 degrees per policy: GD (50 Adam
steps), BC (T = 1), DAgger (T = 10) and DAgger + 10 GD steps, on simulator targets of the shipped voxel mug
generator over the full azimuth circle. The same targets serve every angle.

    python experiments/convergence.py --quick
    python experiments/convergence.py                  # all 18 angles, more targets
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Sequence
from typing import Any

import torch

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[1]))
from experiments import common  # noqa: E402
from navpose_core.state import NavState, wrap_angle

QUICK = {**common.TRAIN_QUICK, "full_azimuth": True, "targets": 16, "angle_step": 30, "policies": "gd,bc,dagger,dagger+gd"}
FULL = {**common.TRAIN_FULL, "full_azimuth": True, "targets": 40, "angle_step": 10, "policies": "gd,bc,dagger,dagger+gd"}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    common.add_common_args(p)
    p.add_argument("--angle-step", type=int, default=None, help="degrees between tested relative azimuths")
    p.add_argument("--policies", default=None, help="comma list of gd, bc, dagger, dagger+gd, sac (needs --sac-env-steps)")
    p.add_argument("--gd-steps", type=int, default=50)
    p.add_argument("--target-seed", type=int, default=None,
                   help="seed of the simulator targets (default: --seed); another one keeps the targets apart from "
                        "those a shipped policy was chosen on")
    return p


def offset_starts(goals: NavState, degrees: float) -> NavState:
    """The goals with the azimuth turned by +-degrees (alternating), z = 0."""
    n = goals.batch_size
    sign = torch.ones(n)
    sign[1::2] = -1.0
    az = wrap_angle(goals.rotation[:, :1] + sign[:, None] * math.radians(degrees))
    rot = torch.cat([az, goals.rotation[:, 1:]], dim=1)
    return NavState(rot, goals.translation.clone(), torch.zeros_like(goals.latent))


def make_policies(args: argparse.Namespace, generator: Any) -> tuple[dict[str, Any], dict[str, Any]]:
    names = [s.strip() for s in args.policies.split(",") if s.strip()]
    policies: dict[str, Any] = {}
    training: dict[str, Any] = {}
    for name in names:
        if name == "gd":
            policies[name] = common.gd_policy(generator, steps=args.gd_steps, full_azimuth=True)
        elif name in ("bc", "dagger"):
            policies[name], training[name] = common.trained_policy(args, generator, name)
        elif name == "dagger+gd":
            base, training["dagger"] = common.trained_policy(args, generator, "dagger")
            policies[name] = common.with_steps(base, refine_steps=10)
        elif name == "sac":  # the paper's RL, trained over the full circle like the others here
            sac = common.trained_sac(args, generator)
            if sac is None:
                raise SystemExit("policy 'sac' needs --sac-env-steps > 0 and the SAC plugin (navpose-policy-sac)")
            policies[name], training[name] = sac
        else:
            raise SystemExit(f"unknown policy {name!r}")
    return policies, training


def main(argv: Sequence[str] | None = None) -> int:
    args = common.resolve(build_parser().parse_args(argv), QUICK, FULL)
    if not args.full_azimuth:
        raise SystemExit("convergence needs --full-azimuth: relative azimuths up to 180 deg")
    common.setup(args)
    command = common.command_line("convergence.py", argv)
    generator = common.load_generator(args)
    policies, training = make_policies(args, generator)
    target_seed = args.seed if args.target_seed is None else args.target_seed
    goals = common.simulator_goals(generator, args.targets, target_seed)
    images = common.render(generator, goals)
    angles = list(range(args.angle_step, 181, args.angle_step))
    if angles[-1] != 180:
        angles.append(180)
    curves: dict[str, dict[str, list[Any]]] = {n: {"AP10": [], "AP10_ci95": [], "AP30": [], "AP30_ci95": [],
                                                   "median": [], "seconds": []} for n in policies}
    hits: dict[str, dict[str, list[Any]]] = {n: {"AP10": [], "AP30": []} for n in policies}  # per target, per angle
    spread: dict[str, list[float]] = {}
    t_all = time.perf_counter()
    for deg in angles:
        starts = offset_starts(goals, deg)
        for name, policy in policies.items():
            r = common.navigate_batches(policy, images, goals.pose, starts, args.batch)
            for thr in (10, 30):
                value, ci = common.rotation_ap(r["rot"], thr)
                curves[name][f"AP{thr}"].append(value)
                curves[name][f"AP{thr}_ci95"].append(ci)
                hits[name][f"AP{thr}"].append(common.per_target(r, f"AP_rot{thr}"))
            curves[name]["median"].append(common.summary(r)["rot_err_median_deg"])
            curves[name]["seconds"].append(r["seconds_per_image"])
            if deg == angles[-1]:
                spread[name] = list(common.collapsed(r["final"]))
        print(f"[convergence] {deg:3d} deg: " + ", ".join(
            f"{n} {c['AP10'][-1]:.0f}/{c['AP30'][-1]:.0f}" for n, c in curves.items()))
    eval_s = time.perf_counter() - t_all

    # ---- findings
    near = [i for i, a in enumerate(angles) if a <= 40] or [0]
    far = [i for i, a in enumerate(angles) if a >= 120] or [len(angles) - 1]

    def mean(xs: list[float], idx: list[int]) -> float:
        return sum(xs[i] for i in idx) / len(idx)

    stats = {n: {k: {"near": mean(c[k], near), "far": mean(c[k], far)} for k in ("AP10", "AP30")}
             for n, c in curves.items()}
    def per_target_mean(name: str, key: str, idx: list[int]) -> Any:
        return sum(hits[name][key][i] for i in idx) / len(idx)  # the same targets at every start angle

    flat_margin = 10.0  # points: "flat" = the near - far interval inside +-10 points
    findings = []
    if "gd" in stats:
        g = stats["gd"]["AP30"]
        d = common.paired(per_target_mean("gd", "AP30", near), per_target_mean("gd", "AP30", far))
        findings.append(f"GD degrades with distance from the start: AP30 {g['near']:.0f} at <= 40 deg vs "
                        f"{g['far']:.0f} at >= 120 deg; near - far {common.diff_text(d)} -> "
                        f"**{common.verdict(d)}**.")
    for n in ("bc", "dagger", "dagger+gd", "sac"):
        if n in stats:
            s30 = stats[n]["AP30"]
            d = common.paired(per_target_mean(n, "AP30", near), per_target_mean(n, "AP30", far))
            flat = -flat_margin < 100 * d.low and 100 * d.high < flat_margin
            level = (s30["near"] + s30["far"]) / 2
            changed = common.verdict(d)  # "held" / "not held": the interval excludes 0, the AP30 did change
            if d.n < common.MIN_MATCHED_TARGETS:
                verdict = changed  # not resolved: too few targets
            elif flat:
                verdict = ("held" if level >= 50 else
                           "not held: flat, but only at a low level (the paper's IL is flat at a high AP30)")
            else:
                verdict = "not held" if changed in ("held", "not held") else "not resolved"
            findings.append(f"{n} stays flat (paper: RL / IL unaffected by the start): AP30 {s30['near']:.0f} at "
                            f"<= 40 deg vs {s30['far']:.0f} at >= 120 deg; near - far {common.diff_text(d)} -> "
                            f"**{verdict}** (flat = the interval inside +-{flat_margin:.0f} points; not held = it "
                            "excludes 0).")
    if "gd" in stats and "dagger" in stats:
        g10, d10 = stats["gd"]["AP10"]["near"], stats["dagger"]["AP10"]["near"]
        d = common.paired(per_target_mean("gd", "AP10", near), per_target_mean("dagger", "AP10", near))
        findings.append(f"GD is the most precise from a good start (paper: best AP10 in [10, 40] deg): GD AP10 "
                        f"{g10:.0f} vs DAgger {d10:.0f} near the target; GD - DAgger {common.diff_text(d)} -> "
                        f"**{common.verdict(d)}**.")
    if "bc" in stats and "dagger" in stats:
        b, dd = stats["bc"]["AP30"], stats["dagger"]["AP30"]
        avg_b, avg_d = (b["near"] + b["far"]) / 2, (dd["near"] + dd["far"]) / 2
        both = near + far
        d = common.paired(per_target_mean("dagger", "AP30", both), per_target_mean("bc", "AP30", both))
        findings.append(f"DAgger beats BC at AP30 (paper: IL_DA superior, IL_BC less competitive): DAgger "
                        f"{avg_d:.0f} vs BC {avg_b:.0f}; DAgger - BC {common.diff_text(d)} -> **{common.verdict(d)}**.")

    for n, (col, az_s, el_s) in spread.items():
        if col:
            findings.append(f"{n} collapsed: its final rotation is the same for every target (spread of the final "
                            f"azimuth {az_s:.1f} deg, elevation {el_s:.1f} deg at 180 deg), so its APs are chance level.")

    # ---- plot
    plt = common.pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8), sharey=True)
    for ax, key in zip(axes, ("AP10", "AP30")):
        for name, c in curves.items():
            ax.plot(angles, c[key], marker="o", label=name)
        ax.set_xlabel("relative azimuth start -> target (deg)")
        ax.set_title(f"rotation AP at {key[2:]} deg")
        ax.set_xticks(angles if len(angles) <= 9 else angles[::2])
        ax.set_ylim(-3, 103)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("AP (%)")
    axes[1].legend()
    fig.suptitle(f"Convergence w.r.t. initialisation ({generator.category}, {args.targets} targets per angle)")

    # ---- outputs
    rows = []
    for i, deg in enumerate(angles):
        rows.append([deg] + [f"{curves[n]['AP10'][i]:.0f} / {curves[n]['AP30'][i]:.0f} "
                             f"[{curves[n]['AP30_ci95'][i][0]:.0f}, {curves[n]['AP30_ci95'][i][1]:.0f}]" for n in curves])
    md = [f"# Convergence w.r.t. initialisation (paper Fig. 3a): {generator.category}", "",
          f"Command: `{command}`", "",
          f"Simulator targets of `{common.generator_tag(args, generator)}` over the full azimuth circle "
          f"({args.targets} targets, seed {target_seed}; the same targets at every angle). Start = the target's own "
          "pose with the azimuth turned by the angle (sign alternating), same elevation / in-plane / translation, "
          f"z = 0. GD: {args.gd_steps} Adam steps; BC T = 1; DAgger T = 10; DAgger+GD = DAgger then 10 GD steps. "
          + (f"Shipped policies (`--policy-weights shipped`): {common.shipped_recipe_text(training)}; trained here: "
             f"{', '.join(sorted(n for n, m in training.items() if m.get('source') != 'shipped')) or 'none'}"
             if common.shipped_weights(args) else "Trained policies")
          + f" ({args.rounds} rounds x {args.samples_per_round} samples). Evaluation took "
          f"{eval_s:.0f} s on {args.threads} thread(s).", "",
          "Rotation AP10 / AP30 [AP30's 95 % Wilson interval] (%) per relative azimuth:", ""]
    md += common.md_table(["rel. azimuth (deg)"] + list(curves), rows)
    md += ["", f"![convergence](exp_{common.result_name(args, generator, 'convergence')}.png)", "", "## Paper findings", ""]
    md += [f"- {f}" for f in findings]
    md += ["", "Note: the learned policies ignore the start here only partly: their first observation is the "
           "rendering of the start state, so a start closer to the target still changes their input. "
           "A policy step turns each angle by at most 90 deg (`ANGLE_ACTION_SCALE`), so BC (T = 1) cannot come within "
           "30 deg of a target 120 deg or more away: its AP30 there is 0 by construction, not by learning; "
           "DAgger's T = 10 damped steps (0.6^k) reach 90 x (1 - 0.6^10) / 0.4 = 225 deg at most.", "",
           "## Honest differences", ""] + [f"- {n}" for n in common.honest_notes(args, generator)]
    result = {"command": command, "settings": vars(args), "angles_deg": angles, "curves": curves, "stats": stats,
              "findings": findings, "final_rotation_spread_deg": spread, "training": training, "eval_seconds": eval_s,
              # per policy, threshold and angle: each target's hit (0/1), the same targets at every angle
              "per_target_hits": {n: {k: [[int(x) for x in v] for v in h[k]] for k in h} for n, h in hits.items()}}
    common.write_outputs(args, common.result_name(args, generator, "convergence"), result, md, fig)
    print("\n".join(findings))
    return 0


if __name__ == "__main__":
    sys.exit(main())
