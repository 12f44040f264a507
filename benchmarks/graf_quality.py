"""Quality and speed of the shipped GRAF car (posed training) on held-out procedural cars.

Usage::

    navpose data synth --category car --instances 100 --views 24 --size 32 --purpose generator --seed 0 \
        --out runs/car_gen32
    python benchmarks/graf_quality.py --data runs/car_gen32 [--checkpoint car] [--threads 1] [--figure]

The dataset's ``test`` split holds cars the generator never saw (same data seed as training: the instances of
the other splits are the training ones). Reports:

* masked PSNR / SSIM (kornia, window 7, images in [0, 1], inside the target's object mask, and over the whole
  image) of ``G(true pose, z)`` against each held-out view, with z (a) from the checkpoint's z encoder (every test
  view) and (b) fitted to that single view at its known pose (Adam on the photometric MSE of 128 random pixels per
  step + ``1e-3 |z|^2``, started at the encoder's z; ``--fit_views`` views per test car, for CPU time); the
  mean-test-image baseline; the fitted views again at 16 / 24 / 32 samples per ray (render time only);
* the azimuth landscape over the full circle on the fitted views (at most ``--landscape_targets``): true elevation,
  z from the encoder (and the fitted z), the image loss
  (``ssim_l1``, ``l1``) on a 5-degree azimuth grid; a target passes when the global minimum lies within 15 degrees
  of the true azimuth (also counted: within 30 deg, and flips = minimum within 15 deg of the opposite azimuth);
* render speed: s/image of a forward render and of render + backward (to z) at 32 and 64 px, batch 8, beside the
  shipped voxel mug generator in the same run.

Writes ``benchmarks/results/graf_quality.json`` and ``.md``; ``--figure`` writes
``plugins/generator_graf/docs/graf_car_grid.png`` (held-out targets vs renders over azimuth, and prior samples).

Convention: images RGB in [-1, 1] (mapped to [0, 1] for PSNR/SSIM); angles in degrees in the report.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import time
from pathlib import Path

import kornia
import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from _provenance import git_commit
from navpose_core.losses import L1Loss, SSIML1Loss
from navpose_core.state import NavState
from navpose_graf.checkpoint import read_checkpoint
from navpose_graf.generator import SHIPPED, GrafGenerator, shipped_checkpoint
from navpose_graf.train_posed import load_posed_views

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
DOCS = ROOT / "plugins" / "generator_graf" / "docs"


def centred(az: torch.Tensor, el: torch.Tensor, z: torch.Tensor) -> NavState:
    n = az.shape[0]
    return NavState(torch.stack([az, el, torch.zeros(n)], 1), torch.tensor([[0.0, 0.0, 1.0]]).expand(n, 3).clone(), z)


def render_batched(gen: GrafGenerator, az: torch.Tensor, el: torch.Tensor, z: torch.Tensor, batch: int = 64) -> torch.Tensor:
    with torch.no_grad():
        return torch.cat([gen.render(centred(az[i:i + batch], el[i:i + batch], z[i:i + batch]))
                          for i in range(0, az.shape[0], batch)])


def metrics(fake: torch.Tensor, images: torch.Tensor, masks: torch.Tensor) -> dict:
    a, b = (fake + 1) / 2, (images + 1) / 2
    m = masks.unsqueeze(1)
    se = (a - b).pow(2)
    mse_masked = (se * m).sum((1, 2, 3)) / (3 * m.sum((1, 2, 3)).clamp_min(1))
    ssim_map = kornia.metrics.ssim(a, b, 7, max_val=1.0)
    return {"masked_psnr_db": round(float((10 * torch.log10(1 / mse_masked.clamp_min(1e-10))).mean()), 2),
            "psnr_db": round(float((10 * torch.log10(1 / se.mean((1, 2, 3)).clamp_min(1e-10))).mean()), 2),
            "masked_ssim": round(float(((ssim_map * m).sum((1, 2, 3)) / (3 * m.sum((1, 2, 3)).clamp_min(1))).mean()), 4),
            "ssim": round(float(ssim_map.mean()), 4)}


def fit_codes(gen: GrafGenerator, images: torch.Tensor, az: torch.Tensor, el: torch.Tensor, z0: torch.Tensor,
              steps: int, rays: int = 128, lr: float = 0.05, prior_weight: float = 1e-3, seed: int = 0) -> torch.Tensor:
    """Per-image z at the known pose: Adam on the MSE of ``rays`` random pixels per image per step."""
    z = z0.clone().requires_grad_(True)
    opt = torch.optim.Adam([z], lr=lr)
    g = torch.Generator().manual_seed(seed)
    n, s = images.shape[0], images.shape[-1]
    for _ in tqdm(range(steps), desc="fit z", leave=False):
        pix = torch.randint(0, s * s, (n, rays), generator=g)
        pts = torch.stack([pix % s, pix // s], -1).float() * (2.0 / (s - 1)) - 1.0
        st = centred(az, el, z)
        pred = gen.render_points(st, pts)  # (N, 3, R)
        target = images.flatten(2).gather(2, pix.unsqueeze(1).expand(n, 3, rays))
        loss = F.mse_loss(pred, target) + prior_weight * z.pow(2).sum(1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return z.detach().clamp(-3.0, 3.0)


def landscape(gen: GrafGenerator, images: torch.Tensor, az: torch.Tensor, el: torch.Tensor, z: torch.Tensor,
              idx: torch.Tensor) -> dict:
    grid = torch.deg2rad(torch.arange(-180.0, 180.0, 5.0))
    losses = {"ssim_l1": SSIML1Loss(), "l1": L1Loss()}
    errs: dict[str, list[float]] = {k: [] for k in losses}
    flips: dict[str, list[bool]] = {k: [] for k in losses}
    n = len(grid)
    for i in tqdm(idx.tolist(), desc="landscape", leave=False):
        fake = render_batched(gen, grid, el[i].expand(n), z[i:i + 1].expand(n, -1), batch=72)
        target = images[i:i + 1].expand(n, -1, -1, -1)
        for name, fn in losses.items():
            best = float(grid[int(fn(fake, target).argmin())])
            d = abs(math.degrees(math.remainder(best - float(az[i]), 2 * math.pi)))
            errs[name].append(d)
            flips[name].append(d >= 165.0)
    out: dict = {"grid_step_deg": 5, "tolerance_deg": 15, "n_targets": int(len(idx))}
    for name in losses:
        e = np.array(errs[name])
        out[name] = {"pass_rate_full_circle": round(float((e <= 15).mean()), 3),
                     "within_30_deg": round(float((e <= 30).mean()), 3),
                     "flip_180_rate": round(float(np.mean(flips[name])), 3),
                     "median_error_deg_full_circle": round(float(np.median(e)), 1)}
    return out


def speed(reps: int = 3, batch: int = 8) -> dict:
    """s/image (forward; render + backward to z) at 32 and 64 px, GRAF car vs the shipped voxel mug."""
    from navpose_voxel.generator import VoxelGenerator

    out: dict = {}
    gens = {"graf_car": lambda s: GrafGenerator(image_size=s), "voxel_mug": lambda s: VoxelGenerator("mug")}
    for name, make in gens.items():
        for size in (32, 64):
            gen = make(size)
            st = gen.prior().sample(batch, gen.latent_dim, generator=torch.Generator().manual_seed(0))
            with torch.no_grad():
                img = gen.render(st)
            native = img.shape[-1]
            t0 = time.perf_counter()
            for _ in range(reps):
                with torch.no_grad():
                    img = gen.render(st)
                    if native != size:
                        img = F.interpolate(img, size=(size, size), mode="bilinear", align_corners=False)
            fwd = (time.perf_counter() - t0) / (reps * batch)
            t0 = time.perf_counter()
            for _ in range(reps):
                z = st.latent.clone().requires_grad_(True)
                img = gen.render(NavState(st.rotation, st.translation, z))
                if native != size:
                    img = F.interpolate(img, size=(size, size), mode="bilinear", align_corners=False)
                img.mean().backward()
            bwd = (time.perf_counter() - t0) / (reps * batch)
            out[f"{name}_{size}px"] = {"native_px": int(native), "render_s_per_image": round(fwd, 5),
                                       "render_backward_s_per_image": round(bwd, 5)}
    return out


def figure(gen: GrafGenerator, root: Path, z_of: dict[int, torch.Tensor], out: Path) -> None:
    """Held-out cars rendered by pybullet (targets) vs G at the same azimuths; last rows: samples of the prior."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from navpose_core.data.synth_camera import Intrinsics
    from navpose_core.data.categories import category_spec
    from navpose_core.data.render import PyBulletRenderer
    from navpose_core.data.shapes import make_instance
    from navpose_core.data.synth import instance_seed

    meta = json.loads((root / "meta.json").read_text())
    size = int(meta["image_size"])
    azs = list(range(-180, 180, 45))
    el = 30.0
    insts = list(z_of)[:3]
    rows: list[tuple[str, torch.Tensor]] = []
    with PyBulletRenderer(Intrinsics.chen(size), category_spec("car").distance) as r:
        for inst in insts:
            r.load(make_instance("car", instance_seed(int(meta["seed"]), "car", inst).spawn(2)[0]))
            real = np.stack([r.render_centred(math.radians(a), math.radians(el))[0] for a in azs])
            rows.append((f"target {inst}", torch.from_numpy(real).permute(0, 3, 1, 2).float() / 127.5 - 1))
            n = len(azs)
            rows.append((f"G, z {inst}", render_batched(gen, torch.deg2rad(torch.tensor(azs, dtype=torch.float32)),
                                                         torch.full((n,), math.radians(el)), z_of[inst].expand(n, -1))))
    zs = gen.prior().sample(2, gen.latent_dim, generator=torch.Generator().manual_seed(1)).latent
    for k in range(2):
        n = len(azs)
        rows.append((f"prior z #{k}", render_batched(gen, torch.deg2rad(torch.tensor(azs, dtype=torch.float32)),
                                                      torch.full((n,), math.radians(el)), zs[k:k + 1].expand(n, -1))))
    fig, axes = plt.subplots(len(rows), len(azs), figsize=(1.2 * len(azs), 1.25 * len(rows)))
    for ri, (label, imgs) in enumerate(rows):
        for c in range(len(azs)):
            ax = axes[ri, c]
            ax.imshow(((imgs[c].permute(1, 2, 0) + 1) / 2).clamp(0, 1).numpy(), interpolation="nearest")
            ax.set_xticks([]), ax.set_yticks([])
            if ri == 0:
                ax.set_title(f"az {azs[c]}", fontsize=7)
        axes[ri, 0].set_ylabel(label, fontsize=6)
    fig.suptitle(f"GRAF car (posed training), held-out cars at elevation {el:.0f} deg; z fitted to one view", fontsize=7)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="navpose dataset whose test split holds unseen cars")
    ap.add_argument("--checkpoint", default="car", help="shipped name or path")
    ap.add_argument("--fit_steps", type=int, default=100)
    ap.add_argument("--fit_views", type=int, default=4, help="views per test car whose z is fitted")
    ap.add_argument("--landscape_targets", type=int, default=40)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--figure", action="store_true")
    ap.add_argument("--skip_speed", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    path = shipped_checkpoint(args.checkpoint) if args.checkpoint in SHIPPED else args.checkpoint
    ckpt = read_checkpoint(path)
    gen = GrafGenerator(path)
    fit_gen = GrafGenerator(path, grad_checkpoint=False)
    data = load_posed_views(args.data, gen.image_size, "test", 0, gen.config)
    images = data.images * 2 - 1
    masks = data.masks
    z_enc = gen.encode(images)
    # the first --fit_views views (by view index) of every test car
    view_rank = torch.cat([torch.arange(int((data.code == k).sum())) for k in range(len(data.instances))])
    sub = (view_rank < args.fit_views).nonzero().squeeze(1)
    t0 = time.perf_counter()
    z_fit = fit_codes(fit_gen, images[sub], data.azimuth[sub], data.elevation[sub], z_enc[sub], args.fit_steps)
    fit_s = time.perf_counter() - t0
    mean_img = images.mean(0, keepdim=True).expand_as(images)
    quality = {"n_images": int(images.shape[0]), "n_instances": len(data.instances), "n_fitted_images": int(sub.numel()),
               "encoder_z": metrics(render_batched(gen, data.azimuth, data.elevation, z_enc), images, masks),
               "encoder_z_on_fitted_views": metrics(render_batched(gen, data.azimuth[sub], data.elevation[sub],
                                                                   z_enc[sub]), images[sub], masks[sub]),
               "fitted_z": metrics(render_batched(gen, data.azimuth[sub], data.elevation[sub], z_fit), images[sub],
                                   masks[sub]),
               "mean_test_image_baseline": metrics(mean_img, images, masks),
               "fit": {"steps": args.fit_steps, "views_per_car": args.fit_views, "rays_per_image": 128, "lr": 0.05,
                       "prior_weight": 1e-3, "wall_s": round(fit_s, 1)}}
    per_samples = {}
    for n in (16, 24, 32):
        g_n = GrafGenerator(path, n_samples=n)
        t = time.perf_counter()
        fake = render_batched(g_n, data.azimuth[sub], data.elevation[sub], z_fit)
        per_samples[str(n)] = {**metrics(fake, images[sub], masks[sub]),
                               "render_s_per_image": round((time.perf_counter() - t) / sub.numel(), 5)}
    quality["fitted_z_by_samples_per_ray"] = per_samples
    pick = torch.randperm(sub.numel(), generator=torch.Generator().manual_seed(0))[:args.landscape_targets]
    li = sub[pick]
    land = {"encoder_z": landscape(gen, images, data.azimuth, data.elevation, z_enc, li),
            "fitted_z_at_true_pose": landscape(gen, images[sub], data.azimuth[sub], data.elevation[sub], z_fit, pick)}
    prov = ckpt.get("provenance", {})
    report = {"machine": f"{platform.machine()}, {args.threads} torch thread(s), shared 2-core CPU (other jobs running)",
              "torch": torch.__version__,
              "commit": git_commit(),
              "command": "python benchmarks/graf_quality.py --data " + args.data
                         + f" --checkpoint {args.checkpoint} --fit_steps {args.fit_steps} --fit_views {args.fit_views}"
                           f" --landscape_targets {args.landscape_targets} --threads {args.threads}"
                         + (" --figure" if args.figure else ""),
              "checkpoint": {"name": args.checkpoint, "steps": ckpt.get("it"), "objective": ckpt.get("objective"),
                             "provenance": prov, "encoder_info": ckpt.get("encoder_info")},
              "test_instances": data.instances, "quality": quality, "landscape": land}
    if not args.skip_speed:
        report["speed"] = speed()
    if args.figure:
        z_of = {}
        for k, inst in enumerate(data.instances[:3]):
            first = int((data.code[sub] == k).nonzero()[0])
            z_of[inst] = z_fit[first:first + 1]
        figure(gen, Path(args.data), z_of, DOCS / "graf_car_grid.png")
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "graf_quality.json").write_text(json.dumps(report, indent=1))
    (RESULTS / "graf_quality.md").write_text(markdown(report))
    print(markdown(report))


def markdown(r: dict) -> str:
    q, land, c = r["quality"], r["landscape"], r["checkpoint"]
    p = c.get("provenance", {})
    lines = ["# GRAF car quality (held-out procedural cars)", "",
             f"Machine: {r['machine']}; torch {r['torch']}; commit {r['commit']}.", "",
             f"Command: `{r['command']}`", "",
             f"Checkpoint `{c['name']}`: objective {c['objective']}, {c['steps']} steps, "
             f"{p.get('wall_s')} s of training, validation masked PSNR (held-out views of training cars) "
             f"{p.get('val_masked_psnr_db')} dB.", "",
             f"Held-out: {q['n_images']} views of {q['n_instances']} unseen cars (test split), 32 px.", "",
             "| z | masked PSNR dB | PSNR dB | masked SSIM | SSIM |", "|---|---|---|---|---|"]
    for key, label in (("encoder_z", f"z encoder (all {q['n_images']} views)"),
                       ("encoder_z_on_fitted_views", f"z encoder ({q['n_fitted_images']} fitted views)"),
                       ("fitted_z", f"fitted at the known pose ({q['fit']['steps']} steps, {q['n_fitted_images']} views)"),
                       ("mean_test_image_baseline", "baseline: mean test image")):
        m = q[key]
        lines.append(f"| {label} | {m['masked_psnr_db']} | {m['psnr_db']} | {m['masked_ssim']} | {m['ssim']} |")
    lines += ["", "Samples per ray (render time, fitted z; trained with 24):", "",
              "| samples | masked PSNR dB | masked SSIM | s/image |", "|---|---|---|---|"]
    for n, m in q["fitted_z_by_samples_per_ray"].items():
        lines.append(f"| {n} | {m['masked_psnr_db']} | {m['masked_ssim']} | {m['render_s_per_image']} |")
    lines += ["", "Azimuth landscape over the full circle (true elevation, 5 deg grid; pass = global minimum within "
              "15 deg; target >= 80 %):", "",
              "| z | loss | pass (15 deg) | within 30 deg | 180 deg flips | median error deg |", "|---|---|---|---|---|---|"]
    for zk, lv in land.items():
        for loss in ("ssim_l1", "l1"):
            e = lv[loss]
            lines.append(f"| {zk} | {loss} | {e['pass_rate_full_circle']} | {e['within_30_deg']} | {e['flip_180_rate']} | "
                         f"{e['median_error_deg_full_circle']} |")
    if "speed" in r:
        lines += ["", "Render speed (batch 8, s/image; the voxel mug renders natively at 64 px and is resized to 32):",
                  "", "| generator | render | render + backward |", "|---|---|---|"]
        for k, v in r["speed"].items():
            lines.append(f"| {k} | {v['render_s_per_image']} | {v['render_backward_s_per_image']} |")
    lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
