"""Two runs of Table 1 (``experiments/table1.py``) paired per target: a re-run against the file it replaces.

    python experiments/table1_compare.py OLD.json NEW.json [--out FILE.md]

Both files keep every target's rotation and translation error per test set and policy (``per_target``); the runs
must have navigated the same targets (the script checks the settings that make them: generator, checkpoint, target
count and seeds, azimuth range, held-out set size). Per test set and policy in both: Table 1's mean AP_rot (10/30/60 deg) of each run and new -
old, paired per target with its paired-bootstrap 95 % interval (points), and whether every target's rotation error
is the same (within 1e-3 deg). ``OLD.json`` may be ``git:REV:PATH`` (read with ``git show``).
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
    args = p.parse_args(argv)
    command = "python experiments/table1_compare.py " + " ".join(argv if argv is not None else sys.argv[1:])
    old, new = load(args.old), load(args.new)
    check_targets(old, new)
    text = markdown(command, old, new, compare(old, new), (args.old, args.new)) + "\n"
    if args.out is None:
        print(text)
    else:
        atomic_write_text(args.out, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
