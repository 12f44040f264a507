"""Benchmark: DAgger inference with and without the per-episode target-feature cache.

Navigates ``--images`` simulator targets of a shipped voxel generator one at a time (batch 1, as the efficiency
experiment), T = 10 steps, alternating cache on / off over ``--repeats`` rounds so both see the same machine load.
The network is untrained (timing only: the actions do not change what is computed). Writes
``benchmarks/results/target_feature_cache.{json,md}``.

    python benchmarks/target_feature_cache.py --images 20 --repeats 3 --threads 1
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import torch


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", default="mug")
    p.add_argument("--images", type=int, default=20)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    from navpose_core.policies.imitation import DAggerPolicy
    from navpose_voxel.generator import VoxelGenerator

    generator = VoxelGenerator(args.checkpoint)
    policy = DAggerPolicy(generator, steps=10).eval()
    goals = generator.prior().sample(args.images, generator.latent_dim, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        targets = generator.render(goals)
    cached_begin = policy.begin_episode

    def seconds_per_image(cache: bool) -> float:
        policy.begin_episode = cached_begin if cache else (lambda target: None)  # type: ignore[method-assign]
        t0 = time.perf_counter()
        with torch.no_grad():
            for i in range(args.images):
                policy.navigate(targets[i:i + 1])
        return (time.perf_counter() - t0) / args.images

    seconds_per_image(True)  # warm-up
    runs: dict[str, list[float]] = {"cache on": [], "cache off": []}
    for _ in range(args.repeats):
        runs["cache on"].append(seconds_per_image(True))
        runs["cache off"].append(seconds_per_image(False))
    med = {k: statistics.median(v) for k, v in runs.items()}
    # where a step's time goes (batch 1): one rendering vs one network pass with and without cached target features
    split: dict[str, float] = {}
    with torch.no_grad():
        one, state = targets[:1], goals.index(slice(0, 1))
        features = policy.network.encode_target(one)
        for name, fn in (("render", lambda: generator.render(state)), ("network", lambda: policy.network(one, one)),
                         ("network, cached target", lambda: policy.network(one, one, features))):
            fn()
            t0 = time.perf_counter()
            for _ in range(50):
                fn()
            split[name] = (time.perf_counter() - t0) / 50
    command = (f"python benchmarks/target_feature_cache.py --checkpoint {args.checkpoint} --images {args.images} "
               f"--repeats {args.repeats} --threads {args.threads}")
    result = {"command": command, "runs_s_per_image": runs, "median_s_per_image": med,
              "speedup": med["cache off"] / med["cache on"], "step_split_s": split, "load_average": os.getloadavg(),
              "machine": {"platform": platform.platform(), "torch": torch.__version__, "threads": args.threads}}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "target_feature_cache.json").write_text(json.dumps(result, indent=2) + "\n")
    md = ["# DAgger inference: per-episode target-feature cache", "", f"Command: `{command}`", "",
          f"Voxel {args.checkpoint}, batch 1, T = 10, {args.images} targets, median of {args.repeats} alternating rounds; "
          f"load average after: {os.getloadavg()[0]:.1f}.", "",
          "| | s / image (median) | rounds |", "|---|---:|---|"]
    md += [f"| {k} | {med[k]:.4f} | {', '.join(f'{x:.4f}' for x in v)} |" for k, v in runs.items()]
    md += ["", f"Speed-up: x{result['speedup']:.2f}. One step at batch 1: rendering {split['render'] * 1e3:.2f} ms, "
           f"network {split['network'] * 1e3:.2f} ms, network with the cached target "
           f"{split['network, cached target'] * 1e3:.2f} ms; a whole step (simulator included) "
           f"{med['cache off'] / 10 * 1e3:.2f} ms: the saving is a few percent at most, the voxel rendering "
           "dominates a step on this CPU."]
    (args.out / "target_feature_cache.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
