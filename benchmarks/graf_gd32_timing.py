"""GD-32 (32 starts x 50 GD steps, voting) through the shipped GRAF car on the first held-out car renders: its
measured s/image and rotation errors (the Table 1 car row did not run GD-32 for CPU time; this gives its cost).

    python benchmarks/graf_gd32_timing.py --targets 1

Uses the held-out navigation set of ``experiments/table1.py`` (``runs/experiments/data/car_nav_32px_seed1000_6x2``,
synthesised there); writes ``benchmarks/results/graf_gd32_timing.{json,md}``.

Convention: rotation errors in degrees; times are wall seconds per target on one torch thread.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from experiments import common  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--targets", type=int, default=1)
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    args = argparse.Namespace(generator="graf", checkpoint=None, cache="runs/experiments", threads=a.threads, seed=0)
    torch.set_num_threads(a.threads)
    gen = common.load_generator(args)
    images, states, info = common.heldout_dataset(args, gen, 6, 2)
    gd32 = common.gd_policy(gen, starts=32, steps=50, full_azimuth=True)
    r = common.navigate_batches(gd32, images[: a.targets], states[: a.targets], None, 1)
    out = {"command": f"python benchmarks/graf_gd32_timing.py --targets {a.targets} --threads {a.threads}",
           "commit": common.git_commit(), "heldout": info, "targets": r["n"],
           "seconds_per_image": r["seconds_per_image"], "rot_err_deg": r["rot"].tolist(),
           "machine": "shared 2-core CPU (other jobs running), " + f"{a.threads} torch thread(s)"}
    res = ROOT / "benchmarks" / "results"
    (res / "graf_gd32_timing.json").write_text(json.dumps(out, indent=1, default=str) + "\n")
    (res / "graf_gd32_timing.md").write_text(
        f"# GD-32 through the GRAF car: measured cost\n\nCommand: `{out['command']}`; commit `{out['commit']}`; "
        f"{out['machine']}.\n\nGD-32 (32 starts x 50 steps) on the first {r['n']} held-out car render(s) of the "
        f"Table 1 car set: {r['seconds_per_image']:.1f} s per target; rotation errors "
        f"{', '.join(f'{e:.1f}' for e in r['rot'].tolist())} deg. Too few targets for an AP: timing only.\n")
    print(out)


if __name__ == "__main__":
    main()
