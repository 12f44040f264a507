"""Why the shipped car DAgger scores AP30 95 on exp_table1_car's 20 simulator targets and ~66 on fresh ones.

    OMP_NUM_THREADS=1 python benchmarks/graf_car_targets.py --threads 1

Three questions, each answered with measurements:

1. Overlap: were the table's targets (``common.simulator_goals(car, 20, seed 0)``) among the policy's training
   goals? Every training goal of the shipped ``dagger_car`` is regenerated from its seeds (the quick run's round 0
   and 4 on-policy rounds, the continuation's round 0 and 10 rounds: DAgger draws each round's goals first from
   ``torch.Generator().manual_seed(seed * 1_000_003 + round * 7919)``), checked against the continuation's saved
   aggregate (``--aggregate``, the run's ``last.ckpt``), and each test target's nearest training goal is measured
   (rotation geodesic; full state vector).
2. Selection: the table's targets chose the shipped policy (the results' git history names the candidates scored
   on them); that is stated in the results, not measured here.
3. Easier targets? Goal features (azimuth distance from the start, elevation, in-plane angle, translation, |z|) of
   the table's 20 against fresh targets (target seeds ``--fresh-seeds``, ``--fresh-targets`` each); the shipped
   policy's per-target errors on all of them (DAgger and DAgger+GD10, the same navigation as the table), its AP30
   by azimuth-distance bin, and the AP30 the fresh targets predict for the table's mix of bins.

Writes ``graf_car_targets.{json,md}`` under ``--results``; per-target errors are cached in ``--cache``.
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

from _provenance import git_commit  # noqa: E402

from experiments import common  # noqa: E402

BINS = [(0, 45), (45, 90), (90, 135), (135, 180.01)]


def training_goals(prior: Any, latent_dim: int, hp: dict[str, Any], stages: list[dict[str, int]]) -> list[torch.Tensor]:
    """Every goal the shipped DAgger trained on, per stage: round 0 off-policy (goal then state from the prior,
    ``rollouts.off_policy_samples``), then each on-policy round's episode goals (``RolloutCollector.collect``
    draws them first)."""
    from navpose_core.policies.rollouts import off_policy_samples

    seed = int(hp["seed"])
    steps = int(hp.get("rollout_steps") or hp["steps"])
    out = []
    for st in stages:
        rng = torch.Generator().manual_seed(seed * 1_000_003 + 0 * 7919)
        goals, _ = off_policy_samples(prior, latent_dim, st["initial_samples"], rng, float(hp["start_fraction"]), False)
        parts = [goals]
        for r in range(1, st["rounds"] + 1):
            rng = torch.Generator().manual_seed(seed * 1_000_003 + r * 7919)
            episodes = max(1, -(-st["samples_per_round"] // steps))
            parts.append(prior.sample(episodes, latent_dim, generator=rng).as_vector())
        out.append(torch.cat(parts))
    return out


def nearest(test: Any, train_vec: torch.Tensor, symmetric: bool) -> dict[str, torch.Tensor]:
    """Per test goal: the rotation geodesic (deg) to the nearest training goal, and the full-vector L2 distance."""
    from navpose_core.geometry import state_rotation_error

    tv = test.as_vector()
    rot_nn, vec_nn = [], []
    for i in range(tv.shape[0]):
        g = tv[i:i + 1].expand(train_vec.shape[0], -1)
        rot = torch.rad2deg(state_rotation_error(train_vec[:, :3], g[:, :3], symmetric))
        rot_nn.append(rot.min())
        vec_nn.append((train_vec - g).norm(dim=1).min())
    return {"rot_deg": torch.stack(rot_nn), "vec": torch.stack(vec_nn)}


def features(prior: Any, goals: Any) -> dict[str, torch.Tensor]:
    from navpose_core.state import wrap_angle

    return {"az_from_start_deg": torch.rad2deg(wrap_angle(goals.rotation[:, :1] - prior.initial[0]).abs().squeeze(1)),
            "elevation_deg": torch.rad2deg(goals.rotation[:, 1]),
            "inplane_abs_deg": torch.rad2deg(goals.rotation[:, 2]).abs(),
            "translation_norm": goals.translation.norm(dim=1),
            "z_norm": goals.latent.norm(dim=1)}


def mean_diff_ci(a: torch.Tensor, b: torch.Tensor, n_boot: int = 4000, seed: int = 0) -> tuple[float, float, float]:
    """mean(a) - mean(b) with a 95 % bootstrap interval (independent samples)."""
    g = torch.Generator().manual_seed(seed)
    a, b = a.double(), b.double()
    ia = torch.randint(0, a.numel(), (n_boot, a.numel()), generator=g)
    ib = torch.randint(0, b.numel(), (n_boot, b.numel()), generator=g)
    d = a[ia].mean(1) - b[ib].mean(1)
    return float(a.mean() - b.mean()), float(d.quantile(0.025)), float(d.quantile(0.975))


def logistic_fit(x: torch.Tensor, y: torch.Tensor, l2: float = 1e-2, iters: int = 500) -> tuple[torch.Tensor, torch.Tensor]:
    """Logistic regression of y (0/1) on standardised features x (N, F) by Newton steps; returns (weights, bias)
    in the standardised space (with the features' mean and std applied by :func:`logistic_predict`)."""
    x = x.double()
    xb = torch.cat([x, torch.ones(x.shape[0], 1, dtype=x.dtype)], 1)
    w = torch.zeros(xb.shape[1], dtype=x.dtype)
    reg = l2 * torch.eye(xb.shape[1], dtype=x.dtype)
    reg[-1, -1] = 0.0
    for _ in range(iters):
        p = torch.sigmoid(xb @ w)
        grad = xb.T @ (p - y.double()) + reg @ w
        hess = xb.T @ (xb * (p * (1 - p)).unsqueeze(1)) + reg
        step = torch.linalg.solve(hess, grad)
        w = w - step
        if float(step.abs().max()) < 1e-10:
            break
    return w[:-1], w[-1]


def poisson_binomial_tail(k: int, p: torch.Tensor) -> float:
    """P(X >= k) for X the number of successes of independent trials with probabilities p."""
    dist = torch.zeros(p.numel() + 1, dtype=torch.float64)
    dist[0] = 1.0
    for q in p.double():
        dist[1:] = dist[1:] * (1 - q) + dist[:-1] * q
        dist[0] = dist[0] * (1 - q)
    return float(dist[k:].sum())


def binom_tail(k: int, n: int, p: float) -> float:
    """P(X >= k) for X ~ Binomial(n, p)."""
    return float(sum(math.comb(n, j) * p ** j * (1 - p) ** (n - j) for j in range(k, n + 1)))


def evaluate_set(policies: dict[str, Any], gen: Any, goals: Any, cache: Path, tag: str) -> dict[str, dict[str, Any]]:
    out = {}
    for name, pol in policies.items():
        f = cache / f"{tag}_{name.replace('+', '_')}.pt"
        if f.exists():
            out[name] = torch.load(f, weights_only=True)
            continue
        images = common.render(gen, goals)
        r = common.navigate_batches(pol, images, goals.pose, None, 20)
        keep = {"rot": r["rot"], "trans": r["trans"], "final": r["final"], "n": r["n"],
                "seconds_per_image": torch.tensor(r["seconds_per_image"]),
                "cpu_seconds_per_image": torch.tensor(r["cpu_seconds_per_image"])}
        torch.save(keep, f)
        out[name] = keep
        print(f"[targets] {tag} {name}: AP30 {common.ap(r['rot'], 30):.1f} ({r['n']} targets, "
              f"{r['seconds_per_image']:.2f} s/image)", flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--table-targets", type=int, default=20)
    ap.add_argument("--fresh-seeds", default="1,2,3,4")
    ap.add_argument("--fresh-targets", type=int, default=40)
    ap.add_argument("--aggregate", type=Path, default=ROOT / "runs" / "car_dagger_warm10x2048" / "last.ckpt",
                    help="the continuation's Lightning checkpoint (its aggregate's goals check the regenerated ones)")
    ap.add_argument("--cache", type=Path, default=ROOT / "runs" / "car_targets")
    ap.add_argument("--results", type=Path, default=ROOT / "benchmarks" / "results")
    args = ap.parse_args()
    commit = git_commit()
    torch.set_num_threads(args.threads)
    args.cache.mkdir(parents=True, exist_ok=True)
    t0, c0 = time.perf_counter(), time.process_time()
    ns = argparse.Namespace(generator="graf", checkpoint=None, policy_weights="shipped")
    gen = common.load_generator(ns)
    dagger, meta = common.shipped_policy(ns, gen, "dagger")
    hybrid, _ = common.shipped_policy(ns, gen, "dagger", refine_steps=10, log=False)
    prior = dagger.prior
    full = prior.with_full_azimuth()
    hp = {k: v for k, v in dict(dagger.hparams).items()}

    # 1. overlap with the training goals
    quick, cont = training_goals(full, gen.latent_dim, hp, [
        {"initial_samples": 4096, "rounds": 4, "samples_per_round": 1024},
        {"initial_samples": 2048, "rounds": 10, "samples_per_round": 2048}])
    check: dict[str, Any] = {"aggregate": str(args.aggregate)}
    if args.aggregate.is_file():
        agg_raw = torch.load(args.aggregate, map_location="cpu", weights_only=True)["imitation"]["goals"]
        check["aggregate_dtype"] = str(agg_raw.dtype)
        agg = agg_raw.float()
        uniq = torch.unique(agg, dim=0)
        regen = torch.unique(cont.float(), dim=0)
        # every regenerated goal in the aggregate (exactly), and the other way round
        exact = "donot_use_mm_for_euclid_dist"  # the matrix-product shortcut is off by ~1e-3 here
        d_ab = torch.cdist(regen, uniq, compute_mode=exact).min(1).values
        d_ba = torch.cdist(uniq, regen, compute_mode=exact).min(1).values
        check.update({"aggregate_samples": int(agg.shape[0]), "aggregate_unique_goals": int(uniq.shape[0]),
                      "regenerated_unique_goals": int(regen.shape[0]),
                      "max_regenerated_to_aggregate": float(d_ab.max()), "max_aggregate_to_regenerated": float(d_ba.max())})
        print("[targets] aggregate check", check, flush=True)
    train_all = torch.cat([quick, cont])
    sets: dict[str, Any] = {"table (seed 0)": common.simulator_goals(gen, args.table_targets, 0, True)}
    seeds = [int(s) for s in args.fresh_seeds.split(",") if s.strip()]
    for s in seeds:
        sets[f"fresh seed {s}"] = common.simulator_goals(gen, args.fresh_targets, s, True)
    overlap = {}
    for name, goals in sets.items():
        nn = nearest(goals, train_all, prior.symmetric)
        overlap[name] = {"nn_rot_deg": nn["rot_deg"].tolist(), "nn_vec": nn["vec"].tolist(),
                         "exact_duplicates": int((nn["vec"] < 1e-5).sum())}
    # the seeds themselves: the test targets' generators vs every training generator
    train_seeds = sorted({int(hp["seed"]) * 1_000_003 + r * 7919 for r in range(0, 11)})
    test_seeds = [10_000 + s for s in [0, *seeds]]

    # 3. features and per-target errors
    feats = {name: features(prior, goals) for name, goals in sets.items()}
    results = {name: evaluate_set({"dagger": dagger, "dagger+gd10": hybrid}, gen, goals, args.cache,
                                  name.replace(" ", "_").replace("(", "").replace(")", ""))
               for name, goals in sets.items()}
    table = "table (seed 0)"
    fresh = [n for n in sets if n != table]

    def pool(key: str, pol: str | None = None) -> torch.Tensor:
        if pol is None:
            return torch.cat([feats[n][key] for n in fresh])
        return torch.cat([results[n][pol][key] for n in fresh])

    summary = {n: {p: common.summary({**r, "seconds_per_image": float(r["seconds_per_image"])}) for p, r in res.items()}
               for n, res in results.items()}
    fresh_pooled = {p: common.summary({"rot": pool("rot", p), "trans": pool("trans", p), "n": int(pool("rot", p).numel()),
                                       "seconds_per_image": float("nan")}) for p in ("dagger", "dagger+gd10")}
    feat_cmp = {k: mean_diff_ci(feats[table][k], pool(k)) for k in feats[table]}
    feat_means = {k: {"table": float(feats[table][k].double().mean()), "fresh": float(pool(k).double().mean())}
                  for k in feats[table]}
    # AP30 by azimuth-distance bin
    bins = []
    az_t, az_f = feats[table]["az_from_start_deg"], pool("az_from_start_deg")
    for lo, hi in BINS:
        mt, mf = (az_t >= lo) & (az_t < hi), (az_f >= lo) & (az_f < hi)
        row: dict[str, Any] = {"bin": [lo, min(hi, 180)], "n_table": int(mt.sum()), "n_fresh": int(mf.sum())}
        for p in ("dagger", "dagger+gd10"):
            row[f"table_{p}"] = common.rotation_ap(results[table][p]["rot"][mt], 30)
            row[f"fresh_{p}"] = common.rotation_ap(pool("rot", p)[mf], 30)
        bins.append(row)
    # the fresh targets' AP30 per bin, weighted by the table's bin counts: what the table's azimuth mix predicts
    predicted = {}
    for p in ("dagger", "dagger+gd10"):
        w = [(b["n_table"], b[f"fresh_{p}"][0]) for b in bins if b["n_fresh"]]
        predicted[p] = sum(n * a for n, a in w) / max(1, sum(n for n, _ in w))
    hits_table = int((results[table]["dagger+gd10"]["rot"] <= 30).sum())
    p_fresh = fresh_pooled["dagger+gd10"]["AP_rot30"] / 100
    chance = {"table_hits": hits_table, "n": args.table_targets,
              "p_at_fresh_rate": binom_tail(hits_table, args.table_targets, p_fresh),
              "p_at_mix_predicted_rate": binom_tail(hits_table, args.table_targets, predicted["dagger+gd10"] / 100)}
    # how unusual is a 20-target block among the fresh ones? (AP30 of DAgger+GD on consecutive blocks of 20)
    # every goal feature at once: a logistic model of the hybrid's AP30 hit on the fresh targets, applied to the
    # table's targets (their expected AP30, and how likely their hit count is under it)
    keys = list(feats[table])
    xf = torch.stack([pool(k) for k in keys], 1).double()
    mu, sd = xf.mean(0), xf.std(0)
    yf = (pool("rot", "dagger+gd10") <= 30).double()
    w, b = logistic_fit((xf - mu) / sd, yf)
    xt = (torch.stack([feats[table][k] for k in keys], 1).double() - mu) / sd
    p_table = torch.sigmoid(xt @ w + b)
    p_fresh_fit = torch.sigmoid(((xf - mu) / sd) @ w + b)
    feature_model = {"features": keys, "weights_per_sd": w.tolist(), "bias": float(b),
                     "expected_table_AP30": 100 * float(p_table.mean()), "expected_fresh_AP30": 100 * float(p_fresh_fit.mean()),
                     "p_table_hits_or_more": poisson_binomial_tail(hits_table, p_table)}
    # AP30 by elevation bin (near top-down views alias azimuth and in-plane rotation)
    el_bins = []
    el_t, el_f = feats[table]["elevation_deg"], pool("elevation_deg")
    for lo, hi in ((-90, 30), (30, 60), (60, 90.01)):
        mt, mf = (el_t >= lo) & (el_t < hi), (el_f >= lo) & (el_f < hi)
        el_bins.append({"bin": [lo, min(hi, 90)], "n_table": int(mt.sum()), "n_fresh": int(mf.sum()),
                        "table_dagger+gd10": common.rotation_ap(results[table]["dagger+gd10"]["rot"][mt], 30),
                        "fresh_dagger+gd10": common.rotation_ap(pool("rot", "dagger+gd10")[mf], 30)})
    blocks = []
    for n in fresh:
        r = results[n]["dagger+gd10"]["rot"]
        for i in range(0, r.numel() - args.table_targets + 1, args.table_targets):
            blocks.append(common.ap(r[i:i + args.table_targets], 30))
    errs_f = pool("rot", "dagger+gd10")
    fail_kinds = {"fresh_failures": int((errs_f > 30).sum()), "fresh_flips_over_150": int((errs_f > 150).sum()),
                  "fresh_30_to_90": int(((errs_f > 30) & (errs_f <= 90)).sum()),
                  "fresh_90_to_150": int(((errs_f > 90) & (errs_f <= 150)).sum())}
    # is DAgger alone's miss what GD cannot fix? fraction of DAgger+GD failures whose DAgger error was > 60 deg
    dag_f = pool("rot", "dagger")
    fail_kinds["fresh_hybrid_failures_with_dagger_over_60"] = int(((errs_f > 30) & (dag_f > 60)).sum())
    elapsed = {"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0}
    nav_cpu = sum(float(r["cpu_seconds_per_image"]) * int(r["n"]) for res in results.values() for r in res.values())
    command = " ".join(["python", "benchmarks/graf_car_targets.py", *sys.argv[1:]])
    out = {"command": command, "commit": commit, "policy": meta, "aggregate_check": check,
           "training_goals": {"quick": int(quick.shape[0]), "continuation": int(cont.shape[0])},
           "train_rng_seeds": train_seeds, "test_rng_seeds": test_seeds, "overlap": overlap,
           "features": {n: {k: v.tolist() for k, v in f.items()} for n, f in feats.items()},
           "feature_means": feat_means, "feature_table_minus_fresh": feat_cmp,
           "summary": summary, "fresh_pooled": fresh_pooled, "bins_az_from_start": bins, "mix_predicted_AP30": predicted,
           "chance": chance, "feature_model": feature_model, "bins_elevation": el_bins, "fresh_blocks_of_20_hybrid_AP30": blocks, "fresh_failure_kinds": fail_kinds,
           "per_target": {n: {p: {"rot_err_deg": r["rot"].tolist(), "trans_err": r["trans"].tolist()}
                              for p, r in res.items()} for n, res in results.items()},
           "elapsed": elapsed, "navigation_cpu_s": nav_cpu, "machine": "shared 2-core CPU, 1 torch thread", "load_at_end": os.getloadavg()}
    args.results.mkdir(parents=True, exist_ok=True)
    (args.results / "graf_car_targets.json").write_text(json.dumps(out, indent=1, default=float))

    def ci(s: dict[str, Any], k: str) -> str:
        return f"{s[k]:.1f} [{s[k + '_ci95'][0]:.1f}, {s[k + '_ci95'][1]:.1f}]"

    nt = len(fresh) * args.fresh_targets
    L = ["# The car DAgger's 20 table targets vs fresh targets: overlap, selection, difficulty", "",
         f"Command: `OMP_NUM_THREADS=1 {command}`", "", f"Commit: `{commit}`.", "",
         f"Policy: the shipped `{meta['file']}` (sha256 {meta['file_sha256'][:12]}); DAgger and DAgger+GD10 navigate "
         "from the mean pose as in exp_table1_car (T = 10, step decay 0.6). Targets: exp_table1_car's "
         f"{args.table_targets} simulator targets (`common.simulator_goals(car, {args.table_targets}, seed 0, full "
         f"azimuth)`) and {len(fresh)} x {args.fresh_targets} fresh ones (target seeds {args.fresh_seeds}), all from the "
         f"same full-circle prior. APs in % with 95 % intervals (Wilson). Shared 2-core CPU, 1 thread; "
         f"navigation {nav_cpu:.0f} CPU s (the per-target errors are cached in `--cache` when first measured; a "
         f"re-run reads them), this run {elapsed['cpu_s']:.0f} CPU s ({elapsed['wall_s']:.0f} s wall).", "",
         "## 1. Were the table's targets training goals?", "",
         f"Every training goal was regenerated from DAgger's seeds: quick run {quick.shape[0]} goal rows (4096 round-0 "
         f"+ 4 x 103 episodes), continuation {cont.shape[0]} (2048 + 10 x 205 episodes). "
         + (f"Check against the continuation's saved aggregate (`{args.aggregate.relative_to(ROOT) if args.aggregate.is_relative_to(ROOT) else args.aggregate}`): "
            f"{check['aggregate_unique_goals']} unique goals there, {check['regenerated_unique_goals']} regenerated, "
            f"largest distance either way {max(check['max_regenerated_to_aggregate'], check['max_aggregate_to_regenerated']):.2g}"
            f" (the same set; the aggregate stores its goals as {check['aggregate_dtype']})." if "aggregate_unique_goals" in check else "(no saved aggregate to check against.)"),
         f"Training goals come from generators seeded {train_seeds[0]}, {train_seeds[1]}, ..., {train_seeds[-1]} "
         f"(seed x 1000003 + round x 7919); the test targets from {', '.join(map(str, test_seeds))} "
         "(10000 + target seed): no shared stream.", "",
         "| target set | targets | exact duplicates of a training goal | nearest training goal, rotation (deg): median | max | nearest, full state vector (L2): median |",
         "|---|---:|---:|---:|---:|---:|"]
    for n, o in overlap.items():
        r, v = torch.tensor(o["nn_rot_deg"]), torch.tensor(o["nn_vec"])
        L.append(f"| {n} | {r.numel()} | {o['exact_duplicates']} | {float(r.median()):.2f} | {float(r.max()):.2f} | "
                 f"{float(v.median()):.2f} |")
    L += ["", "## 2. Selection", "",
          "The table's 20 targets chose the shipped policy: three car DAgger candidates were scored on exactly them "
          "(git history of `graf_car_dagger.md`: 300f0e3 the quick one + 4 rounds x 1024, DAgger+GD AP30 60.0; 125d3c1 "
          "the quick one + 10 rounds x 2048, 95.0; the quick one itself, 65.0 in exp_table1_car) and the best, 95.0, "
          "ships; its per-round curve was measured on them too. So AP30 95.0 on these 20 is a selected figure, not a "
          "test figure; the headline has to come from targets no training or selection saw (the fresh ones here).", "",
          "## 3. Are the table's targets easier?", "",
          f"Goal features, table (20) vs fresh ({nt}); difference of means with a 95 % bootstrap interval:", "",
          "| feature | table mean | fresh mean | table - fresh |", "|---|---:|---:|---:|"]
    for k, (d, lo, hi) in feat_cmp.items():
        L.append(f"| {k} | {feat_means[k]['table']:.2f} | {feat_means[k]['fresh']:.2f} | {d:+.2f} [{lo:+.2f}, {hi:+.2f}] |")
    L += ["", "The shipped policy on every set:", "",
          "| target set | targets | DAgger AP30 | DAgger+GD10 AP10 | DAgger+GD10 AP30 | DAgger+GD10 AP60 | DAgger+GD10 mean AP rot (10/30/60) | s / image (hybrid) |",
          "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for n, s in summary.items():
        h = s["dagger+gd10"]
        L.append(f"| {n} | {h['n']} | {ci(s['dagger'], 'AP_rot30')} | {ci(h, 'AP_rot10')} | {ci(h, 'AP_rot30')} | "
                 f"{ci(h, 'AP_rot60')} | {ci(h, 'table1_mean_AP_rot')} | {h['seconds_per_image']:.2f} |")
    fp = fresh_pooled
    L.append(f"| **all fresh** | {fp['dagger+gd10']['n']} | {ci(fp['dagger'], 'AP_rot30')} | "
             f"{ci(fp['dagger+gd10'], 'AP_rot10')} | **{ci(fp['dagger+gd10'], 'AP_rot30')}** | "
             f"{ci(fp['dagger+gd10'], 'AP_rot60')} | {ci(fp['dagger+gd10'], 'table1_mean_AP_rot')} | – |")
    L += ["", "AP30 by the goal's azimuth distance from the start (the mean pose):", "",
          "| azimuth from start (deg) | table targets | fresh targets | table DAgger | fresh DAgger | table DAgger+GD10 | fresh DAgger+GD10 |",
          "|---|---:|---:|---:|---:|---:|---:|"]
    for b in bins:
        def f(x: tuple[float, list[float]]) -> str:
            return "–" if x[0] != x[0] else f"{x[0]:.1f} [{x[1][0]:.1f}, {x[1][1]:.1f}]"
        L.append(f"| {b['bin'][0]:g}-{b['bin'][1]:g} | {b['n_table']} | {b['n_fresh']} | {f(b['table_dagger'])} | "
                 f"{f(b['fresh_dagger'])} | {f(b['table_dagger+gd10'])} | {f(b['fresh_dagger+gd10'])} |")
    L += ["", f"- The fresh targets' per-bin AP30, weighted by the table's bin counts, predicts DAgger+GD10 AP30 "
          f"{predicted['dagger+gd10']:.1f} (DAgger {predicted['dagger']:.1f}) for the table's azimuth mix, against "
          f"{summary[table]['dagger+gd10']['AP_rot30']:.1f} measured.",
          f"- Chance: {hits_table}/{args.table_targets} hits or more when each target succeeds with the fresh rate "
          f"{100 * p_fresh:.1f} %: p = {chance['p_at_fresh_rate']:.4f}; with the mix-predicted rate: "
          f"p = {chance['p_at_mix_predicted_rate']:.4f}.",
          f"- All five goal features at once (a logistic model of the hybrid's AP30 hit fitted on the {nt} fresh "
          f"targets; weights per standard deviation: "
          + ", ".join(f"{k} {v:+.2f}" for k, v in zip(keys, feature_model["weights_per_sd"]))
          + f") expects AP30 {feature_model['expected_table_AP30']:.1f} on the table's 20 targets "
          f"(on the fresh ones {feature_model['expected_fresh_AP30']:.1f}); {hits_table}/{args.table_targets} or more "
          f"under it: p = {feature_model['p_table_hits_or_more']:.4f}.",
          "- AP30 of DAgger+GD10 by goal elevation: " + "; ".join(
              f"{e['bin'][0]:g}-{e['bin'][1]:g} deg: table {e['table_dagger+gd10'][0]:.0f} ({e['n_table']}), "
              f"fresh {e['fresh_dagger+gd10'][0]:.1f} [{e['fresh_dagger+gd10'][1][0]:.1f}, "
              f"{e['fresh_dagger+gd10'][1][1]:.1f}] ({e['n_fresh']})" for e in el_bins) + ".",
          f"- DAgger+GD10 AP30 on consecutive blocks of {args.table_targets} fresh targets: "
          + ", ".join(f"{b:.0f}" for b in blocks) + ".",
          f"- The fresh targets DAgger+GD10 misses (> 30 deg): {fail_kinds['fresh_failures']} of {nt}: "
          f"{fail_kinds['fresh_30_to_90']} at 30-90 deg, {fail_kinds['fresh_90_to_150']} at 90-150, "
          f"{fail_kinds['fresh_flips_over_150']} over 150 (flips); in {fail_kinds['fresh_hybrid_failures_with_dagger_over_60']} "
          "of them DAgger alone had ended more than 60 deg away (beyond what 10 GD steps repair)."]
    dup = sum(o["exact_duplicates"] for o in overlap.values())
    med = {n: float(torch.tensor(o["nn_rot_deg"]).median()) for n, o in overlap.items()}
    easier = feature_model["expected_table_AP30"] > fresh_pooled["dagger+gd10"]["AP_rot30"] + 10
    L += ["", "## Conclusion", "",
          f"- Overlap: {'none' if dup == 0 else f'{dup} exact duplicates'}: no table target is a training goal, and "
          f"the nearest training goal is as far from the table's targets (median {med[table]:.1f} deg) as from the "
          f"fresh ones ({', '.join(f'{med[n]:.1f}' for n in fresh)} deg): {len(train_all)} training goals over the "
          "circle leave every target a few degrees from one, seen or not.",
          "- Easier: " + ("yes by their features" if easier else "no") + f": the fresh targets' rates predict AP30 "
          f"{predicted['dagger+gd10']:.1f} (azimuth mix) / {feature_model['expected_table_AP30']:.1f} (all features) "
          f"for the table's 20, against {summary[table]['dagger+gd10']['AP_rot30']:.1f} measured.",
          f"- So the table's {hits_table}/{args.table_targets} is a favourable draw (p = "
          f"{feature_model['p_table_hits_or_more']:.3f} under the feature model), and it is the draw the shipped "
          "policy was chosen on (section 2): a selected figure. The honest figure of the shipped car DAgger is the "
          f"fresh one: DAgger+GD10 AP30 **{ci(fresh_pooled['dagger+gd10'], 'AP_rot30')}** on {nt} targets no "
          f"training or selection saw (DAgger alone {ci(fresh_pooled['dagger'], 'AP_rot30')}); the issue's AP30 >= 94 "
          f"is missed by {94 - fresh_pooled['dagger+gd10']['AP_rot30']:.1f} points (by "
          f"{94 - fresh_pooled['dagger+gd10']['AP_rot30_ci95'][1]:.1f} at the interval's upper end)."]
    (args.results / "graf_car_targets.md").write_text("\n".join(L) + "\n")
    print("\n".join(L))


if __name__ == "__main__":
    main()
