"""Benchmark of synthetic data: renderer images/s at 64 and 128 px, and the time to synthesize a
default generator-training set of one category.

Usage: python benchmarks/synth_render.py [--category mug] [--instances 200] [--views 50] [--threads 1]
Writes benchmarks/results/synth_render.json and .md.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from navpose_core.data.synth_camera import Intrinsics
from navpose_core.data.categories import CATEGORIES
from navpose_core.io import atomic_write_bytes, atomic_write_json
from navpose_core.data.render import PyBulletRenderer
from navpose_core.data.shapes import make_instance
from navpose_core.data.synth import SynthConfig, synthesize


def renderer_rate(size: int, supersample: int, n: int = 200) -> float:
    rng = np.random.default_rng(0)
    total, count = 0.0, 0
    with PyBulletRenderer(Intrinsics.chen(size), 1.25, supersample) as r:
        for cat in CATEGORIES:
            r.load(make_instance(cat, 0))
            r.render_centred(0.0, 0.5)  # warm-up
            t0 = time.perf_counter()
            for _ in range(n // len(CATEGORIES)):
                r.render_centred(rng.uniform(-3, 3), rng.uniform(0, 1.5))
            total += time.perf_counter() - t0
            count += n // len(CATEGORIES)
    return count / total


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--category", default="mug")
    p.add_argument("--instances", type=int, default=200)
    p.add_argument("--views", type=int, default=50)
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    rates = {f"{s}px_supersample{ss}": round(renderer_rate(s, ss), 1) for s in (64, 128) for ss in (1, 2)}
    tmp = Path(tempfile.mkdtemp(prefix="synth_bench_"))
    try:
        cfg = SynthConfig(category=args.category, out=tmp / "ds", instances=args.instances, views=args.views, size=64,
                          purpose="generator")
        t0 = time.perf_counter()
        synthesize(cfg, progress=True)
        elapsed = time.perf_counter() - t0
        disk = sum(f.stat().st_size for f in (tmp / "ds").rglob("*") if f.is_file())
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    result = {
        "renderer": "pybullet ER_TINY_RENDERER, p.DIRECT", "renderer_images_per_s": rates,
        "synth": {"command": f"navpose data synth --category {args.category} --instances {args.instances} --views {args.views} "
                             "--size 64 --purpose generator (supersample 2)",
                  "images": args.instances * args.views, "seconds": round(elapsed, 1),
                  "images_per_s": round(args.instances * args.views / elapsed, 1), "disk_mb": round(disk / 2**20, 1)},
        "machine": {"cpus": os.cpu_count(), "torch_threads": args.threads, "python": platform.python_version(),
                    "note": "2 shared cores, other jobs running: ratios matter more than absolute figures"},
    }
    out = Path(__file__).resolve().parent / "results"
    atomic_write_json(out / "synth_render.json", result)
    md = ["# Synthetic data benchmark", "", "`python benchmarks/synth_render.py` (renderer: pybullet TinyRenderer, DIRECT)", "",
          "| image size | supersample | images/s (render only) |", "|---|---|---|"]
    for s in (64, 128):
        for ss in (1, 2):
            md.append(f"| {s} | {ss} | {rates[f'{s}px_supersample{ss}']} |")
    sy = result["synth"]
    md += ["", f"Default training set: `{sy['command']}`: {sy['images']} images in {sy['seconds']} s "
               f"({sy['images_per_s']} img/s end to end, PNG writing included), {sy['disk_mb']} MB on disk.", "",
           f"Machine: {os.cpu_count()} CPUs (shared), torch threads {args.threads}, Python {platform.python_version()}."]
    atomic_write_bytes(out / "synth_render.md", ("\n".join(md) + "\n").encode())
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
