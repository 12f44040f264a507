"""Azimuth-landscape test and sample picture of a trained GRAF car generator (no FID offline).

For held-out car renders with known (azimuth, elevation) (``render_car_images.py`` writes them with a poses file),
z = the generator's encoder on the image; the generator renders at the true elevation over an azimuth grid and
the L1 image loss to the target is computed. A usable simulator has the loss minimum near the true azimuth.

    python plugins/generator_graf/scripts/evaluate_car.py CKPT IMAGES_DIR POSES_TXT --out DIR [--n 24 --grid 24]

Writes ``landscape.json`` and ``samples.png`` (top rows: generator samples over azimuth; bottom: targets and the
best-azimuth renderings) into ``--out``.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import cv2
import numpy as np
import torch

from navpose_core.io import read_image, tensor_to_image
from navpose_core.state import NavState, wrap_angle
from navpose_graf.data import to_tensor
from navpose_graf.generator import GrafGenerator


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("checkpoint")
    ap.add_argument("images", type=Path)
    ap.add_argument("poses", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--n", type=int, default=24)
    ap.add_argument("--grid", type=int, default=24)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    gen = GrafGenerator(args.checkpoint)
    size = gen.image_size
    poses = np.loadtxt(args.poses)
    rng = np.random.default_rng(0)
    pick = rng.choice(len(poses), size=min(args.n, len(poses)), replace=False)
    grid = torch.linspace(-math.pi, math.pi, args.grid + 1)[:-1]
    errors, rows = [], []
    ident = torch.tensor([[0.0, 0.0, 1.0]])
    for k in pick:
        inst, view, az, el = poses[k]
        target = to_tensor(read_image(args.images / f"car_{int(inst):05d}_{int(view):02d}.png", "rgb"), size).unsqueeze(0)
        z = gen.encode(target) if hasattr(gen, "encode") else torch.zeros(1, gen.latent_dim)
        rot = torch.stack([grid, torch.full_like(grid, float(el)), torch.zeros_like(grid)], 1)
        with torch.no_grad():
            imgs = gen.render(NavState(rot, ident.expand(len(grid), 3), z.expand(len(grid), -1)))
        loss = (imgs - target).abs().mean(dim=(1, 2, 3))
        best = int(loss.argmin())
        err = abs(float(wrap_angle(torch.tensor(float(grid[best]) - az))))
        errors.append(math.degrees(err))
        rows.append((target[0], imgs[best]))
    errors_np = np.array(errors)
    chance_30 = 60.0 / 360.0
    result = {"checkpoint": args.checkpoint, "n_targets": len(errors), "azimuth_grid": args.grid,
              "median_abs_azimuth_error_deg": float(np.median(errors_np)),
              "fraction_within_30deg": float((errors_np <= 30).mean()), "chance_within_30deg": chance_30,
              "fraction_within_90deg": float((errors_np <= 90).mean()), "errors_deg": errors}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "landscape.json").write_text(json.dumps(result, indent=2))
    # picture: 2 rows of samples over azimuth, then targets / best renders
    g = torch.Generator().manual_seed(1)
    samples = []
    for _ in range(2):
        z = torch.randn(1, gen.latent_dim, generator=g).expand(8, -1)
        az = torch.linspace(-math.pi, math.pi, 9)[:-1]
        rot = torch.stack([az, torch.full_like(az, math.radians(30)), torch.zeros_like(az)], 1)
        with torch.no_grad():
            imgs = gen.render(NavState(rot, ident.expand(8, 3), z))
        samples.append(np.concatenate([tensor_to_image(i) for i in imgs], 1))
    pairs_t = np.concatenate([tensor_to_image(t) for t, _ in rows[:8]], 1)
    pairs_b = np.concatenate([tensor_to_image(b) for _, b in rows[:8]], 1)
    pic = np.concatenate(samples + [pairs_t, pairs_b], 0)
    pic = cv2.resize(pic, (pic.shape[1] * 3, pic.shape[0] * 3), interpolation=cv2.INTER_NEAREST)
    cv2.imwrite(str(args.out / "samples.png"), cv2.cvtColor(pic, cv2.COLOR_RGB2BGR))
    print(json.dumps({k: v for k, v in result.items() if k != "errors_deg"}, indent=2))


if __name__ == "__main__":
    main()
