"""Benchmark: stable-baselines3 SAC vs navpose SAC (with and without relabelling/demos) on the same task.

All methods learn the same navigation MDP (``navpose_core.env``: the TinyGenerator's simulator,
goals from its prior, start at the mean pose, eq. (3) reward, horizon T) for the same number of
environment steps (transitions collected), and are evaluated every ``--eval-every`` steps with
their deterministic policy on the same fixed goals: mean return and rotation "AP" at 10/30 degrees
(fraction of final rotation errors under the threshold, the official synthetic evaluation).

* ``sb3_sac``: stable-baselines3 ``SAC("MultiInputPolicy")`` on the gymnasium ``NavEnv`` (one
  episode at a time; flattened images + state into an MLP: SB3's CNN needs >= 36 px uint8 images).
* ``navpose_sac``: the plugin's SAC (PolicyNetwork actor, privileged state critic) with hindsight
  relabelling and expert demonstrations.
* ``navpose_sac_plain``: the same without relabelling and demonstrations.

Usage: ``python benchmarks/sac_compare.py [--steps 2400] [--eval-every 600] [--methods ...]``;
writes ``benchmarks/results/sac_compare.json`` and ``.md`` (with the command and the commit it ran on). Every AP
carries its 95 % Wilson interval over the evaluation goals (navpose's metric module). Seconds per step are
wall-clock of the training only (evaluation excluded), with ``--threads`` intra-op threads; CPU s per step is the
process's CPU time over the same span (recorded since session 9).
stable-baselines3 is needed for ``sb3_sac`` only (``pip install stable-baselines3``, which keeps the installed
torch).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm.auto import tqdm

from _provenance import git_commit
from navpose_core.env import EnvConfig, NavEnv
from navpose_core.io import atomic_write_text
from navpose_core.metrics.pose_summary import summarize
from navpose_core.testing.tiny_generator import TinyGenerator

METHODS = ("sb3_sac", "navpose_sac", "navpose_sac_plain")


def _version(dist: str) -> str | None:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(dist)
    except PackageNotFoundError:
        return None


def fixed_goals(gen: TinyGenerator, n: int, seed: int) -> torch.Tensor:
    prior = gen.prior()
    return prior.sample(n, gen.latent_dim, generator=torch.Generator().manual_seed(seed)).as_vector()


def evaluate_sb3(model: Any, env: NavEnv, goals: torch.Tensor, horizon: int) -> dict[str, float]:
    returns, errors = [], []
    for g in goals:
        obs, info = env.reset(options={"goal": g.numpy()})
        total = 0.0
        for _ in range(horizon):
            action, _ = model.predict(obs, deterministic=True)
            obs, r, _, _, info = env.step(action)
            total += r
        returns.append(total)
        errors.append(info["rotation_error_deg"])
    err = np.asarray(errors, dtype=np.float64)
    s = summarize(err, np.zeros_like(err), None, (10.0, 30.0), ())  # navpose's metric module, as SACPolicy.evaluate
    return {"return": float(np.mean(returns)), "AP_rot10": 100.0 * s.ap_rot[10.0],
            "AP_rot10_ci95": [100.0 * v for v in s.ap_rot_ci[10.0]], "AP_rot30": 100.0 * s.ap_rot[30.0],
            "AP_rot30_ci95": [100.0 * v for v in s.ap_rot_ci[30.0]], "rotation_error_mean_deg": s.mean_rot_err_deg}


def run_sb3(gen: TinyGenerator, args: argparse.Namespace) -> dict[str, Any]:
    from stable_baselines3 import SAC

    env = NavEnv(gen, EnvConfig(horizon=args.horizon, latent_scale=args.latent_scale))
    eval_env = NavEnv(gen, EnvConfig(horizon=args.horizon, latent_scale=args.latent_scale))
    model = SAC("MultiInputPolicy", env, learning_rate=args.lr, buffer_size=args.buffer, batch_size=args.batch,
                learning_starts=args.learning_starts, gamma=args.gamma, tau=0.005, train_freq=1, gradient_steps=1,
                policy_kwargs={"net_arch": [args.hidden, args.hidden]}, seed=args.seed, device="cpu", verbose=0)
    goals = fixed_goals(gen, args.eval_goals, args.eval_seed)
    curve = [{"env_steps": 0, "train_seconds": 0.0, **evaluate_sb3(model, eval_env, goals, args.horizon)}]
    seconds = cpu = 0.0
    for _ in tqdm(range(args.steps // args.eval_every), desc="sb3_sac", unit="eval"):
        start, start_cpu = time.perf_counter(), time.process_time()
        model.learn(args.eval_every, reset_num_timesteps=False)
        seconds += time.perf_counter() - start
        cpu += time.process_time() - start_cpu
        curve.append({"env_steps": int(model.num_timesteps), "train_seconds": seconds, "train_cpu_seconds": cpu,
                      **evaluate_sb3(model, eval_env, goals, args.horizon)})
    steps = max(curve[-1]["env_steps"], 1)
    return {"curve": curve, "seconds_per_step": seconds / steps, "cpu_seconds_per_step": cpu / steps,
            "updates": int(model._n_updates)}


def run_navpose(gen: TinyGenerator, args: argparse.Namespace, relabel: bool) -> dict[str, Any]:
    from navpose_sac.policy import SACPolicy

    pol = SACPolicy(gen, horizon=args.horizon, num_envs=args.num_envs, buffer_size=args.buffer,
                    batch_size=args.batch, gamma=args.gamma, actor_lr=args.lr, critic_lr=args.critic_lr,
                    alpha_lr=args.alpha_lr, alpha_init=args.alpha_init, updates_per_step=args.updates_per_step,
                    learning_starts=args.learning_starts, actor_delay=args.actor_delay, hindsight=relabel,
                    demo_fraction=args.demo_fraction if relabel else 0.0, latent_action_scale=args.latent_scale,
                    hidden_dim=args.hidden, seed=args.seed)
    curve = [{"env_steps": 0, "train_seconds": 0.0, **pol.evaluate(args.eval_goals, seed=args.eval_seed)}]
    seconds = cpu = 0.0
    name = "navpose_sac" if relabel else "navpose_sac_plain"
    for _ in tqdm(range(args.steps // args.eval_every), desc=name, unit="eval"):
        start, start_cpu = time.perf_counter(), time.process_time()
        pol.fit_steps(args.eval_every)
        seconds += time.perf_counter() - start
        cpu += time.process_time() - start_cpu
        curve.append({"env_steps": int(pol.env_steps), "train_seconds": seconds, "train_cpu_seconds": cpu,
                      **pol.evaluate(args.eval_goals, seed=args.eval_seed)})
    train_returns = [h["return"] for h in pol.history]
    return {"curve": curve, "seconds_per_step": seconds / max(pol.env_steps, 1),
            "cpu_seconds_per_step": cpu / max(pol.env_steps, 1), "updates": pol.updates,
            "train_return_first": float(np.mean(train_returns[:3])) if train_returns else None,
            "train_return_last": float(np.mean(train_returns[-3:])) if train_returns else None}


def _ap(point: dict[str, Any], key: str) -> str:
    ci = point.get(f"{key}_ci95")
    return f"{point[key]:.1f}" + (f" [{ci[0]:.1f}, {ci[1]:.1f}]" if ci else "")


def _ms(seconds: float | None) -> str:
    return "n/r" if seconds is None else f"{seconds * 1000:.1f} ms"  # n/r: not recorded (runs before CPU time)


def markdown(result: dict[str, Any]) -> str:
    cfg = result["config"]
    lines = [
        f"# SAC comparison on the {cfg.get('generator', 'tiny')} navigation task",
        "",
        f"Command: `{result['command']}`  ",
        f"Commit: `{result.get('commit', 'not recorded')}`  ",
        f"Machine: {result['machine']}, torch {result['torch']}, stable-baselines3 "
        f"{result.get('stable_baselines3') or 'not recorded'}, {cfg['threads']} thread(s)"
        + (f", load average {result['load_average_start'][0]:.1f} at the start, "
           f"{result['load_average_end'][0]:.1f} at the end" if "load_average_end" in result else "") + "; "
        f"image {cfg['image_size']} px, latent {cfg['latent_dim']}, horizon {cfg['horizon']}, "
        f"{cfg['steps']} environment steps per method, {cfg['eval_goals']} fixed evaluation goals.",
        "",
        "Deterministic evaluation (mean eq. (3) return over the horizon; AP = % of final rotation errors under "
        "the threshold, [95 % Wilson interval] over the evaluation goals). Zero-action baseline return: "
        + f"{result['zero_action_return']:.2f}.",
        "",
        "| method | env steps | return | AP_rot10 | AP_rot30 | mean rot. error (deg) | s / env step | CPU s / env step | updates |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for name, res in result["methods"].items():
        for point in res["curve"]:
            lines.append(
                f"| {name} | {point['env_steps']} | {point['return']:.2f} | {_ap(point, 'AP_rot10')} | "
                f"{_ap(point, 'AP_rot30')} | {point['rotation_error_mean_deg']:.1f} | "
                f"{res['seconds_per_step'] * 1000:.1f} ms | {_ms(res.get('cpu_seconds_per_step'))} | "
                f"{res['updates'] if point is res['curve'][-1] else ''} |"
            )
    lines += ["", "Notes: navpose SAC collects `num_envs` episodes in parallel and runs `updates_per_step` "
              "updates per parallel step (update-to-data ratio updates_per_step / num_envs); SB3 runs one update "
              "per transition. navpose's critic is privileged (sees the goal state; asymmetric actor-critic), "
              "SB3's sees only the observation (images + current state). The machine's CPUs were shared with "
              "other jobs: compare ratios, not absolute times. One seed per method (`--seed`): differences of a few "
              "AP points are within seed noise. At 0 steps navpose's deterministic policy runs with BatchNorm's "
              "initial running statistics (mean 0, var 1); after training they are the learned statistics.", ""]
    return "\n".join(lines)


def zero_action_return(gen: TinyGenerator, args: argparse.Namespace) -> float:
    env = NavEnv(gen, EnvConfig(horizon=args.horizon, latent_scale=args.latent_scale))
    total = []
    for g in fixed_goals(gen, args.eval_goals, args.eval_seed):
        env.reset(options={"goal": g.numpy()})
        total.append(sum(env.step(np.zeros(env.action_space.shape, dtype=np.float32))[1] for _ in range(args.horizon)))
    return float(np.mean(total))


def main(argv: list[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--generator", default="tiny", help="tiny (TinyGenerator) or PLUGIN:CHECKPOINT, e.g. voxel:mug")
    p.add_argument("--steps", type=int, default=2400, help="environment steps (transitions) per method")
    p.add_argument("--eval-every", type=int, default=600)
    p.add_argument("--eval-goals", type=int, default=32)
    p.add_argument("--eval-seed", type=int, default=1234)
    p.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    p.add_argument("--image-size", type=int, default=16)
    p.add_argument("--latent-dim", type=int, default=2)
    p.add_argument("--horizon", type=int, default=5)
    p.add_argument("--latent-scale", type=float, default=3.0)
    p.add_argument("--num-envs", type=int, default=8)
    p.add_argument("--updates-per-step", type=int, default=4)
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--buffer", type=int, default=20000)
    p.add_argument("--hidden", type=int, default=64)
    p.add_argument("--gamma", type=float, default=0.8)
    p.add_argument("--lr", type=float, default=3e-4, help="actor (and SB3) learning rate")
    p.add_argument("--critic-lr", type=float, default=1e-3)
    p.add_argument("--alpha-lr", type=float, default=3e-3)
    p.add_argument("--alpha-init", type=float, default=0.1)
    p.add_argument("--learning-starts", type=int, default=128)
    p.add_argument("--actor-delay", type=int, default=100)
    p.add_argument("--demo-fraction", type=float, default=0.125)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results")
    p.add_argument("--name", default="sac_compare")
    p.add_argument("--markdown-from", type=Path, default=None,
                   help="only rewrite the Markdown table from an earlier results JSON")
    args = p.parse_args(argv)
    if args.markdown_from is not None:
        result = json.loads(args.markdown_from.read_text())
        atomic_write_text(args.markdown_from.with_suffix(".md"), markdown(result))
        return result
    commit = git_commit()  # the code this run imported (read at start)
    if args.steps <= 0 or args.eval_every <= 0 or args.steps % args.eval_every:
        p.error("--steps and --eval-every must be > 0 and --steps a multiple of --eval-every")
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    if args.generator == "tiny":
        gen = TinyGenerator(image_size=args.image_size, latent_dim=args.latent_dim)
    else:  # "voxel:<shipped name or path>": a real generator plugin (image size and latent are its own)
        from navpose_core.registry import load_plugin

        plugin, _, checkpoint = args.generator.partition(":")
        gen = load_plugin("generator", plugin)(**({"checkpoint": checkpoint} if checkpoint else {}))
        args.image_size, args.latent_dim = gen.image_size, gen.latent_dim
    result: dict[str, Any] = {
        "command": "python benchmarks/sac_compare.py " + " ".join(argv if argv is not None else os.sys.argv[1:]),
        "commit": commit,
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs", "torch": torch.__version__,
        "stable_baselines3": _version("stable-baselines3"), "load_average_start": list(os.getloadavg()),
        "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
        "zero_action_return": zero_action_return(gen, args), "methods": {},
    }
    for method in args.methods:
        torch.manual_seed(args.seed)
        if method == "sb3_sac":
            result["methods"][method] = run_sb3(gen, args)
        else:
            result["methods"][method] = run_navpose(gen, args, relabel=method == "navpose_sac")
    result["load_average_end"] = list(os.getloadavg())
    args.out.mkdir(parents=True, exist_ok=True)
    for suffix, text in ((".json", json.dumps(result, indent=1)), (".md", markdown(result))):
        atomic_write_text(args.out / f"{args.name}{suffix}", text)
    print(markdown(result))
    return result


if __name__ == "__main__":
    main()
