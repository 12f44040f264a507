"""The voxel fast path of another commit against this checkout's, in one process (issue 21).

Loads ``plugins/generator_voxel/src/navpose_voxel/fast_render.py`` as it was at ``--base`` (``git show``) next to
the current module and times, interleaved, the reference forward (``VoxelGeneratorNet.forward``), the base
commit's fast path and the current one: ms per image of render (no grad) and render + backward (gradients to z
and the angles), the network's own inputs (z, angles; no state mapping, no 2D warp: the part that changed).
Every figure is a median over calls of process CPU time (``time.process_time``); rounds interleave the three
variants because the machine is shared. Also reports the largest difference of each path's image and gradients
from the reference's.

    python benchmarks/render_speed_ab.py --base b773d4a --batches 1 64 --reps 12 --out benchmarks/results/render_speed_ab
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import torch

from _provenance import ROOT, git_commit
from navpose_voxel import fast_render
from navpose_voxel.generator import VoxelGenerator
from navpose_voxel.mapping import state_to_original

MODULE = "plugins/generator_voxel/src/navpose_voxel/fast_render.py"


def load_base(commit: str):  # type: ignore[no-untyped-def]
    """The base commit's fast_render module, imported under another name."""
    text = subprocess.run(["git", "show", f"{commit}:{MODULE}"], cwd=ROOT, capture_output=True, text=True,
                          check=True).stdout
    path = Path(tempfile.mkdtemp()) / "fast_render_base.py"
    path.write_text(text)
    spec = importlib.util.spec_from_file_location("fast_render_base", path)
    module = importlib.util.module_from_spec(spec)  # type: ignore[arg-type]
    sys.modules["fast_render_base"] = module
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    return module


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--base", required=True, help="commit whose fast_render.py is the 'base' fast path")
    p.add_argument("--checkpoint", default="mug")
    p.add_argument("--batches", type=int, nargs="+", default=[1, 64])
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--reps", type=int, default=12, help="interleaved rounds; each runs every variant 8x (batch 1) or 2x")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="benchmarks/results/render_speed_ab")
    args = p.parse_args(argv)
    commit = git_commit()
    base_commit = subprocess.run(["git", "log", "-1", "--format=%H", args.base], cwd=ROOT, capture_output=True, text=True,
                                 check=True).stdout.strip()
    torch.set_num_threads(args.threads)
    gen = VoxelGenerator(args.checkpoint)  # sets fast_render.keep_freed_memory for the whole process
    net = gen.net_g
    mods = {"base": load_base(base_commit), "current": fast_render}
    weights = {k: m.fast_weights(net) for k, m in mods.items()}
    rows = []
    load = [os.getloadavg()]
    for batch in args.batches:
        st = gen.prior().sample(batch, gen.latent_dim, generator=torch.Generator().manual_seed(args.seed))
        inputs = state_to_original(st)
        z0, a0 = inputs.latent, inputs.angle_deg
        grad_weight = torch.linspace(-1.0, 1.0, batch * 3 * gen.image_size ** 2).view(batch, 3, gen.image_size, -1)

        def run(key: str) -> Callable[[], object]:
            def forward(z: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
                if key == "reference":
                    return net(z, a)
                m, w = mods[key], weights[key]
                s = m.styles(w, z)
                return m.fast_decode(net, w, m.fast_volume(net, w, z, s), z, a, s)

            def render() -> object:
                with torch.no_grad():
                    return forward(z0, a0)

            def backward() -> object:
                z, a = z0.clone().requires_grad_(True), a0.clone().requires_grad_(True)
                out = forward(z, a)
                (out * grad_weight).sum().backward()
                return out.detach(), z.grad, a.grad
            return render, backward  # type: ignore[return-value]

        fns: dict[str, Callable[[], object]] = {}
        results = {}
        for key in ("reference", "base", "current"):
            render, backward = run(key)  # type: ignore[misc]
            fns[f"render/{key}"], fns[f"render+backward/{key}"] = render, backward
            results[key] = backward()
        diffs = {key: [float((a - b).abs().max()) for a, b in zip(results[key], results["reference"])]
                 for key in ("base", "current")}
        inner = 8 if batch == 1 else 2
        for f in fns.values():
            f()
        cpu: dict[str, list[float]] = {k: [] for k in fns}
        for _ in range(args.reps):
            for k, f in fns.items():
                for _ in range(inner):
                    c = time.process_time()
                    f()
                    cpu[k].append(time.process_time() - c)
        load.append(os.getloadavg())
        for mode in ("render", "render+backward"):
            ms = {v: 1e3 * statistics.median(cpu[f"{mode}/{v}"]) / batch for v in ("reference", "base", "current")}
            row = {"batch": batch, "mode": mode, "calls": args.reps * inner, **{f"{v}_ms_per_image_cpu": x for v, x in ms.items()},
                   "max_abs_diff_base": diffs["base"], "max_abs_diff_current": diffs["current"]}
            rows.append(row)
            print(row, flush=True)
    out = {"command": "python " + " ".join([sys.argv[0], *(argv if argv is not None else sys.argv[1:])]),
           "commit": commit, "base_commit": base_commit, "torch": torch.__version__, "threads": args.threads,
           "load_average_1_5_15": load, "rows": rows}
    path = Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.with_suffix(".json").write_text(json.dumps(out, indent=2))
    lines = ["# Voxel fast path: base commit vs this one, same process (issue 21)", "",
             f"Command: `{out['command']}`  ", f"Commit: `{commit}`; base fast path: `{base_commit}`; torch {torch.__version__}, "
             f"{args.threads} thread(s), shared CPU machine (load averages 1/5/15 min during the run: "
             + ", ".join("/".join(f"{x:.1f}" for x in la) for la in load) + ").  ",
             "Network inputs (z, angles) straight to the fast path (no state mapping, no 2D warp); ms per image, median "
             "process CPU time over interleaved calls; max |difference| from the reference forward: image, dz, dangle.", "",
             "| batch | mode | reference | base fast path | current | base / current | reference / current | "
             "max diff base (img, dz, da) | max diff current |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        ref, base, cur = r["reference_ms_per_image_cpu"], r["base_ms_per_image_cpu"], r["current_ms_per_image_cpu"]
        fmt = lambda d: ", ".join(f"{x:.1e}" for x in d)  # noqa: E731
        lines.append(f"| {r['batch']} | {r['mode']} | {ref:.3f} | {base:.3f} | {cur:.3f} | {base / cur:.2f}x | {ref / cur:.2f}x | "
                     f"{fmt(r['max_abs_diff_base'])} | {fmt(r['max_abs_diff_current'])} |")
    path.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print(f"wrote {path.with_suffix('.json')} and {path.with_suffix('.md')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
