"""Render speed of the voxel generator (issue 21): reference forward vs the fast path, in the same run.

Measures ms per image of ``render`` (no grad) and ``render + backward`` (gradients to rotation,
translation and z, as GD needs them) at each batch size and thread count, the "before" generator
(``VoxelGenerator(fast_render=False)``, the reference ``VoxelGeneratorNet.forward``) and the "after"
one (the default fast path; its volume cache is cleared before every call, as if z changed, its
weight-derived tensors are kept as in any render loop; ``after_same_z`` renders a fixed z, the cache's
case). Rounds interleave before/after because the machine is shared; within a round each variant runs
several times in a row (a warm path, as in GD's loop); every figure is a median over calls of wall-clock
time AND of process CPU time (``time.process_time``: less sensitive to other processes taking the core;
with 2 threads it sums both threads). It also times the forward's stages (3D decoder, rotation
resampling, projection, 2D decoder, 2D warp) on both paths, prints the top operators of torch.profiler
for render+backward, the seconds per image of policies (``policy.navigate`` on the same simulator
targets, the work ``navpose test`` times) with the before and the after generator (the before policies with
kornia's SSIM in their SSIM+L1 loss, the after ones with ``losses.gaussian_ssim_map``), and profiles the
shipped GRAF car's render (ms per image and top operators; GRAF itself is not changed here).

    python benchmarks/render_speed.py --checkpoint mug --batches 1 64 --threads 1 --reps 15 \\
        --policies gd gd32 dagger dagger+gd --policy-targets 4 --graf-batches 1 64
"""

from __future__ import annotations

import argparse
import contextlib
import json
import platform
import statistics
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import torch

from _provenance import git_commit
from navpose_core.state import NavState
from navpose_voxel import fast_render
from navpose_voxel.generator import VoxelGenerator
from navpose_voxel.mapping import state_to_original
from navpose_voxel.networks import euler2mat, rotate_volume
from navpose_core.warp import similarity_warp


def timed(fn: Callable[[], object]) -> tuple[float, float]:
    w, c = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - w, time.process_time() - c


def interleaved(fns: dict[str, Callable[[], object]], reps: int, warmup: bool = True,
                inner: int = 1) -> dict[str, dict[str, float]]:
    """Median wall / CPU seconds per call of each function (one warm-up call each).

    Rounds interleave the functions (the machine is shared: load drifts); within a round each function
    runs ``inner`` times in a row and every call is one sample, so the samples measure a warm path (as in
    GD's or DAgger's loop of renders) rather than the cache misses of switching paths on every call.
    """
    for f in fns.values() if warmup else ():
        f()
    wall: dict[str, list[float]] = {k: [] for k in fns}
    cpu: dict[str, list[float]] = {k: [] for k in fns}
    for _ in range(reps):
        for k, f in fns.items():
            for _ in range(inner):
                w, c = timed(f)
                wall[k].append(w)
                cpu[k].append(c)
    return {k: {"wall_s": statistics.median(wall[k]), "cpu_s": statistics.median(cpu[k])} for k in fns}


def states(gen: VoxelGenerator, batch: int, seed: int) -> NavState:
    return gen.prior().sample(batch, gen.latent_dim, generator=torch.Generator().manual_seed(seed))


def render_fns(before: VoxelGenerator, after: VoxelGenerator, st: NavState,
               compiled: VoxelGenerator | None = None) -> dict[str, Callable[[], object]]:
    weight = torch.linspace(-1.0, 1.0, st.rotation.shape[0] * 3 * before.image_size ** 2)
    weight = weight.view(-1, 3, before.image_size, before.image_size)

    def fwd(gen: VoxelGenerator, clear: bool) -> Callable[[], object]:
        def f() -> object:
            if clear:
                gen.clear_volume_cache()
            with torch.no_grad():
                return gen.render(st)
        return f

    def fb(gen: VoxelGenerator) -> Callable[[], object]:
        def f() -> object:
            s = NavState(st.rotation.clone().requires_grad_(True), st.translation.clone().requires_grad_(True),
                         st.latent.clone().requires_grad_(True))
            (gen.render(s) * weight).sum().backward()
            return s.latent.grad
        return f

    fns = {"render/before": fwd(before, False), "render/after": fwd(after, True),
           "render/after_same_z": fwd(after, False),
           "render+backward/before": fb(before), "render+backward/after": fb(after)}
    if compiled is not None:  # navpose_voxel.compiled: renders from z every call (no volume cache)
        fns["render/after_compiled"] = fwd(compiled, True)
        fns["render+backward/after_compiled"] = fb(compiled)
    return fns


def cpu_with_children() -> float:
    """CPU seconds of this process and its finished children (inductor compiles in worker processes)."""
    import resource

    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def compile_times(fns: dict[str, Callable[[], object]]) -> dict[str, dict[str, float]]:
    """Wall and CPU seconds (this process + compile workers) of the first call of each compiled variant (its compile)."""
    out = {}
    for key, f in fns.items():
        if key.endswith("after_compiled"):
            w, c = time.perf_counter(), cpu_with_children()
            f()
            out[key] = {"wall_s": time.perf_counter() - w, "cpu_s_with_children": cpu_with_children() - c}
            print("compile", key, out[key], flush=True)
    return out


def stage_fns(gen: VoxelGenerator, st: NavState) -> dict[str, Callable[[], object]]:
    """Forward stages of both paths (no grad), each fed with the previous stage's output."""
    net = gen.net_g
    inputs = state_to_original(st)
    z, angle = inputs.latent, inputs.angle_deg
    with torch.no_grad():
        vol_ref = net.volume(z)
        rotation = euler2mat(torch.deg2rad(angle))
        rot_ref = rotate_volume(vol_ref, rotation, net.grid)
        b, c, d, hh, ww = rot_ref.shape
        proj_ref = net.proj(rot_ref.reshape(b, c * d, hh, ww))
        raw = net(z, angle)
        w = fast_render.fast_weights(net)
        s = fast_render.styles(w, z)
        vol_fast = fast_render.fast_volume(net, w, z, s)

    def ref_2d() -> object:
        h = proj_ref
        for i in range(net.n_up2d):
            h = net._style(getattr(net, f"enc_{3 + i}")(h), 3 + i, z)
        return torch.tanh(getattr(net, f"enc_{3 + net.n_up2d}")(h))

    def nograd(fn: Callable[[], object]) -> Callable[[], object]:
        def f() -> object:
            with torch.no_grad():
                return fn()
        return f

    return {
        "before/3d_decoder": nograd(lambda: net.volume(z)),
        "before/rotation": nograd(lambda: rotate_volume(vol_ref, euler2mat(torch.deg2rad(angle)), net.grid)),
        "before/projection": nograd(lambda: net.proj(rot_ref.reshape(b, c * d, hh, ww))),
        "before/2d_decoder": nograd(ref_2d),
        "after/3d_decoder": nograd(lambda: fast_render.fast_volume(net, w, z, fast_render.styles(w, z))),
        "after/rotation+projection+2d_decoder": nograd(lambda: fast_render.fast_decode(net, w, vol_fast, z, angle, s)),
        "both/2d_warp": nograd(lambda: similarity_warp(raw, inputs.inplane, inputs.translation, fill=1.0)),
    }


def profile_table(fn: Callable[[], object], reps: int, rows: int = 10) -> str:
    from torch.profiler import ProfilerActivity, profile

    fn()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(reps):
            fn()
    return prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=rows)


def graf_profile(batches: list[int], reps: int, seed: int) -> dict:
    """ms per image of the shipped GRAF car's render and render+backward (32 px), and its top operators.

    A profile only (issue 21): the GRAF code is not changed here. Gradients reach rotation, translation and z.
    """
    from navpose_graf.generator import GrafGenerator

    graf = GrafGenerator("car", image_size=32)
    out: dict = {"image_size": graf.image_size, "n_samples": graf.config.n_samples, "rows": [], "profiles": {}}
    for batch in batches:
        st = states(graf, batch, seed)  # type: ignore[arg-type]

        def fwd() -> object:
            with torch.no_grad():
                return graf.render(st)

        def fb() -> object:
            s = NavState(st.rotation.clone().requires_grad_(True), st.translation.clone().requires_grad_(True),
                         st.latent.clone().requires_grad_(True))
            graf.render(s).sum().backward()
            return s.latent.grad

        res = interleaved({"render": fwd, "render+backward": fb}, reps)
        for mode, v in res.items():
            row = {"batch": batch, "mode": mode, "reps": reps, "ms_per_image_wall": 1e3 * v["wall_s"] / batch,
                   "ms_per_image_cpu": 1e3 * v["cpu_s"] / batch}
            out["rows"].append(row)
            print("graf", row, flush=True)
        if batch == min(batches):
            out["profiles"][f"graf render+backward/batch{batch}"] = profile_table(fb, 2)
    return out


ALLOCATOR_CHILD = '''
import sys, time, torch
torch.set_num_threads(1)
from navpose_core.state import NavState
from navpose_voxel.generator import VoxelGenerator
g = VoxelGenerator(sys.argv[1], fast_render=sys.argv[4] == "fast")
batch, calls = int(sys.argv[2]), int(sys.argv[3])
st = g.prior().sample(batch, g.latent_dim, generator=torch.Generator().manual_seed(0))
weight = torch.linspace(-1.0, 1.0, batch * 3 * g.image_size ** 2).view(batch, 3, g.image_size, g.image_size)
def fwd():
    g.clear_volume_cache()
    with torch.no_grad():
        g.render(st)
def fb():
    s = NavState(st.rotation.clone().requires_grad_(True), st.translation.clone().requires_grad_(True),
                 st.latent.clone().requires_grad_(True))
    (g.render(s) * weight).sum().backward()
for f in (fwd, fb):
    times = []
    for i in range(calls + 2):
        c = time.process_time(); f(); times.append(time.process_time() - c)
    times = sorted(times[2:])
    print(1e3 * times[len(times) // 2] / batch)
'''
ALLOCATOR_VARIANTS = (("reference, glibc defaults", "reference", "0"), ("fast, glibc defaults", "fast", "0"),
                      ("fast, keep_freed_memory", "fast", "1"))


def allocator_ab(checkpoint: str, batches: list[int], rounds: int) -> list[dict]:
    """Render and render+backward in child processes, alternating: the reference forward under glibc's allocator
    defaults (the code before issue 21 as it ran), the fast path without and with ``fast_render.keep_freed_memory``
    (``NAVPOSE_KEEP_FREED_MEMORY=0`` leaves glibc's defaults): ms/img CPU, median over the children's medians."""
    import os
    import subprocess

    rows = []
    for batch in batches:
        got: dict[tuple[str, str], list[float]] = {}
        for _ in range(rounds):
            for name, path, flag in ALLOCATOR_VARIANTS:
                env = {**os.environ, "NAVPOSE_KEEP_FREED_MEMORY": flag, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
                out = subprocess.run([sys.executable, "-c", ALLOCATOR_CHILD, checkpoint, str(batch),
                                      str(16 if batch == 1 else 6), path], env=env, capture_output=True, text=True,
                                     check=True)
                for mode, value in zip(("render", "render+backward"), out.stdout.strip().splitlines()[-2:]):
                    got.setdefault((name, mode), []).append(float(value))
        for (name, mode), v in got.items():
            rows.append({"batch": batch, "mode": mode, "variant": name, "ms_per_image_cpu": statistics.median(v),
                         "children": v})
            print("allocator", rows[-1], flush=True)
    return rows


@contextlib.contextmanager
def before_loss(active: bool) -> Iterator[None]:
    """While active, SSIM+L1 computes its SSIM map with kornia's ``ssim`` (the code before issue 21's
    ``losses.gaussian_ssim_map``, the same map within float rounding), so the "before" policies time the old loss."""
    import navpose_core.losses as losses
    from kornia.metrics import ssim as kornia_ssim

    fast = losses.gaussian_ssim_map
    if active:
        losses.gaussian_ssim_map = kornia_ssim  # type: ignore[assignment]
    try:
        yield
    finally:
        losses.gaussian_ssim_map = fast


def policy_seconds(names: list[str], before: VoxelGenerator, after: VoxelGenerator, targets: int,
                   reps: int, seed: int, compiled: VoxelGenerator | None = None) -> dict[str, dict[str, float]]:
    """Seconds per image of each policy's ``navigate`` on the same simulator targets, before vs after (and with the
    compiled generator, after one untimed warm-up call that compiles its shapes: ``compiled_first_call_*``)."""
    from navpose_core.policies.gd import GDPolicy
    from navpose_core.policies.imitation import DAggerPolicy

    def build(name: str, gen: VoxelGenerator) -> torch.nn.Module:
        torch.manual_seed(seed)  # the same (untrained) DAgger network for both generators
        if name == "gd":
            return GDPolicy(gen, steps=50)
        if name == "gd32":
            return GDPolicy(gen, steps=50, starts=32)
        if name == "dagger":
            return DAggerPolicy(gen, steps=10)
        if name == "dagger+gd":
            return DAggerPolicy(gen, steps=10, refine_steps=10)
        raise SystemExit(f"unknown policy {name!r}: choose from gd, gd32, dagger, dagger+gd")

    goal = states(before, targets, seed + 1)
    with torch.no_grad():
        target = before.render(goal)
    out: dict[str, dict[str, float]] = {}
    for name in names:
        pols = {"before": build(name, before).eval(), "after": build(name, after).eval()}
        if compiled is not None:
            pols["after_compiled"] = build(name, compiled).eval()
        finals: dict[str, Tensor] = {}

        def run(key: str) -> Callable[[], object]:
            def f() -> object:
                after.clear_volume_cache()
                with torch.no_grad(), before_loss(key == "before"):
                    finals[key] = pols[key].navigate(target, goal=goal).final.as_vector()
                return finals[key]
            return f

        first: dict[str, float] = {}
        if compiled is not None:
            w, c = time.perf_counter(), cpu_with_children()
            run("after_compiled")()
            first = {"compiled_first_call_wall_s": time.perf_counter() - w,
                     "compiled_first_call_cpu_s_with_children": cpu_with_children() - c}
        res = interleaved({k: run(k) for k in pols}, reps, warmup=False)
        diff = float((finals["before"] - finals["after"]).abs().max())
        out[name] = {f"{k}_{m}_per_image": v[m] / targets for k, v in res.items() for m in ("wall_s", "cpu_s")}
        out[name]["max_abs_final_state_difference"] = diff
        if compiled is not None:
            out[name]["max_abs_final_state_difference_compiled_vs_after"] = float(
                (finals["after_compiled"] - finals["after"]).abs().max())
            out[name].update(first)
        print(f"{name}: {out[name]}", flush=True)
    return out


Tensor = torch.Tensor


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", default="mug")
    p.add_argument("--batches", type=int, nargs="+", default=[1, 64])
    p.add_argument("--threads", type=int, nargs="+", default=[1])
    p.add_argument("--reps", type=int, default=15,
                   help="interleaved rounds per figure; each round runs every variant 8x in a row at batch 1, 2x above")
    p.add_argument("--policies", nargs="*", default=["gd", "gd32", "dagger", "dagger+gd"])
    p.add_argument("--policy-targets", type=int, default=4)
    p.add_argument("--policy-reps", type=int, default=2)
    p.add_argument("--policy-threads", type=int, default=1)
    p.add_argument("--graf-batches", type=int, nargs="*", default=[1, 64],
                   help="profile the shipped GRAF car at these batch sizes (none: skip)")
    p.add_argument("--graf-reps", type=int, default=3)
    p.add_argument("--allocator-rounds", type=int, default=3,
                   help="rounds of child processes per batch (reference / fast without / with keep_freed_memory; 0: skip)")
    p.add_argument("--compiled", action=argparse.BooleanOptionalAction, default=True,
                   help="also time VoxelGenerator(compile=True) (navpose_voxel.compiled), its compile time separately")
    p.add_argument("--policy-compiled", action="store_true",
                   help="also time the policies with the compiled generator (compiles each policy's batch sizes)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="benchmarks/results/render_speed")
    args = p.parse_args(argv)

    before = VoxelGenerator(args.checkpoint, fast_render=False)
    after = VoxelGenerator(args.checkpoint)
    compiled = VoxelGenerator(args.checkpoint, compile=True) if args.compiled else None
    result: dict = {
        "command": "python " + " ".join([sys.argv[0], *(argv if argv is not None else sys.argv[1:])]),
        "commit": git_commit(), "torch": torch.__version__, "cpu": platform.processor(),
        "machine": "shared CPU machine (2 cores, several helpers running at the same time)",
        "checkpoint": args.checkpoint, "image_size": after.image_size, "render": [], "stages": [], "profiles": {},
        "compile": [],
    }
    for threads in args.threads:
        torch.set_num_threads(threads)
        for batch in args.batches:
            st = states(after, batch, args.seed)
            reps, inner = args.reps, (8 if batch == 1 else 2)
            fns = render_fns(before, after, st, compiled)
            for key, v in compile_times(fns).items():
                result["compile"].append({"threads": threads, "batch": batch, "mode": key.split("/")[0], **v})
            res = interleaved(fns, reps, inner=inner)
            for key, v in res.items():
                mode, variant = key.split("/")
                row = {"threads": threads, "batch": batch, "mode": mode, "variant": variant, "reps": reps * inner,
                       "ms_per_image_wall": 1e3 * v["wall_s"] / batch, "ms_per_image_cpu": 1e3 * v["cpu_s"] / batch}
                result["render"].append(row)
                print(row, flush=True)
            if threads == args.threads[0]:
                for key, v in interleaved(stage_fns(after, st), reps, inner=inner).items():
                    path, stage = key.split("/")
                    result["stages"].append({"threads": threads, "batch": batch, "path": path, "stage": stage,
                                             "ms_per_image_wall": 1e3 * v["wall_s"] / batch,
                                             "ms_per_image_cpu": 1e3 * v["cpu_s"] / batch})
                for variant in ("before", "after") + (("after_compiled",) if compiled is not None else ()):
                    result["profiles"][f"render+backward/{variant}/batch{batch}"] = profile_table(
                        fns[f"render+backward/{variant}"], max(2, reps // 4))
    if args.policies:
        torch.set_num_threads(args.policy_threads)
        result["policy_threads"] = args.policy_threads
        result["policy_targets"] = args.policy_targets
        result["policies"] = policy_seconds(args.policies, before, after, args.policy_targets, args.policy_reps,
                                            args.seed, compiled if args.policy_compiled else None)
    if args.allocator_rounds:
        result["allocator_rounds"] = args.allocator_rounds
        result["allocator"] = allocator_ab(args.checkpoint, args.batches, args.allocator_rounds)
    if args.graf_batches:
        torch.set_num_threads(args.threads[0])
        result["graf"] = graf_profile(args.graf_batches, args.graf_reps, args.seed)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(result, indent=2))
    out.with_suffix(".md").write_text(markdown(result))
    print(f"wrote {out.with_suffix('.json')} and {out.with_suffix('.md')}")
    return 0


def markdown(r: dict) -> str:
    lines = ["# Voxel render speed (issue 21): before vs after, same run", "",
             f"Command: `{r['command']}`  ", f"Commit: `{r['commit']}`, torch {r['torch']}, {r['machine']}.  ",
             f"Checkpoint `{r['checkpoint']}`, {r['image_size']} px. Medians over interleaved repetitions; "
             "wall = wall-clock, cpu = process CPU time (sums threads).", "",
             "| threads | batch | mode | before ms/img (wall / cpu) | after ms/img (wall / cpu) | speed-up (wall / cpu) | after, same z (wall / cpu) | compiled ms/img (wall / cpu) | compiled speed-up (wall / cpu) |",
             "|---|---|---|---|---|---|---|---|---|"]
    rows = {(x["threads"], x["batch"], x["mode"], x["variant"]): x for x in r["render"]}
    for (t, b, m, v), x in rows.items():
        if v != "before":
            continue
        a = rows[(t, b, m, "after")]
        same = rows.get((t, b, m, "after_same_z"))
        same_s = f"{same['ms_per_image_wall']:.3f} / {same['ms_per_image_cpu']:.3f}" if same else "-"
        comp = rows.get((t, b, m, "after_compiled"))
        comp_s = (f"{comp['ms_per_image_wall']:.3f} / {comp['ms_per_image_cpu']:.3f} | "
                  f"{x['ms_per_image_wall'] / comp['ms_per_image_wall']:.2f}x / "
                  f"{x['ms_per_image_cpu'] / comp['ms_per_image_cpu']:.2f}x") if comp else "- | -"
        lines.append(f"| {t} | {b} | {m} | {x['ms_per_image_wall']:.3f} / {x['ms_per_image_cpu']:.3f} | "
                     f"{a['ms_per_image_wall']:.3f} / {a['ms_per_image_cpu']:.3f} | "
                     f"{x['ms_per_image_wall'] / a['ms_per_image_wall']:.2f}x / "
                     f"{x['ms_per_image_cpu'] / a['ms_per_image_cpu']:.2f}x | {same_s} | {comp_s} |")
    if r.get("compile"):
        lines += ["", "## Compile time of `VoxelGenerator(compile=True)` (first call per batch size and grad mode; "
                  "CPU includes inductor's compile workers; inductor's on-disk cache shortens a later process's compile)",
                  "", "| threads | batch | mode | wall s | CPU s (incl. workers) |", "|---|---|---|---|---|"]
        for c in r["compile"]:
            lines.append(f"| {c['threads']} | {c['batch']} | {c['mode']} | {c['wall_s']:.1f} | {c['cpu_s_with_children']:.1f} |")
    lines += ["", "## Forward stages (no grad)", "", "| threads | batch | path | stage | ms/img wall | ms/img cpu |",
              "|---|---|---|---|---|---|"]
    for s in r["stages"]:
        lines.append(f"| {s['threads']} | {s['batch']} | {s['path']} | {s['stage']} | {s['ms_per_image_wall']:.3f} | "
                     f"{s['ms_per_image_cpu']:.3f} |")
    if r.get("policies"):
        lines += ["", f"## Policies: seconds per image of `navigate` ({r['policy_targets']} simulator targets, "
                  f"{r['policy_threads']} thread(s); DAgger's network untrained: its cost does not depend on the weights; "
                  "before = reference forward + kornia's SSIM in the SSIM+L1 loss, after = fast path + `gaussian_ssim_map`)",
                  "", "| policy | before s/img (wall / cpu) | after s/img (wall / cpu) | speed-up (wall / cpu) | max |final state difference| |",
                  "|---|---|---|---|---|"]
        for name, v in r["policies"].items():
            lines.append(f"| {name} | {v['before_wall_s_per_image']:.3f} / {v['before_cpu_s_per_image']:.3f} | "
                         f"{v['after_wall_s_per_image']:.3f} / {v['after_cpu_s_per_image']:.3f} | "
                         f"{v['before_wall_s_per_image'] / v['after_wall_s_per_image']:.2f}x / "
                         f"{v['before_cpu_s_per_image'] / v['after_cpu_s_per_image']:.2f}x | "
                         f"{v['max_abs_final_state_difference']:.2e} |")
        comp = {k: v for k, v in r["policies"].items() if "after_compiled_cpu_s_per_image" in v}
        if comp:
            lines += ["", "Compiled generator (`VoxelGenerator(compile=True)`), same run; first call = compiling its batch "
                      "sizes + one navigate (untimed in the medians):", "",
                      "| policy | compiled s/img (wall / cpu) | speed-up vs before (cpu) | vs after (cpu) | first call wall s / CPU s | max |final state difference| vs after |",
                      "|---|---|---|---|---|---|"]
            for name, v in comp.items():
                lines.append(f"| {name} | {v['after_compiled_wall_s_per_image']:.3f} / {v['after_compiled_cpu_s_per_image']:.3f} | "
                             f"{v['before_cpu_s_per_image'] / v['after_compiled_cpu_s_per_image']:.2f}x | "
                             f"{v['after_cpu_s_per_image'] / v['after_compiled_cpu_s_per_image']:.2f}x | "
                             f"{v['compiled_first_call_wall_s']:.1f} / {v['compiled_first_call_cpu_s_with_children']:.1f} | "
                             f"{v['max_abs_final_state_difference_compiled_vs_after']:.2e} |")
    if r.get("allocator"):
        lines += ["", "## Child processes: the allocator setting (`fast_render.keep_freed_memory`, process-wide)", "",
                  "The same-process tables above run both paths under it (it is set when the fast generator is built), "
                  "so their ratio leaves it out. Here each variant runs in its own child process, alternating "
                  f"({r.get('allocator_rounds', '?')} rounds): the reference forward under glibc's defaults is the code "
                  "before issue 21 as it ran; ms/img CPU, median of the children's medians.", "",
                  "| batch | mode | reference, glibc defaults | fast, glibc defaults | fast, keep_freed_memory | "
                  "as shipped: before / after | allocator alone |", "|---|---|---|---|---|---|---|"]
        by = {(x["batch"], x["mode"], x["variant"]): x["ms_per_image_cpu"] for x in r["allocator"]}
        for b, m in dict.fromkeys((x["batch"], x["mode"]) for x in r["allocator"]):
            ref, fd, fk = (by[(b, m, v[0])] for v in ALLOCATOR_VARIANTS)
            lines.append(f"| {b} | {m} | {ref:.3f} | {fd:.3f} | {fk:.3f} | {ref / fk:.2f}x | {fd / fk:.2f}x |")
    if r.get("graf"):
        g = r["graf"]
        lines += ["", f"## GRAF car (shipped `car`, {g['image_size']} px, {g['n_samples']} samples per ray): profile only, "
                  "GRAF code unchanged", "", "| batch | mode | ms/img wall | ms/img cpu |", "|---|---|---|---|"]
        for x in g["rows"]:
            lines.append(f"| {x['batch']} | {x['mode']} | {x['ms_per_image_wall']:.1f} | {x['ms_per_image_cpu']:.1f} |")
        for key, table in g["profiles"].items():
            lines += ["", f"### {key} (top operators by self CPU time)", "", "```", table.strip(), "```"]
    lines += ["", "## torch.profiler, render+backward (top operators by self CPU time)", ""]
    for key, table in r["profiles"].items():
        lines += [f"### {key}", "", "```", table.strip(), "```", ""]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
