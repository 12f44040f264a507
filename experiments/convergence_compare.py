"""Two runs of the convergence experiment (Fig. 3a) side by side: a re-run against the file it replaces.

    python experiments/convergence_compare.py OLD.json NEW.json [--out FILE.md]

Both runs must have navigated the same targets (same generator, target count and target seed). Per policy and
relative azimuth: AP30 of each run with its 95 % Wilson interval. Per policy: the near (<= 40 deg) and far
(>= 120 deg) AP30 bands of each run, and each run's near - far difference with its paired interval. The change of
a band between the runs is paired per target (bootstrap over targets) when both files keep every target's hits
(``per_target_hits``, written since e3a4753); otherwise it is a normal approximation from the two runs' own
intervals, treating the runs as independent (the old file has only per-angle APs: no paired figure exists), and
named as such. ``OLD.json`` may be ``git:REV:PATH`` (read with ``git show``).
"""

from __future__ import annotations

import argparse
import json
import math
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from navpose_core.io import atomic_write_text  # noqa: E402
from navpose_core.metrics.intervals import paired_difference, wilson_interval  # noqa: E402

NEAR_MAX, FAR_MIN = 40, 120  # the bands of experiments/convergence.py's findings
_FINDING = re.compile(r"^(\S+) stays flat .*?near - far ([+-][\d.]+) points \[([+-][\d.]+), ([+-][\d.]+)\]")
_GD_FINDING = re.compile(r"^GD degrades .*?near - far ([+-][\d.]+) points \[([+-][\d.]+), ([+-][\d.]+)\]")


def load(spec: str) -> dict[str, Any]:
    if spec.startswith("git:"):
        rev, _, path = spec[4:].partition(":")
        root = Path(__file__).resolve().parents[1]
        return json.loads(subprocess.run(["git", "show", f"{rev}:{path}"], cwd=root, check=True,
                                         capture_output=True, text=True).stdout)
    return json.loads(Path(spec).read_text())


def bands(angles: list[int]) -> tuple[list[int], list[int]]:
    near = [i for i, a in enumerate(angles) if a <= NEAR_MAX] or [0]
    far = [i for i, a in enumerate(angles) if a >= FAR_MIN] or [len(angles) - 1]
    return near, far


def stated_near_far(result: dict[str, Any]) -> dict[str, tuple[float, float, float]]:
    """Each policy's near - far AP30 difference and interval (points) as the run's findings state them."""
    out = {}
    for f in result.get("findings", []):
        m = _FINDING.match(f)
        if m:
            out[m.group(1)] = (float(m.group(2)), float(m.group(3)), float(m.group(4)))
        m = _GD_FINDING.match(f)
        if m:
            out["gd"] = (float(m.group(1)), float(m.group(2)), float(m.group(3)))
    return out


def target_band(result: dict[str, Any], policy: str, idx: list[int], key: str = "AP30") -> np.ndarray | None:
    """Each target's hit rate over the band's angles (fractions), or None when the file kept no per-target hits."""
    hits = result.get("per_target_hits", {}).get(policy, {}).get(key)
    if hits is None:
        return None
    return np.asarray([hits[i] for i in idx], dtype=np.float64).mean(axis=0)


def normal_change(new: tuple[float, float, float], old: tuple[float, float, float]) -> tuple[float, float, float]:
    """new - old with a 95 % normal interval from the two intervals' half widths (independent runs)."""
    se = math.hypot((new[2] - new[1]) / 3.92, (old[2] - old[1]) / 3.92)
    d = new[0] - old[0]
    return d, d - 1.96 * se, d + 1.96 * se


def compare(old: dict[str, Any], new: dict[str, Any], old_name: str, new_name: str) -> list[str]:
    if old["angles_deg"] != new["angles_deg"]:
        raise SystemExit(f"the runs tested other angles: {old['angles_deg']} vs {new['angles_deg']}")
    for key in ("targets", "checkpoint", "generator"):
        if old["settings"].get(key) != new["settings"].get(key):
            raise SystemExit(f"the runs differ in {key}: {old['settings'].get(key)} vs {new['settings'].get(key)}")
    seed = [r["settings"].get("target_seed") if r["settings"].get("target_seed") is not None else r["settings"]["seed"]
            for r in (old, new)]
    if seed[0] != seed[1]:
        raise SystemExit(f"the runs navigated other targets (target seed {seed[0]} vs {seed[1]})")
    angles = new["angles_deg"]
    n = int(new["settings"]["targets"])
    policies = [p for p in new["curves"] if p in old["curves"]]
    near, far = bands(angles)
    lines = [f"Old: {old_name} (commit `{old.get('commit', '?')[:7]}`); new: {new_name} (commit "
             f"`{new.get('commit', '?')[:7]}`); {n} targets (target seed {seed[1]}), the same in both runs.", "",
             "AP30 (%) [95 % Wilson] per relative azimuth, old -> new:", "",
             "| rel. azimuth (deg) | " + " | ".join(policies) + " |", "|---|" + "---:|" * len(policies)]
    for i, a in enumerate(angles):
        cells = []
        for p in policies:
            o, w = old["curves"][p]["AP30"][i], new["curves"][p]["AP30"][i]
            lo, hi = wilson_interval(round(w * n / 100), n)
            cells.append(f"{o:.0f} -> {w:.0f} [{100 * lo:.0f}, {100 * hi:.0f}]")
        lines.append(f"| {a} | " + " | ".join(cells) + " |")
    lines += ["", f"Bands: near = <= {NEAR_MAX} deg ({len(near)} angles), far = >= {FAR_MIN} deg ({len(far)} angles); "
              "AP30 band = mean over its angles and targets.", ""]
    stated_old, stated_new = stated_near_far(old), stated_near_far(new)
    for p in policies:
        o_near = float(np.mean([old["curves"][p]["AP30"][i] for i in near]))
        o_far = float(np.mean([old["curves"][p]["AP30"][i] for i in far]))
        w_near = float(np.mean([new["curves"][p]["AP30"][i] for i in near]))
        w_far = float(np.mean([new["curves"][p]["AP30"][i] for i in far]))
        text = f"- {p}: AP30 near {o_near:.1f} -> {w_near:.1f}, far {o_far:.1f} -> {w_far:.1f}"
        if p in stated_old and p in stated_new:
            so, sn = stated_old[p], stated_new[p]
            text += (f"; near - far (paired within each run) {so[0]:+.1f} [{so[1]:+.1f}, {so[2]:+.1f}] -> "
                     f"{sn[0]:+.1f} [{sn[1]:+.1f}, {sn[2]:+.1f}]")
        pairs = {b: (target_band(new, p, idx), target_band(old, p, idx)) for b, idx in (("near", near), ("far", far))}
        if all(v is not None for pair in pairs.values() for v in pair):
            for b, (vn, vo) in pairs.items():
                d = paired_difference(vn, vo)
                text += (f"; new - old {b} {100 * d.difference:+.1f} [{100 * d.low:+.1f}, {100 * d.high:+.1f}] "
                         f"(paired on {d.n} targets)")
            dn = pairs["near"][0] - pairs["far"][0]
            do = pairs["near"][1] - pairs["far"][1]
            d = paired_difference(dn, do)
            text += f"; change of near - far {100 * d.difference:+.1f} [{100 * d.low:+.1f}, {100 * d.high:+.1f}] (paired)"
        elif p in stated_old and p in stated_new:
            c = normal_change(stated_new[p], stated_old[p])
            text += (f"; change of near - far {c[0]:+.1f} [{c[1]:+.1f}, {c[2]:+.1f}] (normal approximation from the "
                     "two intervals, runs taken as independent: the old file kept no per-target hits, so no paired "
                     "figure exists)")
        same = old["curves"][p]["AP30"] == new["curves"][p]["AP30"] and old["curves"][p]["AP10"] == new["curves"][p]["AP10"]
        if same:
            text += "; AP10 and AP30 equal at every angle"
        lines.append(text + ".")
    return lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("old")
    p.add_argument("new")
    p.add_argument("--out", type=Path, default=None, help="write the Markdown here (default: print it)")
    args = p.parse_args(argv)
    command = "python experiments/convergence_compare.py " + " ".join(argv if argv is not None else sys.argv[1:])
    lines = [f"Command: `{command}`", ""] + compare(load(args.old), load(args.new), args.old, args.new)
    text = "\n".join(lines) + "\n"
    if args.out is None:
        print(text)
    else:
        atomic_write_text(args.out, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
