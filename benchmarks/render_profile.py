"""torch.profiler of the voxel render (issue 21): operator calls and self CPU per render, reference vs fast vs compiled.

For each batch size and mode (render without grad; render + backward to rotation, translation and z), each path
(``before``: the reference forward; ``after``: the eager fast path; ``compiled``: ``VoxelGenerator(compile=True)``)
is profiled over ``--reps`` calls after warm-up: profiler events per call (every operator call, nested ones and
autograd nodes included), the number of distinct operators, process CPU ms per call while profiling and without the
profiler, and the top operators by self CPU time. The profiler times with the wall clock: on a loaded machine its
self times include waiting for the core; the counts are exact.

    python benchmarks/render_profile.py --batches 1 64 --reps 10 --out benchmarks/results/render_profile
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch

from _provenance import git_commit
from navpose_core.state import NavState
from navpose_voxel.generator import VoxelGenerator


def calls(gen: VoxelGenerator, st: NavState) -> dict:
    weight = torch.linspace(-1.0, 1.0, st.rotation.shape[0] * 3 * gen.image_size ** 2)
    weight = weight.view(-1, 3, gen.image_size, gen.image_size)

    def render() -> object:
        gen.clear_volume_cache()
        with torch.no_grad():
            return gen.render(st)

    def render_backward() -> object:
        s = NavState(st.rotation.clone().requires_grad_(True), st.translation.clone().requires_grad_(True),
                     st.latent.clone().requires_grad_(True))
        (gen.render(s) * weight).sum().backward()
        return s.latent.grad

    return {"render": render, "render+backward": render_backward}


def cpu_ms(fn, reps: int) -> float:  # type: ignore[no-untyped-def]
    out = []
    for _ in range(reps):
        c = time.process_time()
        fn()
        out.append(time.process_time() - c)
    return 1e3 * statistics.median(out)


def main(argv: list[str] | None = None) -> int:
    from torch.profiler import ProfilerActivity, profile

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", default="mug")
    p.add_argument("--batches", type=int, nargs="+", default=[1, 64])
    p.add_argument("--reps", type=int, default=10, help="profiled calls at batch 1 (a quarter, at least 2, above)")
    p.add_argument("--rows", type=int, default=15)
    p.add_argument("--compiled", action=argparse.BooleanOptionalAction, default=True)
    p.add_argument("--out", default="benchmarks/results/render_profile")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    gens = {"before": VoxelGenerator(args.checkpoint, fast_render=False), "after": VoxelGenerator(args.checkpoint)}
    if args.compiled:
        gens["compiled"] = VoxelGenerator(args.checkpoint, compile=True)
    result: dict = {"command": "python " + " ".join([sys.argv[0], *(argv if argv is not None else sys.argv[1:])]),
                    "commit": git_commit(), "torch": torch.__version__, "threads": 1, "rows": []}
    for batch in args.batches:
        st = gens["after"].prior().sample(batch, gens["after"].latent_dim, generator=torch.Generator().manual_seed(0))
        reps = args.reps if batch == 1 else max(2, args.reps // 4)
        for path, gen in gens.items():
            for mode, fn in calls(gen, st).items():
                for _ in range(3):
                    fn()  # warm-up (the compiled path compiles here)
                plain = cpu_ms(fn, reps)
                c = time.process_time()
                with profile(activities=[ProfilerActivity.CPU]) as prof:
                    for _ in range(reps):
                        fn()
                profiled = 1e3 * (time.process_time() - c) / reps
                ka = prof.key_averages()
                row = {"batch": batch, "path": path, "mode": mode, "reps": reps,
                       "events_per_call": sum(e.count for e in ka) / reps, "distinct_operators": len(ka),
                       "cpu_ms_per_call": plain, "cpu_ms_per_call_profiled": profiled,
                       "table": ka.table(sort_by="self_cpu_time_total", row_limit=args.rows)}
                result["rows"].append(row)
                print({k: v for k, v in row.items() if k != "table"}, flush=True)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(result, indent=2))
    lines = ["# Voxel render profile (issue 21): operator calls and self CPU per render", "",
             f"Command: `{result['command']}`  ", f"Commit: `{result['commit']}`, torch {result['torch']}, 1 thread, "
             "shared 2-core machine. before = reference forward, after = eager fast path, compiled = "
             "`VoxelGenerator(compile=True)`. Events = profiler events per call (every operator call, nested ones and "
             "autograd nodes included). CPU ms = process CPU time per call, median without the profiler / mean with it.", "",
             "| batch | mode | path | events per call | distinct operators | CPU ms per call | CPU ms per call (profiled) |",
             "|---|---|---|---|---|---|---|"]
    for r in result["rows"]:
        lines.append(f"| {r['batch']} | {r['mode']} | {r['path']} | {r['events_per_call']:.0f} | {r['distinct_operators']} | "
                     f"{r['cpu_ms_per_call']:.3f} | {r['cpu_ms_per_call_profiled']:.3f} |")
    lines += ["", "Self CPU in the tables below is the profiler's (wall clock while the operator runs); totals are over "
              "all profiled calls.", ""]
    for r in result["rows"]:
        lines += [f"### {r['mode']} / {r['path']} / batch {r['batch']} ({r['reps']} calls)", "", "```", r["table"].strip(),
                  "```", ""]
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out.with_suffix('.md')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
