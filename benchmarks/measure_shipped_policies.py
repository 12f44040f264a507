"""Measure every shipped policy (DAgger, BC, SAC) on simulator targets with ``navpose test``; record it.

Usage: ``OMP_NUM_THREADS=1 python benchmarks/measure_shipped_policies.py [--targets 60] [--policy dagger ...]
[--name mug ...]``

For each shipped file ``<policy>_<name>.ckpt`` (navpose_core's, and the SAC plugin's package data) runs
``navpose test --generator voxel --generator.checkpoint <name> --policy <policy> --policy.checkpoint <name>
--data.num_targets 60`` (the simulator's default target seed, 1234: none of the training or validation
targets, which use seed 0), adds every AP with its 95 % interval to the file's provenance JSON and writes
``benchmarks/results/shipped_policies.md`` (command, commit, machine) with a row per shipped file (the rows of
policies not measured in this run are kept from their JSON).

``--old PATH`` (with one ``--policy`` and one ``--name``): also runs the same ``navpose test`` on the file ``PATH``
(the file the shipped one replaced, e.g. ``git show <commit>:navpose_core/policies/checkpoints/dagger_mug.ckpt >
runs/old/dagger_mug.ckpt``) and pairs the shipped file minus the old one per target (Table 1 mean AP_rot, AP10,
AP30; paired bootstrap), into ``benchmarks/results/shipped_policies_paired.json`` (one entry per shipped file) and
a section of the table's markdown.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
POLICIES = ("dagger", "bc", "sac")


def _files() -> list[tuple[str, str, Path]]:
    from navpose_core.commands.common import shipped_policy_class
    from navpose_core.policies.shipped import shipped_files

    return [(policy, name, path) for policy in POLICIES
            for name, path in shipped_files(policy, shipped_policy_class(policy)).items()
            if json.loads(path.with_suffix(".json").read_text())["generator"]["plugin"] == "voxel"]  # the car: graf_*


def _pct(pair: list[float]) -> list[float]:
    return [round(float(v), 2) for v in pair]


def measure(policy: str, name: str, targets: int, commit: str, checkpoint: str | None = None,
            per_target: bool = False) -> dict[str, Any]:
    """``navpose test`` of the shipped ``<policy>_<name>`` (or of ``checkpoint``, a name or a path) on ``targets``
    simulator targets of the generator ``name``; with ``per_target`` the result adds each target's rotation error."""
    out = Path(tempfile.mkdtemp(prefix=f"shipped_{policy}_{name}_"))
    command = ["navpose", "test", "--generator", "voxel", "--generator.checkpoint", name, "--policy", policy,
               "--policy.checkpoint", checkpoint or name, "--data.num_targets", str(targets),
               "--trainer.enable_progress_bar", "false", "--trainer.logger", "false",
               "--trainer.default_root_dir", str(out / "run"), "--policy.report_dir", str(out)]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "navpose_core", *command[1:]], check=True, cwd=ROOT,
                   capture_output=True, text=True)
    wall = time.perf_counter() - start
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    report = json.loads((out / "report.json").read_text())
    (entry,) = report["results"][policy].values()
    ap = {f"AP_rot{float(k):g}": round(float(v), 2) for k, v in entry["ap_rot_pct"].items()}
    ci = {f"AP_rot{float(k):g}": _pct(v) for k, v in entry["ap_rot_ci95_pct"].items()}
    measured = {"command": " ".join(command[:-4]), "targets": entry["n"], "target_seed": 1234,
            "mean_ap_rot_pct": round(entry["mean_ap_rot_pct"], 2),
            "mean_ap_rot_ci95_pct": _pct(entry["mean_ap_rot_ci95_pct"]),
            "mean_ap_rot_thresholds_deg": entry["mean_ap_rot_thresholds_deg"],
            "table1_mean_ap_rot_pct": round(entry["table1_mean_ap_rot_pct"], 2),
            "table1_mean_ap_rot_ci95_pct": _pct(entry["table1_mean_ap_rot_ci95_pct"]),
            "ap_rot_pct": ap, "ap_rot_ci95_pct": ci,
            "median_rot_err_deg": round(entry["median_rot_err_deg"], 2),
            "seconds_per_image": entry["seconds_per_image"], "wall_time_s": round(wall, 1),
            "cpu_time_s": round((after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime), 1),
            "load_avg_1min": round(os.getloadavg()[0], 2), "commit": commit}
    if per_target:
        measured["rot_err_deg"] = [round(float(t["rotation_error_deg"]), 3) for t in entry["targets"]]
    return measured


PAIRED = ROOT / "benchmarks" / "results" / "shipped_policies_paired.json"


def pair(new: dict[str, Any], old: dict[str, Any]) -> dict[str, Any]:
    """Shipped minus old, per target (both ``measure(..., per_target=True)`` on the same targets): points [95 %]."""
    import torch

    from experiments.common import paired

    def result(m: dict[str, Any]) -> dict[str, Any]:
        rot = torch.tensor(m["rot_err_deg"], dtype=torch.float64)
        return {"rot": rot, "trans": torch.zeros_like(rot), "n": int(rot.numel())}

    out = {}
    for key in ("table1_mean_AP_rot", "AP_rot10", "AP_rot30"):
        d = paired(result(new), result(old), key)
        out[key] = {"difference": round(100 * d.difference, 2), "ci95": [round(100 * d.low, 2), round(100 * d.high, 2)],
                    "n": d.n}
    return out


def _paired_lines() -> list[str]:
    if not PAIRED.is_file():
        return []
    lines = ["", "Shipped file minus the file it replaced, paired per target on the same targets (points [95 %], "
             "paired bootstrap; `--old`):", ""]
    for key, e in json.loads(PAIRED.read_text()).items():
        d = "; ".join(f"{k} {v['difference']:+.1f} [{v['ci95'][0]:+.1f}, {v['ci95'][1]:+.1f}]"
                      for k, v in e["shipped_minus_old"].items())
        o, n = e["old_measured"], e["shipped_measured"]
        lines.append(f"- {key}: {d} ({n['targets']} targets; shipped {n['table1_mean_ap_rot_pct']:.1f}, old "
                     f"{o['table1_mean_ap_rot_pct']:.1f} Table 1 mean AP_rot; old file: {e['old']['labelled_samples']} "
                     f"samples, `{e['old']['command']}`, sha256 {e['old']['file_sha256'][:12]}; measured at "
                     f"`{e['commit'][:7]}`, `{e['command']}`)")
    return lines


def _ap(m: dict[str, Any], key: str) -> str:
    value, (lo, hi) = m["ap_rot_pct"][key], m["ap_rot_ci95_pct"][key]
    return f"{value:.1f} [{lo:.1f}, {hi:.1f}]"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--targets", type=int, default=60)
    p.add_argument("--policy", action="append", choices=POLICIES, default=None,
                   help="measure only these policies (repeatable; default all); the others' rows are kept")
    p.add_argument("--name", action="append", default=None,
                   help="measure only these generator names (repeatable; default all); the others' rows are kept")
    p.add_argument("--old", type=Path, default=None,
                   help="pair the shipped file against this one (the file it replaced; needs one --policy, one --name)")
    args = p.parse_args()
    if args.old is not None and (len(args.policy or ()) != 1 or len(args.name or ()) != 1):
        p.error("--old needs exactly one --policy and one --name")
    import hashlib

    from experiments.common import git_commit
    from navpose_core.io import atomic_write_json

    commit = git_commit()  # the code this run imported (read at start)
    chosen = set(args.policy or POLICIES)
    rows = []
    for policy, name, path in _files():
        provenance_path = path.with_suffix(".json")
        provenance = json.loads(provenance_path.read_text())
        if policy in chosen and (args.name is None or name in args.name):
            measured = measure(policy, name, args.targets, commit, per_target=args.old is not None)
            if args.old is not None:
                old = args.old if args.old.is_absolute() else Path.cwd() / args.old
                old_m = measure(policy, name, args.targets, commit, checkpoint=str(old), per_target=True)
                old_json = old.with_suffix(".json")
                old_prov = json.loads(old_json.read_text()) if old_json.is_file() else provenance.get("replaces", {})
                entries = json.loads(PAIRED.read_text()) if PAIRED.is_file() else {}
                command = (f"OMP_NUM_THREADS=1 python benchmarks/measure_shipped_policies.py --targets {args.targets} "
                           f"--policy {policy} --name {name} --old {args.old}")
                entries[f"{policy}_{name}"] = {
                    "command": command, "commit": commit,
                    "shipped": {"file": str(path.relative_to(ROOT)),
                                "file_sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
                                "labelled_samples": provenance.get("labelled_samples"),
                                "command": provenance.get("command")},
                    "old": {"file": str(args.old), "file_sha256": hashlib.sha256(old.read_bytes()).hexdigest(),
                            "labelled_samples": old_prov.get("labelled_samples"), "command": old_prov.get("command"),
                            "commit": old_prov.get("commit")},
                    "shipped_measured": measured, "old_measured": old_m, "shipped_minus_old": pair(measured, old_m)}
                atomic_write_json(PAIRED, entries)
                t = entries[f"{policy}_{name}"]["shipped_minus_old"]["table1_mean_AP_rot"]
                print(f"[measure] {policy} {name} minus {args.old}: Table 1 mean AP_rot {t['difference']:+.1f} "
                      f"[{t['ci95'][0]:+.1f}, {t['ci95'][1]:+.1f}]", flush=True)
                measured = {k: v for k, v in measured.items() if k != "rot_err_deg"}
            provenance["measured"] = measured
            atomic_write_json(provenance_path, provenance)
            lo, hi = measured["table1_mean_ap_rot_ci95_pct"]
            print(f"[measure] {policy} {name}: Table 1 mean AP_rot {measured['table1_mean_ap_rot_pct']:.1f} "
                  f"[{lo:.1f}, {hi:.1f}] on {measured['targets']} targets ({measured['wall_time_s']:.0f} s)",
                  flush=True)
        rows.append((policy, name, provenance))
    lines = [
        "# Shipped policies on simulator targets",
        "",
        f"Command: `OMP_NUM_THREADS=1 python benchmarks/measure_shipped_policies.py --targets {args.targets}` (commit "
        "per row, `measured at`); it runs, per shipped file, `navpose test --generator voxel --generator.checkpoint "
        f"NAME --policy POLICY --policy.checkpoint NAME --data.num_targets {args.targets}` (target seed 1234, none "
        "of the training or validation targets). AP: % of targets whose final rotation error is under the "
        "threshold, [95 % interval] (Wilson for one threshold, bootstrap over targets for the means). Machine: "
        "shared 2-core CPU, one thread, other jobs running (seconds are indicative only).",
        "",
        "Training: `OMP_NUM_THREADS=1 python benchmarks/train_shipped_policy.py NAME --policy POLICY` (exact command "
        "in each file's JSON). DAgger and BC: the quick-start demo's recipe (4096 initial samples, 6 rounds x 1024, "
        "3 passes per round, seed 0; T = 10 for DAgger, T = 1 for BC, whose rounds are off-policy samples). SAC: "
        "the experiments' settings (16 parallel episodes of horizon 5, 4 updates per step, gamma 0.5, hindsight "
        "relabelling, 1/8 expert demonstrations; T = 10 at inference), 12000 environment steps, seed 0. A file "
        "exported from a learning curve (its JSON has `export`; `benchmarks/learning_curve.py` then "
        "`benchmarks/learning_curve_export.py`, both commands in the JSON) has its own recipe, named in the "
        "training-data column (rounds, episode-start fraction of each round's samples).",
        "",
        "| policy | generator | Table 1 mean AP_rot % (10/30/60) | report mean AP_rot % (5/10/15/30/60) | AP10 | "
        "AP30 | AP60 | median rot. err. deg | targets | training data | training wall s / CPU s | "
        "training commit | measured at |",
        "|---|---|---|---|---|---|---|---:|---:|---|---|---|---|",
    ]
    for policy, name, prov in rows:
        m = prov.get("measured")
        if m is None or "table1_mean_ap_rot_ci95_pct" not in m:
            lines.append(f"| {policy}_{name} | voxel {name} | not measured with this script's current version | "
                         "| | | | | | | | | |")
            continue
        t_lo, t_hi = m["table1_mean_ap_rot_ci95_pct"]
        r_lo, r_hi = m["mean_ap_rot_ci95_pct"]
        data = (f"{prov['env_steps']} env steps" if policy == "sac" else f"{prov['labelled_samples']} samples")
        recipe = prov.get("recipe") or {}
        if prov.get("export"):
            data += (f" ({recipe.get('rounds')} rounds" + (f", start {recipe['round_start_fraction']:g}"
                     if recipe.get("round_start_fraction") else "") + ", learning curve)")
        cpu = prov.get("cpu_time_s")
        seconds = f"{prov['wall_time_s']:.0f} / {cpu:.0f}" if cpu is not None else f"{prov['wall_time_s']:.0f} / –"
        lines.append(f"| {policy}_{name} | voxel {name} | {m['table1_mean_ap_rot_pct']:.1f} [{t_lo:.1f}, {t_hi:.1f}] | "
                     f"{m['mean_ap_rot_pct']:.1f} [{r_lo:.1f}, {r_hi:.1f}] | {_ap(m, 'AP_rot10')} | "
                     f"{_ap(m, 'AP_rot30')} | {_ap(m, 'AP_rot60')} | {m['median_rot_err_deg']:.1f} | "
                     f"{m['targets']} | {data} | {seconds} | `{prov['commit'][:7]}` | `{m['commit'][:7]}` |")
    lines += ["", "The policies of one generator run on the same targets (same seed, same prior): within a "
              "generator the rows compare on matched targets (unpaired intervals above). Rows of different "
              "generators are not a comparison. The quick-recipe DAgger files' training s is wall time only (their "
              "CPU time was not recorded when they were trained)."]
    lines += _paired_lines()
    notes = ROOT / "benchmarks" / "results" / "shipped_policies_notes.md"
    if notes.is_file():
        lines += ["", notes.read_text().rstrip()]
    results = ROOT / "benchmarks" / "results" / "shipped_policies.md"
    tmp = results.with_suffix(".md.tmp")
    tmp.write_text("\n".join(lines) + "\n")
    os.replace(tmp, results)
    print(f"[measure] wrote {results}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
