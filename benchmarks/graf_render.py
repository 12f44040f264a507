"""GRAF render cost: throughput of the original-size and CPU-size fields, peak memory of a chunked 128 x 128 render.

    python benchmarks/graf_render.py [--threads 2] [--out benchmarks/results]

Writes ``graf_render.json`` and ``graf_render.md``. Peak memory is the process's peak resident set size
(``resource.getrusage(RUSAGE_SELF).ru_maxrss``) measured in a fresh child process that only loads the model and
renders, minus its resident size just before the render. Timings are wall-clock on whatever else the machine runs.
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

import torch


def _rss_mb() -> float:
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    return pages * resource.getpagesize() / 2**20


def throughput(preset: str, size: int, batch: int, repeats: int, grad: bool) -> dict[str, float]:
    from navpose_graf.generator import GrafGenerator

    gen = GrafGenerator("random", preset=preset, image_size=size)
    state = gen.prior().sample(batch, gen.latent_dim, generator=torch.Generator().manual_seed(0))
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        if grad:
            z = state.latent.clone().requires_grad_(True)
            gen.render(type(state)(state.rotation, state.translation, z)).sum().backward()
        else:
            with torch.no_grad():
                gen.render(state)
        times.append(time.perf_counter() - t)
    best = min(times)
    return {"preset": preset, "size": size, "batch": batch, "grad": grad, "seconds_per_batch": best,
            "images_per_s": batch / best, "rays_per_s": batch * size * size / best, "n_samples": gen.config.n_samples}


def peak_child(size: int, chunk: int) -> None:
    from navpose_graf.generator import GrafGenerator

    gen = GrafGenerator("random", preset="carla", image_size=size, chunk=chunk)
    state = gen.prior().sample(1, gen.latent_dim, generator=torch.Generator().manual_seed(0))
    before = _rss_mb()
    t = time.perf_counter()
    with torch.no_grad():
        img = gen.render(state)
    dt = time.perf_counter() - t
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB -> MiB on Linux
    print(json.dumps({"size": size, "chunk": chunk, "rss_before_mb": before, "peak_rss_mb": peak,
                      "render_peak_increase_mb": peak - before, "seconds": dt, "finite": bool(torch.isfinite(img).all())}))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results")
    ap.add_argument("--child", nargs=2, type=int, metavar=("SIZE", "CHUNK"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    if args.child:
        peak_child(*args.child)
        return
    rows = [
        throughput("cpu", 32, 8, 3, grad=False),
        throughput("cpu", 32, 8, 2, grad=True),
        throughput("cpu", 64, 2, 2, grad=False),
        throughput("carla", 32, 1, 2, grad=False),
    ]
    child = subprocess.run([sys.executable, __file__, "--threads", str(args.threads), "--child", "128", "1024"],
                           capture_output=True, text=True, check=True)
    peak = json.loads(child.stdout.strip().splitlines()[-1])
    result = {"machine": f"{platform.machine()} {platform.processor() or ''}".strip(), "threads": args.threads,
              "torch": torch.__version__, "throughput": rows, "peak_memory_128_chunked": peak,
              "peak_under_4gb": peak["peak_rss_mb"] < 4096}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "graf_render.json").write_text(json.dumps(result, indent=2))
    lines = ["# GRAF render cost", "", f"`python benchmarks/graf_render.py --threads {args.threads}`; torch {torch.__version__}, "
             f"{args.threads} threads, CPU shared with other jobs (expect +-25 % or worse).", "",
             "| preset | size | batch | backward | s / batch | images / s | rays / s | samples / ray |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['preset']} | {r['size']} | {r['batch']} | {'yes' if r['grad'] else 'no'} | {r['seconds_per_batch']:.3f} | "
                     f"{r['images_per_s']:.3g} | {r['rays_per_s']:.3g} | {r['n_samples']} |")
    lines += ["", f"Original size (8 x 256, 64 samples), one 128 x 128 image, chunk 1024 rays, no grad: "
              f"{peak['seconds']:.1f} s, peak RSS {peak['peak_rss_mb']:.0f} MiB (render added "
              f"{peak['render_peak_increase_mb']:.0f} MiB); under 4 GB: {result['peak_under_4gb']}.", ""]
    (args.out / "graf_render.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
