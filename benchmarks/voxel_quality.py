"""Quality and speed of the shipped voxel generators on held-out synthetic instances.

Usage::

    python benchmarks/voxel_quality.py --data mug=/tmp/vx/data/mug laptop=/tmp/vx/data/laptop \
        bottle=/tmp/vx/data/bottle [--landscape_targets 60] [--threads 1] [--figure]

Each ``--data`` folder is a navpose dataset (``docs/dataset_format.md``) whose ``test`` split holds
instances the generator never saw. Per category:

* masked PSNR / SSIM (kornia) of ``G(true pose, z = encode(target))`` against the target, inside the
  target's object mask (and over the whole image);
* the azimuth landscape: with the true elevation and the encoder's z, the image loss (the core's
  default ``ssim_l1``, and L1) over a 5-degree azimuth grid on the full circle; a target passes when
  the global minimum lies within 15 degrees of the true azimuth (any azimuth passes for symmetric
  categories). Also reported inside the navigation prior (azimuth in +-90 deg, targets and grid);
* render throughput (images/s, forward, batch 64) for the CPU size and Chen et al.'s original size.

Writes ``benchmarks/results/voxel_quality.json`` and ``.md``; ``--figure`` writes
``plugins/generator_voxel/docs/voxel_grid_<category>.png``.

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

from navpose_core.io import read_image
from navpose_core.losses import L1Loss, SSIML1Loss
from navpose_core.state import NavState
from navpose_voxel.config import VoxelConfig
from navpose_voxel.data import to_model_images
from navpose_voxel.generator import VoxelGenerator
from navpose_voxel.priors import SYMMETRIC_CATEGORIES

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
DOCS = ROOT / "plugins" / "generator_voxel" / "docs"


def load_test_split(root: Path, size: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """(images (N,3,S,S) [-1,1], masks (N,1,S,S) [0,1], rotations (N,3) rad, instances (N,))."""
    meta = json.loads((root / "meta.json").read_text())
    test = set(meta["splits"]["test"])
    recs = [json.loads(x) for x in (root / "records.jsonl").read_text().splitlines() if x.strip()]
    recs = [r for r in recs if r["instance"] in test]
    imgs = np.stack([read_image(root / r["image"], "rgba")[..., :3] for r in recs])  # alpha dropped, as before
    masks = np.stack([read_image(root / r["mask"], "gray") for r in recs])[..., None]
    images = to_model_images(imgs, size)
    m = torch.from_numpy(masks).permute(0, 3, 1, 2).float() / 255.0
    m = F.interpolate(m, size=(size, size), mode="bilinear", align_corners=False, antialias=True)
    rot = torch.tensor([[r["state"][0], r["state"][1], 0.0] for r in recs])
    return images, (m > 0.5).float(), rot, torch.tensor([r["instance"] for r in recs])


def centred(rot: torch.Tensor, z: torch.Tensor) -> NavState:
    n = rot.shape[0]
    return NavState(rot, torch.tensor([[0.0, 0.0, 1.0]]).expand(n, 3).clone(), z)


def quality(gen: VoxelGenerator, images: torch.Tensor, masks: torch.Tensor, rot: torch.Tensor) -> dict:
    with torch.no_grad():
        z = gen.encode(images)
        fake = torch.cat([gen.render(centred(rot[i:i + 64], z[i:i + 64])) for i in range(0, len(rot), 64)])
    a, b = (fake + 1) / 2, (images + 1) / 2
    se = (a - b).pow(2)
    mse_masked = (se * masks).sum((1, 2, 3)) / (3 * masks.sum((1, 2, 3)).clamp_min(1))
    psnr_masked = 10 * torch.log10(1.0 / mse_masked.clamp_min(1e-10))
    psnr_full = 10 * torch.log10(1.0 / se.mean((1, 2, 3)).clamp_min(1e-10))
    ssim_map = kornia.metrics.ssim(a, b, 7, max_val=1.0)
    ssim_full = ssim_map.mean((1, 2, 3))
    ssim_masked = (ssim_map * masks).sum((1, 2, 3)) / (3 * masks.sum((1, 2, 3)).clamp_min(1))
    # baseline: the mean test image (what a pose-blind model could reach)
    mean_img = b.mean(0, keepdim=True)
    mse_mean = ((mean_img - b).pow(2) * masks).sum((1, 2, 3)) / (3 * masks.sum((1, 2, 3)).clamp_min(1))
    return {"n_images": int(len(rot)),
            "masked_psnr_db": round(float(psnr_masked.mean()), 2), "psnr_db": round(float(psnr_full.mean()), 2),
            "masked_ssim": round(float(ssim_masked.mean()), 4), "ssim": round(float(ssim_full.mean()), 4),
            "baseline_mean_image_masked_psnr_db": round(float((10 * torch.log10(1 / mse_mean)).mean()), 2)}


def landscape(gen: VoxelGenerator, images: torch.Tensor, rot: torch.Tensor, symmetric: bool, n_targets: int,
              seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    idx = torch.randperm(len(rot), generator=g)[:n_targets]
    grid = torch.deg2rad(torch.arange(-180.0, 180.0, 5.0))
    losses = {"ssim_l1": SSIML1Loss(), "l1": L1Loss()}
    out: dict = {"grid_step_deg": 5, "tolerance_deg": 15, "n_targets": int(len(idx))}
    errs: dict[str, list[float]] = {k: [] for k in losses}
    errs_prior: dict[str, list[float]] = {k: [] for k in losses}
    inside = []
    with torch.no_grad():
        z_all = gen.encode(images[idx])
        for k, i in enumerate(tqdm(idx.tolist(), desc=f"landscape {gen.category}", leave=False)):
            n = len(grid)
            r = torch.stack([grid, rot[i, 1].expand(n), torch.zeros(n)], 1)
            fake = gen.render(centred(r, z_all[k:k + 1].expand(n, -1)))
            target = images[i:i + 1].expand(n, -1, -1, -1)
            true_az = float(rot[i, 0])
            in_prior = abs(true_az) <= math.pi / 2
            inside.append(in_prior)
            for name, fn in losses.items():
                val = fn(fake, target)
                best = float(grid[int(val.argmin())])
                d = abs(math.degrees(math.remainder(best - true_az, 2 * math.pi)))
                errs[name].append(0.0 if symmetric else d)
                if in_prior:
                    sel = grid.abs() <= math.pi / 2 + 1e-6
                    best_p = float(grid[sel][int(val[sel].argmin())])
                    dp = abs(math.degrees(math.remainder(best_p - true_az, 2 * math.pi)))
                    errs_prior[name].append(0.0 if symmetric else dp)
    for name in losses:
        e = np.array(errs[name])
        ep = np.array(errs_prior[name])
        out[name] = {"pass_rate_full_circle": round(float((e <= 15).mean()), 3),
                     "median_error_deg_full_circle": round(float(np.median(e)), 1),
                     "pass_rate_within_prior": round(float((ep <= 15).mean()), 3) if len(ep) else None,
                     "n_targets_within_prior": int(len(ep))}
    out["symmetric"] = symmetric
    return out


def throughput(gen: VoxelGenerator, batch: int = 64, reps: int = 3) -> float:
    st = gen.prior().sample(batch, gen.latent_dim, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        gen.render(st)  # warm-up
        t = time.perf_counter()
        for _ in range(reps):
            gen.render(st)
        dt = time.perf_counter() - t
    return batch * reps / dt


def figure(gen: VoxelGenerator, root: Path, out: Path) -> None:
    """Real renders vs generated at an azimuth x elevation grid, and across z (five test instances)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from navpose_core.data.synth_camera import Intrinsics
    from navpose_core.data.categories import category_spec
    from navpose_core.data.render import PyBulletRenderer
    from navpose_core.data.shapes import make_instance

    meta = json.loads((root / "meta.json").read_text())
    n_total = sum(len(v) for v in meta["splits"].values())
    seeds = np.random.SeedSequence(int(meta["seed"])).spawn(n_total)
    test_ids = meta["splits"]["test"]
    spec = category_spec(gen.category)
    azs, els = [-90, -45, 0, 45, 90], [15, 45, 75]
    size = int(meta["image_size"])

    def real(inst: int, poses: list[tuple[float, float]]) -> torch.Tensor:
        with PyBulletRenderer(Intrinsics.chen(size), spec.distance) as r:
            r.load(make_instance(gen.category, seeds[inst]))
            ims = [r.render_centred(math.radians(a), math.radians(e))[0] for a, e in poses]
        return to_model_images(np.stack(ims), gen.image_size)

    poses = [(a, e) for e in els for a in azs]
    reals = real(test_ids[0], poses)
    with torch.no_grad():
        z = gen.encode(reals[poses.index((0, 45))][None])
        rot = torch.tensor([[math.radians(a), math.radians(e), 0.0] for a, e in poses])
        fakes = gen.render(centred(rot, z.expand(len(poses), -1)))
        inst5 = test_ids[:5]
        reals_z = torch.cat([real(i, [(30, 30)]) for i in inst5])
        zs = gen.encode(reals_z)
        fakes_z = gen.render(centred(torch.tensor([[math.radians(30), math.radians(30), 0.0]]).expand(5, 3), zs))

    def show(ax: plt.Axes, img: torch.Tensor) -> None:
        ax.imshow(((img.permute(1, 2, 0) + 1) / 2).clamp(0, 1).numpy(), interpolation="nearest")
        ax.set_xticks([]), ax.set_yticks([])

    fig, axes = plt.subplots(2 * len(els) + 2, len(azs), figsize=(1.6 * len(azs), 1.6 * (2 * len(els) + 2)))
    for r, e in enumerate(els):
        for c, a in enumerate(azs):
            k = poses.index((a, e))
            show(axes[2 * r, c], reals[k])
            show(axes[2 * r + 1, c], fakes[k])
            if r == 0:
                axes[0, c].set_title(f"az {a}", fontsize=8)
        axes[2 * r, 0].set_ylabel(f"real el {e}", fontsize=7)
        axes[2 * r + 1, 0].set_ylabel(f"G el {e}", fontsize=7)
    for c in range(5):
        show(axes[-2, c], reals_z[c])
        show(axes[-1, c], fakes_z[c])
    axes[-2, 0].set_ylabel("real, 5 inst.", fontsize=7)
    axes[-1, 0].set_ylabel("G, z=E(real)", fontsize=7)
    fig.suptitle(f"voxel generator '{gen.category}' (held-out instances; z from the az 0 / el 45 view)", fontsize=8)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", nargs="+", required=True, help="category=dataset_folder ...")
    ap.add_argument("--landscape_targets", type=int, default=60)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--figure", action="store_true")
    ap.add_argument("--skip_original_throughput", action="store_true")
    ap.add_argument("--merge", action="store_true", help="update the categories of an existing results JSON")
    ap.add_argument("--skip_throughput", action="store_true")
    ap.add_argument("--checkpoint_dir", default=None, help="load <dir>/<category>.pt instead of the shipped checkpoint")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    report: dict = {"machine": f"{platform.machine()}, {torch.get_num_threads()} torch thread(s), shared CPU",
                    "torch": torch.__version__, "categories": {}, "throughput_images_per_s": {}}
    if args.merge and (RESULTS / "voxel_quality.json").is_file():
        report = json.loads((RESULTS / "voxel_quality.json").read_text())
    for item in args.data:
        cat, folder = item.split("=", 1)
        gen = VoxelGenerator(str(Path(args.checkpoint_dir) / f"{cat}.pt") if args.checkpoint_dir else cat, category=cat)
        images, masks, rot, _ = load_test_split(Path(folder), gen.image_size)
        entry = {"checkpoint": cat, "provenance_steps": gen.provenance.get("global_step"),
                 "test_instances": int(len(set(json.loads((Path(folder) / 'meta.json').read_text())['splits']['test']))),
                 "quality": quality(gen, images, masks, rot),
                 "landscape": landscape(gen, images, rot, cat in SYMMETRIC_CATEGORIES, args.landscape_targets)}
        report["categories"][cat] = entry
        print(cat, json.dumps(entry))
        if args.figure:
            figure(gen, Path(folder), DOCS / f"voxel_grid_{cat}.png")
    first = args.data[0].split("=", 1)[0]
    first_gen = VoxelGenerator(str(Path(args.checkpoint_dir) / f"{first}.pt") if args.checkpoint_dir else first)
    if not args.skip_throughput:
        report["throughput_images_per_s"]["cpu_size_32px_8^3"] = round(throughput(first_gen), 1)
    if not args.skip_original_throughput and not args.skip_throughput:
        orig = VoxelGenerator.untrained(VoxelConfig.original())
        report["throughput_images_per_s"]["original_size_64px_16^3"] = round(throughput(orig, reps=1), 1)
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "voxel_quality.json").write_text(json.dumps(report, indent=1))
    (RESULTS / "voxel_quality.md").write_text(markdown(report))
    print(markdown(report))


def markdown(report: dict) -> str:
    lines = ["# Voxel generator quality (held-out synthetic instances)", "",
             f"Machine: {report['machine']}; torch {report['torch']}. Command: see `benchmarks/voxel_quality.py`.", "",
             "| category | steps | test imgs | masked PSNR dB | PSNR dB | masked SSIM | SSIM | mean-image PSNR dB "
             "| landscape pass (ssim_l1, full circle) | (l1) | within prior (ssim_l1) | median az err deg |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for cat, e in report["categories"].items():
        q, l = e["quality"], e["landscape"]
        lines.append(f"| {cat}{' (symmetric)' if l['symmetric'] else ''} | {e['provenance_steps']} | {q['n_images']} | "
                     f"{q['masked_psnr_db']} | {q['psnr_db']} | {q['masked_ssim']} | {q['ssim']} | "
                     f"{q['baseline_mean_image_masked_psnr_db']} | {l['ssim_l1']['pass_rate_full_circle']} | "
                     f"{l['l1']['pass_rate_full_circle']} | {l['ssim_l1']['pass_rate_within_prior']} "
                     f"(n={l['ssim_l1']['n_targets_within_prior']}) | {l['ssim_l1']['median_error_deg_full_circle']} |")
    lines += ["", "Landscape: true elevation, z = encoder mean of the target, loss over azimuth in 5 deg steps; pass = "
              "global minimum within 15 deg of the true azimuth (symmetric categories pass by definition); target: >= 80 %.",
              "", "Render throughput (forward, batch 64, images/s): " +
              ", ".join(f"{k}: {v}" for k, v in report["throughput_images_per_s"].items()), ""]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
