"""The README's main results table: Table 1 of every category, side by side, from the committed results.

Reads ``benchmarks/results/exp_table1*.json`` (written by ``experiments/table1.py``; one file per category) and
writes ``benchmarks/results/exp_summary.md``: mean rotation AP (over 10/30/60 deg) per policy, category and test
set, with the number of targets, the seconds per image of the hybrid and of GD-32, and each file's command.
Nothing is measured here: every number comes from a table1 run.

    python experiments/summary.py
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

COLUMNS = ["regression", "inerf-gd", "gd32", "gd", "sac", "bc", "dagger", "sac+gd10", "dagger+gd10"]
# the paper's Table 1 "Mean AP_rot" row (over REAL275 sym./asym., Cars, Faces); no BC / regression column there
PAPER_MEAN_ROT = {"regression": 27.4, "inerf-gd": 48.3, "gd32": 66.6, "gd": 39.7, "sac": 64.2, "dagger": 67.2,
                  "sac+gd10": 68.0, "dagger+gd10": 70.0}


def _column(table: dict[str, dict], name: str) -> dict | None:
    """The entry of a policy column (the iNeRF column carries its patch size in its name)."""
    for key, value in table.items():
        if key == name or key.startswith(name + " "):
            return value
    return None


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--results", type=Path, default=Path("benchmarks/results"))
    args = p.parse_args(argv)
    files = sorted(args.results.glob("exp_table1*.json"))
    if not files:
        print(f"no exp_table1*.json under {args.results}; run experiments/table1.py first", file=sys.stderr)
        return 2
    md = ["# Table 1 of every category (mean rotation AP over 10/30/60 deg)", "",
          "Command: `python experiments/summary.py` (collects the table1 runs below; measures nothing).", ""]
    header = ["category", "test set"] + COLUMNS + ["targets (GD-32)", "s/img hybrid", "s/img GD-32"]
    md += ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] * 2 + ["---:"] * (len(header) - 2)) + "|"]
    commands = []
    per_set: dict[str, dict[str, list[float]]] = {}
    for path in files:
        data = json.loads(path.read_text())
        category = data["heldout"]["category"]
        commands.append(f"- {category}: `{data['command']}` ({path.name})")
        for set_name, table in data["table"].items():
            cells = []
            for name in COLUMNS:
                entry = _column(table, name)
                cells.append("–" if entry is None else f"{entry['mean_AP_rot']:.1f}")
                if entry is not None:
                    per_set.setdefault(set_name, {}).setdefault(name, []).append(float(entry["mean_AP_rot"]))
            hybrid, gd32 = _column(table, "dagger+gd10"), _column(table, "gd32")
            n = _column(table, "dagger")
            md.append("| " + " | ".join([category, set_name] + cells + [
                f"{n['n'] if n else '–'} ({gd32['n'] if gd32 else '–'})",
                f"{hybrid['seconds_per_image']:.2f}" if hybrid else "–",
                f"{gd32['seconds_per_image']:.1f}" if gd32 else "–"]) + " |")
    if len(files) > 1:
        for set_name, columns in per_set.items():
            cells = [f"{sum(v) / len(v):.1f}" if len(v) == len(files) else "–"
                     for v in (columns.get(name, []) for name in COLUMNS)]
            md.append("| " + " | ".join([f"**mean of {len(files)}**", set_name] + cells + ["", "", ""]) + " |")
    md.append("| " + " | ".join(["paper (Table 1 mean)", "REAL275, Cars, Faces"] +
                                [f"{PAPER_MEAN_ROT[n]}" if n in PAPER_MEAN_ROT else "–" for n in COLUMNS] +
                                ["", "0.033", "4.68"]) + " |")
    md += ["", "The paper's regression column is its VGG baseline, its gd32 column Chen et al.; its times are for one "
           "RTX 3090 and its 64 px generators.", "", "Runs:"] + commands
    out = args.results / "exp_summary.md"
    out.write_text("\n".join(md) + "\n")
    print("\n".join(md))
    print(f"[summary] wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
