"""Measure every shipped DAgger policy on 60 simulator targets with ``navpose test``; record it.

Usage: ``OMP_NUM_THREADS=1 python benchmarks/measure_shipped_policies.py [--targets 60]``

For each ``navpose_core/policies/checkpoints/dagger_<name>.ckpt`` runs
``navpose test --generator voxel --generator.checkpoint <name> --policy dagger --policy.checkpoint <name>
--data.num_targets 60`` (the simulator's default target seed, 1234: none of the training or validation
targets, which use seed 0), adds mean AP_rot with its 95 % interval to the file's provenance JSON and
writes ``benchmarks/results/shipped_policies.md`` (command, commit, machine).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--targets", type=int, default=60)
    args = p.parse_args()
    from navpose_core.io import atomic_write_json
    from navpose_core.policies.shipped import CHECKPOINTS, shipped_names

    from _provenance import git_commit

    commit = git_commit()
    rows = []
    for name in shipped_names("dagger"):
        out = Path(tempfile.mkdtemp(prefix=f"shipped_{name}_"))
        command = ["navpose", "test", "--generator", "voxel", "--generator.checkpoint", name, "--policy", "dagger",
                   "--policy.checkpoint", name, "--data.num_targets", str(args.targets),
                   "--trainer.enable_progress_bar", "false", "--trainer.logger", "false",
                   "--trainer.default_root_dir", str(out / "run"), "--policy.report_dir", str(out)]
        start = time.perf_counter()
        subprocess.run([sys.executable, "-m", "navpose_core", *command[1:]], check=True, cwd=ROOT,
                       capture_output=True, text=True)
        wall = time.perf_counter() - start
        report = json.loads((out / "report.json").read_text())
        (entry,) = report["results"]["dagger"].values()
        lo, hi = entry["mean_ap_rot_ci95_pct"]
        measured = {"command": " ".join(command[:-4]), "targets": entry["n"], "target_seed": 1234,
                    "mean_ap_rot_pct": round(entry["mean_ap_rot_pct"], 2),
                    "mean_ap_rot_ci95_pct": [round(lo, 2), round(hi, 2)],
                    "table1_mean_ap_rot_pct": round(entry["table1_mean_ap_rot_pct"], 2),
                    "median_rot_err_deg": round(entry["median_rot_err_deg"], 2),
                    "wall_time_s": round(wall, 1), "commit": commit}
        provenance_path = CHECKPOINTS / f"dagger_{name}.json"
        provenance = json.loads(provenance_path.read_text())
        provenance["measured"] = measured
        atomic_write_json(provenance_path, provenance)
        rows.append((name, provenance, measured))
        print(f"[measure] {name}: mean AP_rot {measured['mean_ap_rot_pct']:.1f} [{lo:.1f}, {hi:.1f}] on "
              f"{entry['n']} targets ({wall:.0f} s)")
    lines = [
        "# Shipped DAgger policies on simulator targets",
        "",
        f"Command: `OMP_NUM_THREADS=1 python benchmarks/measure_shipped_policies.py --targets {args.targets}` on commit "
        f"`{commit}`; it runs, per shipped policy, `navpose test --generator voxel --generator.checkpoint NAME "
        f"--policy dagger --policy.checkpoint NAME --data.num_targets {args.targets}` (target seed 1234, none of the "
        "training or validation targets). Machine: shared 2-core CPU, one thread, other jobs running (wall times "
        "are indicative only).",
        "",
        "Training: `OMP_NUM_THREADS=1 python benchmarks/train_shipped_policy.py NAME` (the quick-start demo's "
        "recipe: 4096 initial samples, 6 rounds x 1024, 3 passes per round, 10 steps, seed 0).",
        "",
        "| policy | generator | mean AP_rot % [95 % interval] | Table 1 mean AP_rot % | median rot. err. deg | "
        "targets | labelled samples | training s | training commit |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, prov, m in rows:
        lo, hi = m["mean_ap_rot_ci95_pct"]
        lines.append(f"| dagger_{name} | voxel {name} | {m['mean_ap_rot_pct']:.1f} [{lo:.1f}, {hi:.1f}] | "
                     f"{m['table1_mean_ap_rot_pct']:.1f} | {m['median_rot_err_deg']:.1f} | {m['targets']} | "
                     f"{prov['labelled_samples']} | {prov['wall_time_s']:.0f} | `{prov['commit'][:7]}` |")
    lines += ["", "Each category's policy runs on its own generator's targets: the rows are not a comparison "
              "between policies on the same targets."]
    results = ROOT / "benchmarks" / "results" / "shipped_policies.md"
    tmp = results.with_suffix(".md.tmp")
    tmp.write_text("\n".join(lines) + "\n")
    os.replace(tmp, results)
    print(f"[measure] wrote {results}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
