"""Generator scale vs dataset camera (issue 16 item 5): where does the ~17 % translation-scale bias come from?

Part ``scale``: for centred renders (s = 1, t = 0) made exactly like the generator's training data
(``plugins/generator_voxel/scripts/synth_data.py``: 64 px pybullet renders resized to the generator's size) of
the training instances, the warp scale s* that best maps the generator's image at the true rotation onto the
render, for z = E(render) and z = 0, by L1 and by silhouette IoU (pixels darker than 0 in [-1, 1]); also the
render onto itself (the warp's self-consistency) and the renders made directly at the generator's size
(``navpose data synth``'s path) onto the 64 px -> 32 px ones (the dataset camera's consistency). s* = 1 means
generator and dataset agree in scale; s* > 1 means the generator draws the object larger.

Part ``heldout``: the GD policy (50 steps, the mean pose start) on held-out navigation renders (``navpose data
synth --category C --seed 1000 --purpose navigation``): mean AP trans (0.02 / 0.05 / 0.1) with a bootstrap 95 %
interval and the mean signed error of s, next to the same GD on simulator targets.

    OMP_NUM_THREADS=1 python benchmarks/generator_scale.py --checkpoints mug,laptop,bottle --part scale
    OMP_NUM_THREADS=1 python benchmarks/generator_scale.py --checkpoints mug --part heldout

Results: ``benchmarks/results/generator_scale_<part>.{json,md}`` (``--tag`` appends to the stem).
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

from _provenance import git_commit
from navpose_core.data.synth_camera import Intrinsics
from navpose_core.data.categories import category_spec
from navpose_core.data.render import PyBulletRenderer
from navpose_core.data.shapes import make_instance
from navpose_core.geometry import state_rotation_error
from navpose_core.state import NavState
from navpose_core.warp import similarity_warp

TRANS_THRESHOLDS = (0.02, 0.05, 0.1)
SCALE_GRID = torch.linspace(0.8, 1.5, 141)


def best_scale(image: torch.Tensor, reference: torch.Tensor) -> tuple[float, float]:
    """(s* by L1, s* by silhouette IoU) warping ``image`` (3, S, S) onto ``reference`` (3, S, S), both [-1, 1]."""
    n = SCALE_GRID.shape[0]
    tr = torch.stack([torch.zeros(n), torch.zeros(n), SCALE_GRID], 1)
    warped = similarity_warp(image[None].expand(n, -1, -1, -1), torch.zeros(n), tr)
    l1 = (warped - reference[None]).abs().flatten(1).mean(1)
    mw = (warped.min(1).values < 0.0).float()
    mr = (reference.min(0).values < 0.0).float()[None]
    iou = (mw * mr).flatten(1).sum(1) / (mw + mr).clamp(max=1).flatten(1).sum(1).clamp_min(1)
    return float(SCALE_GRID[l1.argmin()]), float(SCALE_GRID[iou.argmax()])


def centred_pairs(category: str, size: int, instances: list[int], views: int, seed: int, azimuth: str = "generator"):
    """Yield (azimuth, elevation, render 64 px -> size (3, S, S), render at size directly) like synth_data.py
    (azimuth drawn from the category's ``generator`` range, or its ``navigation`` one)."""
    from navpose_voxel.data import to_model_images

    spec = category_spec(category)
    seeds = np.random.SeedSequence(seed).spawn(max(instances) + 1)
    rng = np.random.default_rng(seed + 1)
    az_lo, az_hi = (math.radians(v) for v in getattr(spec, f"azimuth_{azimuth}"))
    el_lo, el_hi = (math.radians(v) for v in spec.elevation)
    with PyBulletRenderer(Intrinsics.chen(64), spec.distance) as r64, \
            PyBulletRenderer(Intrinsics.chen(size), spec.distance) as rs:
        for inst in instances:
            obj = make_instance(category, seeds[inst])
            r64.load(obj)
            rs.load(obj)
            for _ in range(views):
                az, el = float(rng.uniform(az_lo, az_hi)), float(rng.uniform(el_lo, el_hi))
                big, _ = r64.render_centred(az, el)
                small, _ = rs.render_centred(az, el)
                yield az, el, to_model_images(big[None], size)[0], to_model_images(small[None], size)[0]


def scale_part(checkpoint: str, args: argparse.Namespace) -> dict[str, object]:
    from navpose_voxel.generator import VoxelGenerator

    gen = VoxelGenerator(checkpoint)
    category = str(gen.category)
    seed = {"mug": 0, "laptop": 1, "bottle": 2}.get(category, 0) if args.data_seed is None else args.data_seed
    rows = []
    for az, el, real, direct in centred_pairs(category, gen.image_size, list(range(0, 48, 48 // args.instances)),
                                              args.views, seed):
        rot = torch.tensor([[az, el, 0.0]])
        zero = NavState(rot, torch.tensor([[0.0, 0.0, 1.0]]), torch.zeros(1, gen.latent_dim))
        with torch.no_grad():
            z = gen.encode(real[None])
            g_enc = gen.render(NavState(zero.rotation, zero.translation, z))[0]
            g_zero = gen.render(zero)[0]
        rows.append(best_scale(g_enc, real) + best_scale(g_zero, real) + best_scale(real, real)
                    + best_scale(direct, real))
    a = np.array(rows)
    names = ["G(E(x)) L1", "G(E(x)) IoU", "G(0) L1", "G(0) IoU", "render onto itself L1", "render onto itself IoU",
             "direct-size render L1", "direct-size render IoU"]
    return {"checkpoint": checkpoint, "category": category, "data_seed": seed, "n": int(a.shape[0]),
            "median": dict(zip(names, np.median(a, 0).round(4).tolist())),
            "mean": dict(zip(names, a.mean(0).round(4).tolist()))}


def bootstrap(values: np.ndarray, stat, reps: int = 2000, seed: int = 0) -> list[float]:
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(values), size=(reps, len(values)))
    return np.percentile([stat(values[i]) for i in idx], [2.5, 97.5]).round(2).tolist()


def mean_ap_trans(trans: np.ndarray) -> float:
    return float(np.mean([(trans <= t).mean() for t in TRANS_THRESHOLDS]) * 100.0)


def gd_scores(policy, images: torch.Tensor, truth: torch.Tensor, latent_dim: int) -> dict[str, object]:
    t0 = time.perf_counter()
    finals = []
    with torch.no_grad():
        for i in range(0, images.shape[0], 24):
            finals.append(policy.navigate(images[i:i + 24]).final)
    final = NavState.cat(finals)
    trans_res = (final.translation - truth[:, 3:6])
    trans = trans_res.norm(dim=1).numpy()
    rot = torch.rad2deg(state_rotation_error(final.rotation, truth[:, :3], policy.prior.symmetric)).numpy()
    ok = rot <= 30
    return {"n": int(len(trans)), "mean_AP_trans": mean_ap_trans(trans),
            "mean_AP_trans_ci95": bootstrap(trans, mean_ap_trans),
            "AP_trans0.02": float((trans <= 0.02).mean() * 100), "AP_trans0.05": float((trans <= 0.05).mean() * 100),
            "AP_trans0.1": float((trans <= 0.1).mean() * 100), "AP_rot30": float((rot <= 30).mean() * 100),
            "rot30_n": int(ok.sum()), "rot30_mean_AP_trans": mean_ap_trans(trans[ok]) if ok.any() else float("nan"),
            "rot30_mean_AP_trans_ci95": bootstrap(trans[ok], mean_ap_trans) if ok.sum() > 1 else [float("nan")] * 2,
            "records": {"trans": trans.round(5).tolist(), "rot_deg": rot.round(3).tolist(),
                        "residual": trans_res.numpy().round(5).tolist()},
            "mean_final_s": float(final.translation[:, 2].mean()), "mean_true_s": float(truth[:, 5].mean()),
            "mean_s_error": float(trans_res[:, 2].mean()), "mean_abs_txy_error": float(trans_res[:, :2].abs().mean()),
            "seconds": round(time.perf_counter() - t0, 1)}


def heldout_part(checkpoint: str, args: argparse.Namespace) -> dict[str, object]:
    from navpose_core.data import synth as synth_mod
    from navpose_core.data.datamodule import NavposeDataset
    from navpose_core.policies.gd import GDPolicy
    from navpose_voxel.generator import VoxelGenerator

    gen = VoxelGenerator(checkpoint)
    category, size = str(gen.category), int(gen.image_size)
    out = Path(args.cache) / f"{category}_nav_{size}px_seed1000_{args.heldout_instances}x{args.heldout_views}"
    cfg = synth_mod.SynthConfig(category=category, out=out, instances=args.heldout_instances,
                                views=args.heldout_views, size=size, seed=1000, split=(0.0, 0.0, 1.0),
                                purpose="navigation")
    synth_mod.synthesize(cfg, progress=False)
    ds = NavposeDataset(out, "test")
    items = [ds[i] for i in range(len(ds))]
    images = torch.stack([it["image"] for it in items])
    truth = torch.stack([it["state"] for it in items]).float()
    gd = GDPolicy(gen, steps=args.gd_steps).eval()
    prior = gen.prior()
    goal = prior.sample(len(items), gen.latent_dim, generator=torch.Generator().manual_seed(10_000))
    with torch.no_grad():
        sim_images = gen.render(goal)
    return {"checkpoint": checkpoint, "category": category,
            "data_command": f"navpose data synth --category {category} --instances {args.heldout_instances} "
                            f"--views {args.heldout_views} --size {size} --seed 1000 --split 0,0,1 "
                            f"--purpose navigation --out {out}",
            "heldout": gd_scores(gd, images, truth, gen.latent_dim),
            "simulator": gd_scores(gd, sim_images, goal.as_vector()[:, :6], gen.latent_dim)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoints", default="mug,laptop,bottle", help="shipped names or paths, comma-separated")
    p.add_argument("--part", choices=("scale", "heldout"), default="scale")
    p.add_argument("--instances", type=int, default=16, help="training instances probed (of the 48)")
    p.add_argument("--views", type=int, default=2)
    p.add_argument("--data-seed", type=int, default=None, help="synth_data.py seed (default: the shipped one)")
    p.add_argument("--heldout-instances", type=int, default=12)
    p.add_argument("--heldout-views", type=int, default=4)
    p.add_argument("--gd-steps", type=int, default=50)
    p.add_argument("--cache", default="runs/generator_scale")
    p.add_argument("--tag", default="")
    p.add_argument("--results", default="benchmarks/results")
    args = p.parse_args(argv)
    commit = git_commit()  # the code that runs, taken at the start
    torch.set_num_threads(1)
    run = scale_part if args.part == "scale" else heldout_part
    rows = [run(c, args) for c in args.checkpoints.split(",")]
    command = "OMP_NUM_THREADS=1 python benchmarks/generator_scale.py " + " ".join(sys.argv[1:] if argv is None else argv)
    result = {"command": command, "commit": commit, "part": args.part,
              "machine": {"threads": 1, "platform": platform.platform(), "torch": torch.__version__,
                          "note": "2-core CPU shared with other jobs"}, "settings": vars(args), "rows": rows}
    stem = f"generator_scale_{args.part}{('_' + args.tag) if args.tag else ''}"
    res = Path(args.results)
    res.mkdir(parents=True, exist_ok=True)
    (res / f"{stem}.json").write_text(json.dumps(result, indent=2))
    lines = [f"# Generator scale vs dataset camera: {args.part}", "", f"Command: `{command}` on commit "
             f"{result['commit']} (1 thread, shared 2-core CPU).", ""]
    if args.part == "scale":
        names = list(rows[0]["median"])
        lines += ["Median best warp scale s* onto centred training-style renders (1 = same scale; > 1 = the "
                  "generator draws the object larger).", "",
                  "| checkpoint | n | " + " | ".join(names) + " |", "|---|---:|" + "---:|" * len(names)]
        for r in rows:
            lines.append(f"| {r['checkpoint']} | {r['n']} | " + " | ".join(f"{v:.3f}" for v in r["median"].values()) + " |")
    else:
        lines += ["GD (50 steps from the mean pose) on held-out navigation renders and on as many simulator targets.", "",
                  "| checkpoint | test set | n | mean AP trans [95 % CI] | AP t0.02 | AP t0.05 | AP t0.1 | AP rot30 | "
                  "rot < 30 deg: n, mean AP trans [95 % CI] | mean final s | mean true s | mean s error | mean abs tx/ty error |",
                  "|---|---|---:|---|---:|---:|---:|---:|---|---:|---:|---:|---:|"]
        for r in rows:
            for key in ("heldout", "simulator"):
                h = r[key]
                lines.append(f"| {r['checkpoint']} | {key} | {h['n']} | {h['mean_AP_trans']:.1f} "
                             f"[{h['mean_AP_trans_ci95'][0]:.1f}, {h['mean_AP_trans_ci95'][1]:.1f}] | "
                             f"{h['AP_trans0.02']:.1f} | {h['AP_trans0.05']:.1f} | "
                             f"{h['AP_trans0.1']:.1f} | {h['AP_rot30']:.1f} | {h['rot30_n']}, {h['rot30_mean_AP_trans']:.1f} "
                             f"[{h['rot30_mean_AP_trans_ci95'][0]:.1f}, {h['rot30_mean_AP_trans_ci95'][1]:.1f}] | "
                             f"{h['mean_final_s']:.3f} | "
                             f"{h['mean_true_s']:.3f} | {h['mean_s_error']:+.3f} | {h['mean_abs_txy_error']:.3f} |")
        lines += ["", "Held-out data: " + "; ".join(f"`{r['data_command']}`" for r in rows)]
    lines.append("")
    (res / f"{stem}.md").write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
