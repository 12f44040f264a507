"""The car DAgger's BatchNorm statistics recalibrated, and car DAgger networks compared paired on fresh targets.

    # 1. re-estimate the shipped dagger_car's BatchNorm running statistics (no weight changes) from samples of
    #    its own training distribution, drawn by the imitation module's samplers
    OMP_NUM_THREADS=1 python benchmarks/graf_car_eval.py recal --out runs/car_eval/dagger_car_recal.pt --threads 1
    # 2. networks compared on the same simulator targets (DAgger and DAgger+GD10, paired per target)
    OMP_NUM_THREADS=1 python benchmarks/graf_car_eval.py compare --policy shipped=shipped \
        --policy recal=runs/car_eval/dagger_car_recal.pt --seeds 1,2,3,4 --targets 40 --name graf_car_bn --threads 1

``recal``: the shipped network was trained before the end-of-round recalibration existed (session 8, 82e4eea), so
eval mode uses the momentum-0.1 running average of its last training batches. Its own training distribution is the
continuation's aggregate: 2048 off-policy samples (round 0) and 10 on-policy rounds of 2048. The recalibration set
has ``--samples`` (default 4096, the module's ``batchnorm_samples``) in that proportion: off-policy pairs from
``rollouts.off_policy_samples`` (goal and state from the full-circle prior, half the states the episode start) and
on-policy pairs from ``RolloutCollector`` episodes driven by the policy itself (``ImitationPolicy._new_samples``, the
next round's beta, 0.5 x 0.5^11 = 0.0002); the episodes are driven with BatchNorm statistics first recalibrated on
``--samples`` off-policy pairs (stage A), then the statistics are recalibrated on the mixed set (stage B) with
``imitation.recalibrate_batchnorm`` (the function every round of training now calls). Seeds: the policy's seed 0
with salts 5000 / 5001 / 5002, streams no training round (salts 0-14, 1000+) or test target (10000 + seed) uses.

``compare``: each ``--policy NAME=SPEC`` (``shipped``: the shipped file as it is; else a network file, roundN.pt /
policy.pt / a .ckpt, loaded into the shipped file's class and hyper-parameters) navigates from the mean pose as
exp_table1_car does (T = 10, step decay 0.6; the hybrid adds GD-10) on ``--targets`` simulator targets per target seed
(``common.simulator_goals(car, n, seed, full azimuth)``). Per-target errors are cached in ``--cache`` (keyed by the
weights' digest); APs with 95 % Wilson intervals; every policy against the first, paired per target (bootstrap).
Writes ``<name>.{json,md}`` under ``--results``.
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import os
import re
import sys
import time
from pathlib import Path
from typing import Any

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from _provenance import git_commit  # noqa: E402

from experiments import common  # noqa: E402
from graf_car_dagger import network_weights  # noqa: E402

SHIPPED_ROUNDS = {"off_policy": 2048, "on_policy": 10 * 2048}  # the shipped continuation's aggregate
NEXT_ROUND = 11
SALT_STAGE_A, SALT_OFF, SALT_ON = 5000, 5001, 5002
KINDS = {"dagger": 0, "dagger+gd10": 10}


def car_args() -> argparse.Namespace:
    return argparse.Namespace(generator="graf", checkpoint="car", policy_weights="shipped")


def shipped(gen: Any, refine_steps: int = 0) -> Any:
    policy, _ = common.shipped_policy(car_args(), gen, "dagger", refine_steps=refine_steps, log=False)
    return policy


def digest(state: dict[str, torch.Tensor]) -> str:
    h = hashlib.sha256()
    for k in sorted(state):
        h.update(k.encode())
        buf = io.BytesIO()
        torch.save(state[k].detach().cpu().contiguous(), buf)
        h.update(buf.getvalue())
    return h.hexdigest()


# --------------------------------------------------------------------------------------------------- recal
def recal(args: argparse.Namespace) -> None:
    from navpose_core.io import atomic_torch_save, atomic_write_json
    from navpose_core.policies.imitation import recalibrate_batchnorm

    torch.set_num_threads(args.threads)
    commit = git_commit()  # the code this process runs (read now, not when the record is written)
    w0, c0 = time.perf_counter(), time.process_time()
    gen = common.load_generator(car_args())
    policy = shipped(gen)
    before = {k: v.clone() for k, v in policy.network.state_dict().items()}
    n = int(args.samples)
    total = SHIPPED_ROUNDS["off_policy"] + SHIPPED_ROUNDS["on_policy"]
    n_off = int(round(n * SHIPPED_ROUNDS["off_policy"] / total))
    n_on = n - n_off

    def render_pairs(goals: torch.Tensor, states: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        from navpose_core.state import NavState

        return (common.render(gen, NavState.from_vector(goals)).float(),
                common.render(gen, NavState.from_vector(states)).float())

    # stage A: off-policy pairs only (the statistics the on-policy episodes are driven with)
    ga, sa = policy._new_samples(n, salt=SALT_STAGE_A, on_policy=False)[:2]
    ta, ra = render_pairs(ga, sa)
    recalibrate_batchnorm(policy.network, ta, ra)
    t_a = time.process_time() - c0
    # stage B: the shipped aggregate's mix: off-policy pairs + the policy's own episodes
    go, so = policy._new_samples(n_off, salt=SALT_OFF, on_policy=False)[:2]
    to, ro = render_pairs(go, so)
    policy.aggregate.round = NEXT_ROUND  # beta of the continuation's next round
    new = policy._new_samples(n_on, salt=SALT_ON, on_policy=True)
    gon, ton, ron = new[0], new[2].float(), new[3].float()
    targets, renderings = torch.cat([to, ton]), torch.cat([ro, ron])
    order = torch.randperm(targets.shape[0], generator=torch.Generator().manual_seed(SALT_ON + 1))
    recalibrate_batchnorm(policy.network, targets[order], renderings[order])
    after = policy.network.state_dict()
    changed = sorted(k for k in after if not torch.equal(after[k], before[k]))
    assert all("running" in k or "num_batches" in k for k in changed), changed  # statistics only
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_torch_save(after, args.out)
    record = {"command": "OMP_NUM_THREADS=1 python benchmarks/graf_car_eval.py " + " ".join(sys.argv[1:]),
              "commit": commit, "source": "navpose_core/policies/checkpoints/dagger_car.ckpt",
              "samples": {"stage_a_off_policy": n, "off_policy": n_off, "on_policy": int(gon.shape[0]),
                          "on_policy_episodes_note": "RolloutCollector episodes of 10 steps from the mean pose",
                          "beta": float(policy.beta_schedule(NEXT_ROUND))},
              "salts": {"stage_a": SALT_STAGE_A, "off": SALT_OFF, "on": SALT_ON}, "seed": int(policy.seed),
              "changed": changed, "weights_sha256": digest(after),
              "cpu_s": time.process_time() - c0, "wall_s": time.perf_counter() - w0, "stage_a_cpu_s": t_a,
              "load_at_end": os.getloadavg()[0]}
    atomic_write_json(args.out.with_suffix(".json"), record, sort_keys=False)
    print("[recal]", json.dumps(record), flush=True)


# ------------------------------------------------------------------------------------------------- compare
def load_policy(gen: Any, spec: str, refine_steps: int) -> tuple[Any, str]:
    policy = shipped(gen, refine_steps)
    if spec != "shipped":
        policy.network.load_state_dict(network_weights(ROOT / spec if not Path(spec).is_absolute() else Path(spec)))
        policy.eval()
    return policy, digest(policy.network.state_dict())


def evaluate(gen: Any, name: str, spec: str, seed: int, n: int, cache: Path) -> dict[str, dict[str, Any]]:
    out = {}
    for kind, refine in KINDS.items():
        policy, sha = load_policy(gen, spec, refine)
        f = cache / f"{sha[:16]}_s{seed}_n{n}_{kind.replace('+', '_')}.pt"
        if f.exists():
            out[kind] = torch.load(f, weights_only=True)
            continue
        goals = common.simulator_goals(gen, n, seed, True)
        images = common.render(gen, goals)
        r = common.navigate_batches(policy, images, goals.pose, None, 20)
        keep = {"rot": r["rot"], "trans": r["trans"], "final": r["final"], "n": r["n"],
                "seconds_per_image": torch.tensor(r["seconds_per_image"]),
                "cpu_seconds_per_image": torch.tensor(r["cpu_seconds_per_image"])}
        torch.save(keep, f)
        out[kind] = keep
        print(f"[compare] {name} seed {seed} {kind}: AP30 {common.ap(r['rot'], 30):.1f} ({n} targets, "
              f"{r['cpu_seconds_per_image']:.2f} CPU s/image)", flush=True)
    return out


def compare(args: argparse.Namespace) -> None:
    torch.set_num_threads(args.threads)
    w0, c0 = time.perf_counter(), time.process_time()
    commit = git_commit()
    args.cache.mkdir(parents=True, exist_ok=True)
    gen = common.load_generator(car_args())
    specs = [p.split("=", 1) for p in args.policy]
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    per: dict[str, dict[str, dict[str, Any]]] = {}
    digests = {}
    for name, spec in specs:
        digests[name] = load_policy(gen, spec, 0)[1]
        runs = [evaluate(gen, name, spec, s, args.targets, args.cache) for s in seeds]
        per[name] = {kind: {"rot": torch.cat([r[kind]["rot"] for r in runs]),
                            "trans": torch.cat([r[kind]["trans"] for r in runs]),
                            "n": sum(int(r[kind]["n"]) for r in runs),
                            "seconds_per_image": float(sum(float(r[kind]["seconds_per_image"]) for r in runs) / len(runs)),
                            "cpu_seconds_per_image": float(sum(float(r[kind]["cpu_seconds_per_image"]) for r in runs)
                                                           / len(runs))}
                     for kind in KINDS}
    summ = {name: {kind: common.summary(r) for kind, r in res.items()} for name, res in per.items()}
    base = specs[0][0]
    keys = ("AP_rot10", "AP_rot30", "AP_rot60", "table1_mean_AP_rot")
    diffs: dict[str, dict[str, dict[str, Any]]] = {}
    for name, _ in specs[1:]:
        diffs[name] = {}
        for kind in KINDS:
            diffs[name][kind] = {}
            for k in keys:
                d = common.paired(per[name][kind], per[base][kind], k)
                diffs[name][kind][k] = {**d.as_dict(100.0), "verdict": common.verdict(d)}
    flips = {name: {kind: {"misses": int((r["rot"] > 30).sum()), "flips_over_150": int((r["rot"] > 150).sum())}
                    for kind, r in res.items()} for name, res in per.items()}
    elapsed = {"wall_s": time.perf_counter() - w0, "cpu_s": time.process_time() - c0}
    command = "OMP_NUM_THREADS=1 python benchmarks/graf_car_eval.py " + " ".join(sys.argv[1:])
    out = {"command": command, "commit": commit, "policies": dict(specs), "weights_sha256": digests,
           "target_seeds": seeds, "targets_per_seed": args.targets, "summary": summ, "paired_vs_" + base: diffs,
           "misses": flips, "per_target_rot_deg": {n: {k: r["rot"].tolist() for k, r in res.items()}
                                                   for n, res in per.items()},
           "elapsed": elapsed, "machine": "shared 2-core CPU, 1 torch thread", "load_at_end": os.getloadavg(),
           "note": args.note}
    args.results.mkdir(parents=True, exist_ok=True)
    (args.results / f"{args.name}.json").write_text(json.dumps(out, indent=1, default=float))

    n = len(seeds) * args.targets
    L = [f"# {args.title or args.name}", "", f"Command: `{command}`", "", f"Commit: `{commit}`.", ""]
    if args.note:
        L += [args.note, ""]
    L += [f"Targets: {len(seeds)} x {args.targets} simulator targets of the full-circle car prior (target seeds "
          f"{args.seeds}: `common.simulator_goals(car, {args.targets}, seed, full azimuth)`); every policy navigates "
          "from the mean pose as exp_table1_car does (T = 10, step decay 0.6; the hybrid adds GD-10). APs in % with "
          "95 % Wilson intervals; differences paired per target against the first policy (bootstrap 95 %). "
          f"Shared 2-core CPU, 1 torch thread; this run {elapsed['cpu_s']:.0f} CPU s ({elapsed['wall_s']:.0f} s wall; "
          "per-target errors cached by weight digest, a re-run reads them).", "",
          "| policy | weights (sha256) | DAgger AP10 | DAgger AP30 | DAgger+GD10 AP10 | DAgger+GD10 AP30 | "
          "DAgger+GD10 AP60 | DAgger+GD10 mean AP rot | hybrid misses (> 30 deg) / flips (> 150 deg) | hybrid CPU s / image |",
          "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for name, spec in specs:
        s, h = summ[name]["dagger"], summ[name]["dagger+gd10"]
        fl = flips[name]["dagger+gd10"]
        L.append(f"| {name} (`{spec}`) | {digests[name][:12]} | {common.fmt_ap(s, 'AP_rot10')} | "
                 f"{common.fmt_ap(s, 'AP_rot30')} | {common.fmt_ap(h, 'AP_rot10')} | **{common.fmt_ap(h, 'AP_rot30')}** | "
                 f"{common.fmt_ap(h, 'AP_rot60')} | {common.fmt_ap(h, 'table1_mean_AP_rot')} | "
                 f"{fl['misses']} / {fl['flips_over_150']} | {h['cpu_seconds_per_image']:.2f} |")
    if diffs:
        L += ["", f"Paired differences against `{base}` ({n} matched targets; percentage points):", "",
              "| policy | navigation | AP10 | AP30 | AP60 | mean AP rot (10/30/60) |", "|---|---|---:|---:|---:|---:|"]
        for name, by_kind in diffs.items():
            for kind, d in by_kind.items():
                cells = [f"{d[k]['difference']:+.1f} [{d[k]['ci95'][0]:+.1f}, {d[k]['ci95'][1]:+.1f}] ({d[k]['verdict']})"
                         for k in keys]
                L.append(f"| {name} | {kind} | " + " | ".join(cells) + " |")
    L += ["", "Against issue 15's target (DAgger+GD AP30 >= 94, paper 94.1): "
          + "; ".join(f"{name} {summ[name]['dagger+gd10']['AP_rot30']:.1f} (short by "
                      f"{94 - summ[name]['dagger+gd10']['AP_rot30']:.1f}; by "
                      f"{94 - summ[name]['dagger+gd10']['AP_rot30_ci95'][1]:.1f} at the interval's upper end)"
                      for name, _ in specs) + "."]
    (args.results / f"{args.name}.md").write_text("\n".join(L) + "\n")
    print("\n".join(L), flush=True)


# ---------------------------------------------------------------------------------------------------- ship
def ship(args: argparse.Namespace) -> None:
    """Write a network of a ``graf_car_dagger.py train`` run as the shipped ``dagger_car.{ckpt,json}``: the run's
    ``last.ckpt`` layout and hyper-parameters, the chosen round's network weights, the aggregate left out; the
    provenance keeps the earlier stages' record and adds this stage (command, commit, samples, CPU/wall time, seed)
    and the measured figures (``--measured``: compare results JSON files)."""
    from navpose_core.io import atomic_torch_save, atomic_write_json

    run = args.run
    last = torch.load(run / "last.ckpt", map_location="cpu", weights_only=True)
    weights = network_weights(run / args.weights)
    old_ckpt = torch.load(args.out, map_location="cpu", weights_only=True)
    old = json.loads(args.out.with_suffix(".json").read_text())
    record = json.loads((run / "run.json").read_text())
    rounds = [json.loads(x) for x in (run / "rounds.jsonl").read_text().splitlines() if x.strip()]
    r = int(args.weights.removeprefix("round").removesuffix(".pt")) if args.weights.startswith("round") else len(rounds)
    done = [x for x in rounds if x["round"] <= r]
    # the class path first, as navpose's own checkpoints record it (navpose test builds the policy class from it)
    hp = {"_class_path": last["navpose"]["policy"], **dict(last["hyper_parameters"])}
    # the round log's "trained_on" is the aggregate after round r's new samples (RoundLog runs after the
    # aggregation): round r trained on the initial samples + (r - 1) on-policy rounds
    trained_on = int(done[-1]["trained_on"]) - int(hp["samples_per_round"])
    state = {f"network.{k}": v for k, v in weights.items()}
    assert set(state) == set(old_ckpt["state_dict"]), "not the shipped network's layout"
    ckpt = {"state_dict": state, "navpose": last["navpose"], "pytorch-lightning_version": last["pytorch-lightning_version"],
            "epoch": r - 1, "global_step": last["global_step"], "hyper_parameters": hp,
            "imitation": {"round": r, "goals": torch.zeros(0, 38), "states": torch.zeros(0, 38),
                          "world_size": 1, "on_policy": True}}
    assert ckpt["navpose"] == old_ckpt["navpose"]
    measured = {p.stem: json.loads(p.read_text()) for p in args.measured}

    sessions = []
    for x in done:  # the log restarts its clock when a run resumes
        if not sessions or x["cpu_s"] < sessions[-1]["cpu_s"]:
            sessions.append(dict(x))
        else:
            sessions[-1] = dict(x)
    cpu = sum(x["cpu_s"] for x in sessions)
    stage = getattr(args, "stage", "session9")
    label = re.sub(r"^session(\d+)$", r"session \1", stage)
    key = f"{stage}_continuation"
    rsf = float(hp.get("round_start_fraction", 0.0))
    what = " with recalibrated BatchNorm every round" + (
        f" and {rsf:g} of every on-policy round drawn at the episode start" if rsf else "")
    starts = f" ({int(round(rsf * hp['samples_per_round']))} of each at the episode start)" if rsf else ""
    wall = sum(x["wall_s"] for x in sessions)
    prov = {"policy": "dagger",
            "command": [*old["command"], f"{record['command']}  ({label}: continues the shipped file{what}; "
                        f"round {r} of {record['rounds']} ships)"],
            "commit": {**old["commit"], key: record["commit"], "shipped_by": git_commit()},
            "generator": old["generator"],
            "labelled_samples": int(old["labelled_samples"]) + trained_on,
            "labelled_samples_note": old["labelled_samples_note"] + f"; then {trained_on} in the {label} continuation "
                                     f"(a fresh aggregate: {hp['initial_samples']} off-policy + {r - 1} on-policy rounds of "
                                     f"{hp['samples_per_round']}{starts}, seed {hp['seed']}, started from the shipped network)",
            "train_seconds": {**old["train_seconds"], f"{key}_wall": wall, f"{key}_cpu": cpu},
            "seed": int(hp["seed"]),
            "seeds": {**old.get("seeds", {"quick": 0, "continuation": 0}), key: int(hp["seed"])},
            "full_azimuth": True, "steps": 10, "step_decay": 0.6, "batchnorm_samples": int(hp.get("batchnorm_samples", 0)),
            "machine": "shared 2-core CPU machine (load 6-8 from other jobs), 1 torch thread, nice 5",
            "measured": {k: {"command": v["command"], "commit": v["commit"], "target_seeds": v["target_seeds"],
                             "summary": {n: {kind: {key: s[key] for key in ("AP_rot10", "AP_rot10_ci95", "AP_rot30",
                                                                           "AP_rot30_ci95", "table1_mean_AP_rot",
                                                                           "table1_mean_AP_rot_ci95", "n")}
                                                for kind, s in by.items()} for n, by in v["summary"].items()}}
                         for k, v in measured.items()},
            "previous": {"file_sha256": hashlib.sha256(args.out.read_bytes()).hexdigest(),
                         "measured": old["measured"], **({"previous": old["previous"]} if "previous" in old else {})},
            "wall_time_s": float(old["wall_time_s"]) + wall}
    atomic_torch_save(ckpt, args.out)
    atomic_write_json(args.out.with_suffix(".json"), prov, sort_keys=False)
    print("[ship]", args.out, hashlib.sha256(args.out.read_bytes()).hexdigest()[:12], flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="phase", required=True)
    r = sub.add_parser("recal")
    r.add_argument("--samples", type=int, default=4096)
    r.add_argument("--out", type=Path, default=ROOT / "runs" / "car_eval" / "dagger_car_recal.pt")
    c = sub.add_parser("compare")
    c.add_argument("--policy", action="append", required=True, help="NAME=SPEC (shipped, or a network file)")
    c.add_argument("--seeds", default="1,2,3,4")
    c.add_argument("--targets", type=int, default=40)
    c.add_argument("--name", required=True)
    c.add_argument("--title", default="")
    c.add_argument("--note", default="")
    c.add_argument("--cache", type=Path, default=ROOT / "runs" / "car_eval")
    c.add_argument("--results", type=Path, default=ROOT / "benchmarks" / "results")
    sh = sub.add_parser("ship")
    sh.add_argument("--run", type=Path, required=True)
    sh.add_argument("--weights", required=True, help="roundN.pt or policy.pt of the run")
    sh.add_argument("--measured", type=Path, nargs="*", default=[])
    sh.add_argument("--out", type=Path, default=ROOT / "navpose_core" / "policies" / "checkpoints" / "dagger_car.ckpt")
    sh.add_argument("--stage", default="session9", help="the provenance's name of this stage (sessionN)")
    for p in (r, c, sh):
        p.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    {"recal": recal, "compare": compare, "ship": ship}[args.phase](args)


if __name__ == "__main__":
    main()
