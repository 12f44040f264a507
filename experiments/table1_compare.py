"""Two runs of Table 1 (``experiments/table1.py``) paired per target: a re-run against the file it replaces.

    python experiments/table1_compare.py OLD.json NEW.json [--out FILE.md]

Both files keep every target's rotation and translation error per test set and policy (``per_target``); the runs
must have navigated the same targets (the script checks the settings that make them: generator, checkpoint, target
count and seeds, azimuth range, held-out set size). Per test set and policy in both: Table 1's mean AP_rot (10/30/60 deg) of each run and new -
old, paired per target with its paired-bootstrap 95 % interval (points), and whether every target's rotation error
is the same (within 1e-3 deg). ``OLD.json`` may be ``git:REV:PATH`` (read with ``git show``).

``--gd32-rows FILE.json`` (a run without GD-32, the GRAF car's): GD-32's per-target rows from another run on the
first targets of the same simulator set (``benchmarks/graf_car_gd32_matched.py``'s ``gd32_rows``), paired with both
runs' DAgger and DAgger+GD on those targets, with issue 20's simulator target (DAgger alone within 3 points of
GD-32's mean AP_rot).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from experiments import common  # noqa: E402
from navpose_core.io import atomic_write_text  # noqa: E402

SAME_DEG = 1e-3


def load(spec: str) -> dict[str, Any]:
    if spec.startswith("git:"):
        rev, _, path = spec[4:].partition(":")
        root = Path(__file__).resolve().parents[1]
        return json.loads(subprocess.run(["git", "show", f"{rev}:{path}"], cwd=root, check=True,
                                         capture_output=True, text=True).stdout)
    return json.loads(Path(spec).read_text())


def hits(record: dict[str, Any]) -> np.ndarray:
    rot = torch.tensor(record["rot_err_deg"], dtype=torch.float64)
    trans = torch.tensor(record["trans_err"], dtype=torch.float64)
    return np.asarray(common.per_target({"rot": rot, "trans": trans}, "table1_mean_AP_rot"), dtype=np.float64)


def compare(old: dict[str, Any], new: dict[str, Any]) -> dict[str, dict[str, dict[str, Any]]]:
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for test_set, policies in new["per_target"].items():
        if test_set not in old.get("per_target", {}):
            continue
        out[test_set] = {}
        for name, rn in policies.items():
            ro = old["per_target"][test_set].get(name)
            if ro is None:
                continue
            n = len(rn["rot_err_deg"])
            if len(ro["rot_err_deg"]) != n:
                raise SystemExit(f"{test_set} / {name}: {len(ro['rot_err_deg'])} vs {len(rn['rot_err_deg'])} targets")
            ho, hn = hits(ro), hits(rn)
            d = common.paired(hn, ho)
            same = bool(np.all(np.abs(np.asarray(ro["rot_err_deg"]) - np.asarray(rn["rot_err_deg"])) <= SAME_DEG))
            out[test_set][name] = {"ap_old": 100 * ho.mean(), "ap_new": 100 * hn.mean(),
                                   "new_minus_old": [100 * d.difference, 100 * d.low, 100 * d.high, d.n],
                                   "verdict": common.verdict(d) if d.n else "no targets", "same_errors": same,
                                   "n": n}
    return out


def check_targets(old: dict[str, Any], new: dict[str, Any]) -> None:
    for key in ("targets", "checkpoint", "generator", "seed", "target_seed", "full_azimuth", "heldout_instances",
                "heldout_views"):
        if old["settings"].get(key) != new["settings"].get(key):
            raise SystemExit(f"the runs differ in {key}: {old['settings'].get(key)} vs {new['settings'].get(key)}")


SIM = "simulator targets"


def gd32_pairs(rows_file: dict[str, Any], runs: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """GD-32's rows (``rows_file["gd32_rows"]``: target index, rot_err_deg, trans_err, cpu_s) paired with each run's
    DAgger and DAgger+GD on the same first simulator targets; refuses rows of other targets."""
    rows = sorted(rows_file["gd32_rows"], key=lambda r: r["target"])
    n = len(rows)
    if [r["target"] for r in rows] != list(range(n)):
        raise SystemExit(f"GD-32 rows are not the first {n} targets: {[r['target'] for r in rows]}")
    g = {"rot_err_deg": [r["rot_err_deg"] for r in rows], "trans_err": [r["trans_err"] for r in rows]}
    hg = hits(g)
    cpu_g = float(np.mean([r["cpu_s"] for r in rows]))
    out: dict[str, Any] = {"n": n, "gd32": 100 * hg.mean(), "gd32_cpu_s_per_image": cpu_g, "pairs": {}}
    for run_name, run in runs.items():
        s = run["settings"]
        if (rows_file.get("target_seed") != (s.get("target_seed") if s.get("target_seed") is not None else s.get("seed"))
                or rows_file.get("targets_in_table1") != s.get("targets")):
            raise SystemExit(f"GD-32 rows were drawn for target seed {rows_file.get('target_seed')} / "
                             f"{rows_file.get('targets_in_table1')} targets, the {run_name} run for "
                             f"{s.get('target_seed')} / {s.get('targets')}")
        for name in ("dagger", "dagger+gd10"):
            rec = run["per_target"][SIM].get(name)
            if rec is None:
                continue
            h = hits({k: rec[k][:n] for k in ("rot_err_deg", "trans_err")})
            d = common.paired(h, hg)
            cpu = run["table"][SIM][name]["cpu_seconds_per_image"]
            out["pairs"][f"{name} ({run_name})"] = {
                "ap": 100 * h.mean(), "minus_gd32": [100 * d.difference, 100 * d.low, 100 * d.high, d.n],
                "within3": common.verdict(d, 3.0) if name == "dagger" else None, "better": common.verdict(d),
                "cpu_s_per_image": cpu, "gd32_cpu_ratio": cpu_g / max(cpu, 1e-9)}
    return out


def gd32_markdown(pairs: dict[str, Any], source: str) -> list[str]:
    lines = [f"## GD-32 on the first {pairs['n']} simulator targets (rows from {source}, not re-run)", "",
             f"GD-32 (32 starts x 50 steps) Table 1 mean AP_rot {pairs['gd32']:.1f} on these {pairs['n']} targets, "
             f"{pairs['gd32_cpu_s_per_image']:.1f} CPU s per image (its own run). Each policy - GD-32 paired per "
             "target (paired-bootstrap 95 %, points); issue 20's simulator target is DAgger alone within 3 points of "
             "GD-32 (held when the interval lies above -3) at <= 1/100 of its time.", "",
             "| policy (run) | mean AP_rot | - GD-32 | better | within 3 points | CPU s / image | GD-32 / it |",
             "|---|---:|---|---|---|---:|---:|"]
    for name, e in pairs["pairs"].items():
        d = e["minus_gd32"]
        lines.append(f"| {name} | {e['ap']:.1f} | {d[0]:+.1f} [{d[1]:+.1f}, {d[2]:+.1f}] on {d[3]} | {e['better']} | "
                     f"{e['within3'] or '–'} | {e['cpu_s_per_image']:.3f} | {e['gd32_cpu_ratio']:.0f} |")
    return lines + [""]


def markdown(command: str, old: dict[str, Any], new: dict[str, Any], res: dict[str, Any], names: tuple[str, str]) -> str:
    lines = [f"Command: `{command}`", "",
             f"Old: {names[0]} (`{old.get('command')}`, commit `{str(old.get('commit'))[:7]}`); new: {names[1]} "
             f"(`{new.get('command')}`, commit `{str(new.get('commit'))[:7]}`); the same targets. Table 1 mean AP_rot "
             "(10/30/60 deg, %); new - old paired per target with its paired-bootstrap 95 % interval (points).", ""]
    for test_set, rows in res.items():
        lines += [f"## {test_set}", "", "| policy | old | new | new - old | every target's error the same |",
                  "|---|---:|---:|---|---|"]
        for name, e in rows.items():
            d = e["new_minus_old"]
            lines.append(f"| {name} | {e['ap_old']:.1f} | {e['ap_new']:.1f} | {d[0]:+.1f} [{d[1]:+.1f}, {d[2]:+.1f}] "
                         f"on {d[3]} | {'yes' if e['same_errors'] else 'no'} |")
        lines.append("")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("old")
    p.add_argument("new")
    p.add_argument("--out", type=Path, default=None, help="write the Markdown here (default: print it)")
    p.add_argument("--gd32-rows", default=None, help="a JSON with GD-32's per-target rows on the first simulator "
                                                     "targets (gd32_rows), paired with both runs' DAgger")
    args = p.parse_args(argv)
    command = "python experiments/table1_compare.py " + " ".join(argv if argv is not None else sys.argv[1:])
    old, new = load(args.old), load(args.new)
    check_targets(old, new)
    text = markdown(command, old, new, compare(old, new), (args.old, args.new))
    if args.gd32_rows is not None:
        text += "\n" + "\n".join(gd32_markdown(gd32_pairs(load(args.gd32_rows), {"old": old, "new": new}),
                                               args.gd32_rows))
    text += "\n"
    if args.out is None:
        print(text)
    else:
        atomic_write_text(args.out, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
