"""Seeds of one DAgger recipe against GD-32, the old recipe and their own earlier rounds, and which goals they miss.

    python benchmarks/learning_curve_recipes.py --checkpoint mug \\
        --new benchmarks/results/learning_curve_dagger_mug_s{0,1,2}_start0.3.json \\
        --old benchmarks/results/learning_curve_dagger_mug_s{0,1,2}.json \\
        --gd32 benchmarks/results/learning_curve_gd32_mug.json --gains 36:45,42:53,44:53,45:53,48:53

Reads only stored per-target rotation errors (``rot_err_deg`` of every ``benchmarks/learning_curve.py`` point, on
the curves' 200 fixed simulator targets; GD-32's from ``learning_curve_gd32.py`` on the same targets): nothing is
trained or navigated. The goals' poses are re-drawn (the same seeded draw as ``learning_curve.FixedTargets``, no
rendering) to describe the misses. Writes ``learning_curve_recipes_<checkpoint>.{json,md,png}``:

* every round all ``--new`` seeds reached: each seed's Table 1 mean AP_rot [95 %], seed mean and SD, each seed
  minus GD-32 and the pooled seeds minus GD-32 (each target's hits averaged over the seeds; paired bootstrap over
  the targets: that interval covers the targets, not the seeds), 'within 3' = the interval's lower end above -3;
* ``--gains a:b``: round b minus round a, per seed and pooled over the seeds that hold both rounds (paired);
* every point of a seed beyond the matched rounds (a longer seed), minus GD-32;
* the misses at ``--error-round`` (default: the last matched round): error quantiles per seed and GD-32, and the
  AP10 miss rate (error > 10 deg) and Table 1 mean per bin of the goal's rotation distance from the episode start
  (the prior's mean pose), |azimuth|, elevation, |in-plane|, scale, |translation| and |z|, pooled over seeds
  (bootstrap over the bin's targets), with GD-32's on the same bins; and the targets that every seed misses;
* ``--probe``: ``learning_curve_probe.py --per-target`` arms of several seeds pooled (e.g. 2 more passes at a low
  learning rate on the final aggregate), and which angle the misses get wrong;
* ``--aggregate``: what a checkpoint's aggregate holds per goal-elevation bin (share, episode-start share);
* the plot: the new seeds (95 % bands), the old recipe's seeds, GD-32's level (band) and GD-32 - 3, against
  labelled samples and training CPU minutes; the miss rate against the goal's elevation and start distance.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import learning_curve as lc  # noqa: E402
from experiments.common import git_commit  # noqa: E402

RESAMPLES = 4000
BINS: dict[str, list[float]] = {
    "start_distance_deg": [0, 30, 45, 60, 90, 180],
    "abs_azimuth_deg": [0, 30, 60, 75, 90],
    "elevation_deg": [0, 15, 30, 60, 75, 90],
    "abs_inplane_deg": [0, 15, 30, 40, 50],
    "scale": [0.9, 0.975, 1.05, 1.125, 1.2],
    "abs_translation": [0.0, 0.1, 0.2, 0.3],
    "latent_norm": [0.0, 0.5, 0.75, 1.0, 10.0],
}


def hits(errors: list[float]) -> np.ndarray:
    """Per-target Table 1 hit fraction (mean over 10/30/60 deg), shape (N,)."""
    return np.asarray(lc.table1_hits(errors), dtype=float).reshape(len(errors), -1).mean(axis=1)


def paired(a: np.ndarray, b: np.ndarray) -> dict[str, Any]:
    from navpose_core.metrics.intervals import paired_difference

    d = paired_difference(a, b)
    return {"difference": 100 * d.difference, "ci95": [100 * d.low, 100 * d.high]}


def boot_mean(x: np.ndarray, seed: int = 0) -> list[float]:
    """95 % percentile bootstrap interval of the mean of ``x`` (over its entries, i.e. targets)."""
    if len(x) == 0:
        return [math.nan, math.nan]
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(x), size=(RESAMPLES, len(x)))
    m = x[idx].mean(axis=1)
    return [float(np.percentile(m, 2.5)), float(np.percentile(m, 97.5))]


def boot_diff(x: np.ndarray, y: np.ndarray, seed: int = 0) -> list[float]:
    """95 % bootstrap interval of mean(x) - mean(y), x and y independent groups of targets."""
    if len(x) == 0 or len(y) == 0:
        return [math.nan, math.nan]
    rng = np.random.default_rng(seed)
    mx = x[rng.integers(0, len(x), size=(RESAMPLES, len(x)))].mean(axis=1)
    my = y[rng.integers(0, len(y), size=(RESAMPLES, len(y)))].mean(axis=1)
    d = mx - my
    return [float(np.percentile(d, 2.5)), float(np.percentile(d, 97.5))]


def goal_features(checkpoint: str, n: int) -> dict[str, np.ndarray]:
    """The curve's n goals (``FixedTargets``' seeded draw, no rendering) described by pose and start distance."""
    import torch

    from navpose_core.geometry import state_rotation_error
    from navpose_core.registry import build_plugin

    gen = build_plugin("generator", "voxel", [f"checkpoint={checkpoint}"])
    prior = gen.prior()  # the imitation policies' prior on the voxel generators (full_azimuth False)
    goals = prior.sample(n, gen.latent_dim, generator=torch.Generator().manual_seed(lc.TARGET_SEED))
    v = goals.as_vector()
    start = torch.tensor(prior.initial, dtype=v.dtype)[:3].expand(n, 3)
    dist = torch.rad2deg(state_rotation_error(start, v[:, :3], prior.symmetric))
    deg = torch.rad2deg(v[:, :3])
    return {"start_distance_deg": dist.numpy().astype(float), "abs_azimuth_deg": deg[:, 0].abs().numpy().astype(float),
            "elevation_deg": deg[:, 1].numpy().astype(float), "abs_inplane_deg": deg[:, 2].abs().numpy().astype(float),
            "scale": v[:, 5].numpy().astype(float), "abs_translation": v[:, 3:5].norm(dim=1).numpy().astype(float),
            "latent_norm": (v[:, 6:].norm(dim=1) / max(1, v.shape[1] - 6) ** 0.5).numpy().astype(float),
            "azimuth_deg": deg[:, 0].numpy().astype(float), "inplane_deg": deg[:, 2].numpy().astype(float)}


def _errors(run: dict[str, Any], rounds: int) -> list[float] | None:
    p = lc.point_at(run, rounds)
    return p.get("rot_err_deg") if p else None


def analyse(new: list[dict[str, Any]], old: list[dict[str, Any]], gd32: dict[str, Any], gains: list[tuple[int, int]],
            features: dict[str, np.ndarray] | None, error_round: int | None = None) -> dict[str, Any]:
    gd_err = [r["rot_err_deg"] for r in sorted(gd32["gd32_rows"], key=lambda r: r["target"])]
    gd_hits = hits(gd_err)
    k = len(gd_err)
    new = sorted(new, key=lambda r: r["seed"])
    seeds = [r["seed"] for r in new]
    common = sorted(set.intersection(*({p["rounds"] for p in r["points"] if "rot_err_deg" in p} for r in new)))
    rows = []
    for rd in common:
        pts = [lc.point_at(r, rd) for r in new]
        hs = [hits(p["rot_err_deg"][:k]) for p in pts]
        vals = [p["table1_mean_AP_rot"] for p in pts]
        sd = statistics.stdev(vals) if len(vals) > 1 else 0.0
        per_seed = []
        for s, p, h in zip(seeds, pts, hs):
            d = paired(h, gd_hits)
            per_seed.append({"seed": s, "value": p["table1_mean_AP_rot"], "ci95": p["table1_mean_AP_rot_ci95"],
                             "AP_rot10": p["AP_rot10"], "cpu_s": p["cpu_s"], "vs_gd32": d,
                             "within_3": d["ci95"][0] > -3.0})
        pooled = np.mean(hs, axis=0)
        dp = paired(pooled, gd_hits)
        rows.append({"rounds": rd, "labelled_samples": pts[0]["labelled_samples"], "per_seed": per_seed,
                     "seed_mean": statistics.fmean(vals), "seed_sd": sd,
                     "pooled": {"value": 100 * float(pooled.mean()), "ci95": [100 * c for c in boot_mean(pooled)],
                                "vs_gd32": dp, "within_3": dp["ci95"][0] > -3.0}})
    extra = []  # points of a longer seed past the matched rounds
    last_common = common[-1] if common else -1
    for r in new:
        for p in r["points"]:
            if p["rounds"] > last_common and "rot_err_deg" in p:
                d = paired(hits(p["rot_err_deg"][:k]), gd_hits)
                extra.append({"seed": r["seed"], "rounds": p["rounds"], "labelled_samples": p["labelled_samples"],
                              "cpu_s": p["cpu_s"], "value": p["table1_mean_AP_rot"],
                              "ci95": p["table1_mean_AP_rot_ci95"], "AP_rot10": p["AP_rot10"], "vs_gd32": d,
                              "within_3": d["ci95"][0] > -3.0})
    gain_rows = []
    for a, b in gains:
        have = [r for r in new if _errors(r, a) is not None and _errors(r, b) is not None]
        if not have:
            continue
        per = []
        for r in have:
            per.append({"seed": r["seed"], **paired(hits(_errors(r, b)), hits(_errors(r, a)))})
        pa = np.mean([hits(_errors(r, a)) for r in have], axis=0)
        pb = np.mean([hits(_errors(r, b)) for r in have], axis=0)
        gain_rows.append({"from": a, "to": b, "seeds": [r["seed"] for r in have], "per_seed": per,
                          "pooled": paired(pb, pa), "level_from": 100 * float(pa.mean()),
                          "level_to": 100 * float(pb.mean())})
    old_rows = []
    for rd in sorted({p["rounds"] for r in old for p in r["points"]}):
        pts = [lc.point_at(r, rd) for r in old]
        pts = [p for p in pts if p is not None]
        old_rows.append({"rounds": rd, "labelled_samples": pts[0]["labelled_samples"],
                         "values": [p["table1_mean_AP_rot"] for p in pts], "cpu_s": [p["cpu_s"] for p in pts]})
    out: dict[str, Any] = {"seeds": seeds, "gd32": {"value": gd32["gd32"]["table1_mean_AP_rot"],
                                                    "ci95": gd32["gd32"]["table1_mean_AP_rot_ci95"], "n": k},
                           "matched": rows, "beyond_matched": extra, "gains": gain_rows, "old": old_rows}
    if features is not None and common:
        out["errors"] = error_analysis(new, gd_err, features, error_round or last_common)
    return out


def error_analysis(new: list[dict[str, Any]], gd_err: list[float], features: dict[str, np.ndarray],
                   rounds: int) -> dict[str, Any]:
    k = len(gd_err)
    errs = np.array([_errors(r, rounds)[:k] for r in new], dtype=float)  # (seeds, k)
    gd = np.asarray(gd_err, dtype=float)
    miss = (errs > 10.0).mean(axis=0)  # per target: fraction of seeds over 10 deg
    t1 = np.mean([hits(list(e)) for e in errs], axis=0)
    gd_miss = (gd > 10.0).astype(float)
    gd_t1 = hits(list(gd))
    quant = {}
    for name, e in [*((f"seed {r['seed']}", errs[i]) for i, r in enumerate(new)), ("GD-32", gd)]:
        quant[name] = {"median": float(np.median(e)), "p90": float(np.percentile(e, 90)),
                       "p95": float(np.percentile(e, 95)), "max": float(e.max()),
                       "over_10": int((e > 10).sum()), "over_15": int((e > 15).sum()),
                       "over_30": int((e > 30).sum()), "n": int(len(e))}
    bins = {}
    for feat, edges in BINS.items():
        x = features[feat][:k]
        rows = []
        for lo, hi in zip(edges[:-1], edges[1:]):
            sel = (x >= lo) & (x < hi) if hi != edges[-1] else (x >= lo) & (x <= hi)
            if not sel.any():
                continue
            rows.append({"low": lo, "high": hi, "n": int(sel.sum()),
                         "miss10": 100 * float(miss[sel].mean()), "miss10_ci95": [100 * c for c in boot_mean(miss[sel])],
                         "miss10_rest": 100 * float(miss[~sel].mean()) if (~sel).any() else math.nan,
                         "miss10_vs_rest_ci95": [100 * c for c in boot_diff(miss[sel], miss[~sel])],
                         "table1": 100 * float(t1[sel].mean()), "table1_ci95": [100 * c for c in boot_mean(t1[sel])],
                         "gd32_miss10": 100 * float(gd_miss[sel].mean()), "gd32_table1": 100 * float(gd_t1[sel].mean())})
        bins[feat] = rows
    every = np.where((errs > 10.0).all(axis=0))[0]
    persistent = [{"target": int(i), "errors_deg": [round(float(e), 1) for e in errs[:, i]],
                   "gd32_deg": round(float(gd[i]), 1),
                   **{f: round(float(features[f][i]), 2) for f in
                      ("start_distance_deg", "azimuth_deg", "elevation_deg", "inplane_deg", "scale", "latent_norm")}}
                  for i in every]
    corr = {f: float(np.corrcoef(features[f][:k], errs.mean(axis=0))[0, 1]) for f in BINS}
    return {"rounds": rounds, "seeds": [r["seed"] for r in new], "quantiles": quant, "bins": bins,
            "missed_by_every_seed": persistent, "any_seed_miss": int(((errs > 10.0).any(axis=0)).sum()),
            "gd32_miss_of_these": int(sum(gd[i] > 10 for i in every)), "error_feature_correlation": corr,
            "miss10_targets_per_seed": [int(v) for v in (errs > 10).sum(axis=1)]}


def aggregate_composition(checkpoint: str, paths: list[Path]) -> list[dict[str, Any]]:
    """Per curve checkpoint: its aggregate's labelled samples by the goal's elevation bin: share of the samples,
    share of the bin's samples at the episode start (the prior's mean pose), median state-goal rotation (deg)."""
    import torch

    from navpose_core.geometry import state_rotation_error
    from navpose_core.registry import build_plugin

    prior = build_plugin("generator", "voxel", [f"checkpoint={checkpoint}"]).prior()
    start = torch.tensor(prior.initial, dtype=torch.float32)
    out = []
    for path in paths:
        data = torch.load(path, map_location="cpu", weights_only=True)["imitation"]
        goals, states = data["goals"].float(), data["states"].float()
        el = torch.rad2deg(goals[:, 1])
        at_start = (states[:, :6] - start).abs().max(dim=1).values < 1e-6
        dist = torch.rad2deg(state_rotation_error(states[:, :3], goals[:, :3], prior.symmetric))
        rows = []
        edges = BINS["elevation_deg"]
        for lo, hi in zip(edges[:-1], edges[1:]):
            sel = (el >= lo) & ((el < hi) if hi != edges[-1] else (el <= hi))
            if sel.any():
                rows.append({"low": lo, "high": hi, "samples": int(sel.sum()),
                             "share": 100 * float(sel.float().mean()),
                             "at_start": 100 * float(at_start[sel].float().mean()),
                             "median_state_goal_deg": float(dist[sel].median())})
        out.append({"file": str(path), "round": int(data["round"]), "samples": int(goals.shape[0]),
                    "at_start": 100 * float(at_start.float().mean()), "by_elevation": rows})
    return out


def probe_summary(probes: list[dict[str, Any]], features: dict[str, np.ndarray] | None) -> dict[str, Any]:
    """``learning_curve_probe.py --per-target`` results of several seeds' checkpoints: each arm pooled over the
    seeds (hits averaged per target) and paired with ``as_is`` and the first lr arm (the control); and, for the
    ``as_is`` arm, which rotation angle is off on the targets over 10 deg, per goal-elevation bin."""
    arms = [a for a in probes[0]["arms"] if all(a in p["arms"] and "rot_err_deg" in p["arms"][a] for p in probes)]
    control = next((a for a in arms if a.startswith("lr=")), None)
    pooled = {a: np.mean([hits(p["arms"][a]["rot_err_deg"]) for p in probes], axis=0) for a in arms}
    rows = []
    for a in arms:
        row: dict[str, Any] = {"arm": a, "value": 100 * float(pooled[a].mean()),
                               "ci95": [100 * c for c in boot_mean(pooled[a])],
                               "per_seed": [p["arms"][a]["table1_mean_AP_rot"] for p in probes],
                               "train_cpu_s": [p["arms"][a]["train_cpu_s"] for p in probes]}
        for ref in ("as_is", control):
            if ref and ref != a:
                row[f"vs_{ref}"] = paired(pooled[a], pooled[ref])
        rows.append(row)
    out: dict[str, Any] = {"seeds": [p["seed"] for p in probes], "rounds": [p["rounds"] for p in probes],
                           "control": control, "arms": rows}
    if features is not None and "as_is" in arms and "final_rotation_deg" in probes[0]["arms"]["as_is"]:
        goal = np.stack([features["azimuth_deg"], features["elevation_deg"], features["inplane_deg"]], axis=1)
        comp = []
        edges = BINS["elevation_deg"]
        for lo, hi in zip(edges[:-1], edges[1:]):
            sel = (features["elevation_deg"] >= lo) & (features["elevation_deg"] <= hi if hi == edges[-1]
                                                       else features["elevation_deg"] < hi)
            d_all, n_miss = [], 0
            for p in probes:
                final = np.asarray(p["arms"]["as_is"]["final_rotation_deg"], dtype=float)
                err = np.asarray(p["arms"]["as_is"]["rot_err_deg"], dtype=float)
                m = sel[:len(err)] & (err > 10.0)
                n_miss += int(m.sum())
                d = (final[m] - goal[:len(err)][m] + 180.0) % 360.0 - 180.0
                d_all.append(d)
            d = np.concatenate(d_all) if d_all else np.zeros((0, 3))
            comp.append({"low": lo, "high": hi, "misses": n_miss,
                         **({"median_abs_deg": [float(v) for v in np.median(np.abs(d), axis=0)],
                             "mean_signed_deg": [float(v) for v in d.mean(axis=0)]} if len(d) else {})})
        out["miss_components_by_elevation"] = comp
    return out


def _c(v: float, ci: list[float], sign: bool = False) -> str:
    f = "+.1f" if sign else ".1f"
    return f"{v:{f}} [{ci[0]:{f}}, {ci[1]:{f}}]"


def markdown(res: dict[str, Any], command: str, commit: str, sources: list[str]) -> list[str]:
    seeds = res["seeds"]
    g = res["gd32"]
    md = [f"# DAgger seeds {', '.join(map(str, seeds))} of one recipe against GD-32 and their own earlier rounds", "",
          f"Command: `{command}`", "", f"Commit: `{commit}`. Sources: " + ", ".join(f"`{s}`" for s in sources) + ".",
          "", "Table 1 mean AP_rot (10/30/60 deg) on the curves' fixed simulator targets [95 %]; differences in "
          "points, paired bootstrap over the targets. 'pooled' = each target's hits averaged over the seeds (the "
          "interval covers the targets, not the seeds). 'within 3' = the interval of (policy - GD-32) lies above "
          f"-3. GD-32 on the same {g['n']} targets: {_c(g['value'], g['ci95'])}.", "",
          "## Matched rounds", "",
          "| rounds | samples | " + " | ".join(f"seed {s} (CPU s)" for s in seeds) + " | seed mean (SD) | pooled | "
          + " | ".join(f"s{s} - GD-32" for s in seeds) + " | pooled - GD-32 |",
          "|---:|---:|" + "---|" * (2 * len(seeds) + 3)]
    for r in res["matched"]:
        if r["rounds"] < 24:
            continue
        cells = [f"{_c(e['value'], e['ci95'])} ({e['cpu_s']:.0f})" for e in r["per_seed"]]
        diffs = [_c(e["vs_gd32"]["difference"], e["vs_gd32"]["ci95"], True) + (" **w3**" if e["within_3"] else "")
                 for e in r["per_seed"]]
        p = r["pooled"]
        md.append(f"| {r['rounds']} | {r['labelled_samples']} | " + " | ".join(cells)
                  + f" | {r['seed_mean']:.1f} ({r['seed_sd']:.1f}) | {_c(p['value'], p['ci95'])} | " + " | ".join(diffs)
                  + f" | {_c(p['vs_gd32']['difference'], p['vs_gd32']['ci95'], True)}"
                  + (" **w3**" if p["within_3"] else "") + " |")
    md += ["", "(Rounds from 24; **w3** = within 3 points of GD-32 by the interval.)", ""]
    if res["beyond_matched"]:
        md += ["## Beyond the matched rounds", "", "| seed | rounds | samples | CPU s | Table 1 mean | AP10 | - GD-32 |",
               "|---:|---:|---:|---:|---|---:|---|"]
        for e in res["beyond_matched"]:
            md.append(f"| {e['seed']} | {e['rounds']} | {e['labelled_samples']} | {e['cpu_s']:.0f} | "
                      f"{_c(e['value'], e['ci95'])} | {e['AP_rot10']:.1f} | "
                      f"{_c(e['vs_gd32']['difference'], e['vs_gd32']['ci95'], True)}"
                      + (" **w3**" if e["within_3"] else "") + " |")
        md.append("")
    if res["gains"]:
        md += ["## Gains between rounds (paired)", "", "| from -> to | seeds | " + " | ".join(f"seed {s}" for s in seeds)
               + " | pooled (levels) |", "|---|---|" + "---|" * (len(seeds) + 1)]
        for gr in res["gains"]:
            cells = []
            for s in seeds:
                e = next((e for e in gr["per_seed"] if e["seed"] == s), None)
                cells.append(_c(e["difference"], e["ci95"], True) if e else "")
            p = gr["pooled"]
            verdict = "held" if p["ci95"][0] > 0 else ("held (worse)" if p["ci95"][1] < 0 else "not resolved")
            md.append(f"| {gr['from']} -> {gr['to']} | {','.join(map(str, gr['seeds']))} | " + " | ".join(cells)
                      + f" | {_c(p['difference'], p['ci95'], True)} ({gr['level_from']:.1f} -> {gr['level_to']:.1f}; "
                      f"{verdict}) |")
        md.append("")
    e = res.get("errors")
    if e:
        md += [f"## Which goals fail at round {e['rounds']} (seeds {', '.join(map(str, e['seeds']))})", "",
               "Rotation error quantiles (deg) and counts over the targets:", "",
               "| | median | 90 % | 95 % | max | > 10 deg | > 15 deg | > 30 deg |", "|---|---:|---:|---:|---:|---:|---:|---:|"]
        for name, q in e["quantiles"].items():
            md.append(f"| {name} | {q['median']:.1f} | {q['p90']:.1f} | {q['p95']:.1f} | {q['max']:.1f} | "
                      f"{q['over_10']} | {q['over_15']} | {q['over_30']} |")
        md += ["", "Per bin of a goal property: AP10 miss rate (% of targets x seeds over 10 deg) with its "
               "bootstrap interval over the bin's targets, the bin's miss rate minus the other targets' (unpaired "
               "bootstrap), the bin's Table 1 mean, and GD-32's miss rate and Table 1 mean on the same targets. "
               "Start distance = the rotation from the episode start (the prior's mean pose) to the goal.", ""]
        for feat, rows in e["bins"].items():
            md += [f"**{feat}** (correlation of the seed-mean error with it: {e['error_feature_correlation'][feat]:+.2f})",
                   "", "| bin | targets | miss10 % | vs rest | Table 1 mean | GD-32 miss10 % | GD-32 Table 1 |",
                   "|---|---:|---|---|---|---:|---:|"]
            for b in rows:
                md.append(f"| {b['low']:g}-{b['high']:g} | {b['n']} | {_c(b['miss10'], b['miss10_ci95'])} | "
                          f"{_c(b['miss10'] - b['miss10_rest'], b['miss10_vs_rest_ci95'], True)} | "
                          f"{_c(b['table1'], b['table1_ci95'])} | {b['gd32_miss10']:.1f} | {b['gd32_table1']:.1f} |")
            md.append("")
        md += [f"Targets over 10 deg in at least one seed: {e['any_seed_miss']}; per seed: "
               f"{e['miss10_targets_per_seed']}; in every seed: {len(e['missed_by_every_seed'])} "
               f"(GD-32 over 10 deg on {e['gd32_miss_of_these']} of those):", "",
               "| target | errors per seed (deg) | GD-32 (deg) | start dist. | azimuth | elevation | in-plane | scale | |z| |",
               "|---:|---|---:|---:|---:|---:|---:|---:|---:|"]
        for t in e["missed_by_every_seed"]:
            md.append(f"| {t['target']} | {' / '.join(map(str, t['errors_deg']))} | {t['gd32_deg']} | "
                      f"{t['start_distance_deg']} | {t['azimuth_deg']} | {t['elevation_deg']} | {t['inplane_deg']} | "
                      f"{t['scale']} | {t['latent_norm']} |")
        md.append("")
    pr = res.get("probe")
    if pr:
        md += [f"## Probe: the round-{'/'.join(map(str, sorted(set(pr['rounds']))))} checkpoints of seeds "
               f"{', '.join(map(str, pr['seeds']))} (`learning_curve_probe.py --per-target`), pooled over the seeds", "",
               "Each arm's per-target hits averaged over the seeds, paired with `as_is` and with the control "
               f"(`{pr['control']}`: the same passes at the curve's own rate); intervals over the targets.", "",
               "| arm | pooled Table 1 mean | per seed | vs as_is | vs control | train CPU s per seed |",
               "|---|---|---|---|---|---|"]
        for r in pr["arms"]:
            vs = [(_c(r[k]["difference"], r[k]["ci95"], True) if k in r else "–")
                  for k in ("vs_as_is", f"vs_{pr['control']}")]
            md.append(f"| {r['arm']} | {_c(r['value'], r['ci95'])} | {' / '.join(f'{v:.1f}' for v in r['per_seed'])} | "
                      f"{vs[0]} | {vs[1]} | {' / '.join(f'{v:.0f}' for v in r['train_cpu_s'])} |")
        md.append("")
        comp = pr.get("miss_components_by_elevation")
        if comp:
            md += ["Where the `as_is` misses (> 10 deg) are off, by the goal's elevation: median |final - goal| "
                   "of azimuth / elevation / in-plane (deg) and the mean signed offset, over the misses of all seeds.", "",
                   "| elevation bin | misses | median abs az / el / ip | mean signed az / el / ip |", "|---|---:|---|---|"]
            for b in comp:
                if b["misses"]:
                    md.append(f"| {b['low']:g}-{b['high']:g} | {b['misses']} | "
                              f"{' / '.join(f'{v:.1f}' for v in b['median_abs_deg'])} | "
                              f"{' / '.join(f'{v:+.1f}' for v in b['mean_signed_deg'])} |")
                else:
                    md.append(f"| {b['low']:g}-{b['high']:g} | 0 | | |")
            md.append("")
    for a in res.get("aggregates", []):
        md += [f"Aggregate of `{a['file']}` (round {a['round']}, {a['samples']} samples, {a['at_start']:.1f} % at the "
               "episode start) by the goal's elevation:", "",
               "| elevation bin | samples | share % | at start % | median state-goal rotation deg |",
               "|---|---:|---:|---:|---:|"]
        for b in a["by_elevation"]:
            md.append(f"| {b['low']:g}-{b['high']:g} | {b['samples']} | {b['share']:.1f} | {b['at_start']:.1f} | "
                      f"{b['median_state_goal_deg']:.1f} |")
        md.append("")
    return md


def plot(res: dict[str, Any], new: list[dict[str, Any]], old: list[dict[str, Any]], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 4, figsize=(22, 5))
    g = res["gd32"]
    for r in sorted(new, key=lambda r: r["seed"]):
        pts = [p for p in r["points"] if p["rounds"] >= 3]
        y = [p["table1_mean_AP_rot"] for p in pts]
        lo = [p["table1_mean_AP_rot_ci95"][0] for p in pts]
        hi = [p["table1_mean_AP_rot_ci95"][1] for p in pts]
        for ax, x in ((axes[0], [p["labelled_samples"] for p in pts]), (axes[1], [p["cpu_s"] / 60 for p in pts])):
            (line,) = ax.plot(x, y, marker="o", markersize=3, label=f"new recipe ({r.get('variant', '')}) seed {r['seed']}")
            ax.fill_between(x, lo, hi, alpha=0.15, color=line.get_color())
    for j, r in enumerate(sorted(old, key=lambda r: r["seed"])):
        pts = [p for p in r["points"] if p["rounds"] >= 3]
        y = [p["table1_mean_AP_rot"] for p in pts]
        for ax, x in ((axes[0], [p["labelled_samples"] for p in pts]), (axes[1], [p["cpu_s"] / 60 for p in pts])):
            ax.plot(x, y, color="0.55", linewidth=1, linestyle="--", marker=".",
                    label="old recipe seeds 0-2 (older code: slower CPU)" if j == 0 else None)
    for ax in axes[:2]:
        ax.axhline(g["value"], color="k", linewidth=1.2, label=f"GD-32 on the same {g['n']} targets")
        ax.axhspan(g["ci95"][0], g["ci95"][1], color="k", alpha=0.08)
        ax.axhline(g["value"] - 3, color="k", linewidth=0.8, linestyle=":", label="GD-32 - 3 (the issue's target)")
        ax.set_ylim(80, 100.5)
        ax.set_ylabel("Table 1 mean AP_rot % (10/30/60 deg), 95 % band")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower right")
    axes[0].set_xlabel("labelled samples")
    axes[1].set_xlabel("training CPU minutes (one thread, shared 2-core machine)")
    e = res.get("errors")
    for ax, feat, label in ((axes[2], "elevation_deg", "goal elevation, deg (bin centre; the prior spans 0-90)"),
                            (axes[3], "start_distance_deg", "rotation from the episode start to the goal, deg (bin centre)")):
        if not e:
            ax.set_visible(False)
            continue
        rows = e["bins"][feat]
        x = [(b["low"] + b["high"]) / 2 for b in rows]
        ax.errorbar(x, [b["miss10"] for b in rows],
                    yerr=[[b["miss10"] - b["miss10_ci95"][0] for b in rows],
                          [b["miss10_ci95"][1] - b["miss10"] for b in rows]],
                    marker="o", capsize=3, label=f"new recipe, seeds pooled, round {e['rounds']}")
        ax.plot(x, [b["gd32_miss10"] for b in rows], marker="s", color="k", label="GD-32")
        for xi, b in zip(x, rows):
            ax.annotate(f"n={b['n']}", (xi, b["miss10_ci95"][1]), fontsize=7, ha="center", va="bottom")
        ax.set_xlabel(label)
        ax.set_ylabel("% of targets over 10 deg (95 % band over targets)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    tmp = path.with_name(path.name + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    tmp.replace(path)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", default="mug")
    ap.add_argument("--new", type=Path, nargs="+", required=True, help="seeds of the recipe under study")
    ap.add_argument("--old", type=Path, nargs="*", default=[], help="seeds of the old recipe (plot only)")
    ap.add_argument("--gd32", type=Path, required=True)
    ap.add_argument("--gains", default="", help="comma-separated from:to round pairs")
    ap.add_argument("--error-round", type=int, default=None)
    ap.add_argument("--aggregate", type=Path, nargs="*", default=[],
                    help="curve checkpoints whose aggregate to describe by the goal's elevation")
    ap.add_argument("--probe", type=Path, nargs="*", default=[],
                    help="learning_curve_probe.py --per-target jsons (one per seed) to pool")
    ap.add_argument("--no-features", action="store_true", help="skip the goal-property analysis (no generator)")
    ap.add_argument("--results", type=Path, default=ROOT / "benchmarks" / "results")
    args = ap.parse_args(argv)
    args.results.mkdir(parents=True, exist_ok=True)
    new = [json.loads(p.read_text()) for p in args.new]
    old = [json.loads(p.read_text()) for p in args.old]
    gd32 = json.loads(args.gd32.read_text())
    gains = [tuple(int(v) for v in s.split(":")) for s in args.gains.split(",") if s]
    features = None if args.no_features else goal_features(args.checkpoint, len(new[0]["points"][-1]["rot_err_deg"]))
    res = analyse(new, old, gd32, gains, features, args.error_round)
    if args.probe:
        res["probe"] = probe_summary([json.loads(p.read_text()) for p in args.probe], features)
    if args.aggregate:
        res["aggregates"] = aggregate_composition(args.checkpoint, args.aggregate)
    command = "python benchmarks/learning_curve_recipes.py " + " ".join(
        str(a) for a in (sys.argv[1:] if argv is None else argv))
    commit = git_commit()
    sources = [p.name for p in (*args.new, *args.old, args.gd32)]
    stem = f"learning_curve_recipes_{args.checkpoint}"
    lc.atomic_text(args.results / f"{stem}.json", json.dumps(
        {"command": command, "commit": commit, "sources": sources,
         "source_commits": {p.name: r.get("commits", [r.get("commit")]) for p, r in zip(args.new, new)}, **res},
        indent=1) + "\n")
    md = markdown(res, command, commit, sources)
    md += [f"![recipes]({stem}.png)", ""]
    lc.atomic_text(args.results / f"{stem}.md", "\n".join(md) + "\n")
    plot(res, new, old, args.results / f"{stem}.png",
         f"DAgger on the voxel {args.checkpoint}: new recipe seeds vs the old recipe and GD-32 (same fixed targets)")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
