"""The README's main results table: Table 1 of every category, side by side, from the committed results.

Reads ``benchmarks/results/exp_table1*.json`` (written by ``experiments/table1.py``; one file per category) and
writes ``benchmarks/results/exp_summary.md``: the Table 1 mean rotation AP (over 10/30/60 deg) per policy,
category and test set with its 95 % interval, on all targets for every policy but GD-32, and GD-32 beside the
hybrid on the targets GD-32 saw (their matched subset, ``table_matched``), with the number of targets, the seconds
per image of the hybrid and of GD-32, and each file's command. Nothing is measured here: every number comes from a
table1 run (files written before the matched tables existed are read as they are and flagged).

    python experiments/summary.py
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from navpose_core.metrics.intervals import stratified_bootstrap_interval
from navpose_core.metrics.thresholds import TABLE1_ROTATION_THRESHOLDS_DEG

COLUMNS = ["regression", "inerf-gd", "gd", "sac", "bc", "dagger", "sac+gd10", "dagger+gd10"]
# the paper's Table 1 "Mean AP_rot" row (over REAL275 sym./asym., Cars, Faces); no BC / regression column there
PAPER_MEAN_ROT = {"regression": 27.4, "inerf-gd": 48.3, "gd32": 66.6, "gd": 39.7, "sac": 64.2, "dagger": 67.2,
                  "sac+gd10": 68.0, "dagger+gd10": 70.0}


def _column(table: dict[str, dict], name: str) -> dict | None:
    """The entry of a policy column (the iNeRF column carries its patch size in its name)."""
    for key, value in table.items():
        if key == name or key.startswith(name + " "):
            return value
    return None


def _mean(entry: dict) -> float:
    """The Table 1 mean (10/30/60 deg) of an entry (``mean_AP_rot`` in files older than the matched tables)."""
    return float(entry["table1_mean_AP_rot"] if "table1_mean_AP_rot" in entry else entry["mean_AP_rot"])


def _per_target_mean(record: dict) -> np.ndarray:
    """Each target's Table 1 mean: the fraction of the 10/30/60 deg thresholds its rotation error is within (as
    the metric module's ``match_grid``)."""
    err = np.asarray(record["rot_err_deg"], dtype=np.float64)
    return np.mean([err <= t for t in TABLE1_ROTATION_THRESHOLDS_DEG], axis=0)  # a NaN error never counts


def _cell(entry: dict | None) -> str:
    if entry is None:
        return "–"
    ci = entry.get("table1_mean_AP_rot_ci95")
    return f"{_mean(entry):.1f}" + (f" [{ci[0]:.1f}, {ci[1]:.1f}]" if ci else "")


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--results", type=Path, default=Path("benchmarks/results"))
    p.add_argument("--mean-of", default="mug,laptop,bottle",
                   help="comma list of the categories averaged in the 'mean of' rows (default: the voxel categories; "
                        "the GRAF car runs another generator over the full circle with columns left out)")
    args = p.parse_args(argv)
    files = sorted(args.results.glob("exp_table1*.json"))
    if not files:
        print(f"no exp_table1*.json under {args.results}; run experiments/table1.py first", file=sys.stderr)
        return 2
    md = ["# Table 1 of every category (mean rotation AP over 10/30/60 deg, %, [95 % interval])", "",
          "Command: `python experiments/summary.py` (collects the table1 runs below; measures nothing).", "",
          "Every column but the last two is on all targets of the set; GD-32 ran on the first few targets only, so "
          "it is shown beside the hybrid on exactly those targets (matched).", ""]
    header = ["category", "test set"] + COLUMNS + ["GD-32 / hybrid (matched)", "targets (GD-32)", "s/img hybrid",
                                                   "s/img GD-32"]
    md += ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] * 2 + ["---:"] * (len(header) - 2)) + "|"]
    commands = []
    mean_of = {c.strip() for c in args.mean_of.split(",") if c.strip()}
    averaged: list[str] = []
    per_set: dict[str, dict[str, list[float]]] = {}
    hits: dict[str, dict[str, list[np.ndarray]]] = {}  # per set and column: each category's per-target Table 1 mean
    for path in files:
        data = json.loads(path.read_text())
        category = data["heldout"]["category"]
        commands.append(f"- {category}: `{data['command']}` ({path.name})")
        in_mean = category in mean_of
        if in_mean:
            averaged.append(category)
        matched_tables = data.get("table_matched")
        for set_name, table in data["table"].items():
            cells = []
            for name in COLUMNS:
                entry = _column(table, name)
                cells.append(_cell(entry))
                if entry is not None and in_mean:
                    per_set.setdefault(set_name, {}).setdefault(name, []).append(_mean(entry))
                    record = _column(data.get("per_target", {}).get(set_name, {}), name)
                    if record is not None:
                        hits.setdefault(set_name, {}).setdefault(name, []).append(_per_target_mean(record))
            hybrid = _column(table, "dagger+gd10")
            if matched_tables is not None:
                mt = matched_tables[set_name]
                gd32, hy_m = _column(mt, "gd32"), _column(mt, "dagger+gd10")
                pair = f"{_cell(gd32)} / {_cell(hy_m)}" if gd32 and hy_m else "–"
            else:  # an old file: GD-32 on its first targets, the hybrid on all (not matched)
                gd32 = _column(table, "gd32")
                pair = f"{_cell(gd32)} / {_cell(hybrid)} (not matched: old file)" if gd32 and hybrid else "–"
            n = _column(table, "dagger")
            md.append("| " + " | ".join([category, set_name] + cells + [pair,
                f"{n['n'] if n else '–'} ({gd32['n'] if gd32 else '–'})",
                f"{hybrid['seconds_per_image']:.2f}" if hybrid else "–",
                f"{gd32['seconds_per_image']:.1f}" if gd32 else "–"]) + " |")
    if len(averaged) > 1:
        for set_name, columns in per_set.items():
            cells = []
            for name in COLUMNS:
                v, groups = columns.get(name, []), hits.get(set_name, {}).get(name, [])
                if len(v) != len(averaged):
                    cells.append("–")
                    continue
                cell = f"{sum(v) / len(v):.1f}"
                if len(groups) == len(averaged):  # every file keeps per-target records: the interval of the mean
                    lo, hi = stratified_bootstrap_interval(groups)
                    cell += f" [{100 * lo:.1f}, {100 * hi:.1f}]"
                cells.append(cell)
            md.append("| " + " | ".join([f"**mean of {len(averaged)}**", set_name] + cells + ["", "", "", ""]) + " |")
    md.append("| " + " | ".join(["paper (Table 1 mean)", "REAL275, Cars, Faces"] +
                                [f"{PAPER_MEAN_ROT[n]}" if n in PAPER_MEAN_ROT else "–" for n in COLUMNS] +
                                [f"{PAPER_MEAN_ROT['gd32']} / {PAPER_MEAN_ROT['dagger+gd10']}", "", "0.033", "4.68"]) + " |")
    md += ["", f"The 'mean of' rows average {', '.join(averaged) or 'no category'} (`--mean-of {args.mean_of}`). "
           "The mean of the categories' APs carries a stratified bootstrap interval (targets resampled within each "
           "category) where every file keeps per-target records.", "",
           "The paper's regression column is its VGG baseline, its gd32 column Chen et al.; its times are for one "
           "RTX 3090 and its 64 px generators.", "", "Runs:"] + commands
    out = args.results / "exp_summary.md"
    out.write_text("\n".join(md) + "\n")
    print("\n".join(md))
    print(f"[summary] wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
