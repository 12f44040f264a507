"""Shared machinery of the paper-figure experiments (issue 9): generators, cached policies, evaluation, output.

Every experiment script under ``experiments/`` builds on this module:

* :func:`add_common_args` / :func:`resolve` — the shared options and the ``--quick`` preset;
* :func:`load_generator` — the shipped voxel generator (``--generator voxel --checkpoint mug``), the shipped GRAF
  car (``--generator graf``, checkpoint ``car``: the paper's Cars experiments) or, for the
  smoke test, the core's analytic ``TinyGenerator`` (``--generator tiny``);
* :func:`trained_policy` — BC / DAgger variants trained once per setting and cached under ``--cache``
  (default ``runs/experiments/``, not committed) with their measured training time, so experiments share them;
* :func:`navigate_batches` — runs a policy on target images from given start states (default: the prior's mean
  pose) and returns rotation errors (degrees; symmetry-aware) and translation errors;
* :func:`heldout_dataset` — renders (once) a navigation test set of held-out procedural instances;
* :func:`summary` / :func:`rotation_ap` — APs from navpose's one metric module
  (:mod:`navpose_core.metrics.pose_metrics`), in percent, each with its 95 % interval (``<key>_ci95``);
* :func:`paired` / :func:`verdict` — the paired difference of two policies on their matched targets (the
  same goal tensor; a costly policy's targets are a prefix of it) with its paired-bootstrap 95 % interval, and
  the finding it supports: "held" only when the interval says so;
* :func:`result_name` / :func:`write_outputs` — ``benchmarks/results/exp_<name>[_<category>].{json,md,png}``.

Convention: everything runs on the CPU with ``torch.set_num_threads(--threads)`` (default 1); all policies
navigate over the full azimuth circle (``--full-azimuth``, the default of the convergence experiment) or over the
generator's own prior (the mug: azimuth +-90 deg; ``--no-full-azimuth``, the default of the others).
"""

from __future__ import annotations

import argparse
import functools
import hashlib
import json
import math
import platform
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from navpose_core.geometry import state_rotation_error
from navpose_core.io import atomic_torch_save, atomic_write_json
from navpose_core.metrics.intervals import PairedDifference, paired_difference
from navpose_core.metrics.pose_summary import match_grid, summarize
from navpose_core.metrics.thresholds import (NORMALISED, ROTATION_THRESHOLDS_DEG, TABLE1_ROTATION_THRESHOLDS_DEG,
                                             TRANSLATION_THRESHOLDS)
from navpose_core.policies.base import NavPolicyModule
from navpose_core.policies.gd import GDPolicy
from navpose_core.policies.imitation import BCPolicy, DAggerPolicy, ImitationPolicy
from navpose_core.state import NavState

ROT_THRESHOLDS = TABLE1_ROTATION_THRESHOLDS_DEG  # the paper's Table 1 columns (10/30/60 deg)
TRANS_THRESHOLDS = TRANSLATION_THRESHOLDS[NORMALISED]

# the trained variants the experiments share: class, fixed options
VARIANTS: dict[str, tuple[type[ImitationPolicy], dict[str, Any]]] = {
    "dagger": (DAggerPolicy, {"steps": 10}),
    "bc": (BCPolicy, {"steps": 1}),
    "bc_noz": (BCPolicy, {"steps": 1, "include_latent_loss": False}),
    "dagger_aug": (DAggerPolicy, {"steps": 10, "augment": True}),
    # the direct-regression baseline: trained on the episode start only, its second input (the start rendering) is
    # constant, so the network regresses the state from the target image alone, in one step
    "regression": (BCPolicy, {"steps": 1, "start_fraction": 1.0}),
}
AUGMENT_STRENGTH = 0.5
# the SAC plugin's settings in the experiments (RL columns): 16 parallel episodes of the official horizon 5, 4 SAC
# updates per parallel step (the plugin's defaults), discount 0.5 instead of 0.8 (the eq. 3 reward compares each
# action with the best one, so the greedy policy is optimal for any discount; `benchmarks/sac_learning_curve.py` on
# the mug, 12000 steps: AP30 73 % vs 66 %, within 1.3 standard errors); relabelling and demonstrations on
SAC_KWARGS: dict[str, Any] = {"num_envs": 16, "updates_per_step": 4, "horizon": 5, "gamma": 0.5}
SAC_STEPS = 10  # navigation steps at inference, as DAgger's
POLICY_WEIGHTS = ("trained", "shipped")
# the experiment variants a shipped file replaces with --policy-weights shipped (variant -> shipped policy name)
SHIPPED_VARIANTS = {"dagger": "dagger", "bc": "bc"}
# training sizes shared by every experiment's presets (so the cached policies are shared too)
TRAIN_QUICK = {"rounds": 4, "samples_per_round": 1024, "initial_samples": 4096, "passes": 3, "full_azimuth": False,
               "sac_env_steps": 24000}
TRAIN_FULL = {"rounds": 8, "samples_per_round": 2048, "initial_samples": 16384, "passes": 4, "full_azimuth": False,
              "sac_env_steps": 96000}


# ------------------------------------------------------------------------------------------------ options
def add_common_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--generator", default="voxel", choices=("voxel", "graf", "tiny"),
                   help="voxel (shipped checkpoint), graf (the shipped GRAF car radiance field) or tiny (the core's "
                        "analytic test generator; smoke tests)")
    p.add_argument("--checkpoint", default=None,
                   help="generator checkpoint (shipped name or path; default: mug for voxel, car for graf)")
    p.add_argument("--quick", action="store_true", help="the small preset (what was run for the committed results)")
    p.add_argument("--rounds", type=int, default=None, help="BC/DAgger rounds (epochs)")
    p.add_argument("--samples-per-round", type=int, default=None, help="labelled samples per round")
    p.add_argument("--initial-samples", type=int, default=None, help="round-0 (off-policy) samples")
    p.add_argument("--passes", type=int, default=None, help="passes over the aggregate per round")
    p.add_argument("--targets", type=int, default=None, help="test targets per condition")
    p.add_argument("--seed", type=int, default=0, help="seed of training (policy) and of the targets")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    p.add_argument("--batch", type=int, default=25, help="targets per navigation batch")
    p.add_argument("--cache", default="runs/experiments", help="trained policies and rendered data (not committed)")
    p.add_argument("--results", default="benchmarks/results", help="where exp_<name>.{json,md,png} go")
    p.add_argument("--retrain", action="store_true", help="ignore cached policies and train again")
    p.add_argument("--sac-env-steps", type=int, default=None,
                   help="environment steps of the SAC plugin's training (RL columns; 0: no SAC)")
    p.add_argument("--full-azimuth", action=argparse.BooleanOptionalAction, default=None,
                   help="targets and navigation over the full azimuth circle (default: the experiment's preset)")
    p.add_argument("--policy-weights", default="trained", choices=POLICY_WEIGHTS,
                   help="trained: BC / DAgger / SAC trained with the preset (cached); shipped: the shipped policies "
                        "of the generator's checkpoint name (navpose_core/policies/checkpoints/{bc,dagger}_<name>.ckpt, "
                        "the SAC plugin's sac_<name>.ckpt; their own recipe, recorded in the results); the other "
                        "variants (regression, bc_noz, dagger_aug) are trained either way")


def resolve(args: argparse.Namespace, quick: dict[str, Any], full: dict[str, Any]) -> argparse.Namespace:
    """Fill every option left at None from the quick or the full preset."""
    preset = quick if args.quick else full
    for key, value in preset.items():
        if getattr(args, key, None) is None:
            setattr(args, key, value)
    return args


def command_line(script: str, argv: Sequence[str] | None) -> str:
    rest = list(sys.argv[1:] if argv is None else argv)
    return " ".join(["python", f"experiments/{script}"] + rest)


def setup(args: argparse.Namespace) -> None:
    git_commit()  # the commit of the code this run imported (cached; written with the results)
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)


# --------------------------------------------------------------------------------------------- generator
DEFAULT_CHECKPOINT = {"voxel": "mug", "graf": "car"}


def load_generator(args: argparse.Namespace) -> Any:
    """The experiment's generator; fills ``args.checkpoint`` with the generator's default when it was left out."""
    if args.generator == "tiny":
        from navpose_core.testing import TinyGenerator

        return TinyGenerator(image_size=16, latent_dim=2)
    if getattr(args, "checkpoint", None) is None:
        args.checkpoint = DEFAULT_CHECKPOINT[args.generator]
    if args.generator == "graf":
        from navpose_graf.generator import GrafGenerator

        return GrafGenerator(args.checkpoint)
    from navpose_voxel.generator import VoxelGenerator

    return VoxelGenerator(args.checkpoint)


def _field_digest(generator: Any) -> str:
    """8 hex digits of the GRAF field's weights: the cache key changes when the field does (not its z encoder,
    which no experiment policy reads)."""
    h = hashlib.sha1()
    for key, value in sorted(generator.nerf.state_dict().items()):
        h.update(key.encode())
        h.update(value.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:8]


def generator_tag(args: argparse.Namespace, generator: Any) -> str:
    if args.generator == "tiny":
        name = "tiny"
    elif args.generator == "graf":
        name = f"graf-{Path(str(args.checkpoint)).stem}-{_field_digest(generator)}"
    else:
        name = f"voxel-{Path(str(args.checkpoint)).stem}"
    return f"{name}-{generator.image_size}px-z{generator.latent_dim}"


# ------------------------------------------------------------------------------------------------ policies
def imitation_kwargs(args: argparse.Namespace, variant: str, seed: int) -> dict[str, Any]:
    _, fixed = VARIANTS[variant]
    kw: dict[str, Any] = {"samples_per_round": args.samples_per_round, "initial_samples": args.initial_samples,
                          "passes_per_round": args.passes, "full_azimuth": bool(args.full_azimuth), "seed": seed}
    # the options of a shipped recipe a variant is trained with (shipped_recipe_args; empty: the presets)
    kw.update(getattr(args, "recipe_options", None) or {})
    kw.update(fixed)
    if kw.get("augment"):
        kw["augment_strength"] = AUGMENT_STRENGTH
    return kw


def build_policy(generator: Any, variant: str, kwargs: dict[str, Any]) -> ImitationPolicy:
    cls, _ = VARIANTS[variant]
    policy = cls(generator, **kwargs)
    return policy


def _fit(policy: ImitationPolicy, rounds: int, root: Path) -> float:
    import lightning as L

    from navpose_core.commands.lightning import Terminated, stop_on_sigterm
    from navpose_core.data.simulator import SimulatorTargets

    start = time.perf_counter()
    trainer = L.Trainer(max_epochs=rounds, reload_dataloaders_every_n_epochs=1, inference_mode=False,
                        default_root_dir=str(root), enable_progress_bar=False, enable_model_summary=False,
                        devices=1, accelerator="cpu", logger=False, enable_checkpointing=False,
                        limit_val_batches=0)
    try:  # SIGTERM ends the run (exit 143) instead of Lightning's log-and-continue; the cache keeps what finished
        with stop_on_sigterm():
            trainer.fit(policy, datamodule=SimulatorTargets(num_targets=8, num_val_targets=0))
    except Terminated:
        raise SystemExit(143) from None
    return time.perf_counter() - start


def init_seed(variant: str, seed: int) -> int:
    """The global torch seed set right before a trained variant is built (its initial weights, and SAC's
    stochastic actions), so a training does not depend on which policies were cached or trained before it."""
    return int(hashlib.sha1(f"{variant}:{seed}".encode()).hexdigest()[:8], 16)


def generator_digest(generator: Any) -> str:
    """sha256 of the generator's weights (its state dict, in key order): what a cached policy was trained on.

    The cache key names the generator by its checkpoint's *name* (``voxel-mug-32px-z16``); a retrained checkpoint
    keeps the name, so each cache entry also records this digest and a mismatch is refused (:func:`_load_or_train`).
    """
    h = hashlib.sha256()
    state = generator.state_dict() if hasattr(generator, "state_dict") else {}
    for name, value in state.items():
        h.update(name.encode())
        if isinstance(value, Tensor):
            h.update(value.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def _cache_stem(args: argparse.Namespace, variant: str, tag: str, key: dict[str, Any]) -> Path:
    digest = hashlib.sha1(json.dumps(key, sort_keys=True).encode()).hexdigest()[:10]
    root = Path(args.cache) / "policies"
    root.mkdir(parents=True, exist_ok=True)
    return root / f"{variant}_{key['generator']}_{tag}_{digest}"


def _load_or_train(args: argparse.Namespace, policy: NavPolicyModule, stem: Path, key: dict[str, Any], label: str,
                   size: str, train: Any, log: bool = True) -> dict[str, Any]:
    """Load ``policy.network`` from ``stem.pt`` (+ ``stem.json``, its record) when cached, else ``train()`` it and
    write both (the weights atomically). Returns the record with ``cached``; leaves the policy in eval mode.

    The record holds ``generator_sha256`` (:func:`generator_digest`); a cached entry trained on other generator
    weights (a retrained checkpoint under the same name) is refused. Entries written before the digest was
    recorded have none and are loaded as they are (they were trained after the last generator retraining)."""
    network = policy.network  # type: ignore[attr-defined]
    weights, meta_path = stem.with_suffix(".pt"), stem.with_suffix(".json")
    digest = generator_digest(policy.generator)
    if weights.exists() and meta_path.exists() and not args.retrain:
        meta = {**json.loads(meta_path.read_text()), "cached": True}
        recorded = meta.get("generator_sha256")
        if recorded is not None and recorded != digest:
            raise SystemExit(f"cached {label} {weights} was trained on other generator weights (sha256 "
                             f"{recorded[:12]}..., this generator {digest[:12]}...): the checkpoint was retrained "
                             "under the same name; pass --retrain or delete that entry")
        network.load_state_dict(torch.load(weights, weights_only=True))
        if log:
            note = "" if recorded else "; no generator digest recorded (entry predates it)"
            print(f"[exp] {label} from cache {weights} (trained in {meta['train_seconds']:.0f} s{note})")
    else:
        if log:
            print(f"[exp] training {label}: {size}")
        meta = {**train(), "threads": args.threads, "key": key, "generator_sha256": digest,
                "trained_at": time.strftime("%Y-%m-%d %H:%M:%S")}
        atomic_torch_save(network.state_dict(), weights)
        atomic_write_json(meta_path, meta, sort_keys=False)
        meta["cached"] = False
        if log:
            print(f"[exp] {label} trained in {meta['train_seconds']:.0f} s -> {weights}")
    policy.eval()
    return meta


def shipped_weights(args: argparse.Namespace) -> bool:
    return getattr(args, "policy_weights", "trained") == "shipped"


def shipped_policy(args: argparse.Namespace, generator: Any, policy_name: str, refine_steps: int | None = None,
                   log: bool = True) -> tuple[NavPolicyModule, dict[str, Any]]:
    """The shipped ``policy_name`` (``dagger``, ``bc``, ``sac``) policy of the generator's checkpoint name, loaded
    with ``torch.load(weights_only=True)`` into the class and hyper-parameters the file records (``refine_steps``:
    the hybrid on the same weights). Its record holds the file, its sha256 and the provenance of its training
    (recipe, command, commit, recorded wall time as ``train_seconds``)."""
    from navpose_core.commands.common import shipped_policy_class
    from navpose_core.policies.base import generator_identity
    from navpose_core.policies.shipped import shipped_files

    cls = shipped_policy_class(policy_name)
    name = Path(str(getattr(args, "checkpoint", None) or "")).stem
    files = shipped_files(policy_name, cls) if cls is not None else {}
    if getattr(args, "generator", "voxel") not in ("voxel", "graf") or name not in files:
        raise SystemExit(f"--policy-weights shipped: no shipped {policy_name} policy for --generator "
                         f"{args.generator} --checkpoint {args.checkpoint} (shipped: {', '.join(sorted(files)) or 'none'})")
    path = files[name]
    checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    identity = generator_identity(generator)
    if checkpoint["navpose"]["generator"] != identity:
        raise SystemExit(f"shipped {path} was trained for {checkpoint['navpose']['generator']}, not {identity}")
    hparams = {k: v for k, v in dict(checkpoint["hyper_parameters"]).items() if k != "_class_path"}
    if refine_steps is not None:
        hparams["refine_steps"] = refine_steps
    policy = cls(generator, **hparams)
    policy.load_state_dict(checkpoint["state_dict"])
    policy.eval()
    provenance = json.loads(path.with_suffix(".json").read_text())
    try:
        shown = str(path.resolve().relative_to(Path(__file__).resolve().parents[1]))
    except ValueError:
        shown = str(path)
    meta = {"variant": policy_name, "source": "shipped", "file": shown,
            "file_sha256": hashlib.sha256(path.read_bytes()).hexdigest(), "recipe": provenance.get("recipe"),
            "train_seconds": float(provenance.get("wall_time_s", float("nan"))),
            "train_seconds_note": "wall time recorded in the shipped file's provenance (another machine load)",
            "train_cpu_seconds": provenance.get("cpu_time_s"),
            "train_command": provenance.get("command"), "train_commit": provenance.get("commit"),
            "labelled_samples": provenance.get("labelled_samples"), "env_steps": provenance.get("env_steps"),
            "updates": provenance.get("updates"), "cached": True}
    if log:
        print(f"[exp] {policy_name}: shipped {shown} ({provenance.get('command')})")
    return policy, meta


def has_shipped(args: argparse.Namespace, variant: str) -> bool:
    """Whether a shipped file replaces ``variant`` for this generator (the voxel shapes ship BC and DAgger, the
    GRAF car DAgger only: its BC is trained with the preset even under ``--policy-weights shipped``)."""
    from navpose_core.commands.common import shipped_policy_class
    from navpose_core.policies.shipped import shipped_files

    if getattr(args, "generator", "voxel") != "graf":
        return True  # every voxel shape ships both (a missing one, or the tiny generator, is refused by shipped_policy)
    cls = shipped_policy_class(SHIPPED_VARIANTS[variant])
    name = Path(str(getattr(args, "checkpoint", None) or "")).stem
    return cls is not None and name in shipped_files(SHIPPED_VARIANTS[variant], cls)


def shipped_recipe_text(training: dict[str, Any]) -> str:
    """One sentence on the shipped policies an experiment used (``training``: variant -> record)."""
    parts = []
    for variant, meta in training.items():
        if meta.get("source") != "shipped":
            continue
        r = meta.get("recipe") or {}
        if variant == "sac":
            size = f"{r.get('env_steps', meta.get('env_steps'))} environment steps, {meta.get('updates')} updates"
        elif not r:  # no one-stage recipe (the GRAF car's DAgger: quick run + continuation, its commands)
            size = f"{meta.get('labelled_samples')} labelled samples"
        else:
            size = (f"{r.get('initial_samples')} + {r.get('rounds')} x {r.get('samples_per_round')} samples, "
                    f"{r.get('passes_per_round')} passes")
            if r.get("round_start_fraction"):
                size += f", {100 * r['round_start_fraction']:g} % of each round's samples at the episode start"
            if r.get("lr_schedule", "constant") != "constant":
                size += (f", {r['lr_schedule']} learning rate to x{r.get('lr_floor')} at round "
                         f"{r.get('lr_schedule_rounds')}")
        cmd = meta["train_command"]
        cmd = " then ".join(f"`{c}`" for c in cmd) if isinstance(cmd, list) else f"`{cmd}`"
        parts.append(f"{variant} `{meta['file']}` ({size}; {cmd})")
    return "; ".join(parts)


# the imitation options of a shipped recipe besides its sizes (ImitationPolicy's; absent: the default)
RECIPE_OPTIONS = ("round_start_fraction", "lr_schedule", "lr_schedule_rounds", "lr_floor")


def shipped_recipe_args(args: argparse.Namespace, meta: dict[str, Any]) -> argparse.Namespace:
    """``args`` with the recipe of a shipped imitation policy (``meta``: its record): its sizes (rounds, samples
    per round, initial samples, passes) and its other imitation options (``RECIPE_OPTIONS`` the record's recipe
    holds: DAgger's episode-start fraction, the learning-rate schedule), so that a variant trained here (the
    aug-trained DAgger, BC without the z loss) differs from the shipped one in its variant's options only."""
    r = meta["recipe"]
    options = {k: r[k] for k in RECIPE_OPTIONS if k in r}
    if options.get("lr_schedule", "constant") == "constant":  # constant: the schedule's horizon and floor unused
        options = {k: v for k, v in options.items() if k not in ("lr_schedule", "lr_schedule_rounds", "lr_floor")}
    return argparse.Namespace(**{**vars(args), "rounds": r["rounds"], "samples_per_round": r["samples_per_round"],
                                 "initial_samples": r["initial_samples"], "passes": r["passes_per_round"],
                                 "recipe_options": options})


def trained_policy(args: argparse.Namespace, generator: Any, variant: str, seed: int | None = None,
                   log: bool = True) -> tuple[ImitationPolicy, dict[str, Any]]:
    """A trained BC/DAgger variant: from the cache when the same setting was trained before, else trained now;
    with ``--policy-weights shipped`` the shipped file for ``dagger`` and ``bc`` (seed 0 only: what ships).

    Returns the policy (eval mode) and its record ``{"variant", "train_seconds", "rounds", ...}``.
    """
    seed = args.seed if seed is None else seed
    if shipped_weights(args) and variant in SHIPPED_VARIANTS and has_shipped(args, variant):
        if seed != 0:
            raise SystemExit(f"--policy-weights shipped: the shipped {variant} policy is training seed 0, not {seed}")
        return shipped_policy(args, generator, SHIPPED_VARIANTS[variant], log=log)  # type: ignore[return-value]
    kwargs = imitation_kwargs(args, variant, seed)
    torch.manual_seed(init_seed(variant, seed))  # the network's initial weights: independent of what ran before
    policy = build_policy(generator, variant, kwargs)
    # every hyper-parameter of the built policy (defaults included) is part of the key: a changed default retrains
    hparams = {k: v for k, v in dict(policy.hparams).items() if isinstance(v, (int, float, str, bool, type(None)))}
    key = {"generator": generator_tag(args, generator), "variant": variant, "rounds": args.rounds, **kwargs,
           "hparams": hparams}
    stem = _cache_stem(args, variant, f"r{args.rounds}x{args.samples_per_round}_s{seed}", key)

    def train() -> dict[str, Any]:
        seconds = _fit(policy, args.rounds, Path(args.cache) / "lightning")
        return {"variant": variant, "train_seconds": seconds, "rounds": args.rounds,
                "samples_per_round": args.samples_per_round, "aggregate_size": len(policy.aggregate)}

    meta = _load_or_train(args, policy, stem, key, f"{variant} (seed {seed})",
                          f"{args.rounds} rounds x {args.samples_per_round} samples", train, log)
    return policy, meta


def trained_sac(args: argparse.Namespace, generator: Any, seed: int | None = None,
                refine_steps: int = 0) -> tuple[NavPolicyModule, dict[str, Any]] | None:
    """The SAC plugin trained for ``--sac-env-steps`` environment steps (cached like the imitation policies).

    Returns None when ``--sac-env-steps`` is 0 or the SAC plugin is not installed. ``refine_steps`` > 0 gives the
    hybrid SAC + GD on the same trained actor.
    """
    if not getattr(args, "sac_env_steps", 0):
        return None
    if shipped_weights(args):
        if (args.seed if seed is None else seed) != 0:
            raise SystemExit("--policy-weights shipped: the shipped SAC policy is training seed 0")
        return shipped_policy(args, generator, "sac", refine_steps=refine_steps)
    from navpose_core.errors import PluginError
    from navpose_core.registry import load_plugin

    try:
        cls = load_plugin("policy", "sac")
    except PluginError as exc:
        print(f"[exp] no SAC columns: {exc}")
        return None
    seed = args.seed if seed is None else seed
    kwargs = {**SAC_KWARGS, "full_azimuth": bool(args.full_azimuth), "seed": seed}
    torch.manual_seed(init_seed("sac", seed))
    policy = cls(generator, steps=SAC_STEPS, refine_steps=refine_steps, **kwargs)
    hparams = {k: v for k, v in dict(policy.hparams).items()
               if isinstance(v, (int, float, str, bool, type(None))) and k != "refine_steps"}
    key = {"generator": generator_tag(args, generator), "variant": "sac", "env_steps": args.sac_env_steps,
           "hparams": hparams}
    stem = _cache_stem(args, "sac", f"e{args.sac_env_steps}_s{seed}", key)

    def train() -> dict[str, Any]:
        start = time.perf_counter()
        policy.fit_steps(args.sac_env_steps, progress=True)
        last = policy.history[-1] if policy.history else {}
        return {"variant": "sac", "train_seconds": time.perf_counter() - start, "env_steps": args.sac_env_steps,
                "updates": int(policy.updates), "last_training_return": last.get("return")}

    meta = _load_or_train(args, policy, stem, key, f"sac (seed {seed})", f"{args.sac_env_steps} environment steps",
                          train)
    return policy, meta


def with_steps(policy: ImitationPolicy, steps: int | None = None, refine_steps: int | None = None) -> ImitationPolicy:
    """The same trained network with other inference steps T and/or GD refinement steps (the hybrid)."""
    hp = dict(policy.hparams)
    if steps is not None:
        hp["steps"] = steps
    if refine_steps is not None:
        hp["refine_steps"] = refine_steps
    hp["augment"] = False  # inference only
    clone = type(policy)(policy._generator, **hp)
    clone.network.load_state_dict(policy.network.state_dict())
    clone.eval()
    return clone


def gd_policy(generator: Any, starts: int = 1, steps: int = 50, full_azimuth: bool = True,
              patch_size: int = 0) -> GDPolicy:
    return GDPolicy(generator, steps=steps, starts=starts, full_azimuth=full_azimuth, patch_size=patch_size).eval()


def label(policy: NavPolicyModule) -> str:
    return policy.display_name


# ------------------------------------------------------------------------------------------------- targets
def simulator_goals(generator: Any, n: int, seed: int, full_azimuth: bool = True) -> NavState:
    """Goal states from the (full-azimuth) prior (the paper's targets sampled from G), seeded on the CPU."""
    prior = generator.prior().with_full_azimuth() if full_azimuth else generator.prior()
    return prior.sample(n, generator.latent_dim, generator=torch.Generator().manual_seed(10_000 + seed))


@torch.no_grad()
def render(generator: Any, states: NavState, batch: int = 50) -> Tensor:
    return torch.cat([generator.render(states.index(slice(i, i + batch))) for i in range(0, states.batch_size, batch)])


def heldout_dataset(args: argparse.Namespace, generator: Any, instances: int, views: int,
                    seed: int = 1000) -> tuple[Tensor, Tensor, dict[str, Any]]:
    """Renders of held-out procedural instances (navigation purpose), all in the test split.

    Instances come from synthesis seed ``seed`` (the shipped voxel generators were trained on seeds 0-2),
    so their shapes never entered the generator's training. Returns images (N, 3, S, S) in [-1, 1],
    ground-truth states (N, 6) and a description.
    """
    from navpose_core.data import synth as synth_mod
    from navpose_core.data.datamodule import NavposeDataset

    category = "mug" if args.generator == "tiny" else str(generator.category)
    size = int(generator.image_size)
    out = Path(args.cache) / "data" / f"{category}_nav_{size}px_seed{seed}_{instances}x{views}"
    config = synth_mod.SynthConfig(category=category, out=out, instances=instances, views=views, size=size,
                                   seed=seed, split=(0.0, 0.0, 1.0), purpose="navigation")
    start = time.perf_counter()
    synth_mod.synthesize(config, progress=False)
    ds = NavposeDataset(out, "test")
    items = [ds[i] for i in range(len(ds))]
    images = torch.stack([it["image"] for it in items])
    states = torch.stack([it["state"] for it in items])
    info = {"path": str(out), "category": category, "instances": instances, "views": views, "size": size,
            "synth_seed": seed, "purpose": "navigation", "n": len(items),
            "seconds": round(time.perf_counter() - start, 1),
            "command": f"navpose data synth --category {category} --instances {instances} --views {views} "
                       f"--size {size} --seed {seed} --split 0,0,1 --purpose navigation --out {out}"}
    return images, states, info


# ---------------------------------------------------------------------------------------------- navigation
def navigate_batches(policy: NavPolicyModule, images: Tensor, truth: Tensor, starts: NavState | None = None,
                     batch: int = 25) -> dict[str, Any]:
    """Navigate every target image; returns errors and the wall and CPU (this process's) time per image.

    ``truth`` (N, 6): ground-truth (az, el, ip, tx, ty, s); ``starts`` (N) optional start states.
    """
    policy.eval()
    symmetric = policy.prior.symmetric
    rot_err, trans_err, finals = [], [], []
    seconds = cpu = 0.0
    for i in range(0, images.shape[0], batch):
        sl = slice(i, i + batch)
        start = starts.index(sl) if starts is not None else None
        t0, c0 = time.perf_counter(), time.process_time()
        with torch.no_grad():
            final = policy.navigate(images[sl], start=start).final
        seconds += time.perf_counter() - t0
        cpu += time.process_time() - c0
        gt = truth[sl]
        finals.append(final.pose.detach().cpu())
        rot_err.append(torch.rad2deg(state_rotation_error(final.rotation, gt[:, :3], symmetric)))
        trans_err.append((final.translation - gt[:, 3:6]).norm(dim=1))
    rot, trans = torch.cat(rot_err).double(), torch.cat(trans_err).double()
    return {"rot": rot, "trans": trans, "seconds_per_image": seconds / max(1, images.shape[0]),
            "cpu_seconds_per_image": cpu / max(1, images.shape[0]), "n": int(rot.numel()), "final": torch.cat(finals)}



def navigate_each_cached(policy: NavPolicyModule, images: Tensor, truth: Tensor, cache: Path, commit: str,
                         label: str = "gd32") -> list[dict[str, Any]]:
    """Navigate every target image on its own (batch 1), each result cached as ``cache/<label>_targetNNN.json``
    (written atomically): the same call continues an interrupted run and a longer ``images`` extends it.

    For costly policies (GD-32): returns one row per target, ``{"target", "rot_err_deg", "trans_err", "final",
    "wall_s", "cpu_s", "commit", "load1"}`` (rows read from the cache keep the keys they were written with).
    """
    import os

    cache.mkdir(parents=True, exist_ok=True)
    rows = []
    for i in range(images.shape[0]):
        f = cache / f"{label}_target{i:03d}.json"
        if f.exists():
            rows.append(json.loads(f.read_text()))
            continue
        r = navigate_batches(policy, images[i:i + 1], truth[i:i + 1], None, 1)
        row = {"target": i, "rot_err_deg": float(r["rot"][0]), "trans_err": float(r["trans"][0]),
               "final": r["final"][0].tolist(), "wall_s": float(r["seconds_per_image"]),
               "cpu_s": float(r["cpu_seconds_per_image"]), "commit": commit, "load1": round(os.getloadavg()[0], 2)}
        atomic_write_json(f, row)
        rows.append(row)
        print(f"[{label}] target {i}: rot err {row['rot_err_deg']:.1f} deg, {row['cpu_s']:.1f} CPU s "
              f"({row['wall_s']:.1f} s wall)", flush=True)
    return rows


def head(result: dict[str, Any], k: int) -> dict[str, Any]:
    """A :func:`navigate_batches` result on its first ``k`` targets (a prefix of the same goal tensor)."""
    k = min(k, int(result["n"]))
    return {**result, "rot": result["rot"][:k], "trans": result["trans"][:k], "final": result["final"][:k], "n": k}


def collapsed(final_pose: Tensor) -> tuple[bool, float, float]:
    """Whether a policy ends in (nearly) the same rotation for every target: (collapsed, az spread, el spread) in
    degrees (circular spread of the azimuth, std of the elevation)."""
    az = final_pose[:, 0].double()
    r = torch.sqrt(torch.cos(az).mean() ** 2 + torch.sin(az).mean() ** 2).clamp(1e-12, 1.0)
    az_spread = math.degrees(math.sqrt(max(-2.0 * math.log(float(r)), 0.0)))
    el_spread = math.degrees(float(final_pose[:, 1].double().std())) if final_pose.shape[0] > 1 else 0.0
    return (az_spread < 5.0 and el_spread < 5.0 and final_pose.shape[0] > 2), az_spread, el_spread


def _np(x: Tensor | Any) -> Any:
    import numpy as np

    return x.detach().cpu().double().numpy() if isinstance(x, Tensor) else np.asarray(x, dtype=np.float64)


def rotation_ap(errors: Tensor, threshold: float) -> tuple[float, list[float]]:
    """AP (%) of rotation errors at ``threshold`` degrees and its 95 % Wilson interval (%), via the metric module."""
    if errors.numel() == 0:
        return float("nan"), [float("nan"), float("nan")]
    rot = _np(errors)
    s = summarize(rot, rot * 0.0, None, (float(threshold),), ())
    lo, hi = s.ap_rot_ci[float(threshold)]
    return 100.0 * s.ap_rot[float(threshold)], [100.0 * lo, 100.0 * hi]


def ap(errors: Tensor, threshold: float) -> float:
    """AP (%) of rotation errors at ``threshold`` degrees (:func:`rotation_ap` without the interval)."""
    return rotation_ap(errors, threshold)[0]


def summary(result: dict[str, Any]) -> dict[str, Any]:
    """Every AP (%) of a :func:`navigate_batches` result with its 95 % interval (``<key>_ci95``, %).

    ``table1_mean_AP_rot`` is the paper's Table 1 mean (10/30/60 deg), ``report_mean_AP_rot`` the report's
    (5/10/15/30/60 deg); ``mean_AP_trans`` is over the three translation thresholds.
    """
    rot, trans = _np(result["rot"]), _np(result["trans"])
    s = summarize(rot, trans, None, ROTATION_THRESHOLDS_DEG, TRANS_THRESHOLDS, shift_unit=NORMALISED)
    out: dict[str, Any] = {}
    for d in ROTATION_THRESHOLDS_DEG:
        out[f"AP_rot{d:g}"] = 100.0 * s.ap_rot[d]
        out[f"AP_rot{d:g}_ci95"] = [100.0 * v for v in s.ap_rot_ci[d]]
    for t in TRANS_THRESHOLDS:
        out[f"AP_trans{t:g}"] = 100.0 * s.ap_trans[t]
        out[f"AP_trans{t:g}_ci95"] = [100.0 * v for v in s.ap_trans_ci[t]]
    out["table1_mean_AP_rot"] = 100.0 * s.table1_mean_ap_rot
    out["table1_mean_AP_rot_ci95"] = [100.0 * v for v in s.table1_mean_ap_rot_ci]
    out["report_mean_AP_rot"] = 100.0 * s.mean_ap_rot
    out["report_mean_AP_rot_ci95"] = [100.0 * v for v in s.mean_ap_rot_ci]
    out["mean_AP_trans"] = 100.0 * s.mean_ap_trans
    out["mean_AP_trans_ci95"] = [100.0 * v for v in s.mean_ap_trans_ci]
    out["rot_err_median_deg"] = s.median_rot_err_deg
    out["trans_err_mean"] = s.mean_trans_err
    out["seconds_per_image"] = float(result["seconds_per_image"])
    out["cpu_seconds_per_image"] = float(result.get("cpu_seconds_per_image", float("nan")))
    out["n"] = int(result["n"])
    return out


def per_target(result: dict[str, Any], key: str) -> Any:
    """Per-target values whose mean is the AP ``key`` of :func:`summary` (fractions; (N,) or (N, K) hits)."""
    rot, trans = _np(result["rot"]), _np(result["trans"])
    rts, tts = ROTATION_THRESHOLDS_DEG, TRANS_THRESHOLDS
    hits = match_grid(rot, trans, list(rts) + [math.inf], list(tts) + [math.inf])  # (D + 1, S + 1, N)
    if key.startswith("AP_rot"):
        return hits[rts.index(float(key[len("AP_rot"):])), -1]
    if key.startswith("AP_trans"):
        return hits[-1, tts.index(float(key[len("AP_trans"):]))]
    if key == "table1_mean_AP_rot":
        return hits[[rts.index(d) for d in TABLE1_ROTATION_THRESHOLDS_DEG], -1].T
    if key == "report_mean_AP_rot":
        return hits[: len(rts), -1].T
    if key == "mean_AP_trans":
        return hits[-1, : len(tts)].T
    raise KeyError(f"no per-target form of {key!r}")


def paired(a: dict[str, Any] | Any, b: dict[str, Any] | Any, key: str = "") -> PairedDifference:
    """``a - b`` of AP ``key`` on the targets both saw (the first min(n_a, n_b) of the same goal tensor: the
    experiments give a costly policy a prefix of the others' targets), with its paired-bootstrap interval.
    Fractions; ``a``/``b`` are :func:`navigate_batches` results or (N,) / (N, K) per-target values."""
    va = per_target(a, key) if isinstance(a, dict) else _np(a)
    vb = per_target(b, key) if isinstance(b, dict) else _np(b)
    n = min(va.shape[0], vb.shape[0])
    return paired_difference(va[:n], vb[:n])


def fmt_ap(s: dict[str, Any], key: str, digits: int = 1) -> str:
    """``42.5 [30.1, 55.0]``: an AP of :func:`summary` with its 95 % interval."""
    lo, hi = s[f"{key}_ci95"]
    return f"{s[key]:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


MIN_MATCHED_TARGETS = 10  # below this a percentile bootstrap is too coarse to decide anything


def verdict(diff: PairedDifference, margin: float = 0.0) -> str:
    """The finding "a - b > -margin" (percentage points; margin 0: "a is better than b", margin 2: "a is at
    least as good as b, within 2 points") as the paired interval supports it: **held** when the whole interval
    lies above ``-margin``, **not held** when it lies below, **not resolved** when it straddles, or when fewer
    than :data:`MIN_MATCHED_TARGETS` matched targets back it."""
    m = margin / 100.0
    if diff.n < MIN_MATCHED_TARGETS:
        return f"not resolved ({diff.n} matched targets; at least {MIN_MATCHED_TARGETS} needed)"
    if diff.low > -m:
        return "held"
    if diff.high < -m:
        return "not held"
    return "not resolved"


def diff_text(diff: PairedDifference) -> str:
    return (f"{100 * diff.difference:+.1f} points [{100 * diff.low:+.1f}, {100 * diff.high:+.1f}] "
            f"on {diff.n} matched targets")


# -------------------------------------------------------------------------------------------------- output
@functools.lru_cache(maxsize=1)
def git_commit() -> str:
    """The commit the experiment ran on (``unknown`` outside a git checkout); ``+dirty`` with local changes.

    Read once per process, at :func:`setup` (the code an experiment imported), not when its results are written:
    a run of half an hour would otherwise name whatever was committed while it ran."""
    import subprocess

    root = Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True,
                              cwd=root).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                               text=True, check=True, cwd=root).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def machine() -> dict[str, Any]:
    return {"platform": platform.platform(), "python": platform.python_version(), "torch": torch.__version__,
            "threads": torch.get_num_threads()}


def result_name(args: argparse.Namespace, generator: Any, base: str) -> str:
    """The results name of an experiment: ``base`` for the default generator (the shipped voxel mug, and the tiny
    smoke-test generator), ``base_<category>`` for every other voxel checkpoint (``table1_laptop``)."""
    if args.generator == "tiny":
        return base
    category = str(getattr(generator, "category", "") or Path(str(args.checkpoint)).stem)
    return base if category == "mug" else f"{base}_{category}"


def write_outputs(args: argparse.Namespace, name: str, result: dict[str, Any], markdown: list[str],
                  figure: Any | None) -> dict[str, Path]:
    res = Path(args.results)
    res.mkdir(parents=True, exist_ok=True)
    paths = {"json": res / f"exp_{name}.json", "md": res / f"exp_{name}.md"}
    result = {**result, "machine": machine()}
    result.setdefault("commit", git_commit())
    paths["json"].write_text(json.dumps(result, indent=2, default=_jsonable) + "\n")
    paths["md"].write_text("\n".join(with_commit_line(markdown, str(result["commit"]))).rstrip() + "\n")
    if figure is not None:
        paths["png"] = res / f"exp_{name}.png"
        figure.savefig(paths["png"], dpi=110, bbox_inches="tight")
        import matplotlib.pyplot as plt

        plt.close(figure)
    for p in paths.values():
        print(f"[exp] wrote {p}")
    return paths


def with_commit_line(markdown: list[str], commit: str) -> list[str]:
    """The markdown with a ``Commit:`` line after its ``Command:`` line (unless it names its commit already)."""
    if any(line.startswith("Commit:") for line in markdown):
        return list(markdown)
    out: list[str] = []
    for line in markdown:
        out.append(line)
        if line.startswith("Command:"):
            out += ["", f"Commit: `{commit}`."]
    return out


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, Tensor):
        return obj.tolist()
    if isinstance(obj, Path):
        return str(obj)
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")


def pyplot() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def md_table(header: Sequence[str], rows: Sequence[Sequence[Any]], align_first_left: bool = True) -> list[str]:
    def fmt(v: Any) -> str:
        if isinstance(v, float):
            return "–" if math.isnan(v) else f"{v:.1f}"
        return str(v)

    lines = ["| " + " | ".join(header) + " |",
             "|" + "|".join(["---"] + ["---:"] * (len(header) - 1)) + "|" if align_first_left
             else "|" + "|".join(["---:"] * len(header)) + "|"]
    lines += ["| " + " | ".join(fmt(v) for v in row) + " |" for row in rows]
    return lines


def honest_notes(args: argparse.Namespace, generator: Any) -> list[str]:
    seeds = str(getattr(args, "train_seeds", None) or args.seed).split(",")
    seed_text = "one training seed" if len(seeds) == 1 else f"{len(seeds)} training seeds"
    if getattr(args, "generator", "voxel") == "graf":
        simulator = ("navpose's CPU-sized GRAF radiance field (posed auto-decoder training, "
                     f"{generator.image_size} px, z = {generator.latent_dim}) trained on procedural synthetic car "
                     "instances, not GRAF's 64 px GAN on the CARLA cars")
    else:
        simulator = ("navpose's CPU-sized voxel generator "
                     f"({generator.image_size} px, z = {generator.latent_dim}) trained on procedural synthetic "
                     f"{getattr(generator, 'category', 'mug')} instances, not Chen et "
                     "al.'s 64 px GPU model on ShapeNet/NOCS renders")
    if shipped_weights(args):
        training = ("the policies are navpose's shipped BC / DAgger / SAC files (`--policy-weights shipped`, one "
                    "training seed, trained for minutes on a shared 2-core CPU with their own recipe; the other "
                    "variants trained here, with the sizes named above)")
    else:
        training = (f"the policies are trained for minutes on a shared 2-core CPU ({args.rounds} rounds x "
                    f"{args.samples_per_round} samples, {seed_text})")
    return [
        f"Differences from the paper (all experiments): the simulator is {simulator}; {training} instead of hours on a "
        "GPU with 10 seeds; a few dozen targets per condition instead of thousands, so every AP carries its 95 % "
        "interval (Wilson; bootstrap over targets for means) and every finding the paired-bootstrap 95 % "
        "interval of its difference on matched targets (\"held\" only when the interval excludes the "
        "opposite); GD uses navpose's default SSIM+L1 image loss "
        "(no VGG weights can be downloaded here), not the perceptual loss.",
    ]
