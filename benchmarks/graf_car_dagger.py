"""Why the quick DAgger fails on the GRAF car's full circle, and a longer DAgger on the same targets.

    # 1. cheap diagnosis (a few hundred renders): action/label ceiling, front/back near-symmetry, the quick
    #    policy's first action against the label over the azimuth circle
    OMP_NUM_THREADS=1 python benchmarks/graf_car_dagger.py diagnose --threads 1
    # 2. a longer DAgger, resumable (Lightning checkpoint after every round, written atomically; the same
    #    command continues it), network weights of every round kept
    OMP_NUM_THREADS=1 nice -n 5 python benchmarks/graf_car_dagger.py train --rounds 8 --samples-per-round 2048 \
        --initial-samples 8192 --passes 3 --out runs/car_dagger_r8x2048 --threads 1
    # 3. quick (exp_table1_car's cached policy) vs the longer one on exp_table1_car's 20 simulator targets
    OMP_NUM_THREADS=1 python benchmarks/graf_car_dagger.py evaluate --run runs/car_dagger_r8x2048 --threads 1

Every policy here is navpose's DAgger with exp_table1_car's hyper-parameters (``experiments/common.py``
``VARIANTS["dagger"]``, full azimuth circle, seed 0); only the data size (rounds, samples per round, round 0,
passes) differs. The simulator targets are exp_table1_car's (``common.simulator_goals(car, 20, seed 0, full
azimuth)``), so per-target results pair with that table's. Writes ``graf_car_dagger_diagnosis.{json,md}`` and
``graf_car_dagger.{json,md}`` under ``--results``.

"two starts": the policy navigates from the mean pose (azimuth 0) and from the pose turned by 180 degrees, and
the final state whose rendering matches the target better (the policy's ``refine_loss``, SSIM + L1) is kept
(then GD-10 from it for ``+gd10``): a cheap answer to front/back flips, as GD-32 answers them with 32 starts.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from experiments import common  # noqa: E402

QUICK_CACHE = "runs/experiments/policies/dagger_graf-car-80688e11-32px-z32_r4x1024_s0_8c9abfb49c"
QUICK = {"rounds": 4, "samples_per_round": 1024, "initial_samples": 4096, "passes": 3}


def dagger_kwargs(samples_per_round: int, initial_samples: int, passes: int, seed: int = 0,
                  round_start_fraction: float = 0.0) -> dict[str, Any]:
    """exp_table1_car's DAgger hyper-parameters (``common.imitation_kwargs`` for the full circle) at a data size;
    ``round_start_fraction`` > 0 adds the start-sample recipe (the share of every on-policy round drawn at the
    episode start, ``ImitationPolicy``; 0, the default, leaves the kwargs as before)."""
    args = argparse.Namespace(samples_per_round=samples_per_round, initial_samples=initial_samples, passes=passes,
                              full_azimuth=True)
    kw = common.imitation_kwargs(args, "dagger", seed)
    if round_start_fraction:
        kw["round_start_fraction"] = float(round_start_fraction)
    return kw


def load_car() -> Any:
    from navpose_graf.generator import GrafGenerator

    return GrafGenerator("car")


# ------------------------------------------------------------------------------------------------ training
def network_weights(path: Path) -> dict[str, torch.Tensor]:
    """A policy network's state dict from ``path``: a network file (roundN.pt, policy.pt) or a policy checkpoint
    (a shipped ``dagger_car.ckpt``, a Lightning ``last.ckpt``: its ``network.*`` entries), ``weights_only=True``."""
    data = torch.load(path, map_location="cpu", weights_only=True)
    if "state_dict" in data:
        data = {k[len("network."):]: v for k, v in data["state_dict"].items() if k.startswith("network.")}
    return data


def train(args: argparse.Namespace) -> None:
    import lightning as L
    from lightning.pytorch.callbacks import Checkpoint

    from navpose_core.data.simulator import SimulatorTargets
    from navpose_core.io import atomic_torch_save, atomic_write_json

    class RoundCheckpoint(Checkpoint):
        """``last.ckpt`` after every round, written to a temporary sibling and moved into place. A Checkpoint
        callback runs after the policy's AggregationCallback, so the file holds the round's new samples."""

        def __init__(self, path: Path) -> None:
            self.path = path

        def on_train_epoch_end(self, trainer: L.Trainer, pl_module: Any) -> None:
            tmp = str(self.path) + ".tmp"
            trainer.save_checkpoint(tmp)
            os.replace(tmp, self.path)

    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    log_path = out / "rounds.jsonl"

    class RoundLog(Checkpoint):
        """After every round (epoch): the network's weights (roundN.pt) and a line of timing. A Checkpoint, so
        Lightning runs it after the policy's AggregationCallback: roundN.pt holds the BatchNorm statistics
        recalibrated with the round's final weights (a plain Callback ran before the recalibration)."""

        def __init__(self) -> None:
            self.w0, self.c0 = time.perf_counter(), time.process_time()

        def on_train_epoch_end(self, trainer: L.Trainer, pl_module: Any) -> None:
            r = trainer.current_epoch + 1
            atomic_torch_save(pl_module.network.state_dict(), out / f"round{r}.pt")
            line = {"round": r, "wall_s": time.perf_counter() - self.w0, "cpu_s": time.process_time() - self.c0,
                    "trained_on": len(pl_module.aggregate), "load": os.getloadavg()[0],
                    "utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
            with open(log_path, "a") as f:
                f.write(json.dumps(line) + "\n")
            print("[train]", line, flush=True)

    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    gen = load_car()
    kwargs = dagger_kwargs(args.samples_per_round, args.initial_samples, args.passes, args.seed,
                           args.round_start_fraction)
    torch.manual_seed(common.init_seed("dagger", args.seed))
    policy = common.build_policy(gen, "dagger", kwargs)
    if args.init_from is not None:  # warm start: continue a trained network with fresh DAgger rounds
        policy.network.load_state_dict(network_weights(ROOT / args.init_from))
    atomic_write_json(out / "run.json", {"command": " ".join(["python", "benchmarks/graf_car_dagger.py", *sys.argv[1:]]),
                                         "commit": common.git_commit(), "kwargs": kwargs, "rounds": args.rounds,
                                         "init_from": args.init_from}, sort_keys=False)
    last = out / "last.ckpt"
    ckpt = RoundCheckpoint(last)
    trainer = L.Trainer(max_epochs=args.rounds, reload_dataloaders_every_n_epochs=1, inference_mode=False,
                        default_root_dir=str(out), enable_progress_bar=False, enable_model_summary=False,
                        devices=1, accelerator="cpu", logger=False, callbacks=[RoundLog(), ckpt],
                        limit_val_batches=0)
    w0, c0 = time.perf_counter(), time.process_time()
    trainer.fit(policy, datamodule=SimulatorTargets(num_targets=8, num_val_targets=0),
                ckpt_path=str(last) if last.exists() else None)
    atomic_torch_save(policy.network.state_dict(), out / "policy.pt")
    rounds = [json.loads(x) for x in log_path.read_text().splitlines() if x.strip()]
    record = {"command": " ".join(["python", "benchmarks/graf_car_dagger.py", *sys.argv[1:]]),
              "commit": common.git_commit(), "kwargs": kwargs, "rounds": args.rounds, "init_from": args.init_from,
              "aggregate_size": len(policy.aggregate), "this_session_wall_s": time.perf_counter() - w0,
              "this_session_cpu_s": time.process_time() - c0, "round_log": rounds,
              "machine": "shared 2-core CPU (other helpers' jobs and figure runs), 1 torch thread, nice 5"}
    atomic_write_json(out / "policy.json", record, sort_keys=False)
    print("[train] done", record["aggregate_size"], "samples", flush=True)


# ---------------------------------------------------------------------------------------------- policies
def quick_policy(gen: Any) -> Any:
    policy = common.build_policy(gen, "dagger", dagger_kwargs(QUICK["samples_per_round"], QUICK["initial_samples"],
                                                               QUICK["passes"]))
    policy.network.load_state_dict(torch.load(ROOT / (QUICK_CACHE + ".pt"), weights_only=True))
    return policy.eval()


def run_record(run: Path) -> dict[str, Any]:
    """The long run's record: policy.json when it finished, else run.json + the rounds done so far."""
    if (run / "policy.json").exists():
        return json.loads((run / "policy.json").read_text())
    rec = json.loads((run / "run.json").read_text())
    rec["round_log"] = [json.loads(x) for x in (run / "rounds.jsonl").read_text().splitlines() if x.strip()]
    rec["planned_rounds"], rec["rounds"] = rec["rounds"], len(rec["round_log"])
    rec["aggregate_size"] = rec["round_log"][-1]["trained_on"] if rec["round_log"] else 0
    return rec


def run_policy(gen: Any, run: Path, weights: str | None = None) -> Any:
    rec = run_record(run)
    kw = rec["kwargs"]
    weights = weights or ("policy.pt" if (run / "policy.pt").exists() else f"round{rec['rounds']}.pt")
    policy = common.build_policy(gen, "dagger", kw)
    policy.network.load_state_dict(torch.load(run / weights, weights_only=True))
    return policy.eval()


def turned(state: Any, angle: float) -> Any:
    from navpose_core.state import NavState, wrap_angle

    rot = state.rotation.clone()
    rot[:, 0] = wrap_angle(rot[:, :1] + angle).squeeze(1)
    return NavState(rot, state.translation.clone(), state.latent.clone())


def two_start(policy: Any, images: torch.Tensor, truth: torch.Tensor, refine: bool, batch: int = 25) -> dict[str, Any]:
    """:func:`common.navigate_batches` for the two-start policy (mean pose and mean pose + 180 deg, the better
    final rendering kept; GD-10 from it when ``refine``)."""
    from navpose_core.geometry import state_rotation_error
    from navpose_core.losses import loss_by_name

    gen = policy.generator
    loss = loss_by_name(policy.refine_loss)
    gd = common.with_steps(policy, steps=0, refine_steps=10) if refine else None
    rot_err, trans_err, finals, picked_b = [], [], [], []
    seconds = 0.0
    for i in range(0, images.shape[0], batch):
        tgt, gt = images[i:i + batch], truth[i:i + batch]
        t0 = time.perf_counter()
        with torch.no_grad():
            start = policy.start_state(tgt)
            fa = policy.navigate(tgt, start=start).final
            fb = policy.navigate(tgt, start=turned(start, math.pi)).final
            la = torch.stack([loss(gen.render(fa.index(slice(j, j + 1))), tgt[j:j + 1]) for j in range(tgt.shape[0])])
            lb = torch.stack([loss(gen.render(fb.index(slice(j, j + 1))), tgt[j:j + 1]) for j in range(tgt.shape[0])])
            use_b = (lb < la).view(-1)
            final = type(fa).from_vector(torch.where(use_b.unsqueeze(1), fb.as_vector(), fa.as_vector()))
            if gd is not None:
                final = gd.navigate(tgt, start=final).final
        seconds += time.perf_counter() - t0
        finals.append(final.pose.detach().cpu())
        picked_b.append(use_b)
        rot_err.append(torch.rad2deg(state_rotation_error(final.rotation, gt[:, :3], policy.prior.symmetric)))
        trans_err.append((final.translation - gt[:, 3:6]).norm(dim=1))
    rot, trans = torch.cat(rot_err).double(), torch.cat(trans_err).double()
    return {"rot": rot, "trans": trans, "seconds_per_image": seconds / max(1, images.shape[0]), "n": int(rot.numel()),
            "final": torch.cat(finals), "picked_turned": torch.cat(picked_b)}


def start_offsets_deg(prior: Any, goals: Any) -> torch.Tensor:
    """|azimuth of the goal - azimuth of the start| on the circle, degrees (N,)."""
    from navpose_core.state import wrap_angle

    return torch.rad2deg(wrap_angle(goals.rotation[:, :1] - prior.initial[0]).abs().squeeze(1))


# ------------------------------------------------------------------------------------------------ diagnose
def oracle(prior: Any, mapping: Any, goals: Any, steps: int, decay: float) -> torch.Tensor:
    """Final rotation error (deg) of the expert itself acting as the policy does at test time: the clipped
    label (``clip_expert``) damped by ``decay ** k`` for T steps, with the environment's transition."""
    from navpose_core.expert import expert_action
    from navpose_core.geometry import state_rotation_error
    from navpose_core.state import NavState

    state = prior.initial_state(goals.batch_size, goals.latent_dim)
    for k in range(steps):
        a = expert_action(prior, goals, state, mapping)
        state = prior.clamp(state + NavState.from_vector(a.as_vector() * decay ** k))
    return torch.rad2deg(state_rotation_error(state.rotation, goals.rotation, prior.symmetric))


def diagnose(args: argparse.Namespace) -> None:
    from navpose_core.expert import expert_action
    from navpose_core.losses import loss_by_name
    from navpose_core.state import NavState

    torch.set_num_threads(args.threads)
    t_start = time.perf_counter()
    gen = load_car()
    policy = quick_policy(gen)
    prior = policy.prior
    mapping = policy.network.action_mapping
    res: dict[str, Any] = {"command": " ".join(["python", "benchmarks/graf_car_dagger.py", *sys.argv[1:]]),
                           "commit": common.git_commit()}
    # (a) the action parametrisation's ceiling on exp_table1_car's targets and over the circle
    goals = common.simulator_goals(gen, args.targets, 0, True)
    err = oracle(prior, mapping, goals, policy.steps, policy.step_decay)
    res["oracle_table1_targets"] = {"rot_err_deg": err.tolist(), **{k: common.rotation_ap(err, t) for k, t in
                                                                     (("AP10", 10), ("AP30", 30), ("AP60", 60))}}
    offs = torch.arange(0, 181, 15, dtype=torch.float32)
    g = prior.initial_state(offs.numel(), gen.latent_dim)
    g.rotation[:, 0] = torch.deg2rad(offs)
    res["oracle_vs_offset"] = {"offset_deg": offs.tolist(),
                               "final_err_deg": oracle(prior, mapping, g, policy.steps, policy.step_decay).tolist(),
                               "final_err_deg_undamped": oracle(prior, mapping, g, policy.steps, 1.0).tolist()}
    # (b) front/back near-symmetry of the car: image distance between azimuth a and a + delta
    z_gen = torch.Generator().manual_seed(7)
    n_z = args.sym_objects
    base = prior.sample(n_z, gen.latent_dim, generator=z_gen)
    base = NavState(torch.stack([torch.rand(n_z, generator=z_gen) * 2 * math.pi - math.pi, base.rotation[:, 1],
                                 torch.zeros(n_z)], 1), torch.tensor([[0.0, 0.0, 1.0]]).expand(n_z, 3).clone(), base.latent)
    deltas = list(range(0, 181, 15))
    ssim_l1 = loss_by_name("ssim_l1")
    with torch.no_grad():
        ref = gen.render(base)
        d_l1, d_loss = [], []
        for d in deltas:
            img = gen.render(turned(base, math.radians(d)))
            d_l1.append(float((img - ref).abs().mean()))
            d_loss.append(float(torch.stack([ssim_l1(img[j:j + 1], ref[j:j + 1]) for j in range(n_z)]).mean()))
        # the mirror image of the view at -a equals the view at a for a left/right-symmetric car
        mir = gen.render(turned(NavState(base.rotation * torch.tensor([-1.0, 1.0, 1.0]), base.translation, base.latent), 0.0))
        mirror_l1 = float((mir.flip(-1) - ref).abs().mean())
    res["symmetry"] = {"objects": n_z, "delta_deg": deltas, "mean_abs_diff": d_l1, "ssim_l1_loss": d_loss,
                       "left_right_mirror_mean_abs_diff": mirror_l1}
    # (c) the quick policy's first action over the circle: prediction vs the (clipped) label
    n_per = args.first_step_objects
    first = []
    with torch.no_grad():
        zs = prior.sample(n_per, gen.latent_dim, generator=torch.Generator().manual_seed(11))
        for d in range(-165, 181, 15):
            goal = prior.initial_state(n_per, gen.latent_dim)
            goal.rotation[:, 0] = math.radians(d if d != 180 else 179.9)
            goal.rotation[:, 1] = zs.rotation[:, 1]
            goal = NavState(goal.rotation, goal.translation, zs.latent)
            target = gen.render(goal)
            start = policy.start_state(target)
            from navpose_core.env import NavSimulator

            sim = NavSimulator(gen, prior, use_encoder=False)
            obs = sim.reset(target=target, initial=start, check_target=False)
            policy.begin_episode(obs.target)
            act = policy.act(obs, gen)
            policy.end_episode()
            label = expert_action(prior, goal, start, mapping)
            pa = torch.rad2deg(act.rotation[:, 0])
            la = torch.rad2deg(label.rotation[:, 0])
            first.append({"offset_deg": d, "pred_daz_mean": float(pa.mean()), "pred_daz_abs_mean": float(pa.abs().mean()),
                          "label_daz": float(la.mean()), "sign_agrees": float(((pa * la) > 0).float().mean()),
                          "pred": pa.tolist()})
    res["first_action"] = first
    res["wall_s"] = time.perf_counter() - t_start
    out = args.results
    (out / "graf_car_dagger_diagnosis.json").write_text(json.dumps(res, indent=1))
    lines = ["# Why the quick DAgger fails on the car's full circle: cheap measurements", "",
             f"Command: `OMP_NUM_THREADS=1 {res['command']}`", "", f"Commit: `{res['commit']}`. "
             f"Shared 2-core CPU, 1 thread; {res['wall_s']:.0f} s.", "",
             "## (a) What the action parametrisation allows: the expert as the policy", "",
             f"The expert's clipped label (+-90 deg per angle and step) damped by {policy.step_decay} ** k for "
             f"T = {policy.steps} steps (what the trained policy does at test time), from the mean pose:", ""]
    o = res["oracle_table1_targets"]
    lines += [f"- on exp_table1_car's {args.targets} simulator targets: AP10 {o['AP10'][0]:.1f} "
              f"[{o['AP10'][1][0]:.1f}, {o['AP10'][1][1]:.1f}], AP30 {o['AP30'][0]:.1f} [{o['AP30'][1][0]:.1f}, "
              f"{o['AP30'][1][1]:.1f}], AP60 {o['AP60'][0]:.1f} [{o['AP60'][1][0]:.1f}, {o['AP60'][1][1]:.1f}];", ""]
    ov = res["oracle_vs_offset"]
    lines += ["| azimuth offset of the goal (deg) | " + " | ".join(f"{v:.0f}" for v in ov["offset_deg"]) + " |",
              "|---|" + "---:|" * len(ov["offset_deg"]),
              "| final error, damped (deg) | " + " | ".join(f"{v:.1f}" for v in ov["final_err_deg"]) + " |",
              "| final error, undamped (deg) | " + " | ".join(f"{v:.1f}" for v in ov["final_err_deg_undamped"]) + " |", ""]
    s = res["symmetry"]
    lines += ["## (b) Front/back near-symmetry of the car (image distance between azimuth a and a + delta)", "",
              f"{n_z} cars (prior z, random azimuth a and elevation, no in-plane/shift), images in [-1, 1]:", "",
              "| delta (deg) | " + " | ".join(str(d) for d in deltas) + " |", "|---|" + "---:|" * len(deltas),
              "| mean abs diff | " + " | ".join(f"{v:.3f}" for v in s["mean_abs_diff"]) + " |",
              "| SSIM+L1 loss | " + " | ".join(f"{v:.3f}" for v in s["ssim_l1_loss"]) + " |", "",
              f"Left/right mirror check (view at -a flipped vs view at a): mean abs diff {mirror_l1:.3f}.", "",
              "## (c) The quick DAgger's first action over the circle (vs the clipped label)", "",
              f"{n_per} cars per goal azimuth (prior z and elevation, no in-plane/shift), start at the mean pose:", "",
              "| goal azimuth (deg) | label d-az (deg) | predicted d-az, mean | mean abs | sign agrees |",
              "|---:|---:|---:|---:|---:|"]
    for f in first:
        lines.append(f"| {f['offset_deg']} | {f['label_daz']:.0f} | {f['pred_daz_mean']:.1f} | {f['pred_daz_abs_mean']:.1f} | "
                     f"{100 * f['sign_agrees']:.0f} % |")
    lines.append("")
    (out / "graf_car_dagger_diagnosis.md").write_text("\n".join(lines))
    print("\n".join(lines))


# ------------------------------------------------------------------------------------------------ evaluate
def evaluate(args: argparse.Namespace) -> None:
    torch.set_num_threads(args.threads)
    gen = load_car()
    goals = common.simulator_goals(gen, args.targets, 0, True)
    images = common.render(gen, goals)
    truth = goals.pose
    quick = quick_policy(gen)
    longer = run_policy(gen, args.run)
    rec = run_record(args.run)
    policies: dict[str, Any] = {"quick dagger": quick, "quick dagger+gd10": common.with_steps(quick, refine_steps=10),
                                "long dagger": longer, "long dagger+gd10": common.with_steps(longer, refine_steps=10)}
    results: dict[str, dict[str, Any]] = {}
    t0 = time.perf_counter()
    reused = []
    if args.quick_from_table1:  # exp_table1_car's own per-target results of the quick policies, same targets
        t1 = json.loads((ROOT / "benchmarks/results/exp_table1_car.json").read_text())
        for ours, theirs in (("quick dagger", "dagger"), ("quick dagger+gd10", "dagger+gd10")):
            pt = t1["per_target"]["simulator targets"][theirs]
            results[ours] = {"rot": torch.tensor(pt["rot_err_deg"], dtype=torch.float64)[: args.targets],
                             "trans": torch.tensor(pt["trans_err"], dtype=torch.float64)[: args.targets],
                             "final": torch.tensor(pt["final"])[: args.targets], "n": args.targets,
                             "seconds_per_image": t1["table"]["simulator targets"][theirs]["seconds_per_image"]}
            reused.append(ours)
    for name, p in policies.items():
        if name in results:
            continue
        results[name] = common.navigate_batches(p, images, truth, None, 25)
        print("[eval]", name, common.summary(results[name])["AP_rot30"], flush=True)
    if not args.no_two_start:
        for base_name, p in (("quick", quick), ("long", longer)):
            results[f"{base_name} dagger x2 starts"] = two_start(p, images, truth, refine=False)
            print("[eval]", base_name, "x2", flush=True)
            if not args.no_two_start_gd:
                results[f"{base_name} dagger+gd10 x2 starts"] = two_start(p, images, truth, refine=True)
    # DAgger alone at every kept round of the longer run (the training-size curve)
    curve = []
    for r in range(1, int(rec["rounds"]) + 1):
        if (args.run / f"round{r}.pt").exists() and not args.no_curve:
            res_r = common.navigate_batches(run_policy(gen, args.run, f"round{r}.pt"), images, truth, None, 25)
            s = common.summary(res_r)
            curve.append({"round": r, "trained_on": next((x.get("trained_on", x.get("aggregate")) for x in rec["round_log"] if x["round"] == r), None),
                          **{k: s[k] for k in ("AP_rot10", "AP_rot10_ci95", "AP_rot30", "AP_rot30_ci95", "AP_rot60", "AP_rot60_ci95")}})
            print("[eval] round", r, s["AP_rot30"], flush=True)
    eval_s = time.perf_counter() - t0
    table = {k: common.summary(v) for k, v in results.items()}
    offs = start_offsets_deg(quick.prior, goals)
    far = offs > 90
    per_target = {k: {"rot_err_deg": v["rot"].tolist(), "trans_err": v["trans"].tolist()} for k, v in results.items()}
    flips = {k: int(((v["rot"] > 150)).sum()) for k, v in results.items()}
    high = torch.rad2deg(goals.rotation[:, 1]) > 60  # near top-down: azimuth and in-plane rotation nearly alias
    near_far = {k: {"near_AP30": common.rotation_ap(v["rot"][~far], 30), "far_AP30": common.rotation_ap(v["rot"][far], 30),
                    "low_el_AP30": common.rotation_ap(v["rot"][~high], 30), "high_el_AP30": common.rotation_ap(v["rot"][high], 30)}
                for k, v in results.items()}
    pairs = [("long dagger", "quick dagger"), ("long dagger+gd10", "quick dagger+gd10"),
             ("quick dagger x2 starts", "quick dagger"), ("quick dagger+gd10 x2 starts", "quick dagger+gd10"),
             ("long dagger x2 starts", "long dagger"), ("long dagger+gd10 x2 starts", "long dagger+gd10")]
    diffs = []
    for a, b in pairs:
        if a in results and b in results:
            for key in ("AP_rot10", "AP_rot30", "table1_mean_AP_rot"):
                d = common.paired(results[a], results[b], key)
                diffs.append({"a": a, "b": b, "key": key, "difference": 100 * d.difference, "ci95": [100 * d.low, 100 * d.high],
                              "n": d.n, "verdict": common.verdict(d)})
    # exp_table1_car's own per-target errors of the quick policies (the same targets): reproduced?
    t1 = json.loads((ROOT / "benchmarks/results/exp_table1_car.json").read_text())["per_target"]["simulator targets"]
    repro = {}
    for ours, theirs in (("quick dagger", "dagger"), ("quick dagger+gd10", "dagger+gd10")):
        if theirs in t1 and isinstance(t1[theirs], dict) and "rot_err_deg" in t1[theirs]:
            a = torch.tensor(t1[theirs]["rot_err_deg"], dtype=torch.float64)[: args.targets]
            repro[ours] = float((a - results[ours]["rot"][: a.numel()]).abs().max())
    more: list[dict[str, Any]] = []
    for seed in [int(x) for x in args.more_seeds.split(",") if x.strip()]:
        more_goals = common.simulator_goals(gen, args.more_targets, seed, True)
        more_images = common.render(gen, more_goals)
        for name in ("long dagger", "long dagger+gd10"):
            r = common.navigate_batches(policies[name], more_images, more_goals.pose, None, 20)
            more.append({"seed": seed, "policy": name, "n": args.more_targets, **common.summary(r)})
            print("[eval] more targets seed", seed, name, more[-1]["AP_rot30"], flush=True)
    quick_record = ROOT / f"{QUICK_CACHE}.json"  # the experiments cache's record of the quick policy's training
    quick_seconds = float(json.loads(quick_record.read_text())["train_seconds"]) if quick_record.is_file() else None
    result = {"command": " ".join(["python", "benchmarks/graf_car_dagger.py", *sys.argv[1:]]), "commit": common.git_commit(),
              "targets": args.targets, "training": {"quick": {**QUICK, "train_seconds": quick_seconds, "source": QUICK_CACHE},
                                                      "long": rec},
              "table": table, "paired": diffs, "round_curve": curve, "flips_over_150deg": flips,
              "near_far_start_offset_90deg": near_far, "n_far": int(far.sum()), "per_target": per_target,
              "goal_start_offset_deg": offs.tolist(), "goal_elevation_deg": torch.rad2deg(goals.rotation[:, 1]).tolist(),
              "goal_inplane_deg": torch.rad2deg(goals.rotation[:, 2]).tolist(), "table1_reproduction_max_abs_rot_err_diff_deg": repro,
              "eval_seconds": eval_s, "more_targets": more, "reused_from_exp_table1_car": reused, "machine": "shared 2-core CPU, 1 torch thread", "load_at_end": os.getloadavg()}
    (args.results / "graf_car_dagger.json").write_text(json.dumps(result, indent=1, default=float))
    names = list(table)
    lines = ["# A longer car DAgger vs exp_table1_car's quick one, on the same 20 simulator targets", "",
             f"Command: `OMP_NUM_THREADS=1 {result['command']}`", "", f"Commit: `{result['commit']}`. Policy training: "
             f"`{rec['command']}` (commit {rec['commit']}).", "",
             f"Targets: exp_table1_car's {args.targets} simulator targets (seed 0, full azimuth circle; "
             f"{int(far.sum())} of them more than 90 deg from the start). quick = exp_table1_car's cached DAgger "
             "(4 rounds x 1024, round 0 4096, 3 passes"
             + (f"; trained in {quick_seconds:.0f} s" if quick_seconds is not None else "") + f"); long = {rec['rounds']} rounds x "
             f"{rec['kwargs']['samples_per_round']}, round 0 {rec['kwargs']['initial_samples']}, "
             f"{rec['kwargs']['passes_per_round']} passes ({rec['aggregate_size']} samples trained on"
             + (f"; stopped after {rec['rounds']} of {rec['planned_rounds']} planned rounds for the deadline"
                if rec.get("planned_rounds", rec["rounds"]) > rec["rounds"] else "")
             + (f"; warm start from `{rec['init_from']}`" if rec.get("init_from") else "")
             + (f"; trained {rec['round_log'][-1]['wall_s']:.0f} s wall / {rec['round_log'][-1]['cpu_s']:.0f} s CPU"
                if rec.get("round_log") else "")
             + "), the same hyper-parameters "
             "otherwise. APs in % with 95 % intervals (Wilson; bootstrap over targets for the mean). Shared 2-core CPU, "
             f"1 thread; evaluation {eval_s:.0f} s.", "",
             "| metric | " + " | ".join(names) + " |", "|---|" + "---:|" * len(names)]
    for key, lab in (("AP_rot10", "AP 10°"), ("AP_rot30", "AP 30°"), ("AP_rot60", "AP 60°"),
                     ("table1_mean_AP_rot", "mean AP rot (10/30/60)"), ("mean_AP_trans", "mean AP trans")):
        lines.append(f"| {lab} | " + " | ".join(common.fmt_ap(table[n], key) for n in names) + " |")
    lines.append("| AP30, goal <= 90° from start | " + " | ".join(
        f"{near_far[n]['near_AP30'][0]:.1f} [{near_far[n]['near_AP30'][1][0]:.1f}, {near_far[n]['near_AP30'][1][1]:.1f}]" for n in names) + " |")
    lines.append("| AP30, goal > 90° from start | " + " | ".join(
        f"{near_far[n]['far_AP30'][0]:.1f} [{near_far[n]['far_AP30'][1][0]:.1f}, {near_far[n]['far_AP30'][1][1]:.1f}]" for n in names) + " |")
    lines.append(f"| AP30, goal elevation <= 60° ({int((~high).sum())}) | " + " | ".join(
        f"{near_far[n]['low_el_AP30'][0]:.1f} [{near_far[n]['low_el_AP30'][1][0]:.1f}, {near_far[n]['low_el_AP30'][1][1]:.1f}]" for n in names) + " |")
    lines.append(f"| AP30, goal elevation > 60° ({int(high.sum())}) | " + " | ".join(
        f"{near_far[n]['high_el_AP30'][0]:.1f} [{near_far[n]['high_el_AP30'][1][0]:.1f}, {near_far[n]['high_el_AP30'][1][1]:.1f}]" for n in names) + " |")
    lines.append("| errors > 150° (flips) | " + " | ".join(str(flips[n]) for n in names) + " |")
    lines.append("| s / image | " + " | ".join(f"{table[n]['seconds_per_image']:.2f}" for n in names) + " |")
    lines += ["", "## Paired differences (percentage points, paired bootstrap 95 %)", ""]
    for d in diffs:
        lines.append(f"- {d['a']} - {d['b']}, {d['key']}: {d['difference']:+.1f} [{d['ci95'][0]:+.1f}, {d['ci95'][1]:+.1f}] "
                     f"on {d['n']} targets -> **{d['verdict']}**")
    if curve:
        lines += ["", "## DAgger alone after each round of the long run (training-size curve)", "",
                  "| round | samples trained on | AP 10° | AP 30° | AP 60° |", "|---:|---:|---:|---:|---:|"]
        for c in curve:
            lines.append(f"| {c['round']} | {c['trained_on']} | " + " | ".join(
                f"{c[k]:.1f} [{c[k + '_ci95'][0]:.1f}, {c[k + '_ci95'][1]:.1f}]" for k in ("AP_rot10", "AP_rot30", "AP_rot60")) + " |")
    if reused:
        lines += ["", "Columns " + ", ".join(reused) + ": exp_table1_car's own per-target errors (the same 20 targets and "
                  "cached policy; not re-run here, for CPU time; its s / image is that run's)."]
    if more:
        lines += ["", "## The long policy on fresh simulator targets (same prior, other target seeds)", "",
                  "| target seed | policy | targets | AP 10° | AP 30° | AP 60° | mean AP rot (10/30/60) |",
                  "|---:|---|---:|---:|---:|---:|---:|"]
        for m in more:
            lines.append(f"| {m['seed']} | {m['policy']} | {m['n']} | " + " | ".join(
                common.fmt_ap(m, k) for k in ("AP_rot10", "AP_rot30", "AP_rot60", "table1_mean_AP_rot")) + " |")
    if repro and not reused:
        lines += ["", "Reproduction of exp_table1_car's quick columns on these targets (max |rotation error "
                  "difference|, deg): " + ", ".join(f"{k} {v:.3g}" for k, v in repro.items()) + "."]
    lines.append("")
    (args.results / "graf_car_dagger.md").write_text("\n".join(lines))
    print("\n".join(lines))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="phase", required=True)
    for name in ("diagnose", "train", "evaluate"):
        p = sub.add_parser(name)
        p.add_argument("--threads", type=int, default=1)
        p.add_argument("--results", type=Path, default=ROOT / "benchmarks" / "results")
        p.add_argument("--targets", type=int, default=20)
        p.add_argument("--seed", type=int, default=0)
        if name == "diagnose":
            p.add_argument("--sym-objects", type=int, default=16)
            p.add_argument("--first-step-objects", type=int, default=8)
        if name == "train":
            p.add_argument("--rounds", type=int, default=8)
            p.add_argument("--samples-per-round", type=int, default=2048)
            p.add_argument("--initial-samples", type=int, default=8192)
            p.add_argument("--passes", type=int, default=3)
            p.add_argument("--out", type=Path, default=ROOT / "runs" / "car_dagger_r8x2048")
            p.add_argument("--init-from", default=None,
                           help="network weights to start from (e.g. exp_table1_car's cached quick DAgger, "
                                f"{QUICK_CACHE}.pt): the new rounds continue it")
            p.add_argument("--round-start-fraction", type=float, default=0.0,
                           help="share of every on-policy round's samples drawn at the episode start (the "
                                "start-sample recipe of the mug's session 9; 0: the paper's DAgger)")
        if name == "evaluate":
            p.add_argument("--run", type=Path, default=ROOT / "runs" / "car_dagger_r8x2048")
            p.add_argument("--no-two-start", action="store_true")
            p.add_argument("--no-curve", action="store_true")
            p.add_argument("--no-two-start-gd", action="store_true", help="two starts without the GD-10 variants")
            p.add_argument("--more-seeds", default="", help="comma list of target seeds: the long policy again on "
                           "--more-targets fresh simulator targets per seed (is the 20-target figure typical?)")
            p.add_argument("--more-targets", type=int, default=40)
            p.add_argument("--quick-from-table1", action="store_true",
                           help="take the quick policies' per-target errors from exp_table1_car.json (the same "
                                "targets and policy; saves their CPU time) instead of re-running them")
    args = ap.parse_args()
    {"diagnose": diagnose, "train": train, "evaluate": evaluate}[args.phase](args)


if __name__ == "__main__":
    main()
