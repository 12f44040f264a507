"""Benchmark: DAgger trained on generator images only (the paper) vs a mix with rendered training instances.

The paper's policy learns from the generator's images only; on renders of unseen instances it falls behind GD-32.
navpose's renderer makes posed images of *training* instances with exact poses, so the expert can label them
(pose exactly; their z is unknown and left out of the loss). Variants, all with the quick preset of the
experiments (4096 initial samples + 4 rounds x 1024, 3 passes, T = 10, azimuth +-90 deg, training seed 0, the
same initial weights), one training at a time on one thread:

* ``paper``: generator images only (the experiments' ``dagger``);
* ``mix+colour``: half of every round's targets are renders of training instances (``--policy.rendered_targets``,
  ``rendered_fraction`` 0.5), every target colour/lighting-augmented (``colour_augment`` 0.5);
* ``mix``: the renders without the augmentation; ``colour``: the augmentation without the renders.

Training renders: ``navpose data synth --category mug --instances I --views V --size 32 --seed 0 --split 1,0,0
--purpose navigation`` (seed 0: the generator's own training instances; the held-out test instances come from
seed 1000 and never enter training). Test sets: renders of held-out mug instances exactly as
``experiments/table1.py`` builds them (synthesis seed 1000, ``--purpose navigation``, all in the test split), and
simulator targets (seed 0 of ``experiments/common.simulator_goals``). Every policy sees the same targets; each
variant's paired difference to ``paper`` carries its paired-bootstrap 95 % interval ("held" only when it
excludes 0).

    OMP_NUM_THREADS=1 python benchmarks/dagger_unseen.py --variants paper,mix+colour

Trained networks are cached under ``--cache`` (a re-run with more variants trains only the new ones). Writes
``benchmarks/results/dagger_unseen.{json,md}``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "experiments"))

VARIANTS = {
    "paper": {},
    "mix+colour": {"rendered_fraction": 0.5, "colour_augment": 0.5, "rendered": True},
    "mix": {"rendered_fraction": 0.5, "rendered": True},
    "colour": {"colour_augment": 0.5},
}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--variants", default="paper,mix+colour")
    p.add_argument("--train-instances", type=int, default=50)
    p.add_argument("--train-views", type=int, default=40)
    p.add_argument("--heldout-instances", type=int, default=25)
    p.add_argument("--heldout-views", type=int, default=8)
    p.add_argument("--sim-targets", type=int, default=100)
    p.add_argument("--seed", type=int, default=0, help="training seed (samples and initial weights)")
    p.add_argument("--cache", type=Path, default=ROOT / "runs" / "dagger_unseen")
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    args = p.parse_args(argv)

    import torch

    torch.set_num_threads(1)
    import common

    common.git_commit()  # read (and cached) at the start: the commit of the code this run imported
    from navpose_core.data import synth as synth_mod
    from navpose_core.io import atomic_torch_save

    ns = argparse.Namespace(generator="voxel", checkpoint="mug", quick=True, cache=str(args.cache), seed=0,
                            threads=1, **{k: v for k, v in common.TRAIN_QUICK.items()})
    generator = common.load_generator(ns)
    size = int(generator.image_size)
    train_dir = args.cache / "data" / f"mug_nav_{size}px_seed0_{args.train_instances}x{args.train_views}_train"
    t0 = time.perf_counter()
    synth_mod.synthesize(synth_mod.SynthConfig(category="mug", out=train_dir, instances=args.train_instances,
                                               views=args.train_views, size=size, seed=0, split=(1.0, 0.0, 0.0),
                                               purpose="navigation"), progress=False)
    train_info = {"path": str(train_dir.relative_to(ROOT)) if train_dir.is_relative_to(ROOT) else str(train_dir),
                  "seconds": round(time.perf_counter() - t0, 1),
                  "command": f"navpose data synth --category mug --instances {args.train_instances} --views "
                             f"{args.train_views} --size {size} --seed 0 --split 1,0,0 --purpose navigation "
                             f"--out {train_dir}"}
    h_images, h_states, h_info = common.heldout_dataset(ns, generator, args.heldout_instances, args.heldout_views)
    sim_goals = common.simulator_goals(generator, args.sim_targets, 0, full_azimuth=False)
    sim_images = common.render(generator, sim_goals)

    results: dict[str, dict] = {}
    training: dict[str, dict] = {}
    for name in args.variants.split(","):
        spec = dict(VARIANTS[name])
        use_renders = spec.pop("rendered", False)
        kwargs = {**common.imitation_kwargs(ns, "dagger", args.seed), **spec}
        if use_renders:
            kwargs["rendered_targets"] = str(train_dir)
        torch.manual_seed(common.init_seed("dagger", args.seed))  # the same initial weights for every variant
        policy = common.build_policy(generator, "dagger", kwargs)
        weights = args.cache / f"{name.replace('+', '_')}{'' if args.seed == 0 else f'_seed{args.seed}'}.pt"
        meta_path = weights.with_suffix(".json")
        if weights.exists() and meta_path.exists():
            policy.network.load_state_dict(torch.load(weights, weights_only=True))
            meta = json.loads(meta_path.read_text())
            print(f"[unseen] {name}: from cache ({meta['train_seconds']:.0f} s)", flush=True)
        else:
            print(f"[unseen] training {name} ...", flush=True)
            load = os.getloadavg()[0]
            seconds = common._fit(policy, ns.rounds, args.cache / "lightning")
            meta = {"train_seconds": round(seconds, 1), "samples": len(policy.aggregate),
                    "rendered_target_samples": int((policy.aggregate.sources >= 0).sum()),
                    "load_before": load, "load_after": os.getloadavg()[0],
                    "kwargs": {k: v for k, v in kwargs.items()}, "commit": common.git_commit()}
            atomic_torch_save(policy.network.state_dict(), weights)
            meta_path.write_text(json.dumps(meta, indent=2))
            print(f"[unseen] {name}: trained in {seconds:.0f} s", flush=True)
        policy.eval()
        training[name] = meta
        results[name] = {"heldout": common.navigate_batches(policy, h_images, h_states),
                         "simulator": common.navigate_batches(policy, sim_images, sim_goals.pose)}

    key = "table1_mean_AP_rot"
    out: dict[str, dict] = {}
    for name, res in results.items():
        out[name] = {"training": training[name]}
        for test_set, r in res.items():
            s = common.summary(r)
            entry = {key: s[key], f"{key}_ci95": s[f"{key}_ci95"], "AP_rot10": s["AP_rot10"],
                     "AP_rot30": s["AP_rot30"], "AP_rot60": s["AP_rot60"],
                     "rot_err_median_deg": s["rot_err_median_deg"], "n": s["n"],
                     # per target, in the test set's order: what benchmarks/dagger_unseen_pooled.py pairs over seeds
                     "rot_err_deg": [round(float(v), 4) for v in r["rot"]]}
            if name != "paper" and "paper" in results:
                diff = common.paired(r, results["paper"][test_set], key)
                entry["vs_paper"] = common.diff_text(diff)
                entry["vs_paper_verdict"] = common.verdict(diff)
                entry["vs_paper_diff"] = [100 * diff.difference, 100 * diff.low, 100 * diff.high]
            out[name][test_set] = entry
    cmd = "OMP_NUM_THREADS=1 python benchmarks/dagger_unseen.py " + " ".join(argv if argv is not None else sys.argv[1:])
    record = {"command": cmd.strip(), "commit": common.git_commit(), "train_renders": train_info, "heldout": h_info,
              "sim_targets": args.sim_targets, "results": out, "machine": common.machine()}
    args.out.mkdir(parents=True, exist_ok=True)
    stem = "dagger_unseen" if args.seed == 0 else f"dagger_unseen_seed{args.seed}"
    (args.out / f"{stem}.json").write_text(json.dumps(record, indent=2, default=str).replace(str(ROOT) + "/", "") + "\n")
    md = ["# DAgger on unseen objects: generator images only (the paper) vs a mix with rendered training instances",
          "", f"Command: `{record['command']}` on commit `{record['commit']}`.", "",
          f"Training renders: `{train_info['command']}` ({args.train_instances * args.train_views} images of "
          f"{args.train_instances} training instances). Held-out test set: {h_info['n']} renders of "
          f"{args.heldout_instances} held-out mug instances (`{h_info['command']}`, as experiments/table1.py builds "
          f"them). Simulator test set: {args.sim_targets} goals from the generator's prior (seed 0). Every policy: "
          "DAgger, quick preset (4096 + 4 x 1024 samples, 3 passes, T = 10, azimuth +-90 deg), training seed "
          f"{args.seed}, "
          "same initial weights, one thread, one training at a time on the shared 2-core machine (load average "
          "per training below). Mean AP_rot = Table 1's mean over 10/30/60 deg, in %, [95 % interval, bootstrap "
          "over targets]; differences to `paper` on the same targets with their paired-bootstrap 95 % interval.", ""]
    for test_set, title in (("heldout", "held-out renders"), ("simulator", "simulator targets")):
        md += [f"## {title}", "", "| variant | mean AP_rot % [95 %] | AP10 | AP30 | AP60 | median err deg | "
               "vs paper (paired, points) | verdict |", "|---|---:|---:|---:|---:|---:|---|---|"]
        for name, o in out.items():
            e = o[test_set]
            lo, hi = e[f"{key}_ci95"]
            md.append(f"| {name} | {e[key]:.1f} [{lo:.1f}, {hi:.1f}] | {e['AP_rot10']:.1f} | {e['AP_rot30']:.1f} | "
                      f"{e['AP_rot60']:.1f} | {e['rot_err_median_deg']:.1f} | {e.get('vs_paper', '–')} | "
                      f"{e.get('vs_paper_verdict', '–')} |")
        md.append("")
    md += ["## training", "", "| variant | seconds | samples | with rendered targets | load before / after |",
           "|---|---:|---:|---:|---|"]
    for name, o in out.items():
        t = o["training"]
        md.append(f"| {name} | {t['train_seconds']:.0f} | {t['samples']} | {t.get('rendered_target_samples', 0)} | "
                  f"{t['load_before']:.1f} / {t['load_after']:.1f} |")
    md += ["", "Notes:", "",
           "- A rendered target's label is exact in pose (the residual to the render's recorded pose, clipped as every "
           "label); its z is unknown, so the eq. (5) z term is left out for it, and in DAgger's rollouts towards it "
           "the expert moves the pose only (its z action is the learner's). Half of round 0's off-policy samples and "
           "half of every round's rollout episodes had rendered targets (`with rendered targets` above).",
           "- The training renders are of seed-0 instances (the voxel generator's own training shapes), the test "
           "renders of seed-1000 instances: no test instance, view or image enters training. Same renderer, lighting "
           "variation and pose range for both (`--purpose navigation`).",
           "- One training seed per variant and the quick preset: the intervals are over test targets, not over "
           "training seeds; a second training seed is in `dagger_unseen_seed1.md` (`--seed 1`), both seeds paired per "
           "target in `dagger_unseen_pooled.md` (`benchmarks/dagger_unseen_pooled.py`).",
           "- Cached trained networks are reused when the command is repeated (their training commit is in the JSON, "
           "`results.<variant>.training.commit`)."]
    (args.out / f"{stem}.md").write_text("\n".join(md).replace(str(ROOT) + "/", "") + "\n")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
