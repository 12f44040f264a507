"""GD-32 on the first K simulator targets of the car's Table 1 run, paired with every policy there.

    OMP_NUM_THREADS=1 python benchmarks/graf_car_gd32_matched.py --targets 10 --threads 1

GD-32 (Chen et al.: 32 starts x 50 Adam steps, the lowest-loss cluster voted; ``common.gd_policy(car, starts=32)``,
the same policy ``experiments/table1.py`` builds) costs ~150 CPU s per car target, too much to run inside
``table1.py`` beside everything else at this machine's load. This script runs it separately on the first
``--targets`` targets of the same goal tensor (``common.simulator_goals(car, N, target seed, full circle)`` with N and
the target seed read from ``exp_table1_car.json``), one target at a time, each cached under ``--cache`` (resumable:
the same command continues), and pairs it with table1's per-target errors of every other policy on those targets.
The shipped DAgger+GD10 also runs here on the same K targets, so that its CPU time per image and GD-32's come from
one run (and its errors check table1's when table1 ran the same file: the shipped file's sha256 is compared with
table1's; when they differ the table1 columns are the older file's and the hybrid's paired change is reported).
``--gd32-rows-from RESULTS.json`` fills the cache with the GD-32 rows a previous run wrote into its results json
(each row keeps the commit it ran at; ``git:REV:PATH`` reads it with ``git show``), so that a re-pairing does not re-run GD-32. Writes ``graf_car_gd32_matched.{json,md}`` under ``--results``.

One difference from a GD-32 column inside table1.py: there GD-32 navigates the K targets as one batch, and each
target's 32 starts get the latent noise of its place in the batch; here each target is its own batch (the first
place's noise). Both are seeded start sets of the same distribution.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from _provenance import git_commit  # noqa: E402

from experiments import common  # noqa: E402


def read_spec(spec: str) -> str:
    """A file's text; ``git:REV:PATH`` is read from the repository's history."""
    if spec.startswith("git:"):
        rev, _, path = spec[4:].partition(":")
        return subprocess.run(["git", "show", f"{rev}:{path}"], cwd=ROOT, check=True, capture_output=True,
                              text=True).stdout
    return Path(spec).read_text()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--targets", type=int, default=10, help="the first K simulator targets of the table1 run")
    ap.add_argument("--table1", type=Path, default=ROOT / "benchmarks" / "results" / "exp_table1_car.json")
    ap.add_argument("--cache", type=Path, default=ROOT / "runs" / "car_gd32")
    ap.add_argument("--results", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--gd32-rows-from", default=None,
                    help="a previous graf_car_gd32_matched.json whose gd32_rows seed the cache (rows not re-run)")
    args = ap.parse_args()
    commit = git_commit()
    torch.set_num_threads(args.threads)
    t1 = json.loads(args.table1.read_text())
    settings = t1["settings"]
    target_seed = int(t1.get("target_seed", settings["seed"]))
    n_all, k = int(settings["targets"]), int(args.targets)
    ns = argparse.Namespace(generator="graf", checkpoint=settings.get("checkpoint"), policy_weights="shipped")
    gen = common.load_generator(ns)
    goals = common.simulator_goals(gen, n_all, target_seed, bool(settings["full_azimuth"]))
    images = common.render(gen, goals)[:k]
    truth = goals.pose[:k]
    cache = args.cache / f"seed{target_seed}_n{n_all}"
    cache.mkdir(parents=True, exist_ok=True)

    if args.gd32_rows_from is not None:
        prev = json.loads(read_spec(args.gd32_rows_from))
        if int(prev["target_seed"]) != target_seed or int(prev["targets_in_table1"]) != n_all:
            raise SystemExit("--gd32-rows-from: other targets (target seed / count differ)")
        for row in prev["gd32_rows"]:
            f = cache / f"gd32_target{int(row['target']):03d}.json"
            if not f.exists():
                f.write_text(json.dumps(row))
    gd32 = common.gd_policy(gen, starts=32, steps=int(settings.get("gd_steps", 50)), full_azimuth=True)
    rows = common.navigate_each_cached(gd32, images[:k], truth[:k], cache, commit)
    g = {"rot": torch.tensor([r["rot_err_deg"] for r in rows], dtype=torch.float64),
         "trans": torch.tensor([r["trans_err"] for r in rows], dtype=torch.float64), "n": k,
         "seconds_per_image": sum(r["wall_s"] for r in rows) / k, "cpu_seconds_per_image": sum(r["cpu_s"] for r in rows) / k}

    # the shipped hybrid on the same K targets, in this run (its CPU time beside GD-32's; its errors check table1's)
    hybrid, meta = common.shipped_policy(ns, gen, "dagger", refine_steps=10)
    h = common.navigate_batches(hybrid, images, truth, None, k)
    pt = t1["per_target"]["simulator targets"]
    t1_hy = torch.tensor(pt["dagger+gd10"]["rot_err_deg"][:k], dtype=torch.float64)
    repro = float((t1_hy - h["rot"]).abs().max())
    t1_sha = (t1.get("training", {}).get("dagger") or {}).get("file_sha256")
    same_file = t1_sha is not None and t1_sha == meta.get("file_sha256")
    t1_h = {"rot": t1_hy, "trans": torch.tensor(pt["dagger+gd10"]["trans_err"][:k], dtype=torch.float64), "n": k}
    vs_table1 = {key: common.paired(h, t1_h, key) for key in ("AP_rot10", "AP_rot30")}
    gd32_commits = sorted({r.get("commit", "?") for r in rows})

    policies: dict[str, dict[str, Any]] = {}
    for name, v in pt.items():
        if name == "gd32":
            continue
        policies[name] = {"rot": torch.tensor(v["rot_err_deg"][:k], dtype=torch.float64),
                          "trans": torch.tensor(v["trans_err"][:k], dtype=torch.float64), "n": k,
                          "seconds_per_image": t1["table"]["simulator targets"][name]["seconds_per_image"],
                          "cpu_seconds_per_image": t1["table"]["simulator targets"][name].get("cpu_seconds_per_image",
                                                                                              float("nan"))}
    policies["gd32"] = g
    policies["dagger+gd10 (this run)"] = h
    table = {n: common.summary(r) for n, r in policies.items()}
    diffs = []
    for a in [n for n in policies if n not in ("gd32",)]:
        for key in ("AP_rot10", "AP_rot30", "table1_mean_AP_rot"):
            d = common.paired(policies[a], g, key)
            diffs.append({"a": a, "b": "gd32", "key": key, "difference": 100 * d.difference,
                          "ci95": [100 * d.low, 100 * d.high], "n": d.n, "verdict_better": common.verdict(d),
                          "verdict_within_2": common.verdict(d, 2.0)})
    cpu_ratio = g["cpu_seconds_per_image"] / max(h["cpu_seconds_per_image"], 1e-9)
    wall_ratio = g["seconds_per_image"] / max(h["seconds_per_image"], 1e-9)
    hy_all = t1["table"]["simulator targets"]["dagger+gd10"]
    command = " ".join(["python", "benchmarks/graf_car_gd32_matched.py", *sys.argv[1:]])
    out = {"command": command, "commit": commit, "table1": {"file": str(args.table1.relative_to(ROOT)),
                                                             "command": t1["command"], "commit": t1["commit"]},
           "target_seed": target_seed, "targets_in_table1": n_all, "matched_targets": k, "gd32_rows": rows,
           "table": table, "paired_vs_gd32": diffs, "cpu_ratio_gd32_over_hybrid": cpu_ratio,
           "wall_ratio_gd32_over_hybrid": wall_ratio, "hybrid_reproduces_table1_max_abs_rot_diff_deg": repro,
           "policy": meta, "table1_dagger_sha256": t1_sha, "same_dagger_file_as_table1": same_file,
           "hybrid_this_run_minus_table1_hybrid": {key: {"difference": 100 * d.difference,
                                                          "ci95": [100 * d.low, 100 * d.high], "n": d.n,
                                                          "verdict": common.verdict(d)}
                                                    for key, d in vs_table1.items()},
           "gd32_rows_commits": gd32_commits, "gd32_rows_from": (str(args.gd32_rows_from)
                                                                 if args.gd32_rows_from else None),
           "machine": "shared 2-core CPU, 1 torch thread"}
    args.results.mkdir(parents=True, exist_ok=True)
    (args.results / "graf_car_gd32_matched.json").write_text(json.dumps(out, indent=1, default=float))

    names = list(policies)
    L = ["# GD-32 vs every Table 1 policy on the car's first matched simulator targets", "",
         f"Command: `OMP_NUM_THREADS=1 {command}`", "", f"Commit: `{commit}`.", "",
         f"Targets: the first {k} of exp_table1_car's {n_all} simulator targets (target seed {target_seed}, full circle; "
         f"`{t1['command']}` at `{t1['commit']}`): targets no car policy was trained or chosen on. Every column but "
         "GD-32 and `dagger+gd10 (this run)` is table1's own per-target errors on these targets; GD-32 (32 starts x "
         f"{settings.get('gd_steps', 50)} steps, voted) ran one target at a time (rows at commit(s) "
         f"{', '.join(c[:7] for c in gd32_commits)}"
         + (f", read from `{args.gd32_rows_from}`, not re-run" if args.gd32_rows_from else "") + "); "
         + (f"the shipped DAgger+GD10 ran here again on the same {k} (largest |rotation error - table1's| "
            f"{repro:.2g} deg), so its CPU time and GD-32's come from one run." if same_file else
            f"the shipped DAgger+GD10 ran here on the same {k} with the current shipped file (sha256 "
            f"{str(meta.get('file_sha256'))[:12]}), while table1's `dagger` and `dagger+gd10` columns are an older "
            f"file's (sha256 {str(t1_sha)[:12]}); its CPU time is this run's, GD-32's the rows' own run's.")
         + " APs in % with 95 % intervals (Wilson; bootstrap over targets for the mean); shared 2-core CPU, 1 thread.",
         "",
         "| metric | " + " | ".join(names) + " |", "|---|" + "---:|" * len(names)]
    for key, lab in (("AP_rot10", "AP 10°"), ("AP_rot30", "AP 30°"), ("AP_rot60", "AP 60°"),
                     ("table1_mean_AP_rot", "mean AP rot (10/30/60)"), ("mean_AP_trans", "mean AP trans")):
        L.append(f"| {lab} | " + " | ".join(common.fmt_ap(table[n], key) for n in names) + " |")
    L.append("| CPU s / image | " + " | ".join(f"{table[n]['cpu_seconds_per_image']:.2f}" for n in names) + " |")
    L.append("| s / image (wall) | " + " | ".join(f"{table[n]['seconds_per_image']:.2f}" for n in names) + " |")
    L += ["", "## Paired differences to GD-32 (percentage points, paired bootstrap 95 %)", ""]
    for d in diffs:
        L.append(f"- {d['a']} - gd32, {d['key']}: {d['difference']:+.1f} [{d['ci95'][0]:+.1f}, {d['ci95'][1]:+.1f}] "
                 f"on {d['n']} targets -> better: **{d['verdict_better']}**; within 2 points or better: "
                 f"**{d['verdict_within_2']}**")
    hy = table["dagger+gd10 (this run)"]
    if not same_file:
        L += ["", "## The current shipped file vs table1's (older) file, DAgger+GD10 on these targets (paired)", ""]
        for key, d in vs_table1.items():
            L.append(f"- this run - table1, {key}: {common.diff_text(d)} -> **{common.verdict(d)}**")
    L += ["", "## The issue's target (issue 15: DAgger+GD on simulator car targets over the full circle, AP30 >= 94 "
          "at <= 1/100 of GD-32's time)", "",
          f"- Time: DAgger+GD10 {h['cpu_seconds_per_image']:.2f} CPU s per image vs GD-32 "
          f"{g['cpu_seconds_per_image']:.1f}: 1/{cpu_ratio:.0f} of GD-32's CPU time (wall 1/{wall_ratio:.0f}) -> "
          f"**{'met' if cpu_ratio >= 100 else 'missed'}**.",
          (f"- AP30: DAgger+GD10 {common.fmt_ap(hy_all, 'AP_rot30')} on all {n_all} table1 targets "
           f"({common.fmt_ap(hy, 'AP_rot30')} on these {k}; GD-32 {common.fmt_ap(table['gd32'], 'AP_rot30')}) -> "
           f"**{'met' if hy_all['AP_rot30'] >= 94 else 'missed'}**"
           + (f", by {94 - hy_all['AP_rot30']:.1f} points." if hy_all['AP_rot30'] < 94 else ".")) if same_file else
          (f"- AP30: the current file's DAgger+GD10 {common.fmt_ap(hy, 'AP_rot30')} on these {k} (GD-32 "
           f"{common.fmt_ap(table['gd32'], 'AP_rot30')}; table1's {n_all} targets ran the older file: "
           f"{common.fmt_ap(hy_all, 'AP_rot30')}) -> **{'missed' if hy['AP_rot30_ci95'][1] < 94 else 'not resolved'}**"
           " (missed = the interval's upper end below 94).")]
    (args.results / "graf_car_gd32_matched.md").write_text("\n".join(L) + "\n")
    print("\n".join(L))


if __name__ == "__main__":
    main()
