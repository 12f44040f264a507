"""A recipe variant's learning curve against the default recipe's seeds, round for round, paired on the targets.

    python benchmarks/learning_curve_compare.py \\
        --variant benchmarks/results/learning_curve_dagger_mug_s0_cosine30f0.1_start0.3.json \\
        --baseline benchmarks/results/learning_curve_dagger_mug_s{0,1,2}.json

Every curve of ``benchmarks/learning_curve.py`` is evaluated on the same 200 fixed simulator targets and (since
session 8) stores each point's per-target rotation errors. At every round where the variant's point and at least one
baseline seed's point hold them, this writes: variant - each baseline seed (Table 1 mean AP_rot, points, paired
bootstrap over the targets) and variant - the pooled baseline (each target's hits at 10/30/60 deg averaged over the
seeds that have that round, then paired bootstrap over the targets: the interval covers the targets, not the seeds).
Also the variant's own gain over the last ``learning_curve.PLATEAU_ROUNDS`` rounds before each point (paired), where
it flattens. Evaluation only of stored errors: nothing is trained or rendered.

Writes ``benchmarks/results/learning_curve_compare_<variant json stem>[_<tag>].{json,md}``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import learning_curve as lc  # noqa: E402
from experiments.common import git_commit  # noqa: E402


def compare(variant: dict[str, Any], baselines: list[dict[str, Any]]) -> dict[str, Any]:
    from navpose_core.metrics.intervals import paired_difference

    rows = []
    for p in variant["points"]:
        if "rot_err_deg" not in p:
            continue
        hits = lc.table1_hits(p["rot_err_deg"])
        row: dict[str, Any] = {"rounds": p["rounds"], "labelled_samples": p["labelled_samples"], "cpu_s": p["cpu_s"],
                               "variant": p["table1_mean_AP_rot"], "variant_ci95": p["table1_mean_AP_rot_ci95"],
                               "AP_rot10": p["AP_rot10"], "AP_rot30": p["AP_rot30"], "per_seed": [], "pooled": None}
        pool = []
        for b in baselines:
            q = lc.point_at(b, p["rounds"])
            if q is None or "rot_err_deg" not in q or len(q["rot_err_deg"]) != len(p["rot_err_deg"]):
                continue
            bh = lc.table1_hits(q["rot_err_deg"])
            pool.append(bh)
            d = paired_difference(hits, bh)
            row["per_seed"].append({"seed": b["seed"], "baseline": q["table1_mean_AP_rot"],
                                    "baseline_cpu_s": q["cpu_s"], "difference": 100 * d.difference,
                                    "ci95": [100 * d.low, 100 * d.high]})
        if pool:
            pooled = np.mean(pool, axis=0)
            d = paired_difference(hits, pooled)
            row["pooled"] = {"seeds": [e["seed"] for e in row["per_seed"]], "baseline": 100 * float(pooled.mean()),
                             "difference": 100 * d.difference, "ci95": [100 * d.low, 100 * d.high]}
        old = lc.point_at(variant, p["rounds"] - lc.PLATEAU_ROUNDS)
        if old is not None and p["rounds"] >= lc.PLATEAU_ROUNDS:
            row["gain"] = {"from_rounds": old["rounds"], **lc.point_gain(p, old)}
        rows.append(row)
    return {"rows": rows}


def _ci(v: float, ci: list[float], sign: bool = True) -> str:
    f = "+.1f" if sign else ".1f"
    return f"{v:{f}} [{ci[0]:{f}}, {ci[1]:{f}}]"


def _verdict(ci: list[float]) -> str:
    return "held" if ci[0] > 0 else ("held (worse)" if ci[1] < 0 else "not resolved")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--variant", type=Path, required=True)
    ap.add_argument("--baseline", type=Path, nargs="+", required=True)
    ap.add_argument("--tag", default="", help="suffix of the results files (another set of baselines)")
    ap.add_argument("--results", type=Path, default=ROOT / "benchmarks" / "results")
    args = ap.parse_args(argv)
    variant = json.loads(args.variant.read_text())
    baselines = [json.loads(b.read_text()) for b in args.baseline]
    out = compare(variant, baselines)
    command = "python benchmarks/learning_curve_compare.py " + " ".join(sys.argv[1:] if argv is None else argv)
    commit = git_commit()
    out = {"command": command, "commit": commit, "variant": {"file": args.variant.name, "command": variant["command"],
                                                             "commit": variant["commit"], "settings": variant["settings"]},
           "baselines": [{"file": b.name, "seed": r["seed"], "commit": r["commit"]}
                         for b, r in zip(args.baseline, baselines)], **out}
    stem = args.variant.stem + (f"_{args.tag}" if args.tag else "")
    lc.atomic_text(args.results / f"learning_curve_compare_{stem}.json", json.dumps(out, indent=1) + "\n")
    seeds = [r["seed"] for r in baselines]
    names = ", ".join(f"{r.get('variant') or 'default recipe'} seed {r['seed']}" for r in baselines)
    md = [f"# {variant['policy']} {variant.get('variant', '')} vs {names} ({variant['checkpoint']})", "", f"Command: `{command}`", "", f"Commit: `{commit}`. Variant: "
          f"`{variant['command']}` at `{variant['commit']}`; baselines: " + ", ".join(
              f"seed {r['seed']} `{r['commit'][:7]}`" for r in baselines) + ".", "",
          "Table 1 mean AP_rot (10/30/60 deg) on the curves' 200 fixed targets [95 %]; differences in points, paired "
          "bootstrap over the targets; 'pooled' = each target's hits averaged over the baseline seeds that have the "
          "round (interval over targets, not seeds). Gain = the variant's own change over the previous "
          f"{lc.PLATEAU_ROUNDS} rounds (paired). CPU s = training CPU seconds (shared machine).", "",
          "| rounds | samples | CPU s | variant | AP10 | AP30 | " + " | ".join(f"- seed {s}" for s in seeds)
          + " | - pooled seeds | gain over 9 rounds |", "|---:|---:|---:|---|---:|---:|" + "---|" * (len(seeds) + 2)]
    for r in out["rows"]:
        cells = []
        for s in seeds:
            e = next((e for e in r["per_seed"] if e["seed"] == s), None)
            cells.append(f"{_ci(e['difference'], e['ci95'])} ({e['baseline']:.1f})" if e else "")
        pooled = r["pooled"]
        pooled_cell = (f"{_ci(pooled['difference'], pooled['ci95'])} ({pooled['baseline']:.1f}, seeds "
                       f"{','.join(map(str, pooled['seeds']))}; {_verdict(pooled['ci95'])})") if pooled else ""
        g = r.get("gain")
        gain = f"{_ci(g['gain'], g['ci95'])} from {g['from_rounds']} ({_verdict(g['ci95'])})" if g else ""
        md.append(f"| {r['rounds']} | {r['labelled_samples']} | {r['cpu_s']:.0f} | "
                  f"{_ci(r['variant'], r['variant_ci95'], False)} | {r['AP_rot10']:.1f} | {r['AP_rot30']:.1f} | "
                  + " | ".join(cells) + f" | {pooled_cell} | {gain} |")
    lc.atomic_text(args.results / f"learning_curve_compare_{stem}.md", "\n".join(md) + "\n")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
