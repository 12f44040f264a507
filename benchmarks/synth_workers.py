"""Benchmark of ``navpose data synth --workers N``: end-to-end images/s at each worker count, and a check that
every worker count wrote bitwise the same dataset.

Runs alternate between the worker counts (1, 2, 1, 2, ...) so that a change of the machine's load hits each
count alike; the load average is recorded before and after every run.

Usage: python benchmarks/synth_workers.py [--workers 1,2] [--repeats 2] [--category mug] [--instances 40]
                                          [--views 50] [--size 64] [--supersample 2]
Writes benchmarks/results/synth_workers.json and .md.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import torch

from _provenance import git_commit
from navpose_core.data.synth import SynthConfig, synthesize
from navpose_core.io import atomic_write_bytes, atomic_write_json


def digest(root: Path) -> str:
    """One sha256 over every file's relative path and bytes, in path order."""
    h = hashlib.sha256()
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        h.update(str(path.relative_to(root)).encode())
        h.update(hashlib.sha256(path.read_bytes()).digest())
    return h.hexdigest()



def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--workers", default="1,2", help="comma-separated worker counts")
    p.add_argument("--repeats", type=int, default=2)
    p.add_argument("--category", default="mug")
    p.add_argument("--instances", type=int, default=40)
    p.add_argument("--views", type=int, default=50)
    p.add_argument("--size", type=int, default=64)
    p.add_argument("--supersample", type=int, default=2)
    args = p.parse_args()
    torch.set_num_threads(1)
    counts = [int(w) for w in args.workers.split(",")]
    images = args.instances * args.views
    command = (f"navpose data synth --category {args.category} --instances {args.instances} --views {args.views} "
               f"--size {args.size} --supersample {args.supersample} --purpose generator --workers N")
    runs: list[dict[str, float | int | str]] = []
    digests: dict[int, set[str]] = {w: set() for w in counts}
    tmp = Path(tempfile.mkdtemp(prefix="synth_workers_"))
    try:
        for rep in range(args.repeats):
            for w in counts:
                out = tmp / f"w{w}_r{rep}"
                cfg = SynthConfig(category=args.category, out=out, instances=args.instances, views=args.views,
                                  size=args.size, supersample=args.supersample, purpose="generator")
                load_before = os.getloadavg()[0]
                t0 = time.perf_counter()
                synthesize(cfg, progress=False, workers=w)
                seconds = time.perf_counter() - t0
                digests[w].add(digest(out))
                runs.append({"workers": w, "repeat": rep, "seconds": round(seconds, 2),
                             "images_per_s": round(images / seconds, 1), "load_before": round(load_before, 1),
                             "load_after": round(os.getloadavg()[0], 1)})
                print(json.dumps(runs[-1]), flush=True)
                shutil.rmtree(out, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    all_digests = set().union(*digests.values())
    summary = {str(w): {"images_per_s_median": round(statistics.median(float(r["images_per_s"]) for r in runs
                                                                       if r["workers"] == w), 1),
                        "seconds": [r["seconds"] for r in runs if r["workers"] == w]} for w in counts}
    base = summary[str(counts[0])]["images_per_s_median"]
    for w in counts:
        summary[str(w)]["speedup_vs_first"] = round(summary[str(w)]["images_per_s_median"] / base, 2)
    result = {
        "command": command, "benchmark": "python benchmarks/synth_workers.py " + " ".join(
            f"--{k} {v}" for k, v in vars(args).items()),
        "commit": git_commit(), "images_per_run": images, "runs": runs, "summary": summary,
        "bitwise_identical_across_worker_counts": len(all_digests) == 1, "dataset_sha256": sorted(all_digests),
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "torch_threads_per_process": 1,
                    "note": "2 CPU cores shared with ~6 other jobs (see load averages): absolute figures and "
                            "the speed-up are lower bounds of an idle machine's"},
    }
    out_dir = Path(__file__).resolve().parent / "results"
    atomic_write_json(out_dir / "synth_workers.json", result)
    md = ["# Synthesis over worker processes", "",
          f"`{result['benchmark']}` on commit `{result['commit']}`; each run: `{command}` "
          f"({images} images, PNG writing and the spawn of the workers included).", "",
          "| workers | median images/s | speed-up | runs (s) |", "|---|---|---|---|"]
    for w in counts:
        s = summary[str(w)]
        md.append(f"| {w} | {s['images_per_s_median']} | {s['speedup_vs_first']} | "
                  f"{', '.join(str(x) for x in s['seconds'])} |")
    md += ["", f"Bitwise the same dataset at every worker count: **{result['bitwise_identical_across_worker_counts']}** "
               f"(sha256 over all files `{sorted(all_digests)[0][:16]}...`).", "",
           "Load average (1 min) before/after each run: " + "; ".join(
               f"w{r['workers']}: {r['load_before']}/{r['load_after']}" for r in runs) + ".", "",
           f"Machine: {os.cpu_count()} CPUs, shared with other jobs during the runs (~6 helpers on 2 cores), "
           "one torch thread per process. The speed-up on an idle machine with more cores is not measured here."]
    atomic_write_bytes(out_dir / "synth_workers.md", ("\n".join(md) + "\n").encode())
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
