"""Benchmark: DAgger's training pipeline (render, label, optimise) before and after, in one run.

Trains the quick-preset DAgger of the experiments (shipped voxel mug, 4096 initial samples + 4 rounds x 1024,
3 passes per round, batch 64, T = 10, seed 0, one torch thread: ``experiments/common.py`` ``TRAIN_QUICK``) once
per variant, one variant at a time, each in its own process:

* ``before``: the pipeline of ``--base`` (default be7439b, when issue 20 was filed): its ``navpose_core`` and its
  voxel plugin (``navpose_voxel``, the renderer of that time) extracted with ``git archive`` and put first on the path
  (``--base-plugin current`` keeps today's renderer, as the session-6/7 runs of this script did);
* ``start``: the ``navpose_core`` of ``--start`` (default f1cc634, session 9's start: the fast renderer merged, the
  network not yet changed) with today's voxel plugin;
* ``after``: this checkout, one torch thread, rendering in one process;
* ``after+worker``: this checkout with ``render_workers=1`` (every training render split over two processes);
* ``after+2threads``: this checkout with two torch intra-op threads (network and rendering), no worker;
* ``after+worker+2threads``: the worker renders half of every batch while this process renders the other half with
  one thread; the network runs with two threads between render calls (the two-core path).

Per variant: wall and CPU seconds of ``trainer.fit`` (CPU of the training process plus its render worker),
labelled samples in the final aggregate, images the generator rendered in the training process, and the trained
network. Then every network navigates the same ``--targets`` simulator targets (seed 1234, not training data):
mean AP_rot (Table 1's 10/30/60) with its interval, and the paired difference to ``before`` on those matched
targets; the weights' largest difference to ``before`` says whether the speed-up is pure (same result).

    OMP_NUM_THREADS=1 python benchmarks/dagger_throughput.py --targets 100

Writes ``benchmarks/results/dagger_throughput.{json,md}``. The machine is shared: CPU time per sample is the
figure to compare; the load average is recorded before and after each variant.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
QUICK = {"steps": 10, "samples_per_round": 1024, "initial_samples": 4096, "passes_per_round": 3,
         "full_azimuth": False, "seed": 0}
ROUNDS = 4
VARIANTS: dict[str, dict] = {
    "before": {"core": "base", "plugin": "base"}, "start": {"core": "start"}, "after": {},
    "after+worker": {"policy": {"render_workers": 1}}, "after+2threads": {"threads": 2},
    "after+worker+2threads": {"policy": {"render_workers": 1}, "threads": 2}}
DEFAULT_VARIANTS = "before,start,after,after+worker"


def child(variant: str, out: Path, checkpoint: str, smoke: bool = False) -> None:
    """Train one variant (in its own process) and write its timings and weights under ``out``."""
    if smoke:  # a seconds-long check of the script itself (not a measurement)
        QUICK.update(samples_per_round=64, initial_samples=128, passes_per_round=1)
    import hashlib

    import lightning as L
    import torch

    threads = int(VARIANTS[variant].get("threads", 1))
    torch.set_num_threads(threads)
    import navpose_core
    from navpose_core.data.simulator import SimulatorTargets
    from navpose_core.policies.imitation import DAggerPolicy
    from navpose_voxel.generator import VoxelGenerator

    generator = VoxelGenerator(checkpoint)
    counts = {"images": 0, "render_calls": 0, "render_cpu_s": 0.0}
    render = generator.render

    def counted(state):  # type: ignore[no-untyped-def]
        c0 = time.process_time()
        image = render(state)
        counts["images"] += int(image.shape[0])
        counts["render_calls"] += 1
        counts["render_cpu_s"] += time.process_time() - c0
        return image

    generator.render = counted  # type: ignore[method-assign]
    torch.manual_seed(int(hashlib.sha1(b"dagger:0").hexdigest()[:8], 16))  # experiments/common.py init_seed
    policy = DAggerPolicy(generator, **QUICK, **VARIANTS[variant].get("policy", {}))
    steps = {"n": 0, "cpu_s": 0.0}
    phases = {"optimizer_step_cpu_s": 0.0, "setup_cpu_s": 0.0, "aggregate_round_cpu_s": 0.0,
              "recalibrate_cpu_s": 0.0}
    train_step = policy.training_step

    def timed_step(batch, batch_idx):  # type: ignore[no-untyped-def]
        c0 = time.process_time()
        loss = train_step(batch, batch_idx)
        steps["n"] += 1
        steps["cpu_s"] += time.process_time() - c0
        return loss

    policy.training_step = timed_step  # type: ignore[method-assign]

    def timed(name, method):  # type: ignore[no-untyped-def]
        def run(*args, **kwargs):  # type: ignore[no-untyped-def]
            c0 = time.process_time()
            try:
                return method(*args, **kwargs)
            finally:
                phases[name] += time.process_time() - c0
        return run

    # the phases (CPU s of the training process): optimizer_step = training_step + backward + Adam (Lightning's
    # closure); setup = round 0's aggregate; aggregate_round = the rollouts of rounds 1-4; their renders are in
    # render_cpu_s as well
    for name, attr in (("optimizer_step_cpu_s", "optimizer_step"), ("setup_cpu_s", "setup"),
                       ("aggregate_round_cpu_s", "aggregate_round"), ("recalibrate_cpu_s", "recalibrate_batchnorm")):
        if hasattr(policy, attr):
            setattr(policy, attr, timed(name, getattr(policy, attr)))
    trainer = L.Trainer(max_epochs=ROUNDS, reload_dataloaders_every_n_epochs=1, inference_mode=False,
                        default_root_dir=str(out / "lightning"), enable_progress_bar=False,
                        enable_model_summary=False, devices=1, accelerator="cpu", logger=False,
                        enable_checkpointing=False, limit_val_batches=0)
    load = os.getloadavg()[0]
    w0, c0 = time.perf_counter(), time.process_time()
    trainer.fit(policy, datamodule=SimulatorTargets(num_targets=8, num_val_targets=0))
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    if hasattr(policy, "close_render_workers"):
        policy.close_render_workers()
    worker_cpu = sum(getattr(resource.getrusage(resource.RUSAGE_CHILDREN), f) for f in ("ru_utime", "ru_stime"))
    torch.save(policy.network.state_dict(), out / "weights.pt")
    record = {"variant": variant, "navpose_core": str(Path(navpose_core.__file__).parent), "wall_s": wall,
              "cpu_s": cpu, "worker_cpu_s": worker_cpu, "samples": len(policy.aggregate),
              "load_before": load, "load_after": os.getloadavg()[0], "optimiser_steps": steps["n"],
              "optimiser_cpu_s": steps["cpu_s"], "threads": threads, **phases, **counts}
    (out / "record.json").write_text(json.dumps(record, indent=2))


def extract(commit: str, into: Path, *paths: str) -> Path:
    """``paths`` of ``commit`` under ``into`` (to be put first on PYTHONPATH)."""
    into.mkdir(parents=True, exist_ok=True)
    archive = subprocess.run(["git", "archive", commit, *paths], cwd=ROOT, check=True, capture_output=True)
    subprocess.run(["tar", "-x", "-C", str(into)], input=archive.stdout, check=True)
    return into


def evaluate(weights: dict[str, Path], checkpoint: str, n: int) -> dict[str, dict]:
    """Mean AP_rot of each trained network on the same n simulator targets, and paired differences to before."""
    import torch

    sys.path.insert(0, str(ROOT / "experiments"))
    import common  # experiments/common.py

    from navpose_core.policies.imitation import DAggerPolicy
    from navpose_voxel.generator import VoxelGenerator

    generator = VoxelGenerator(checkpoint)
    goals = generator.prior().sample(n, generator.latent_dim, generator=torch.Generator().manual_seed(1234))
    images = common.render(generator, goals)
    results, out = {}, {}
    if n <= 0:
        return {}
    for name, path in weights.items():
        policy = DAggerPolicy(generator, **QUICK)
        policy.network.load_state_dict(torch.load(path, weights_only=True))
        results[name] = common.navigate_batches(policy.eval(), images, goals.pose)
    base_sd = torch.load(weights["before"], weights_only=True)
    for name, result in results.items():
        s = common.summary(result)
        sd = torch.load(weights[name], weights_only=True)
        diff = common.paired(result, results["before"], "table1_mean_AP_rot")
        out[name] = {"table1_mean_AP_rot": s["table1_mean_AP_rot"], "ci95": s["table1_mean_AP_rot_ci95"],
                     "targets": n, "vs_before": common.diff_text(diff),
                     "weights_max_abs_diff_vs_before": max(float((sd[k].float() - base_sd[k].float()).abs().max())
                                                           for k in sd if sd[k].is_floating_point())}
    return out


def phase_table(rows: list[dict], ref: dict | None) -> list[str]:
    """One row per variant: throughput, speed-ups against ``ref`` (same run), the CPU phases, quality."""
    md = ["| variant | torch threads | samples | wall s | CPU s (training process + worker) | CPU ms / sample "
          "| samples / s (wall) | speed-up wall | speed-up CPU | render CPU s (training process / worker) "
          "| optimiser steps CPU s (training_step) | rollouts CPU s | rest CPU s | images rendered in the training "
          "process | load before / after | mean AP_rot % [95 %] | vs before (paired) | max weight diff vs before |",
          "|---|---:|---:|---:|---|---:|---:|---:|---:|---|---|---:|---:|---:|---|---|---|---:|"]
    for row in rows:
        cpu = row["cpu_s"] + row["worker_cpu_s"]
        ap = (f"{row['table1_mean_AP_rot']:.1f} [{row['ci95'][0]:.1f}, {row['ci95'][1]:.1f}]"
              if "table1_mean_AP_rot" in row else "–")
        worker = f"{row['worker_cpu_s']:.1f}" if row["worker_cpu_s"] >= 0.05 else "–"
        wall_x = f"x{ref['wall_s'] / row['wall_s'] * row['samples'] / ref['samples']:.2f}" if ref else "–"
        cpu_x = (f"x{(ref['cpu_s'] + ref['worker_cpu_s']) / cpu * row['samples'] / ref['samples']:.2f}"
                 if ref else "–")
        opt = (f"{row['optimizer_step_cpu_s']:.1f} ({row['optimiser_cpu_s']:.1f})"
               if "optimizer_step_cpu_s" in row else "–")
        rollouts = f"{row['aggregate_round_cpu_s']:.1f}" if "aggregate_round_cpu_s" in row else "–"
        rest = f"{row['rest_cpu_s']:.1f}" if "rest_cpu_s" in row else "–"
        wd = row.get("weights_max_abs_diff_vs_before")
        md.append(f"| {row['variant']} | {row.get('threads', 1)} | {row['samples']} | {row['wall_s']:.1f} | "
                  f"{row['cpu_s']:.1f} + {row['worker_cpu_s']:.1f} = {cpu:.1f} | {1000 * cpu / row['samples']:.2f} | "
                  f"{row['samples'] / row['wall_s']:.1f} | {wall_x} | {cpu_x} | {row['render_cpu_s']:.1f} / {worker} | "
                  f"{opt} | {rollouts} | {rest} | {row['images']} | {row['load_before']:.1f} / "
                  f"{row['load_after']:.1f} | {ap} | {row.get('vs_before', '–')} | "
                  f"{'–' if wd is None else f'{wd:.2g}'} |")
    return md


def write_markdown(result: dict, path: Path) -> None:
    """``dagger_throughput.md`` (or ``_idle.md``) from the JSON record (``--markdown-only`` rewrites it)."""
    rows = result["rows"]
    ref = next((r for r in rows if r["variant"] == "before"), None)
    plugin = ("its voxel plugin too (the renderer of that time)" if result.get("base_plugin", "current") == "base"
              else "today's voxel plugin")
    idle = result.get("idle")
    md = [f"# DAgger training throughput (render, label, optimise): before and after{' (idle machine)' if idle else ''}",
          "", f"Command: `{result['command']}` on commit `{result['commit']}`; `before` is the pipeline of "
          f"`{result['base']}` ({plugin}); `start` the `navpose_core` of `{result.get('start', '–')}` with today's "
          "plugin.", "",
          f"Quick-preset DAgger on the shipped voxel {result['checkpoint']} (4096 initial samples + {ROUNDS} rounds "
          "x 1024, 3 passes, batch 64, T = 10, seed 0), each variant trained once in its own process, one after the "
          f"other, on {result.get('cpu_count', '?')} cores. Load average (1 min) per variant as given. Speed-ups are "
          "per labelled sample against this run's `before`. CPU phases of the training process: 'optimiser steps' = "
          "Lightning's optimizer_step (training_step = forward + expert label + loss, in brackets; backward and Adam "
          "are the difference); 'rollouts' = the end-of-round aggregation (rounds 1-4, renders included); 'rest' = "
          "round 0's aggregate, the BatchNorm recalibration excluded, the loader and Lightning's loop. 'samples' = "
          "labelled samples in the final aggregate (the same for every variant).", "", *phase_table(rows, ref)]
    notes = path.with_name(path.stem + "_notes.md")  # written after the run from its figures
    if notes.is_file():
        md += ["", notes.read_text().rstrip()]
    if not idle:
        md += idle_section(path.parent)
    path.write_text("\n".join(md) + "\n")
    print("\n".join(md))


def idle_section(results: Path) -> list[str]:
    """The session-7 "idle machine" section: the rows of ``dagger_throughput_idle_s7.json`` (the lead's run of this
    script at 3f38aa5 with ``--variants after,after+worker``), speed-ups against its own ``after`` row, then
    ``dagger_throughput_idle_s7_notes.md``. Nothing if absent."""
    source = results / "dagger_throughput_idle_s7.json"
    if not source.is_file():
        return []
    idle = json.loads(source.read_text())
    rows = {row["variant"]: row for row in idle["rows"]}
    ref = rows.get("after")
    md = ["", "## Idle machine, session 7 (superseded by `dagger_throughput_idle.md` once the lead runs it)", "",
          f"Command: `{idle['command']}` on commit `{idle['commit']}` ({idle.get('cpu_count', '?')} cores), the "
          "same recipe as above (`before` was not part of it; the renderer and network of that commit); results "
          "copied verbatim into `dagger_throughput_idle_s7.json`. Speed-ups relative to this run's own `after` row. "
          "'training_step CPU s': forward, expert label and loss.", "",
          "| variant | samples | wall s | CPU s (training process + worker) | CPU ms / sample | samples / s (wall) "
          "| wall speed-up vs after | render CPU s (training process / worker) | training_step CPU s | images rendered "
          "in the training process | load before / after |",
          "|---|---:|---:|---|---:|---:|---:|---|---:|---:|---|"]
    for name, row in rows.items():
        cpu = row["cpu_s"] + row["worker_cpu_s"]
        speed = f"x{ref['wall_s'] / row['wall_s']:.2f}" if ref else "–"
        worker = f"{row['worker_cpu_s']:.1f}" if row["worker_cpu_s"] >= 0.05 else "–"
        md.append(f"| {name} | {row['samples']} | {row['wall_s']:.1f} | {row['cpu_s']:.1f} + {row['worker_cpu_s']:.1f} "
                  f"= {cpu:.1f} | {1000 * cpu / row['samples']:.2f} | {row['samples'] / row['wall_s']:.1f} | {speed} | "
                  f"{row['render_cpu_s']:.1f} / {worker} | {row['optimiser_cpu_s']:.1f} | {row['images']} | "
                  f"{row['load_before']:.1f} / {row['load_after']:.1f} |")
    notes = results / "dagger_throughput_idle_s7_notes.md"
    if notes.is_file():
        md += ["", notes.read_text().rstrip()]
    return md


def network_ab(threads: int, reps: int = 8) -> dict:
    """Same-process A/B of the policy network's training step (batch 64, 32 px, train mode, random images and labels):
    Adam's three implementations (the optimiser step alone; parameters after 20 steps with the same gradients) and
    the encoders on channels-last tensors (NHWC, not adopted: see the notes); forward + backward + fused Adam with 1
    and ``threads`` intra-op threads (wall and CPU: only meaningful on an idle machine). Interleaved repetitions."""
    import copy

    import torch
    import torch.nn.functional as F

    from navpose_core.networks import PolicyNetwork

    torch.set_num_threads(1)
    torch.manual_seed(0)
    net0 = PolicyNetwork(latent_dim=16, image_size=32).train()
    target, rendering = torch.rand(2, 64, 3, 32, 32) * 2 - 1
    label = torch.rand(64, 22) * 2 - 1
    out: dict = {"threads": threads, "reps": reps}

    def trainable(net):  # type: ignore[no-untyped-def]
        return [p for p in net.parameters() if p.requires_grad]

    # Adam: default (for-loop), foreach, fused
    kinds = {"loop": {}, "foreach": {"foreach": True}, "fused": {"fused": True}}
    nets = {k: copy.deepcopy(net0) for k in kinds}
    opts = {k: torch.optim.Adam(trainable(nets[k]), lr=1e-3, **kw) for k, kw in kinds.items()}
    gen = torch.Generator().manual_seed(0)
    for _ in range(20):
        grads = [torch.randn(p.shape, generator=gen) for p in trainable(net0)]
        for k in kinds:
            for p, g in zip(trainable(nets[k]), grads):
                p.grad = g.clone()
            opts[k].step()
    ref = dict(nets["loop"].named_parameters())
    out["adam_max_param_diff_vs_loop_after_20_steps"] = {
        k: max(float((p - ref[n]).detach().abs().max()) for n, p in nets[k].named_parameters()) for k in kinds}
    cpu = {k: 0.0 for k in kinds}
    for _ in range(reps):
        for k in kinds:
            c0 = time.process_time()
            for _ in range(50):
                opts[k].step()
            cpu[k] += time.process_time() - c0
    out["adam_step_cpu_ms"] = {k: 1000 * v / (50 * reps) for k, v in cpu.items()}

    # encoders channels-last vs NCHW (forward + backward, one step's outputs and gradients compared)
    def encode_nhwc(self, x, suffix):  # type: ignore[no-untyped-def]
        x = x.contiguous(memory_format=torch.channels_last)
        for i in (1, 2, 3):
            x = F.relu(getattr(self, f"bn{i}{suffix}")(getattr(self, f"conv{i}{suffix}")(x)))
        return getattr(self, "head" + suffix)(x.flatten(1))

    nchw, nhwc = copy.deepcopy(net0), copy.deepcopy(net0)
    nhwc._encode_rotation = lambda x: encode_nhwc(nhwc, x, "")  # type: ignore[method-assign]
    nhwc._encode_translation = lambda x: encode_nhwc(nhwc, x, "_1")  # type: ignore[method-assign]
    results = {}
    for name, net in (("nchw", nchw), ("nhwc", nhwc)):
        y = net.raw_action(target, rendering)
        net.zero_grad()
        ((y - label) ** 2).mean().backward()
        results[name] = (y.detach(), {n: p.grad.clone() for n, p in net.named_parameters() if p.grad is not None})
    out["nhwc_max_output_diff"] = float((results["nhwc"][0] - results["nchw"][0]).abs().max())
    out["nhwc_max_grad_diff"] = max(float((g - results["nchw"][1][n]).abs().max()) for n, g in results["nhwc"][1].items())
    full = {}
    for name, net in (("nchw", nchw), ("nhwc", nhwc), ("nchw_fused", nchw)):
        full[name] = torch.optim.Adam(trainable(net), lr=0.0, fused=name == "nchw_fused")  # lr 0: weights fixed

    def step(name, net):  # type: ignore[no-untyped-def]
        y = net.raw_action(target, rendering)
        full[name].zero_grad()
        ((y - label) ** 2).mean().backward()
        full[name].step()

    cases = {"nchw loop Adam, 1 thread": ("nchw", nchw, 1), "nhwc loop Adam, 1 thread": ("nhwc", nhwc, 1),
             "nchw fused Adam, 1 thread": ("nchw_fused", nchw, 1)}
    if threads > 1:
        cases[f"nchw fused Adam, {threads} threads"] = ("nchw_fused", nchw, threads)
    cpu = {c: 0.0 for c in cases}
    wall = {c: 0.0 for c in cases}
    for _ in range(reps):
        for case, (name, net, t) in cases.items():
            torch.set_num_threads(t)
            step(name, net)
            w0, c0 = time.perf_counter(), time.process_time()
            for _ in range(20):
                step(name, net)
            cpu[case] += time.process_time() - c0
            wall[case] += time.perf_counter() - w0
    torch.set_num_threads(1)
    out["train_step_ms"] = {c: {"cpu": 1000 * cpu[c] / (20 * reps), "wall": 1000 * wall[c] / (20 * reps)}
                            for c in cases}
    out["load_after"] = os.getloadavg()[0]
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", default="mug")
    p.add_argument("--base", default="be7439b", help="the commit whose pipeline is 'before'")
    p.add_argument("--targets", type=int, default=100, help="simulator targets of the quality check")
    p.add_argument("--start", default="f1cc634", help="the commit whose navpose_core is 'start'")
    p.add_argument("--base-plugin", choices=["base", "current"], default="base",
                   help="'before' renders with the voxel plugin of --base (default) or with today's")
    p.add_argument("--variants", default=DEFAULT_VARIANTS, help=f"comma-separated, of {', '.join(VARIANTS)}")
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results")
    p.add_argument("--idle", action="store_true",
                   help="an idle-machine run: write dagger_throughput_idle.{json,md} instead of the main files")
    p.add_argument("--markdown-only", action="store_true", help="rewrite the .md from the .json (no training)")
    p.add_argument("--ab", action="store_true",
                   help="only the same-process A/B of the network step (Adam kinds, NHWC, threads): "
                        "writes dagger_throughput_ab[_idle].json")
    p.add_argument("--ab-threads", type=int, default=2, help="intra-op threads of the A/B's multi-thread case")
    p.add_argument("--smoke", action="store_true", help="a tiny recipe to check the script (no figures)")
    p.add_argument("--child", default=None, help=argparse.SUPPRESS)
    p.add_argument("--child-out", type=Path, default=None, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        child(args.child, args.child_out, args.checkpoint, args.smoke)
        return 0
    stem = "dagger_throughput_idle" if args.idle else "dagger_throughput"
    if args.ab:
        sys.path.insert(0, str(ROOT / "experiments"))
        import common

        record = {"command": "python benchmarks/dagger_throughput.py " + " ".join(argv if argv is not None else
                                                                                 sys.argv[1:]),
                  "commit": common.git_commit(), "cpu_count": os.cpu_count(), "load_before": os.getloadavg()[0],
                  **network_ab(args.ab_threads)}
        name = "dagger_throughput_ab_idle.json" if args.idle else "dagger_throughput_ab.json"
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / name).write_text(json.dumps(record, indent=2) + "\n")
        print(json.dumps(record, indent=2))
        return 0
    if args.markdown_only:
        write_markdown(json.loads((args.out / f"{stem}.json").read_text()), args.out / f"{stem}.md")
        return 0
    sys.path.insert(0, str(ROOT / "experiments"))
    import common

    commit = common.git_commit()
    records, weights = {}, {}
    with tempfile.TemporaryDirectory(prefix="dagger_throughput_") as tmp:
        trees = {"base": (args.base, Path(tmp) / "base"), "start": (args.start, Path(tmp) / "start")}
        plugin_src = "plugins/generator_voxel/src"
        for variant in args.variants.split(","):
            spec = VARIANTS[variant]
            out = Path(tmp) / variant.replace("+", "_")
            out.mkdir()
            env = {**os.environ, "OMP_NUM_THREADS": str(spec.get("threads", 1))}
            paths = []
            if spec.get("core"):
                commit_, into = trees[spec["core"]]
                paths.append(str(extract(commit_, into / "core", "navpose_core")))
            if spec.get("plugin") == "base" and args.base_plugin == "base":
                paths.append(str(extract(args.base, Path(tmp) / "base" / "plugin", plugin_src) / plugin_src))
            if paths:
                env["PYTHONPATH"] = os.pathsep.join(paths + [q for q in [env.get("PYTHONPATH")] if q])
            print(f"[throughput] training {variant} ...", flush=True)
            subprocess.run([sys.executable, __file__, "--checkpoint", args.checkpoint, "--child", variant,
                            "--child-out", str(out)] + (["--smoke"] if args.smoke else []), env=env, check=True)
            records[variant] = json.loads((out / "record.json").read_text())
            r = records[variant]
            print(f"[throughput] {variant}: {r['samples']} samples, wall {r['wall_s']:.1f} s, "
                  f"CPU {r['cpu_s'] + r['worker_cpu_s']:.1f} s, load {r['load_before']:.1f}", flush=True)
            weights[variant] = out / "weights.pt"
        quality = evaluate(weights, args.checkpoint, args.targets) if "before" in weights else {}
    for r in records.values():
        r["rest_cpu_s"] = (r["cpu_s"] - r.get("optimizer_step_cpu_s", 0) - r.get("setup_cpu_s", 0)
                           - r.get("aggregate_round_cpu_s", 0) - r.get("recalibrate_cpu_s", 0))
    rows = []
    base_r = records.get("before")
    for name, r in records.items():
        cpu = r["cpu_s"] + r["worker_cpu_s"]
        row = {**r, "total_cpu_s": cpu, "samples_per_s_wall": r["samples"] / r["wall_s"],
               "cpu_ms_per_sample": 1000 * cpu / r["samples"], **quality.get(name, {})}
        if base_r:
            row["speedup_wall"] = base_r["wall_s"] / r["wall_s"] * r["samples"] / base_r["samples"]
            row["speedup_cpu"] = (base_r["cpu_s"] + base_r["worker_cpu_s"]) / cpu * r["samples"] / base_r["samples"]
        rows.append(row)
    cmd = "OMP_NUM_THREADS=1 python benchmarks/dagger_throughput.py " + " ".join(argv if argv is not None else sys.argv[1:])
    result = {"command": cmd.strip(), "commit": commit, "base": args.base, "start": args.start,
              "base_plugin": args.base_plugin, "idle": bool(args.idle), "recipe": {**QUICK, "rounds": ROUNDS},
              "checkpoint": args.checkpoint, "rows": rows, "cpu_count": os.cpu_count()}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / f"{stem}.json").write_text(json.dumps(result, indent=2) + "\n")
    write_markdown(result, args.out / f"{stem}.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
