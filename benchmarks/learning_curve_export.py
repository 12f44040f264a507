"""Export a learning curve's last checkpoint as a (candidate) shipped policy file and pair it with the shipped one.

    OMP_NUM_THREADS=1 python benchmarks/learning_curve_export.py \\
        --run-dir runs/learning_curve/dagger_mug_s0_cosine30f0.1_start0.3 \\
        --out navpose_core/policies/checkpoints/candidates/dagger_mug.ckpt

The run's ``last.ckpt`` (a full Lightning checkpoint with the aggregate, written by ``benchmarks/learning_curve.py``)
is stripped as ``benchmarks/train_shipped_policy.py`` strips a shipped file (``strip_checkpoint``: weights,
hyper-parameters, navpose metadata, the round counter, an empty aggregate; loads with ``weights_only=True``) and
written atomically to ``--out`` with its provenance JSON next to it (the curve's command and commit, labelled
samples, training wall and CPU seconds, seed, recipe, generator identity, and this export's command). A folder
under the shipped folder (``checkpoints/candidates/``) is not searched for shipped names: the candidate is chosen
by its path and replaces nothing.

Then both the candidate and ``--old`` (default the shipped ``dagger_<name>.ckpt``) run through
``navpose test --generator voxel --generator.checkpoint NAME --policy dagger --policy.checkpoint PATH
--data.num_targets 60`` (``benchmarks/measure_shipped_policies.py``'s command, on its 60 targets, seed 1234), and
the candidate minus the old file is paired per target (Table 1 mean AP_rot, AP10, AP30; paired bootstrap). The
candidate's measurement goes into its JSON (``measured``, the layout of the shipped files' JSON); the comparison is
written to ``benchmarks/results/learning_curve_export_<name>.{json,md}``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import learning_curve as lc  # noqa: E402
import measure_shipped_policies  # noqa: E402
from experiments.common import git_commit, paired  # noqa: E402

SHIPPED = ROOT / "navpose_core" / "policies" / "checkpoints"


def _rel(path: Path) -> str:
    try:
        return str(path.resolve().relative_to(ROOT))
    except ValueError:
        return str(path)


def measure(policy: str, name: str, path: Path, targets: int, commit: str) -> dict[str, Any]:
    """``navpose test`` of the file ``path`` on ``targets`` simulator targets: the measured dict of the shipped files'
    JSON (``measure_shipped_policies.measure``, which runs it) plus the per-target rotation errors."""
    return measure_shipped_policies.measure(policy, name, targets, commit, checkpoint=_rel(path), per_target=True)


def export(run_dir: Path, curve_json: Path, out: Path, name: str, commit: str, command: str) -> dict[str, Any]:
    from navpose_core.policies.base import generator_identity
    from navpose_core.policies.shipped import strip_checkpoint
    from navpose_core.registry import build_plugin

    full = torch.load(run_dir / "last.ckpt", map_location="cpu", weights_only=True)
    curve = json.loads(curve_json.read_text())
    state = next(v for k, v in full.get("callbacks", {}).items() if "Curve" in k)
    collected = int(full["imitation"]["goals"].shape[-2])
    rounds = int(full["imitation"]["round"])
    generator = build_plugin("generator", "voxel", [f"checkpoint={name}"])
    settings = curve["settings"]
    provenance = {
        "policy": curve["policy"], "name": name, "command": curve["command"],
        "labelled_samples": collected, "trained_on_samples": collected - int(settings["samples_per_round"]),
        "recipe": {**settings, "rounds": rounds, "seed": curve["seed"]},
        "wall_time_s": round(float(state["wall_s"]), 1), "cpu_time_s": round(float(state["cpu_s"]), 1),
        "resume_cpu_s": state.get("resume_cpu_s", 0.0), "threads": 1,
        "machine": "shared 2-core CPU machine (other jobs running)", "seed": curve["seed"], "commit": curve["commit"],
        "learning_curve": {"json": _rel(curve_json), "last_point": {k: curve["points"][-1][k] for k in
                           ("rounds", "labelled_samples", "cpu_s", "table1_mean_AP_rot", "table1_mean_AP_rot_ci95")}},
        "export": {"command": command, "commit": commit, "from": _rel(run_dir / "last.ckpt")},
        "generator": {"plugin": "voxel", "checkpoint": name, **generator_identity(generator)},
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".ckpt.tmp")
    torch.save(strip_checkpoint(full), tmp)
    os.replace(tmp, out)
    return provenance


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--run-dir", type=Path, required=True, help="a learning curve's run directory (its last.ckpt)")
    ap.add_argument("--curve-json", type=Path, default=None,
                    help="its results json (default: benchmarks/results/learning_curve_<run dir name>.json)")
    ap.add_argument("--name", default="mug")
    ap.add_argument("--out", type=Path, required=True, help="the candidate file (.ckpt; its .json next to it)")
    ap.add_argument("--old", type=Path, default=None, help="the file to pair against (default the shipped one)")
    ap.add_argument("--targets", type=int, default=60)
    ap.add_argument("--results", type=Path, default=ROOT / "benchmarks" / "results")
    args = ap.parse_args(argv)
    from navpose_core.io import atomic_write_json

    torch.set_num_threads(1)
    commit = git_commit()
    command = "OMP_NUM_THREADS=1 python benchmarks/learning_curve_export.py " + " ".join(
        sys.argv[1:] if argv is None else argv)
    curve_json = args.curve_json or args.results / f"learning_curve_{args.run_dir.name}.json"
    provenance = export(args.run_dir, curve_json, args.out, args.name, commit, command)
    policy = provenance["policy"]
    old = args.old or SHIPPED / f"{policy}_{args.name}.ckpt"
    new_m = measure(policy, args.name, args.out, args.targets, commit)
    old_m = measure(policy, args.name, old, args.targets, commit)
    provenance["measured"] = {k: v for k, v in new_m.items() if k != "rot_err_deg"}
    atomic_write_json(args.out.with_suffix(".json"), provenance)

    def result(m: dict[str, Any]) -> dict[str, Any]:
        rot = torch.tensor(m["rot_err_deg"], dtype=torch.float64)
        return {"rot": rot, "trans": torch.zeros_like(rot), "n": int(rot.numel())}

    diffs = {}
    for key in ("table1_mean_AP_rot", "AP_rot10", "AP_rot30"):
        d = paired(result(new_m), result(old_m), key)
        diffs[key] = {"difference": 100 * d.difference, "ci95": [100 * d.low, 100 * d.high], "n": d.n}
    old_prov = json.loads(old.with_suffix(".json").read_text())
    summary = {"command": command, "commit": commit, "candidate": _rel(args.out), "old": _rel(old),
               "candidate_provenance": provenance, "old_recipe": old_prov.get("recipe"),
               "old_labelled_samples": old_prov.get("labelled_samples"), "candidate_measured": new_m,
               "old_measured": old_m, "candidate_minus_old": diffs}
    lc.atomic_text(args.results / f"learning_curve_export_{args.name}.json", json.dumps(summary, indent=1) + "\n")

    def row(label: str, m: dict[str, Any], samples: Any) -> str:
        t = m["table1_mean_ap_rot_ci95_pct"]
        a10, a30 = m["ap_rot_ci95_pct"]["AP_rot10"], m["ap_rot_ci95_pct"]["AP_rot30"]
        return (f"| {label} | {samples} | {m['table1_mean_ap_rot_pct']:.1f} [{t[0]:.1f}, {t[1]:.1f}] | "
                f"{m['ap_rot_pct']['AP_rot10']:.1f} [{a10[0]:.1f}, {a10[1]:.1f}] | "
                f"{m['ap_rot_pct']['AP_rot30']:.1f} [{a30[0]:.1f}, {a30[1]:.1f}] | {m['median_rot_err_deg']:.1f} | "
                f"`{m['command']}` |")

    md = [f"# Candidate shipped {policy} {args.name} (from a learning curve) vs the shipped file", "",
          f"Command: `{command}`", "", f"Commit: `{commit}`. Candidate: `{_rel(args.out)}` from "
          f"`{provenance['export']['from']}` (curve `{provenance['command']}` at `{provenance['commit']}`; "
          f"{provenance['labelled_samples']} labelled samples, round {provenance['recipe']['rounds']}, "
          f"{provenance['cpu_time_s']:.0f} training CPU s, {provenance['wall_time_s']:.0f} wall s). Old: `{_rel(old)}` "
          f"({old_prov.get('labelled_samples')} samples, `{old_prov.get('command')}`).", "",
          f"Both on `navpose test`'s {args.targets} simulator targets (seed 1234; the shipped-policy table's targets), "
          "one thread, shared 2-core machine. AP % [95 %].", "",
          "| file | samples | Table 1 mean AP_rot | AP10 | AP30 | median rot. err. deg | command |",
          "|---|---:|---|---|---|---:|---|",
          row("candidate", new_m, provenance["labelled_samples"]), row("shipped (old)", old_m,
                                                                       old_prov.get("labelled_samples")), "",
          "Candidate - old, paired bootstrap over the targets (points [95 %]): " + "; ".join(
              f"{k} {v['difference']:+.1f} [{v['ci95'][0]:+.1f}, {v['ci95'][1]:+.1f}]" for k, v in diffs.items()), ""]
    lc.atomic_text(args.results / f"learning_curve_export_{args.name}.md", "\n".join(md) + "\n")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
