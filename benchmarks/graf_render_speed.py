"""GRAF render speed before -> after in one run: the shipped car's render and render+backward, CPU time.

    OMP_NUM_THREADS=1 python benchmarks/graf_render_speed.py --baseline 7fd8538 [--threads 1] [--rounds 2]
        [--reps 5] [--configs 32x1 64x1 32x64] [--out benchmarks/results]

The baseline is the plugin's source (``plugins/generator_graf/src/navpose_graf``) at the ``--baseline`` commit,
extracted with ``git archive`` and put first on ``PYTHONPATH`` of a child process; the current code runs in another
child. The two children alternate ``--rounds`` times (baseline, current, baseline, ...) so a change in the machine's
load hits both. Each child renders the same seeded states of the shipped car for every ``SIZExBATCH`` config:
``render`` (no grad) and ``render+backward`` (gradients to rotation, translation and z, the GD / hybrid case),
``--reps`` times after one warm-up; the figure is the median over all rounds of per-process CPU time
(``time.process_time``; wall time recorded too) per image. The first round's images and gradients are compared
between baseline and current (max |difference|; images must agree within 1e-5).

Writes ``graf_render_speed.json`` and ``graf_render_speed.md``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SRC = "plugins/generator_graf/src/navpose_graf"


def child(configs: list[str], reps: int, threads: int, dump: Path) -> None:
    import torch

    torch.set_num_threads(threads)
    import navpose_graf
    from navpose_core.state import NavState
    from navpose_graf.generator import GrafGenerator

    out: dict = {"module": navpose_graf.__file__, "rows": []}
    tensors: dict[str, torch.Tensor] = {}
    for cfg in configs:
        size, batch = (int(v) for v in cfg.split("x"))
        gen = GrafGenerator("car", image_size=size)
        st = gen.prior().sample(batch, gen.latent_dim, generator=torch.Generator().manual_seed(size * 1000 + batch))
        weight = torch.linspace(-1.0, 1.0, batch * 3 * size * size).view(batch, 3, size, size)

        def fwd() -> torch.Tensor:
            with torch.no_grad():
                return gen.render(st)

        def fwd_bwd() -> tuple[torch.Tensor, ...]:
            r = st.rotation.clone().requires_grad_(True)
            t = st.translation.clone().requires_grad_(True)
            z = st.latent.clone().requires_grad_(True)
            (gen.render(NavState(r, t, z)) * weight).sum().backward()
            return r.grad, t.grad, z.grad  # type: ignore[return-value]

        for name, fn in (("render", fwd), ("render+backward", fwd_bwd)):
            res = fn()  # warm-up; its outputs are the ones compared
            if name == "render":
                tensors[f"{cfg}/image"] = res  # type: ignore[assignment]
            else:
                for key, g in zip(("grad_rotation", "grad_translation", "grad_z"), res):
                    tensors[f"{cfg}/{key}"] = g
            cpu, wall = [], []
            for _ in range(reps):
                c0, w0 = time.process_time(), time.perf_counter()
                fn()
                cpu.append(time.process_time() - c0)
                wall.append(time.perf_counter() - w0)
            out["rows"].append({"config": cfg, "size": size, "batch": batch, "op": name,
                                "cpu_s": cpu, "wall_s": wall, "n_samples": gen.config.n_samples})
    torch.save(tensors, dump)
    print(json.dumps(out))


def profile_child(threads: int, reps: int) -> None:
    """Top operators (self CPU) of the car's render+backward, 32 px, batch 1, printed as JSON rows."""
    import torch
    from torch.profiler import ProfilerActivity, profile

    torch.set_num_threads(threads)
    import navpose_graf
    from navpose_core.state import NavState
    from navpose_graf.generator import GrafGenerator

    gen = GrafGenerator("car", image_size=32)
    st = gen.prior().sample(1, gen.latent_dim, generator=torch.Generator().manual_seed(0))

    def fwd_bwd() -> None:
        r = st.rotation.clone().requires_grad_(True)
        z = st.latent.clone().requires_grad_(True)
        gen.render(NavState(r, st.translation, z)).sum().backward()

    fwd_bwd()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(reps):
            fwd_bwd()
    events = sorted(prof.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)
    total = sum(e.self_cpu_time_total for e in events)
    rows = [{"op": e.key, "self_cpu_ms_per_image": e.self_cpu_time_total / 1000 / reps,
             "share": e.self_cpu_time_total / total, "calls_per_image": e.count / reps} for e in events[:10]]
    print(json.dumps({"module": navpose_graf.__file__, "total_self_cpu_ms_per_image": total / 1000 / reps, "rows": rows}))


def run_child(src: Path | None, configs: list[str], reps: int, threads: int, dump: Path,
              profile_only: bool = False) -> dict:
    env = dict(os.environ, OMP_NUM_THREADS=str(threads))
    if src is not None:
        env["PYTHONPATH"] = str(src) + os.pathsep + env.get("PYTHONPATH", "")
    cmd = [sys.executable, __file__, "--child", "--threads", str(threads), "--reps", str(reps),
           "--configs", *configs, "--dump", str(dump)]
    if profile_only:
        cmd = [sys.executable, __file__, "--child", "--profile", "--threads", str(threads), "--reps", str(reps)]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--baseline", default="7fd8538", help="commit of the 'before' code")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--configs", nargs="+", default=["32x1", "64x1", "32x64"], help="SIZExBATCH")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--dump", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--profile", action="store_true",
                    help="only the top operators of render+backward (32 px, batch 1), before and after: "
                         "graf_render_speed_profile.md")
    args = ap.parse_args()
    if args.child:
        if args.profile:
            profile_child(args.threads, args.reps)
        else:
            child(args.configs, args.reps, args.threads, args.dump)
        return
    import torch
    from _provenance import git_commit  # here, not at the top: the child processes import the baseline's code

    commit = git_commit()  # the run's own commit: the benchmarks' shared lookup
    dirty = bool(git("status", "--porcelain", "--", "plugins/generator_graf", "benchmarks/graf_render_speed.py"))
    base_commit = git("log", "-1", "--format=%H", args.baseline)  # the baseline ref resolved to its commit
    cmd = ("OMP_NUM_THREADS=1 python benchmarks/graf_render_speed.py --baseline " + args.baseline +
           f" --threads {args.threads} --rounds {args.rounds} --reps {args.reps} --configs {' '.join(args.configs)}")
    with tempfile.TemporaryDirectory() as tmp:
        tmpdir = Path(tmp)
        archive = subprocess.run(["git", "archive", base_commit, SRC], cwd=ROOT, capture_output=True, check=True).stdout
        subprocess.run(["tar", "-x", "-C", str(tmpdir)], input=archive, check=True)
        base_src = tmpdir / Path(SRC).parent
        if args.profile:
            write_profile(args, commit, dirty, base_commit,
                          {label: run_child(src, [], args.reps, args.threads, tmpdir / "p.pt", profile_only=True)
                           for label, src in (("before", base_src), ("after", None))})
            return
        runs: dict[str, list[dict]] = {"before": [], "after": []}
        for rnd in range(args.rounds):
            for label, src in (("before", base_src), ("after", None)):
                res = run_child(src, args.configs, args.reps, args.threads, tmpdir / f"{label}{rnd}.pt")
                runs[label].append(res)
                print(label, rnd, res["module"], flush=True)
        assert str(base_src) in runs["before"][0]["module"], "the baseline child did not import the baseline code"
        before = torch.load(tmpdir / "before0.pt", weights_only=True)
        after = torch.load(tmpdir / "after0.pt", weights_only=True)
    diffs = {k: {"max_abs_diff": float((before[k] - after[k]).abs().max()),
                 "max_abs": float(before[k].abs().max())} for k in before}
    rows = []
    for i, r0 in enumerate(runs["before"][0]["rows"]):
        row = {"config": r0["config"], "size": r0["size"], "batch": r0["batch"], "op": r0["op"], "n_samples": r0["n_samples"]}
        for label in ("before", "after"):
            cpu = [v for run in runs[label] for v in run["rows"][i]["cpu_s"]]
            wall = [v for run in runs[label] for v in run["rows"][i]["wall_s"]]
            row[f"{label}_cpu_ms_per_image"] = 1000 * statistics.median(cpu) / r0["batch"]
            row[f"{label}_wall_ms_per_image"] = 1000 * statistics.median(wall) / r0["batch"]
        row["speedup_cpu"] = row["before_cpu_ms_per_image"] / row["after_cpu_ms_per_image"]
        rows.append(row)
        print(row, flush=True)
    image_ok = all(v["max_abs_diff"] <= 1e-5 for k, v in diffs.items() if k.endswith("/image"))
    load = os.getloadavg()
    result = {"command": cmd, "commit": commit + ("+dirty" if dirty else ""), "baseline_commit": base_commit,
              "torch": torch.__version__, "threads": args.threads, "machine": platform.machine(),
              "load_average_at_end": load, "rows": rows, "output_diffs": diffs, "images_equal_within_1e-5": image_ok}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "graf_render_speed.json").write_text(json.dumps(result, indent=2))
    lines = ["# GRAF render speed: before -> after (shipped car)", "",
             f"Command: `{cmd}`", "", f"Commit: `{result['commit']}`; baseline (before): `{base_commit}`.", "",
             f"torch {torch.__version__}, {args.threads} thread, CPU time per image (`time.process_time`, median of "
             f"{args.rounds} alternating rounds x {args.reps} reps per process). The machine was shared with other "
             f"jobs (load average at the end {load[0]:.1f}); CPU time is less load-sensitive than wall time but not immune.",
             "", "| size | batch | op | before ms/image | after ms/image | speed-up | before wall | after wall |",
             "|---:|---:|---|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['size']} | {r['batch']} | {r['op']} | {r['before_cpu_ms_per_image']:.1f} | "
                     f"{r['after_cpu_ms_per_image']:.1f} | {r['speedup_cpu']:.2f}x | {r['before_wall_ms_per_image']:.1f} | "
                     f"{r['after_wall_ms_per_image']:.1f} |")
    lines += ["", f"Outputs, before vs after (first round; max |difference| / max |value|); images equal within 1e-5: "
              f"**{image_ok}**.", "", "| output | max abs diff | max abs |", "|---|---:|---:|"]
    for k, v in diffs.items():
        lines.append(f"| {k} | {v['max_abs_diff']:.2e} | {v['max_abs']:.3g} |")
    lines += ["", "What changed: the field is evaluated without per-sample input rows. GRAF concatenates "
              "`[embed(p), z_shape]` and `[embed(d), z_app]` for every sample (and `[pts_in, h]` again at the skip); "
              "now every weight block that sees a per-ray input (z_shape, z_app, the view encoding, the biases) is "
              "applied once per ray, the first and skip layers' point-encoding blocks are one product accumulated in "
              "place (x, sin, cos), `views_linears[0]` after `feature_linear` (no nonlinearity between) is one fused "
              "head with `alpha_linear`, and a render that fits one chunk is not recomputed in backward "
              "(gradient checkpointing only bounds memory when there are several chunks). Weights unchanged; "
              "`render_rays(..., reference=True)` keeps GRAF's per-sample path (tested equal).", ""]
    (args.out / "graf_render_speed.md").write_text("\n".join(lines))
    print("\n".join(lines))


def write_profile(args: argparse.Namespace, commit: str, dirty: bool, base_commit: str, prof: dict) -> None:
    cmd = f"OMP_NUM_THREADS=1 python benchmarks/graf_render_speed.py --profile --baseline {args.baseline} --reps {args.reps}"
    load = os.getloadavg()
    lines = ["# GRAF car render+backward profile (32 px, batch 1): before and after", "",
             f"Command: `{cmd}`", "", f"Commit: `{commit}{'+dirty' if dirty else ''}`; before = `{base_commit}`. "
             f"torch.profiler self CPU time per image over {args.reps} reps, 1 thread; shared machine (load "
             f"{load[0]:.1f}): the shares are the point, the absolute times move with the load.", ""]
    for label in ("before", "after"):
        p = prof[label]
        lines += [f"## {label}: {p['total_self_cpu_ms_per_image']:.1f} ms self CPU per image", "",
                  "| op | ms / image | share | calls / image |", "|---|---:|---:|---:|"]
        lines += [f"| {r['op']} | {r['self_cpu_ms_per_image']:.2f} | {100 * r['share']:.1f} % | {r['calls_per_image']:.0f} |"
                  for r in p["rows"]]
        lines.append("")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "graf_render_speed_profile.json").write_text(json.dumps({"command": cmd, "commit": commit, **prof}, indent=1))
    (args.out / "graf_render_speed_profile.md").write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
