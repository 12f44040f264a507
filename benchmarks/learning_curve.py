"""Benchmark: learning curves of the learned policies (DAgger, BC, SAC) on a shipped voxel generator.

Trains one policy from scratch and evaluates it at fixed intervals on fixed simulator targets (the policy's own
prior, target seed 1234 as ``navpose test``'s default: none of the training goals), recording per point the
labelled samples (imitation) or environment steps (SAC), the training CPU seconds and wall seconds, and every
rotation AP with its 95 % interval (the Table 1 mean over 10/30/60 degrees, the report mean over
5/10/15/30/60 degrees, AP10, AP30). Evaluation time is not counted in the training clocks.

    OMP_NUM_THREADS=1 nice -n 5 python benchmarks/learning_curve.py --policy dagger --checkpoint mug --seed 0 \\
        --cpu-minutes 45 --eval-every 3 --eval-targets 200 --threads 1

Imitation recipe: the shipped policies' (``benchmarks/train_shipped_policy.py``: 4096 initial samples, rounds of
1024, 3 passes over the whole aggregate per round, T = 10 for DAgger and 1 for BC, seed ``--seed``), for as many
rounds as ``--cpu-minutes`` of training CPU allow. SAC: the experiments' settings (``experiments/common.py``
``SAC_KWARGS``, T = 10 at evaluation), ``--eval-every`` counts environment steps.

Recipe variants (imitation; defaults = the recipe above): ``--lr-schedule cosine|exponential`` with
``--lr-schedule-rounds`` and ``--lr-floor`` (the learning rate over rounds, ``ImitationPolicy(lr_schedule=...)``)
and ``--round-start-fraction`` (DAgger: that fraction of every round's samples at the episode start). A variant's
run directory and json carry a tag (e.g. ``dagger_mug_s0_cosine36f0.1_start0.3``), so a default run is never
resumed into it; the report lists it as its own curve (not as another seed of the default recipe).

Resumable: the run directory (``runs/learning_curve/<policy>_<checkpoint>_s<seed>[_<tag>]/``) holds ``last.ckpt``
(written atomically at every evaluation point, with the curve so far and the training clocks); a re-run with the
same options continues from it (a larger ``--cpu-minutes`` extends the curve). A resumed imitation run re-renders
its aggregate once (the image cache is not checkpointed; that time is recorded as ``resume_cpu_s``, not as
training). A resumed SAC run restarts with an empty replay buffer unless ``--sac-save-replay`` kept it.

Writes ``benchmarks/results/learning_curve_<policy>_<checkpoint>_s<seed>.json`` after every point, and
``learning_curve_<checkpoint>.{md,png}`` from every such json of that checkpoint (``--report-only`` rewrites them).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path
from typing import Any

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from experiments.common import (  # noqa: E402
    SAC_KWARGS, SAC_STEPS, git_commit, navigate_batches, render, summary,
)

RESULTS = ROOT / "benchmarks" / "results"
RECIPE = {"samples_per_round": 1024, "initial_samples": 4096, "passes_per_round": 3}
STEPS = {"dagger": 10, "bc": 1, "sac": SAC_STEPS}
KEYS = ("table1_mean_AP_rot", "report_mean_AP_rot", "AP_rot10", "AP_rot30")
TARGET_SEED = 1234


# ---------------------------------------------------------------------------------------------- evaluation
class FixedTargets:
    """The evaluation targets: ``n`` goals of the policy's prior (seed 1234), rendered once.

    Convention: goals are drawn as :class:`navpose_core.data.simulator.SimulatorTargets` draws its test goals
    (``prior.sample(n, D, generator=manual_seed(1234))``, full azimuth only if the policy uses it), so a
    point of the curve is measured on the same targets as ``navpose test --data.num_targets n``.
    """

    def __init__(self, policy: Any, n: int) -> None:
        gen = policy.generator
        prior = gen.prior().with_full_azimuth() if policy.full_azimuth else gen.prior()
        self.goals = prior.sample(n, gen.latent_dim, generator=torch.Generator().manual_seed(TARGET_SEED))
        self.images = render(gen, self.goals)
        self.truth = self.goals.as_vector()[:, :6]

    def evaluate(self, policy: Any) -> dict[str, Any]:
        was_training = policy.training
        try:
            result = navigate_batches(policy, self.images, self.truth, batch=50)
        finally:
            policy.train(was_training)
        s = summary(result)
        out = {k: v for k, v in s.items() if k.startswith(KEYS) or k in ("rot_err_median_deg", "n")}
        # per-target final rotation errors (deg, target order): paired differences between points and seeds
        out["rot_err_deg"] = [round(float(v), 3) for v in result["rot"]]
        return out


class Clock:
    """Training CPU and wall seconds of this process since ``start``, minus what ``pause`` excluded."""

    def __init__(self, cpu_s: float = 0.0, wall_s: float = 0.0) -> None:
        self.base_cpu, self.base_wall = cpu_s, wall_s
        self.cpu0, self.wall0 = time.process_time(), time.perf_counter()
        self.excluded_cpu = self.excluded_wall = 0.0

    def read(self) -> tuple[float, float]:
        return (self.base_cpu + time.process_time() - self.cpu0 - self.excluded_cpu,
                self.base_wall + time.perf_counter() - self.wall0 - self.excluded_wall)

    def exclude(self, fn: Any) -> Any:
        c, w = time.process_time(), time.perf_counter()
        try:
            return fn()
        finally:
            self.excluded_cpu += time.process_time() - c
            self.excluded_wall += time.perf_counter() - w


def atomic_save(obj: Any, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def atomic_text(path: Path, text: str) -> None:
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")  # per process: two runs may write the same report
    tmp.write_text(text)
    os.replace(tmp, path)


# ------------------------------------------------------------------------------------------------ imitation
def variant_options(args: argparse.Namespace) -> dict[str, Any]:
    """The imitation options of a recipe variant that differ from the default recipe (empty: the default)."""
    out: dict[str, Any] = {}
    if getattr(args, "lr_schedule", "constant") != "constant":
        out.update(lr_schedule=args.lr_schedule, lr_schedule_rounds=args.lr_schedule_rounds, lr_floor=args.lr_floor)
    if getattr(args, "round_start_fraction", 0.0):
        out["round_start_fraction"] = args.round_start_fraction
    return out


def variant_tag(options: dict[str, Any]) -> str:
    """The run name's suffix of a variant ('' for the default recipe), e.g. ``cosine36f0.1_start0.3``."""
    parts = []
    if "lr_schedule" in options:
        parts.append(f"{options['lr_schedule']}{options['lr_schedule_rounds']}f{options['lr_floor']:g}")
    if options.get("round_start_fraction"):
        parts.append(f"start{options['round_start_fraction']:g}")
    return "_".join(parts)


def load_imitation_checkpoint(policy_name: str, checkpoint: str, path: Path, seed: int = 0,
                              options: dict[str, Any] | None = None) -> tuple[Any, dict[str, Any]]:
    """(policy in eval mode, the raw checkpoint dict) of an imitation curve's Lightning checkpoint, on the shipped
    voxel generator ``checkpoint`` with the curve's recipe (and variant ``options``; aggregate and round counter
    restored)."""
    from navpose_core.policies.imitation import BCPolicy, DAggerPolicy
    from navpose_core.registry import build_plugin

    generator = build_plugin("generator", "voxel", [f"checkpoint={checkpoint}"])
    cls = DAggerPolicy if policy_name == "dagger" else BCPolicy
    policy = cls(generator, steps=STEPS[policy_name], seed=seed, **RECIPE, **(options or {}))
    state = torch.load(path, map_location="cpu", weights_only=True)
    policy.load_state_dict(state["state_dict"])
    policy.on_load_checkpoint(state)
    return policy.eval(), state


def run_imitation(args: argparse.Namespace, run_dir: Path, record: Any) -> None:
    import lightning as L
    from lightning.pytorch.callbacks import Checkpoint

    from navpose_core.data.simulator import SimulatorTargets
    from navpose_core.policies.imitation import BCPolicy, DAggerPolicy
    from navpose_core.registry import build_plugin

    generator = build_plugin("generator", "voxel", [f"checkpoint={args.checkpoint}"])
    cls = DAggerPolicy if args.policy == "dagger" else BCPolicy
    L.seed_everything(args.seed, verbose=False)
    policy = cls(generator, steps=STEPS[args.policy], seed=args.seed, **RECIPE, **variant_options(args))
    last = run_dir / "last.ckpt"
    budget = 60.0 * args.cpu_minutes

    class Curve(Checkpoint):
        """Evaluates, checkpoints (atomically, with the curve) and stops on the CPU budget at round ends.

        A ``Checkpoint`` subclass: Lightning runs it after the aggregation callback, so the checkpoint holds
        the next round's samples (as ``navpose fit``'s checkpoints do)."""

        def __init__(self) -> None:
            self.points: list[dict[str, Any]] = []
            self.clock_cpu = self.clock_wall = self.resume_cpu = 0.0
            self.clock: Clock | None = None
            self.targets: FixedTargets | None = None

        def state_dict(self) -> dict[str, Any]:
            cpu, wall = self.clock.read() if self.clock else (self.clock_cpu, self.clock_wall)
            return {"points": self.points, "cpu_s": cpu, "wall_s": wall, "resume_cpu_s": self.resume_cpu}

        def load_state_dict(self, state: dict[str, Any]) -> None:
            self.points = list(state["points"])
            self.clock_cpu, self.clock_wall = float(state["cpu_s"]), float(state["wall_s"])
            self.resume_cpu = float(state.get("resume_cpu_s", 0.0))

        def on_fit_start(self, trainer: L.Trainer, module: Any) -> None:
            if self.points:  # resumed: rebuild the image cache outside the training clock
                c = time.process_time()
                module.aggregate.rendered()
                self.resume_cpu += time.process_time() - c
            self.clock = Clock(self.clock_cpu, self.clock_wall)
            self.targets = self.clock.exclude(lambda: FixedTargets(module, args.eval_targets))
            if not self.points:
                self._point(trainer, module, rounds=0)

        def _point(self, trainer: L.Trainer, module: Any, rounds: int) -> None:
            assert self.clock is not None and self.targets is not None
            cpu, wall = self.clock.read()
            values = self.clock.exclude(lambda: self.targets.evaluate(module))
            trained_on = len(module.aggregate) - (module.samples_per_round if rounds else 0)
            point = {"rounds": rounds, "labelled_samples": trained_on if rounds else 0,
                     "collected_samples": len(module.aggregate), "cpu_s": round(cpu, 1), "wall_s": round(wall, 1),
                     "load1": round(os.getloadavg()[0], 2), **values}
            self.points.append(point)
            print(f"[curve] {args.policy} s{args.seed} round {rounds}: {point['labelled_samples']} samples, "
                  f"{cpu:.0f} CPU s, {wall:.0f} wall s: Table 1 mean AP_rot {values['table1_mean_AP_rot']:.1f} "
                  f"[{values['table1_mean_AP_rot_ci95'][0]:.1f}, {values['table1_mean_AP_rot_ci95'][1]:.1f}]",
                  flush=True)
            if rounds:
                self.clock.exclude(lambda: self._save(trainer))
            record(self.points, {"resume_cpu_s": round(self.resume_cpu, 1)})

        def _save(self, trainer: L.Trainer) -> None:
            tmp = last.with_name("last.ckpt.tmp")
            trainer.save_checkpoint(tmp, weights_only=False)  # with optimizer and callback states
            os.replace(tmp, last)

        def on_train_epoch_end(self, trainer: L.Trainer, module: Any) -> None:
            rounds = module.aggregate.round
            assert self.clock is not None
            over = self.clock.read()[0] >= budget or rounds >= args.max_rounds
            if rounds % args.eval_every == 0 or over:
                self._point(trainer, module, rounds)
            if over:
                trainer.should_stop = True

    curve = Curve()
    if last.is_file():
        state = torch.load(last, map_location="cpu", weights_only=True)
        saved = next(v for k, v in state.get("callbacks", {}).items() if "Curve" in k)
        if saved["cpu_s"] >= budget or saved["points"][-1]["rounds"] >= args.max_rounds:
            print(f"[curve] {last} already holds {saved['cpu_s']:.0f} CPU s (budget {budget:.0f}): nothing to train")
            record(saved["points"], {"resume_cpu_s": saved.get("resume_cpu_s", 0.0)})
            return
    trainer = L.Trainer(max_epochs=args.max_rounds, reload_dataloaders_every_n_epochs=1, inference_mode=False,
                        default_root_dir=str(run_dir), enable_progress_bar=False, enable_model_summary=False,
                        devices=1, accelerator="cpu", logger=False, enable_checkpointing=True, callbacks=[curve],
                        limit_val_batches=0, num_sanity_val_steps=0)
    trainer.fit(policy, datamodule=SimulatorTargets(num_targets=8, num_val_targets=0),
                ckpt_path=str(last) if last.is_file() else None, weights_only=True)


# ------------------------------------------------------------------------------------------------------ SAC
def run_sac(args: argparse.Namespace, run_dir: Path, record: Any) -> None:
    from navpose_core.registry import build_plugin, load_plugin

    generator = build_plugin("generator", "voxel", [f"checkpoint={args.checkpoint}"])
    torch.manual_seed(args.seed)
    sac = load_plugin("policy", "sac")(generator, steps=SAC_STEPS, seed=args.seed, **SAC_KWARGS)
    opts = sac.configure_optimizers()
    last = run_dir / "last.ckpt"
    points: list[dict[str, Any]] = []
    cpu0 = wall0 = resume_cpu = 0.0
    if last.is_file():
        c = time.process_time()
        state = torch.load(last, map_location="cpu", weights_only=True)
        sac.load_state_dict(state["state_dict"])
        sac.on_load_checkpoint(state)
        for opt, sd in zip(opts, state["optimizers"]):
            opt.load_state_dict(sd)
        points, cpu0, wall0 = list(state["curve"]["points"]), state["curve"]["cpu_s"], state["curve"]["wall_s"]
        resume_cpu = float(state["curve"].get("resume_cpu_s", 0.0)) + time.process_time() - c
    clock = Clock(cpu0, wall0)
    targets = clock.exclude(lambda: FixedTargets(sac, args.eval_targets))

    def point() -> None:
        cpu, wall = clock.read()
        values = clock.exclude(lambda: targets.evaluate(sac))
        points.append({"env_steps": sac.env_steps, "updates": sac.updates, "cpu_s": round(cpu, 1),
                       "wall_s": round(wall, 1), "load1": round(os.getloadavg()[0], 2), **values})
        print(f"[curve] sac s{args.seed} {sac.env_steps} env steps, {cpu:.0f} CPU s: Table 1 mean AP_rot "
              f"{values['table1_mean_AP_rot']:.1f}", flush=True)

    if not points:
        point()
    budget = 60.0 * args.cpu_minutes
    while clock.read()[0] < budget and sac.env_steps < args.max_env_steps:
        sac.fit_steps(args.eval_every, optimizers=opts)  # optimizers kept across evaluation points
        point()

        def save() -> None:
            ckpt: dict[str, Any] = {"state_dict": sac.state_dict(), "optimizers": [o.state_dict() for o in opts]}
            sac.on_save_checkpoint(ckpt)
            if not args.sac_save_replay:
                ckpt["navpose_sac"]["replay"] = None
            cpu, wall = clock.read()
            ckpt["curve"] = {"points": points, "cpu_s": cpu, "wall_s": wall, "resume_cpu_s": resume_cpu}
            atomic_save(ckpt, last)

        clock.exclude(save)
        record(points, {"resume_cpu_s": round(resume_cpu, 1), "replay_checkpointed": bool(args.sac_save_replay)})
    record(points, {"resume_cpu_s": round(resume_cpu, 1), "replay_checkpointed": bool(args.sac_save_replay)})


# ------------------------------------------------------------------------------------------------ diagnosis
def diagnose(args: argparse.Namespace, run_dir: Path) -> dict[str, Any]:
    """What limits an imitation run's last point, measured on its last checkpoint (evaluation only).

    * generalisation: the same evaluation on goals the network trained on (the first ``--eval-targets`` goals
      of round 0, rendered as the aggregate renders them) next to the held-out targets;
    * inference horizon: the held-out targets with T = 2 x the trained T (more steps of the same network; the
      k-th step is damped by step_decay^k, 0.6 by default) and with T undamped steps (step_decay 1);
    * where the misses are: the fraction of held-out targets with a final rotation error over 60 and 90 deg
      (gross failures: a wrong side or flip) and the median error of those under 30 deg (fine precision).
    """
    import numpy as np


    if args.policy == "sac":
        raise SystemExit("--diagnose is for the imitation runs (dagger, bc)")
    last = run_dir / "last.ckpt"
    if not last.is_file():
        raise SystemExit(f"--diagnose needs {last}: run the curve first")
    policy, _ = load_imitation_checkpoint(args.policy, args.checkpoint, last, args.seed, variant_options(args))
    targets = FixedTargets(policy, args.eval_targets)
    out: dict[str, Any] = {"rounds": int(policy.aggregate.round), "checkpoint": str(last.relative_to(ROOT))
                           if last.is_relative_to(ROOT) else str(last)}
    result = navigate_batches(policy, targets.images, targets.truth, batch=50)
    out["heldout"] = {k: v for k, v in summary(result).items() if k.startswith(KEYS) or k == "n"}
    rot = result["rot"].numpy()
    fine = rot[rot < 30.0]
    out["errors"] = {"over_60_deg_pct": round(100.0 * float((rot > 60.0).mean()), 1),
                     "over_90_deg_pct": round(100.0 * float((rot > 90.0).mean()), 1),
                     "median_of_under_30_deg": round(float(np.median(fine)), 2) if fine.size else None,
                     "median_deg": round(float(np.median(rot)), 2)}
    n = min(args.eval_targets, int(policy.aggregate.goals.shape[0]))
    train_goals = policy.aggregate.goals[:n]
    from navpose_core.state import NavState

    goals = NavState.from_vector(train_goals)
    images = render(policy.generator, goals)
    trained = navigate_batches(policy, images, train_goals[:, :6], batch=50)
    out["training_goals"] = {k: v for k, v in summary(trained).items() if k.startswith(KEYS) or k == "n"}
    policy.steps = 2 * STEPS[args.policy]
    longer = navigate_batches(policy, targets.images, targets.truth, batch=50)
    out["heldout_2T"] = {"steps": policy.steps,
                         **{k: v for k, v in summary(longer).items() if k.startswith(KEYS) or k == "n"}}
    decay, policy.steps, policy.step_decay = policy.step_decay, STEPS[args.policy], 1.0
    undamped = navigate_batches(policy, targets.images, targets.truth, batch=50)
    out["heldout_undamped"] = {"steps": policy.steps, "step_decay": 1.0, "trained_step_decay": decay,
                               **{k: v for k, v in summary(undamped).items() if k.startswith(KEYS) or k == "n"}}
    return out


def backfill_errors(args: argparse.Namespace, run_dir: Path, started: dict[str, Any], commit: str) -> dict[str, Any]:
    """The per-target rotation errors of an imitation run's last point, re-measured on its ``last.ckpt`` (for
    runs recorded before the points held them): the checkpoint is evaluated on the curve's fixed targets and the
    errors are added to the last point only if that evaluation reproduces the point's recorded APs and median."""
    if args.policy == "sac":
        raise SystemExit("--backfill-errors is for the imitation runs (dagger, bc)")
    last = run_dir / "last.ckpt"
    if not last.is_file():
        raise SystemExit(f"--backfill-errors needs {last}")
    policy, _ = load_imitation_checkpoint(args.policy, args.checkpoint, last, args.seed, variant_options(args))
    point = started["points"][-1]
    if int(policy.aggregate.round) != int(point["rounds"]):
        raise SystemExit(f"{last} is at round {int(policy.aggregate.round)}, the json's last point at {point['rounds']}")
    values = FixedTargets(policy, int(point["n"])).evaluate(policy)
    keys = ("table1_mean_AP_rot", "report_mean_AP_rot", "AP_rot10", "AP_rot30", "rot_err_median_deg")
    off = {k: (point[k], values[k]) for k in keys if abs(point[k] - values[k]) > 1e-6}
    if off:
        raise SystemExit(f"re-evaluation does not reproduce round {point['rounds']} (recorded, now): {off}")
    point["rot_err_deg"] = values["rot_err_deg"]
    point["rot_err_deg_source"] = (f"re-evaluated from {last.name} at {commit} (--backfill-errors); the point's "
                                   f"{', '.join(keys)} reproduced exactly")
    return started


# --------------------------------------------------------------------------------------------------- report
def _fmt(p: dict[str, Any], key: str) -> str:
    lo, hi = p[f"{key}_ci95"]
    return f"{p[key]:.1f} [{lo:.1f}, {hi:.1f}]"


T975 = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365, 8: 2.306, 9: 2.262}  # t(0.975, df)
PLATEAU_ROUNDS = 9  # "where it plateaus": the gain over this many rounds before a point


def table1_hits(errors: list[float]) -> Any:
    """(N, 3) per-target hits at 10/30/60 deg (mean = the Table 1 mean AP_rot) of per-target rotation errors."""
    import numpy as np

    from experiments.common import per_target

    rot = torch.tensor(errors, dtype=torch.float64)
    return np.asarray(per_target({"rot": rot, "trans": torch.zeros_like(rot)}, "table1_mean_AP_rot"))


def point_at(run: dict[str, Any], rounds: int) -> dict[str, Any] | None:
    return next((p for p in run["points"] if p.get("rounds") == rounds), None)


def point_gain(new: dict[str, Any], old: dict[str, Any]) -> dict[str, Any]:
    """``new - old`` Table 1 mean AP_rot (points) of two points of one curve (the same fixed targets).

    Paired bootstrap over targets when both points hold per-target errors (``rot_err_deg``); otherwise an
    approximate unpaired interval (the two bootstrap half-widths added in quadrature: wider than the paired one,
    since both points are measured on the same targets and their errors are positively correlated)."""
    from navpose_core.metrics.intervals import paired_difference

    if "rot_err_deg" in new and "rot_err_deg" in old:
        d = paired_difference(table1_hits(new["rot_err_deg"]), table1_hits(old["rot_err_deg"]))
        return {"gain": 100 * d.difference, "ci95": [100 * d.low, 100 * d.high], "paired": True, "n": d.n}
    half = [(p["table1_mean_AP_rot_ci95"][1] - p["table1_mean_AP_rot_ci95"][0]) / 2 for p in (new, old)]
    g = new["table1_mean_AP_rot"] - old["table1_mean_AP_rot"]
    w = (half[0] ** 2 + half[1] ** 2) ** 0.5
    return {"gain": g, "ci95": [g - w, g + w], "paired": False, "n": int(new["n"])}


def seed_summary(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Several seeds of one policy on one checkpoint (the same fixed targets): the Table 1 mean AP_rot at every
    round all seeds reached (mean over seeds, sample SD, range, Student-t 95 % interval of the seed mean: that
    interval is over seeds, conditional on these targets), each seed's gain over the last ``PLATEAU_ROUNDS``
    rounds of its curve (and of the matched rounds), and the paired seed differences at equal rounds where both
    points hold per-target errors."""
    import itertools
    import statistics

    from navpose_core.metrics.intervals import paired_difference

    runs = sorted(runs, key=lambda r: r["seed"])
    common = sorted(set.intersection(*({p["rounds"] for p in r["points"]} for r in runs)))
    rows = []
    for rd in common:
        pts = [point_at(r, rd) for r in runs]
        vals = [p["table1_mean_AP_rot"] for p in pts]
        k = len(vals)
        mean = statistics.fmean(vals)
        sd = statistics.stdev(vals) if k > 1 else 0.0
        t = T975.get(k - 1, 1.96) * sd / k ** 0.5
        rows.append({"rounds": rd, "labelled_samples": [p["labelled_samples"] for p in pts],
                     "cpu_s": [p["cpu_s"] for p in pts], "values": vals,
                     "ci95": [p["table1_mean_AP_rot_ci95"] for p in pts], "mean": mean, "sd": sd,
                     "min": min(vals), "max": max(vals), "seed_mean_ci95": [mean - t, mean + t]})
    plateau = []
    for r in runs:
        last = r["points"][-1]
        old = point_at(r, last["rounds"] - PLATEAU_ROUNDS)
        entry: dict[str, Any] = {"seed": r["seed"], "last_rounds": last["rounds"],
                                 "last": last["table1_mean_AP_rot"], "last_ci95": last["table1_mean_AP_rot_ci95"]}
        if old is not None:
            entry["gain_last"] = {"from_rounds": old["rounds"], **point_gain(last, old)}
        if common and common[-1] != last["rounds"]:
            a, b = point_at(r, common[-1]), point_at(r, common[-1] - PLATEAU_ROUNDS)
            if a is not None and b is not None:
                entry["gain_matched"] = {"rounds": common[-1], "from_rounds": b["rounds"], **point_gain(a, b)}
        plateau.append(entry)
    pairs = []
    for a, b in itertools.combinations(runs, 2):
        for rd in common:
            pa, pb = point_at(a, rd), point_at(b, rd)
            if "rot_err_deg" in pa and "rot_err_deg" in pb:
                d = paired_difference(table1_hits(pa["rot_err_deg"]), table1_hits(pb["rot_err_deg"]))
                pairs.append({"a": a["seed"], "b": b["seed"], "rounds": rd, "difference": 100 * d.difference,
                              "ci95": [100 * d.low, 100 * d.high], "n": d.n})
    gains = []  # each seed's gain over the PLATEAU_ROUNDS rounds before every point (the plot's plateau panel)
    for r in runs:
        for p in r["points"]:
            old = point_at(r, p["rounds"] - PLATEAU_ROUNDS)
            if p["rounds"] >= PLATEAU_ROUNDS and old is not None:
                gains.append({"seed": r["seed"], "rounds": p["rounds"], **point_gain(p, old)})
    return {"policy": runs[0]["policy"], "seeds": [r["seed"] for r in runs],
            "commits": {r["seed"]: r["commit"] for r in runs}, "rows": rows, "plateau": plateau,
            "pairs": pairs, "gains": gains}


def _ci(v: float, ci: list[float], sign: bool = False) -> str:
    f = "+.1f" if sign else ".1f"
    return f"{v:{f}} [{ci[0]:{f}}, {ci[1]:{f}}]"


def seeds_markdown(sm: dict[str, Any]) -> list[str]:
    seeds = sm["seeds"]
    md = [f"## {sm['policy']}: seeds {', '.join(map(str, seeds))} together", "",
          "Commits: " + "; ".join(f"seed {s} `{c[:7]}`" for s, c in sm["commits"].items()) + ". Table 1 mean "
          "AP_rot at every round all seeds reached; 'seed mean' with its Student-t 95 % interval over the seeds "
          "(conditional on the 200 fixed targets, which all seeds share), SD = the seed-to-seed sample standard "
          "deviation.", ""]
    head = " | ".join(f"seed {s}" for s in seeds)
    md += [f"| rounds | samples | CPU s (per seed) | {head} | seed mean [t 95 %] | SD | min-max |",
           "|---:|---:|---|" + "---|" * len(seeds) + "---|---:|---|"]
    for row in sm["rows"]:
        samples = row["labelled_samples"]
        sam = str(samples[0]) if len(set(samples)) == 1 else "/".join(map(str, samples))
        vals = " | ".join(_ci(v, ci) for v, ci in zip(row["values"], row["ci95"]))
        md.append(f"| {row['rounds']} | {sam} | {' / '.join(f'{c:.0f}' for c in row['cpu_s'])} | {vals} | "
                  f"{_ci(row['mean'], row['seed_mean_ci95'])} | {row['sd']:.1f} | {row['min']:.1f}-{row['max']:.1f} |")
    md += ["", f"Where each seed flattens: the gain in Table 1 mean AP_rot over the last {PLATEAU_ROUNDS} rounds "
           "before its last point (and before the last round all seeds reached), with its 95 % interval: paired "
           "bootstrap over the 200 targets where both points hold per-target errors, otherwise (marked *) the "
           "approximate unpaired interval (half-widths in quadrature; wider than the paired one). 'held' = the "
           "interval excludes 0 (still rising); 'not resolved' = flat within the interval.", ""]
    for e in sm["plateau"]:
        line = f"- seed {e['seed']}: round {e['last_rounds']} {_ci(e['last'], e['last_ci95'])}"
        for key, label in (("gain_last", "last"), ("gain_matched", "matched")):
            g = e.get(key)
            if g:
                upto = g.get("rounds", e["last_rounds"])
                verdict = "held" if g["ci95"][0] > 0 else ("not held" if g["ci95"][1] < 0 else "not resolved")
                line += (f"; gain rounds {g['from_rounds']} -> {upto}: {_ci(g['gain'], g['ci95'], True)}"
                         f"{'' if g['paired'] else '*'} ({verdict})")
        md.append(line)
    if sm["pairs"]:
        md += ["", "Seeds compared at equal rounds (paired on the 200 targets; only points that hold per-target "
               "errors): difference in Table 1 mean AP_rot, points [95 % interval].", "",
               "| rounds | " + " | ".join(sorted({f"s{p['a']} - s{p['b']}" for p in sm["pairs"]})) + " |"]
        cols = sorted({f"s{p['a']} - s{p['b']}" for p in sm["pairs"]})
        md.append("|---:|" + "---|" * len(cols))
        for rd in sorted({p["rounds"] for p in sm["pairs"]}):
            cells = []
            for c in cols:
                hit = [p for p in sm["pairs"] if p["rounds"] == rd and f"s{p['a']} - s{p['b']}" == c]
                cells.append(_ci(hit[0]["difference"], hit[0]["ci95"], True) if hit else "")
            md.append(f"| {rd} | " + " | ".join(cells) + " |")
    md.append("")
    return md


def _variant_label(run: dict[str, Any]) -> str:
    tag = run.get("variant", "")
    return f" ({tag})" if tag else ""


def write_report(checkpoint: str, out: Path) -> None:
    runs = []
    for path in sorted(out.glob(f"learning_curve_*_{checkpoint}_s*.json")):
        run = json.loads(path.read_text())
        if isinstance(run, dict) and "points" in run and "policy" in run:  # a curve (not another script's json)
            runs.append(run)
    if not runs:
        return
    md = [f"# Learning curves on the shipped voxel {checkpoint}", "",
          "Each run: `benchmarks/learning_curve.py` (command and commit per run below), one torch thread, "
          "evaluated on the same fixed simulator targets (the policy's prior, target seed 1234, the targets of "
          "`navpose test --data.num_targets N`; none are training goals). AP: % of targets whose final rotation "
          "error is under the threshold, [95 % interval] (Wilson for one threshold, bootstrap over targets for "
          "the means). 'samples' = labelled samples the network has trained on; CPU s / wall s = training only "
          "(evaluation excluded). The machine was shared (2 cores, other helpers' jobs; load average per point "
          "in the json): seconds are indicative, samples are exact.", ""]
    for run in runs:
        imitation = run["policy"] != "sac"
        md += [f"## {run['policy']} seed {run['seed']}{_variant_label(run)}", "", f"Command: `{run['command']}`", "",
               f"Commit: `{run['commit']}`. Settings: {json.dumps(run['settings'])}. "
               f"Resume CPU s (cache rebuild, not training): {run.get('resume_cpu_s', 0)}.", ""]
        head = ("rounds | samples" if imitation else "env steps | updates")
        md += [f"| {head} | CPU s | wall s | Table 1 mean AP_rot | report mean AP_rot | AP10 | AP30 | "
               "median rot. err. deg | targets |", "|---:|---:|---:|---:|---|---|---|---|---:|---:|"]
        for p in run["points"]:
            first = (f"{p['rounds']} | {p['labelled_samples']}" if imitation else f"{p['env_steps']} | {p['updates']}")
            md.append(f"| {first} | {p['cpu_s']:.0f} | {p['wall_s']:.0f} | {_fmt(p, 'table1_mean_AP_rot')} | "
                      f"{_fmt(p, 'report_mean_AP_rot')} | {_fmt(p, 'AP_rot10')} | {_fmt(p, 'AP_rot30')} | "
                      f"{p['rot_err_median_deg']:.1f} | {p['n']} |")
        md.append("")
        d = run.get("diagnosis")
        if d:
            md += [f"Diagnosis of the last checkpoint (round {d['rounds']}, `--diagnose`): held-out Table 1 mean "
                   f"{_fmt(d['heldout'], 'table1_mean_AP_rot')} vs {_fmt(d['training_goals'], 'table1_mean_AP_rot')} "
                   f"on {d['training_goals']['n']} goals it trained on (round 0); with T = {d['heldout_2T']['steps']} "
                   f"instead of {run['settings']['steps']}: {_fmt(d['heldout_2T'], 'table1_mean_AP_rot')}, with "
                   f"{run['settings']['steps']} undamped steps (step_decay 1 instead of "
                   f"{d['heldout_undamped']['trained_step_decay']}): {_fmt(d['heldout_undamped'], 'table1_mean_AP_rot')}; "
                   f"held-out errors over 60 deg: {d['errors']['over_60_deg_pct']} %, over 90 deg: "
                   f"{d['errors']['over_90_deg_pct']} %, median of those under 30 deg: "
                   f"{d['errors']['median_of_under_30_deg']} deg.", ""]
    groups: dict[str, list[dict[str, Any]]] = {}
    for run in runs:  # seeds of one recipe: a variant is its own group
        groups.setdefault(run["policy"] + _variant_label(run), []).append(run)
    summaries = [seed_summary(rs) for rs in groups.values() if len(rs) >= 2]
    for sm in summaries:
        md += seeds_markdown(sm)
    md += [f"![curves](learning_curve_{checkpoint}.png)", ""]
    notes = out / f"learning_curve_{checkpoint}_notes.md"
    if notes.is_file():
        md += [notes.read_text().rstrip(), ""]
    atomic_text(out / f"learning_curve_{checkpoint}.md", "\n".join(md))
    if summaries:
        atomic_text(out / f"learning_curve_{checkpoint}_seeds.json",
                    json.dumps({"checkpoint": checkpoint, "summaries": summaries,
                                "sources": [f"learning_curve_{r['policy']}_{checkpoint}_s{r['seed']}"
                                            f"{'_' + r['variant'] if r.get('variant') else ''}.json"
                                            for rs in groups.values() if len(rs) >= 2 for r in rs]},
                               indent=2) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, grid = plt.subplots(2 if summaries else 1, 3, figsize=(16, 8.5 if summaries else 4), squeeze=False)
    axes = grid[0]
    for run in runs:
        label = f"{run['policy']} s{run['seed']}{_variant_label(run)}"
        pts = run["points"]
        y = [p["table1_mean_AP_rot"] for p in pts]
        lo = [p["table1_mean_AP_rot_ci95"][0] for p in pts]
        hi = [p["table1_mean_AP_rot_ci95"][1] for p in pts]
        xs = [p["labelled_samples"] if run["policy"] != "sac" else p["env_steps"] for p in pts]
        ts = [p["cpu_s"] / 60.0 for p in pts]
        for ax, x in ((axes[0], xs), (axes[1], ts)):
            (line,) = ax.plot(x, y, marker="o", markersize=3, label=label)
            ax.fill_between(x, lo, hi, alpha=0.15, color=line.get_color())
        for key, style in (("AP_rot10", "--"), ("AP_rot30", "-")):
            (line,) = axes[2].plot(xs, [p[key] for p in pts], marker="o", markersize=3, linestyle=style,
                                   label=f"{label} {key}")
            axes[2].fill_between(xs, [p[f"{key}_ci95"][0] for p in pts], [p[f"{key}_ci95"][1] for p in pts],
                                 alpha=0.12, color=line.get_color())
    axes[0].set_xlabel("labelled samples (imitation) / environment steps (SAC)")
    axes[1].set_xlabel("training CPU minutes (one thread, shared machine)")
    axes[2].set_xlabel(axes[0].get_xlabel())
    for ax in axes[:2]:
        ax.set_ylabel("Table 1 mean AP_rot % (10/30/60 deg), 95 % band")
    axes[2].set_ylabel("AP_rot10 / AP_rot30 %, 95 % band")
    for sm in summaries:
        rows = [r for r in sm["rows"] if r["rounds"] > 0]  # from round 3: the plateau region, not the start
        xs = [r["labelled_samples"][0] for r in rows]
        ts = [sum(r["cpu_s"]) / len(r["cpu_s"]) / 60.0 for r in rows]
        label = f"{sm['policy']} mean of seeds {','.join(map(str, sm['seeds']))}"
        for ax, x in ((grid[1][0], xs), (grid[1][1], ts)):
            (line,) = ax.plot(x, [r["mean"] for r in rows], marker="o", markersize=3, label=label)
            ax.fill_between(x, [r["min"] for r in rows], [r["max"] for r in rows], alpha=0.25,
                            color=line.get_color(), label="seed range (min-max)")
            ax.plot(x, [r["mean"] - r["sd"] for r in rows], ":", color=line.get_color(), label="mean +- SD")
            ax.plot(x, [r["mean"] + r["sd"] for r in rows], ":", color=line.get_color())
        for seed in sm["seeds"]:
            g = [e for e in sm["gains"] if e["seed"] == seed]
            if not g:
                continue
            x = [e["rounds"] for e in g]
            (line,) = grid[1][2].plot(x, [e["gain"] for e in g], marker="o", markersize=3,
                                      linestyle="-" if all(e["paired"] for e in g) else "--",
                                      label=f"{sm['policy']} s{seed}" + ("" if all(e["paired"] for e in g)
                                                                          else " (unpaired interval)"))
            grid[1][2].fill_between(x, [e["ci95"][0] for e in g], [e["ci95"][1] for e in g], alpha=0.12,
                                    color=line.get_color())
    if summaries:
        grid[1][0].set_xlabel("labelled samples")
        grid[1][1].set_xlabel("training CPU minutes (mean over seeds at each round)")
        for ax in grid[1][:2]:
            ax.set_ylabel("Table 1 mean AP_rot %, mean over seeds (from round 3)")
        grid[1][2].axhline(0.0, color="k", linewidth=0.8)
        grid[1][2].set_ylim(-6.0, 20.0)  # the first gains (about +55 at round 9) lie above: the plateau is the point
        grid[1][2].set_xlabel("round")
        grid[1][2].set_ylabel(f"gain over the previous {PLATEAU_ROUNDS} rounds, points (95 %)")
    for ax in grid.ravel():
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(f"Learning curves on the voxel {checkpoint} (fixed simulator targets)")
    fig.tight_layout()
    tmp = out / f"learning_curve_{checkpoint}.png.{os.getpid()}.tmp.png"
    fig.savefig(tmp, dpi=110)
    os.replace(tmp, out / f"learning_curve_{checkpoint}.png")
    plt.close(fig)


# ----------------------------------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--policy", choices=("dagger", "bc", "sac"), default="dagger")
    p.add_argument("--checkpoint", default="mug", help="shipped voxel generator (mug, laptop, bottle)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--cpu-minutes", type=float, default=45.0, help="training CPU budget (evaluation excluded)")
    p.add_argument("--eval-every", type=int, default=3, help="rounds (bc/dagger) or env steps (sac) per point")
    p.add_argument("--eval-targets", type=int, default=200)
    p.add_argument("--max-rounds", type=int, default=1000)
    p.add_argument("--max-env-steps", type=int, default=10**9)
    p.add_argument("--sac-save-replay", action="store_true", help="keep SAC's replay buffer in the checkpoint")
    p.add_argument("--lr-schedule", choices=("constant", "cosine", "exponential"), default="constant",
                   help="imitation: learning rate over rounds (ImitationPolicy lr_schedule)")
    p.add_argument("--lr-schedule-rounds", type=int, default=40, help="the schedule's horizon in rounds")
    p.add_argument("--lr-floor", type=float, default=0.1, help="the schedule's final factor of the learning rate")
    p.add_argument("--round-start-fraction", type=float, default=0.0,
                   help="dagger: fraction of every round's samples drawn at the episode start (off-policy)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--run-dir", type=Path, default=None)
    p.add_argument("--out", type=Path, default=RESULTS)
    p.add_argument("--report-only", action="store_true", help="only rewrite the md and png from the jsons")
    p.add_argument("--backfill-errors", action="store_true",
                   help="add per-target errors to the json's last point from the run's last.ckpt (if it reproduces)")
    p.add_argument("--diagnose", action="store_true",
                   help="evaluate the run's last checkpoint for what limits it (into its json); no training")
    args = p.parse_args(argv)
    if args.eval_every <= 0 or args.eval_targets <= 0 or args.cpu_minutes <= 0:
        p.error("--eval-every, --eval-targets and --cpu-minutes must be > 0")
    args.out.mkdir(parents=True, exist_ok=True)
    if args.report_only:
        write_report(args.checkpoint, args.out)
        return 0
    commit = git_commit()
    torch.set_num_threads(args.threads)
    if args.policy == "sac" and variant_options(args):
        p.error("--lr-schedule and --round-start-fraction are imitation options (bc, dagger)")
    if args.policy == "bc" and args.round_start_fraction:
        p.error("--round-start-fraction is a DAgger option (BC's rounds are off-policy: its start_fraction is 0.5)")
    tag = variant_tag(variant_options(args))
    suffix = f"_{tag}" if tag else ""
    run_dir = args.run_dir or ROOT / "runs" / "learning_curve" / f"{args.policy}_{args.checkpoint}_s{args.seed}{suffix}"
    run_dir.mkdir(parents=True, exist_ok=True)
    command = ("OMP_NUM_THREADS=1 python benchmarks/learning_curve.py "
               + " ".join(sys.argv[1:] if argv is None else argv))
    settings = ({**RECIPE, "steps": STEPS[args.policy], **variant_options(args)} if args.policy != "sac"
                else {**SAC_KWARGS, "steps": SAC_STEPS})
    name = f"learning_curve_{args.policy}_{args.checkpoint}_s{args.seed}{suffix}"
    started = json.loads((args.out / f"{name}.json").read_text()) if (args.out / f"{name}.json").is_file() else {}
    resumed = (run_dir / "last.ckpt").is_file()  # a fresh run does not inherit an old json's commits
    commits = [c for c in started.get("commits", []) if c != commit and (resumed or args.diagnose)] + [commit]

    def record(points: list[dict[str, Any]], extra: dict[str, Any]) -> None:
        data = {"policy": args.policy, "checkpoint": args.checkpoint, "seed": args.seed, **({"variant": tag} if tag else {}),
                "command": command,
                "commit": commit, "commits": commits, "settings": settings, "cpu_minutes_budget": args.cpu_minutes,
                "eval_every": args.eval_every, "eval_targets": args.eval_targets, "target_seed": TARGET_SEED,
                "ap_unit": "percent", "machine": {"platform": platform.platform(), "torch": torch.__version__,
                                                  "threads": args.threads, "shared": "2-core CPU, other jobs"},
                **extra, "points": points}
        atomic_text(args.out / f"{name}.json", json.dumps(data, indent=2, allow_nan=True) + "\n")
        write_report(args.checkpoint, args.out)

    if args.backfill_errors:
        if not started:
            p.error(f"--backfill-errors needs {args.out / name}.json")
        atomic_text(args.out / f"{name}.json",
                    json.dumps(backfill_errors(args, run_dir, started, commit), indent=2, allow_nan=True) + "\n")
        write_report(args.checkpoint, args.out)
        print(f"[curve] per-target errors of round {started['points'][-1]['rounds']} added to {name}.json")
        return 0
    if args.diagnose:
        if not started:
            p.error(f"--diagnose needs {args.out / name}.json: run the curve first")
        started["diagnosis"] = {**diagnose(args, run_dir), "command": command, "commit": commit}
        atomic_text(args.out / f"{name}.json", json.dumps(started, indent=2, allow_nan=True) + "\n")
        write_report(args.checkpoint, args.out)
        print(f"[curve] diagnosis: {json.dumps(started['diagnosis'])}")
        return 0
    (run_sac if args.policy == "sac" else run_imitation)(args, run_dir, record)
    print(f"[curve] wrote {args.out / name}.json and learning_curve_{args.checkpoint}.{{md,png}}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
