"""Why GD's translation is worse on held-out renders than on simulator targets (issue 16 item 5, after the scale fix).

For one generator, on the 48 held-out navigation renders of ``benchmarks/generator_scale.py --part heldout`` and on
48 simulator targets (the same seeds), single-start GD (50 steps, Chen's learning rates) from several starts, with
per-target records (the (tx, ty, s) residual, the rotation error, the final image loss):

* ``mean``: the policy's default start (the mean pose, z = 0): the figure of ``generator_scale_heldout.md``;
* ``true_rot``: the true rotation, the mean translation and z = 0, everything free (a rotation-correct start);
* ``true_rot_frozen``: the same with the rotation held at the truth (learning rates 0): translation and z only;
* ``true_pose_frozen``: the true rotation and translation, z = 0, rotation held: how far the loss's optimum
  lies from the true translation.

``--variants`` runs GD variants per start on the same targets, paired against the first (``parse_variant``):
``last`` (the state after the last update: GD before it returned its best state), ``moments`` / ``momentsfg``
((tx, ty, s) initialised from the target's silhouette moments, ``navpose_core.descent.silhouette_translation``),
``warmupK`` (K translation-only steps first), ``cosineD`` / ``stepD`` (translation learning-rate decay in the last
D steps), ``lrtX`` (translation learning rates times X), ``polish`` / ``polishmask`` ((tx, ty, s) re-set after GD
from the silhouette moments at GD's final rotation and z), ``startsN`` (GD-N: N starts and Chen et al.'s vote),
joined with ``+``.

Reported per start and set: mean AP trans (0.02 / 0.05 / 0.1, normalised (tx, ty, s) units) with a bootstrap 95 %
interval over targets, each threshold's AP, the same on the targets whose rotation converged (< 30 deg), and
paired differences between starts on the same targets; held-out minus simulator differences are unpaired (other
targets) and get an unpaired bootstrap interval. Part ``centroid`` compares the silhouette centroid of the
generator at the true state (z = E(x) and z = 0) with the render's, per target, on the held-out renders and on
centred renders of the generator's own training instances.

    OMP_NUM_THREADS=1 python benchmarks/heldout_translation.py --checkpoint mug --starts mean,true_rot
    OMP_NUM_THREADS=1 python benchmarks/heldout_translation.py --checkpoint mug --starts mean --no-centroid \
        --variants default,last,moments,warmup10,cosine20 --tag variants
    python benchmarks/heldout_translation.py --compare BEFORE.json AFTER.json OUT.md   # paired, same targets

Results: ``benchmarks/results/heldout_translation_<checkpoint>[_<tag>].{json,md}``.
"""

from __future__ import annotations

import argparse
import json
import platform
import shlex
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _provenance import git_commit  # noqa: E402
from generator_scale import TRANS_THRESHOLDS, centred_pairs  # noqa: E402

from navpose_core.descent import (GDConfig, build_loss, gradient_descent, multi_starts,  # noqa: E402
                                  silhouette_translation, vote)
from navpose_core.metrics.thresholds import ROTATION_THRESHOLDS_DEG  # noqa: E402
from navpose_core.geometry import state_rotation_error  # noqa: E402
from navpose_core.state import NavState  # noqa: E402

STARTS = ("mean", "true_rot", "true_rot_frozen", "true_pose_frozen")
REPS = 2000


def per_target_score(trans: np.ndarray) -> np.ndarray:
    """Each target's share of the mean AP trans (mean over thresholds of err <= thr), in %."""
    return np.mean([(trans <= t) for t in TRANS_THRESHOLDS], axis=0) * 100.0


def per_target_rot_score(rot_deg: np.ndarray) -> np.ndarray:
    """Each target's share of the report's mean AP rot (mean over 5/10/15/30/60 deg of err <= thr), in %."""
    return np.mean([(rot_deg <= t) for t in ROTATION_THRESHOLDS_DEG], axis=0) * 100.0


def parse_variant(variant: str, config: GDConfig) -> tuple[GDConfig, str, str, int]:
    """A variant name (tokens joined by '+': ``default``, ``last``, ``moments`` (silhouette-moment start from the
    target's mask where one exists), ``momentsfg`` (from the target's foreground, as the reference's), ``warmupK``,
    ``cosineD``, ``stepD``, ``lrtX`` (translation and scale learning rates times X), ``polish`` / ``polishmask``
    ((tx, ty, s) after GD re-set from the silhouette moments of the target against the generator at GD's final
    rotation and z: foreground / mask), ``startsN`` (N starts, azimuths spread, Chen et al.'s vote, as GD-N) ->
    (GD config, moment start, moment polish: ``""``, ``"mask"`` or ``"fg"``, starts)."""
    moments = polish = ""
    starts = 1
    for tok in variant.split("+"):
        if tok == "default":
            continue
        if tok == "last":
            config = config.replace(return_best=False)
        elif tok == "moments":
            moments = "mask"
        elif tok == "momentsfg":
            moments = "fg"
        elif tok == "polish":
            polish = "fg"
        elif tok == "polishmask":
            polish = "mask"
        elif tok.startswith("starts"):
            starts = int(tok[6:])
        elif tok.startswith("warmup"):
            config = config.replace(translation_warmup=int(tok[6:]))
        elif tok.startswith("cosine"):
            config = config.replace(translation_decay="cosine", decay_steps=int(tok[6:]))
        elif tok.startswith("step"):
            config = config.replace(translation_decay="step", decay_steps=int(tok[4:]))
        elif tok.startswith("lrt"):
            f = float(tok[3:])
            config = config.replace(lr_translation=config.lr_translation * f, lr_scale=config.lr_scale * f)
        else:
            raise SystemExit(f"unknown variant token {tok!r} in {variant!r}")
    return config, moments, polish, starts


def ci(values: np.ndarray, seed: int = 0) -> list[float]:
    """Bootstrap 95 % interval of the mean over targets."""
    if len(values) == 0:
        return [float("nan"), float("nan")]
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(values), size=(REPS, len(values)))
    return np.percentile(values[idx].mean(1), [2.5, 97.5]).round(4).tolist()


def unpaired_ci(a: np.ndarray, b: np.ndarray, seed: int = 0) -> list[float]:
    rng = np.random.default_rng(seed)
    ia = rng.integers(0, len(a), size=(REPS, len(a)))
    ib = rng.integers(0, len(b), size=(REPS, len(b)))
    return np.percentile(a[ia].mean(1) - b[ib].mean(1), [2.5, 97.5]).round(4).tolist()


def summary(rec: dict[str, list[float]]) -> dict[str, object]:
    trans, rot = np.array(rec["trans"]), np.array(rec["rot_deg"])
    score = per_target_score(trans)
    ok = rot <= 30.0
    rscore = per_target_rot_score(rot)
    out: dict[str, object] = {"n": int(len(trans)), "mean_AP_trans": float(score.mean()), "mean_AP_trans_ci95": ci(score),
                              "mean_AP_rot": float(rscore.mean()), "mean_AP_rot_ci95": ci(rscore),
                              "AP_rot30": float(ok.mean() * 100),
                              "rot_failed": {"n": int((~ok).sum()),
                                             "mean_AP_trans": float(score[~ok].mean()) if (~ok).any() else float("nan"),
                                             "mean_AP_trans_ci95": ci(score[~ok])},
                              "median_trans": float(np.median(trans)),
                              "median_abs_txy": float(np.median(np.abs(np.array([rec["dtx"], rec["dty"]])))),
                              "median_abs_s": float(np.median(np.abs(rec["ds"]))),
                              "rot_converged": {"n": int(ok.sum()), "mean_AP_trans": float(score[ok].mean()) if ok.any() else float("nan"),
                                                "mean_AP_trans_ci95": ci(score[ok]),
                                                "median_trans": float(np.median(trans[ok])) if ok.any() else float("nan")}}
    for t in TRANS_THRESHOLDS:
        out[f"AP_t{t}"] = float((trans <= t).mean() * 100)
        out["rot_converged"][f"AP_t{t}"] = float((trans[ok] <= t).mean() * 100) if ok.any() else float("nan")  # type: ignore[index]
    return out


def run_gd(gen, targets: torch.Tensor, truth: torch.Tensor, start: str, config: GDConfig, prior,
           z0: str = "zero", masks: torch.Tensor | None = None, moments: str = "",
           polish: str = "", starts: int = 1) -> dict[str, list[float]]:
    """GD from ``start`` on (B, 3, S, S) targets with true (B, 6) poses; per-target records. ``moments`` ``"mask"``:
    (tx, ty, s) start from the target's silhouette moments (``masks`` where given, else the target's foreground),
    ``"fg"``: from the foreground always; ``polish`` the same for the translation after GD (at GD's final
    rotation and z); ``starts`` > 1: multi-start GD with Chen et al.'s vote (GD-N's layout and selection)."""
    n = targets.shape[0]
    base = prior.initial_state(n, gen.latent_dim)
    if z0 == "encoder":
        with torch.no_grad():
            base = prior.clamp(NavState(base.rotation, base.translation, gen.encode(targets)))
    rotation, translation = base.rotation.clone(), base.translation.clone()
    if start != "mean":
        rotation = truth[:, :3].clone()
    if start == "true_pose_frozen":
        translation = truth[:, 3:6].clone()
    init = NavState(rotation, translation, base.latent.clone())
    if moments and start in ("mean", "true_rot"):
        init = silhouette_translation(gen, targets, init, prior, masks if moments == "mask" else None)
    cfg = config
    if start.endswith("_frozen"):
        cfg = config.replace(lr_azimuth=0.0, lr_elevation=0.0, lr_inplane=0.0)
    finals, losses = [], []
    loss_fn = build_loss(cfg)
    chunk = 24 if starts == 1 else max(1, 48 // starts)
    for i in range(0, n, chunk):
        sl = slice(i, i + chunk)
        if starts == 1:
            res = gradient_descent(gen, targets[sl], init.index(sl), cfg, prior, 0, final_image_loss=True, loss_fn=loss_fn)
            finals.append(res.state)
            losses.append(res.final_image_loss)
            continue
        ms = multi_starts(init.index(sl), prior, starts, 0.5, 0)
        tg = targets[sl].repeat_interleave(starts, 0)
        res = gradient_descent(gen, tg, ms, cfg, prior, 0, loss_fn=loss_fn)
        picked = vote(res.state, res.loss, starts, prior.symmetric)
        finals.append(picked)
        with torch.no_grad():
            losses.append(loss_fn(gen.render(picked), targets[sl]))
    final = NavState.cat(finals)
    if polish:
        final = silhouette_translation(gen, targets, final, prior, masks if polish == "mask" else None)
        with torch.no_grad():
            losses = [loss_fn(gen.render(final), targets)]
    res_t = final.translation - truth[:, 3:6]
    rot = torch.rad2deg(state_rotation_error(final.rotation, truth[:, :3], prior.symmetric))
    init_t = init.translation - truth[:, 3:6]
    return {"dtx": res_t[:, 0].tolist(), "dty": res_t[:, 1].tolist(), "ds": res_t[:, 2].tolist(),
            "trans": res_t.norm(dim=1).tolist(), "rot_deg": rot.tolist(), "final_loss": torch.cat(losses).tolist(),
            "init_trans": init_t.norm(dim=1).tolist(), "init_ds": init_t[:, 2].tolist()}


def training_targets(gen, prior, n: int = 48) -> tuple[torch.Tensor, torch.Tensor]:
    """Navigation targets of the generator's own training instances: centred renders made exactly like its training
    data (``scripts/synth_data.py``, 64 px resized), warped by (in-plane, tx, ty, s) drawn from the prior."""
    from navpose_core.warp import similarity_warp

    seed = {"mug": 0, "laptop": 1, "bottle": 2}.get(str(gen.category), 0)
    rows = list(centred_pairs(str(gen.category), gen.image_size, list(range(0, 48, 2)), n // 24, seed,
                              azimuth="navigation"))
    images = torch.stack([r[2] for r in rows])
    warp = prior.sample(len(rows), gen.latent_dim, generator=torch.Generator().manual_seed(20_000)).as_vector()[:, :6]
    truth = torch.cat([torch.tensor([[r[0], r[1]] for r in rows]), warp[:, 2:6]], 1).float()
    return similarity_warp(images, truth[:, 2], truth[:, 3:6]), truth


def heldout_targets(gen, args: argparse.Namespace) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    from navpose_core.data import synth as synth_mod
    from navpose_core.data.datamodule import NavposeDataset

    category, size = str(gen.category), int(gen.image_size)
    light = "" if args.lighting == 1.0 else f"_light{args.lighting:g}"
    out = Path(args.cache) / f"{category}_nav_{size}px_seed1000_12x4{light}"
    synth_mod.synthesize(synth_mod.SynthConfig(category=category, out=out, instances=12, views=4, size=size,
                                               seed=1000, split=(0.0, 0.0, 1.0), purpose="navigation",
                                               lighting=args.lighting), progress=False)
    ds = NavposeDataset(out, "test")
    items = [ds[i] for i in range(len(ds))]
    return (torch.stack([it["image"] for it in items]), torch.stack([it["state"] for it in items]).float(),
            torch.stack([it["mask"] for it in items]))


def centroid(images: torch.Tensor, masks: torch.Tensor | None = None) -> torch.Tensor:
    """(B, 2) silhouette centroid (x, y) in normalised coordinates (align_corners=True); silhouette = the mask or
    the pixels at least 10 % darker than the white background."""
    w = masks[:, 0] if masks is not None else (((1.0 - images.mean(1)) / 2.0) > 0.05).float()
    g = torch.linspace(-1.0, 1.0, images.shape[-1])
    total = w.flatten(1).sum(1).clamp_min(1.0)
    return torch.stack([(w * g[None, None, :]).flatten(1).sum(1) / total, (w * g[None, :, None]).flatten(1).sum(1) / total], 1)


def centroid_part(gen, images: torch.Tensor, truth: torch.Tensor, masks: torch.Tensor, args) -> dict[str, object]:
    """Generator-at-truth minus render silhouette centroids (normalised units), held-out and training renders."""
    out: dict[str, object] = {}
    with torch.no_grad():
        z = gen.encode(images)
        for name, lat in (("z=E(x)", z), ("z=0", torch.zeros_like(z))):
            g = gen.render(NavState(truth[:, :3], truth[:, 3:6], lat))
            d = (centroid(g) - centroid(images)).numpy()
            dm = (centroid(g) - centroid(images, masks)).numpy()
            out[f"heldout {name}"] = {"mean_dx": float(d[:, 0].mean()), "mean_dy": float(d[:, 1].mean()),
                                      "mean_dx_ci95": ci(d[:, 0]), "mean_dy_ci95": ci(d[:, 1]),
                                      "mean_abs_dx": float(np.abs(d[:, 0]).mean()), "mean_abs_dy": float(np.abs(d[:, 1]).mean()),
                                      "median_norm": float(np.median(np.linalg.norm(d, axis=1))),
                                      "vs_dataset_mask_mean_dx": float(dm[:, 0].mean()), "vs_dataset_mask_mean_dy": float(dm[:, 1].mean())}
        # the generator's own training instances, centred (s = 1, t = 0), made like its training data
        seed = {"mug": 0, "laptop": 1, "bottle": 2}.get(str(gen.category), 0)
        rows = []
        for az, el, real, _direct in centred_pairs(str(gen.category), gen.image_size, list(range(0, 48, 3)), 2, seed):
            zt = gen.encode(real[None])
            g = gen.render(NavState(torch.tensor([[az, el, 0.0]]), torch.tensor([[0.0, 0.0, 1.0]]), zt))
            rows.append((centroid(g) - centroid(real[None]))[0].numpy())
        d = np.array(rows)
        out["training z=E(x)"] = {"n": int(len(d)), "mean_dx": float(d[:, 0].mean()), "mean_dy": float(d[:, 1].mean()),
                                  "mean_dx_ci95": ci(d[:, 0]), "mean_dy_ci95": ci(d[:, 1]),
                                  "mean_abs_dx": float(np.abs(d[:, 0]).mean()), "mean_abs_dy": float(np.abs(d[:, 1]).mean()),
                                  "median_norm": float(np.median(np.linalg.norm(d, axis=1)))}
    return out


def compare(before: Path, after: Path, out: Path) -> None:
    """Paired differences (after - before) of mean AP trans per start and set, on the same targets (the same seeds:
    the same instances and poses; e.g. the held-out renders before and after a renderer fix)."""
    a, b = json.loads(before.read_text()), json.loads(after.read_text())
    lines = [f"# Held-out translation: {after.name} vs {before.name}, paired on the same targets", "",
             f"Before: `{a['command']}` on {a['commit']}; after: `{b['command']}` on {b['commit']} (1 thread, shared "
             "2-core CPU). Mean AP trans (%, 0.02 / 0.05 / 0.1) with bootstrap 95 % intervals; the difference is paired "
             "over targets.", "", "| start | set | n | before | after | after - before [95 % CI] | mean (dtx, dty, ds) "
             "before | after |", "|---|---|---:|---|---|---|---|---|"]
    for start, sets in b["records"].items():
        for name, rec in sets.items():
            old = a["records"].get(start, {}).get(name)
            if old is None or len(old["trans"]) != len(rec["trans"]):
                continue
            x, y = per_target_score(np.array(old["trans"])), per_target_score(np.array(rec["trans"]))
            cx, cy, cd = ci(x), ci(y), ci(y - x)
            mb = np.array([old["dtx"], old["dty"], old["ds"]]).mean(1).round(4).tolist()
            ma = np.array([rec["dtx"], rec["dty"], rec["ds"]]).mean(1).round(4).tolist()
            lines.append(f"| {start} | {name} | {len(x)} | {x.mean():.1f} [{cx[0]:.1f}, {cx[1]:.1f}] | {y.mean():.1f} "
                         f"[{cy[0]:.1f}, {cy[1]:.1f}] | {(y - x).mean():+.1f} [{cd[0]:+.1f}, {cd[1]:+.1f}] | {mb} | {ma} |")
    out.write_text("\n".join(lines + [""]))
    print("\n".join(lines))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", default="mug")
    p.add_argument("--starts", default="mean,true_rot,true_rot_frozen,true_pose_frozen")
    p.add_argument("--sets", default="heldout,simulator")
    p.add_argument("--steps", type=int, default=50)
    p.add_argument("--loss", default="ssim_l1")
    p.add_argument("--loss-options", default="{}", help="JSON options of the loss")
    p.add_argument("--lr-latent", type=float, default=None)
    p.add_argument("--lighting", type=float, default=1.0, help="held-out renders' lighting variation (navpose data synth --lighting)")
    p.add_argument("--z0", choices=("zero", "encoder"), default="zero", help="GD's start z: 0 (the policy's) or E(x)")
    p.add_argument("--variants", default="default",
                   help="comma-separated GD variants run per start on the same targets (see parse_variant), e.g. "
                        "default,last,moments,warmup10,cosine20,moments+cosine20; paired against the first")
    p.add_argument("--no-centroid", action="store_true")
    p.add_argument("--baseline", default=None,
                   help="an earlier results JSON of the same checkpoint and sets: its records of --baseline-key come "
                        "first (the paired baseline) instead of being re-run (GD is deterministic on these targets)")
    p.add_argument("--baseline-key", default="mean")
    p.add_argument("--cache", default="runs/generator_scale")
    p.add_argument("--tag", default="")
    p.add_argument("--results", default="benchmarks/results")
    p.add_argument("--compare", nargs=3, metavar=("BEFORE_JSON", "AFTER_JSON", "OUT_MD"), default=None,
                   help="only write the paired comparison of two earlier results files")
    args = p.parse_args(argv)
    if args.compare:
        compare(Path(args.compare[0]), Path(args.compare[1]), Path(args.compare[2]))
        return 0
    commit = git_commit()
    torch.set_num_threads(1)
    from navpose_voxel.generator import VoxelGenerator

    gen = VoxelGenerator(args.checkpoint)
    prior = gen.prior()
    images, truth, masks = heldout_targets(gen, args)
    goal = prior.sample(images.shape[0], gen.latent_dim, generator=torch.Generator().manual_seed(10_000))
    with torch.no_grad():
        sim_images = gen.render(goal)
    sets = {"heldout": (images, truth, masks), "simulator": (sim_images, goal.as_vector()[:, :6].float(), None)}
    if "training" in args.sets.split(","):
        sets["training"] = (*training_targets(gen, prior), None)
    config = GDConfig(steps=args.steps, loss=args.loss, loss_options=json.loads(args.loss_options))
    if args.lr_latent is not None:
        config = config.replace(lr_latent=args.lr_latent)
    records: dict[str, dict[str, dict[str, list[float]]]] = {}
    seconds: dict[str, float] = {}
    variants = {}
    for variant in args.variants.split(","):
        variants[variant] = parse_variant(variant, config)
    for start in args.starts.split(","):
        if start not in STARTS:
            raise SystemExit(f"unknown start {start!r}; choose from {', '.join(STARTS)}")
        for variant, (cfg, moments, polish, nstarts) in variants.items():
            key = start if variant == "default" else f"{start}:{variant}"
            for name in args.sets.split(","):
                im, tr, mk = sets[name]
                t0, c0 = time.perf_counter(), time.process_time()
                records.setdefault(key, {})[name] = run_gd(gen, im, tr, start, cfg, prior, args.z0, mk, moments,
                                                             polish, nstarts)
                seconds[f"{key}/{name}"] = round(time.perf_counter() - t0, 1)
                seconds[f"{key}/{name} cpu"] = round(time.process_time() - c0, 1)
                print(key, name, seconds[f"{key}/{name}"], "s", flush=True)
    baseline_note = ""
    if args.baseline:
        old = json.loads(Path(args.baseline).read_text())
        records = {args.baseline_key: old["records"][args.baseline_key], **records}
        baseline_note = (f" The first row's records ({args.baseline_key}) come from `{args.baseline}` (`{old['command']}` "
                         f"on {old['commit']}), the same targets.")
    summaries = {s: {n: summary(r) for n, r in v.items()} for s, v in records.items()}
    paired: dict[str, object] = {}
    starts = list(records)
    for name in args.sets.split(","):
        base = per_target_score(np.array(records[starts[0]][name]["trans"]))
        base_r = per_target_rot_score(np.array(records[starts[0]][name]["rot_deg"]))
        for s in starts[1:]:
            other = per_target_score(np.array(records[s][name]["trans"]))
            other_r = per_target_rot_score(np.array(records[s][name]["rot_deg"]))
            paired[f"{name}: {s} - {starts[0]}"] = {"diff": float((other - base).mean()), "ci95": ci(other - base),
                                                   "rot_diff": float((other_r - base_r).mean()),
                                                   "rot_ci95": ci(other_r - base_r)}
    if {"heldout", "simulator"} <= set(args.sets.split(",")):
        for s in starts:
            h = per_target_score(np.array(records[s]["heldout"]["trans"]))
            m = per_target_score(np.array(records[s]["simulator"]["trans"]))
            paired[f"{s}: heldout - simulator (unpaired)"] = {"diff": float(h.mean() - m.mean()), "ci95": unpaired_ci(h, m)}
    cent = {} if args.no_centroid else centroid_part(gen, images, truth, masks, args)
    command = "OMP_NUM_THREADS=1 python benchmarks/heldout_translation.py " + shlex.join(sys.argv[1:] if argv is None else argv)
    result = {"command": command, "commit": commit, "checkpoint": args.checkpoint, "settings": vars(args),
              "machine": {"threads": 1, "platform": platform.platform(), "torch": torch.__version__,
                          "note": "2-core CPU shared with other jobs (load ~2-6)"},
              "seconds": seconds, "summary": summaries, "differences": paired, "centroid": cent, "records": records}
    stem = f"heldout_translation_{args.checkpoint}{('_' + args.tag) if args.tag else ''}"
    res = Path(args.results)
    res.mkdir(parents=True, exist_ok=True)
    (res / f"{stem}.json").write_text(json.dumps(result, indent=1))
    lines = [f"# Held-out translation diagnosis: {args.checkpoint}", "",
             f"Command: `{command}` on commit {commit} (1 thread, shared 2-core CPU). GD {args.steps} steps, loss "
             f"{args.loss} {args.loss_options}. APs in % with bootstrap 95 % intervals over targets; translation "
             "thresholds 0.02 / 0.05 / 0.1 on the (tx, ty, s) residual (normalised image units)." + baseline_note, "",
             "Mean AP rot: the report's mean over 5/10/15/30/60 deg. Variants (start:variant): `last` = the state "
             "after the last update (the old return), `moments` = (tx, ty, s) from the target's silhouette moments "
             "(held-out: the dataset mask; simulator: the foreground), `warmupK` = K translation-only steps first, "
             "`cosineD` / `stepD` = translation learning-rate decay in the last D steps, `lrtX` = translation "
             "learning rates times X (`navpose_core.descent.GDConfig`), `polish` = (tx, ty, s) re-set after GD from the "
             "silhouette moments at GD's final rotation and z (foreground; `polishmask`: the dataset mask), `startsN` = "
             "GD-N (N starts, azimuths spread, Chen et al.'s vote; N times the compute).", "",
             "| start | set | n | mean AP trans [95 % CI] | mean AP rot [95 % CI] | AP t0.02 | AP t0.05 | AP t0.1 | AP rot30 "
             "| median t err | rot < 30: n | rot < 30: mean AP trans [95 % CI] | rot < 30: AP t0.02 / 0.05 / 0.1 | "
             "rot >= 30: mean AP trans [95 % CI] |",
             "|---|---|---:|---|---|---:|---:|---:|---:|---:|---:|---|---|---|"]
    for s, v in summaries.items():
        for n, h in v.items():
            rc, rf = h["rot_converged"], h["rot_failed"]
            lines.append(f"| {s} | {n} | {h['n']} | {h['mean_AP_trans']:.1f} [{h['mean_AP_trans_ci95'][0]:.1f}, "
                         f"{h['mean_AP_trans_ci95'][1]:.1f}] | {h['mean_AP_rot']:.1f} [{h['mean_AP_rot_ci95'][0]:.1f}, "
                         f"{h['mean_AP_rot_ci95'][1]:.1f}] | {h['AP_t0.02']:.1f} | {h['AP_t0.05']:.1f} | {h['AP_t0.1']:.1f} | "
                         f"{h['AP_rot30']:.1f} | {h['median_trans']:.4f} | {rc['n']} | {rc['mean_AP_trans']:.1f} "
                         f"[{rc['mean_AP_trans_ci95'][0]:.1f}, {rc['mean_AP_trans_ci95'][1]:.1f}] | "
                         f"{rc['AP_t0.02']:.1f} / {rc['AP_t0.05']:.1f} / {rc['AP_t0.1']:.1f} | {rf['mean_AP_trans']:.1f} "
                         f"[{rf['mean_AP_trans_ci95'][0]:.1f}, {rf['mean_AP_trans_ci95'][1]:.1f}] (n {rf['n']}) |")
    lines += ["", "Differences of mean AP trans and mean AP rot (points; paired over the same targets unless marked "
              "unpaired):", ""]
    lines += [f"- {k}: trans {v['diff']:+.1f} [{v['ci95'][0]:+.1f}, {v['ci95'][1]:+.1f}]"
              + (f", rot {v['rot_diff']:+.1f} [{v['rot_ci95'][0]:+.1f}, {v['rot_ci95'][1]:+.1f}]" if "rot_diff" in v else "")
              for k, v in paired.items()]
    if cent:
        lines += ["", "Silhouette centroid of the generator at the true state minus the render's (normalised units; "
                  "1 px = 2 / (S - 1)):", "", "| what | mean dx [95 % CI] | mean dy [95 % CI] | mean abs dx | mean abs dy | median norm |",
                  "|---|---|---|---:|---:|---:|"]
        for k, v in cent.items():
            lines.append(f"| {k} | {v['mean_dx']:+.4f} [{v['mean_dx_ci95'][0]:+.4f}, {v['mean_dx_ci95'][1]:+.4f}] | "
                         f"{v['mean_dy']:+.4f} [{v['mean_dy_ci95'][0]:+.4f}, {v['mean_dy_ci95'][1]:+.4f}] | "
                         f"{v['mean_abs_dx']:.4f} | {v['mean_abs_dy']:.4f} | {v['median_norm']:.4f} |")
    lines.append("")
    (res / f"{stem}.md").write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
