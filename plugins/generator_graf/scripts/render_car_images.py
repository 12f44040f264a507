"""Render an unposed car image set (CARLA folder layout) for training the small GRAF car model.

Procedural cars from ``navpose_core.data.shapes.make_instance("car", seed)`` (NOCS frame, unit bounding-box
diagonal) rendered headless with pybullet TinyRenderer (``navpose_core.data.render.PyBulletRenderer``) at poses
from the GRAF config's pose distribution (u, v uniform, i.e. uniform on the sphere cap), with the config's camera:
distance = ``radius``, focal = ``W / 2 / tan(fov / 2)``.

Convention: the renderer places the object at ``state_rotation_matrix(az, el, 0)`` in an OpenCV camera, which is
exactly what the GRAF camera at (theta = az, phi = pi/2 - el) sees (``navpose_graf.camera``); the renderer's
principal point is ((S-1)/2, (S-1)/2) while GRAF's rays put it at S/2: a half-pixel shift, left as is.

    python plugins/generator_graf/scripts/render_car_images.py OUT_DIR --instances 200 --views 10 --size 64
"""

from __future__ import annotations

import argparse
from pathlib import Path

import cv2
import numpy as np
import torch
from tqdm import tqdm

from navpose_core.data.synth_camera import Intrinsics
from navpose_core.data.render import Lighting, PyBulletRenderer
from navpose_core.data.shapes import make_instance
from navpose_graf.config import preset
from navpose_graf.train_gan import sample_poses


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", type=Path)
    ap.add_argument("--instances", type=int, default=200)
    ap.add_argument("--views", type=int, default=10)
    ap.add_argument("--size", type=int, default=64, help="rendered side (the trainer resizes to its image size)")
    ap.add_argument("--preset", default="car")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    cfg = preset(args.preset)
    args.out.mkdir(parents=True, exist_ok=True)
    g = torch.Generator().manual_seed(args.seed)
    intr = Intrinsics(size=args.size, focal=cfg.focal(args.size))
    poses = []
    with PyBulletRenderer(intr, distance=cfg.radius, supersample=2) as renderer:
        for k in tqdm(range(args.instances), desc="car instances"):
            renderer.load(make_instance("car", args.seed * 100003 + k))
            az, el = sample_poses(cfg, args.views, g)
            for v in range(args.views):
                rgb, _ = renderer.render_centred(float(az[v]), float(el[v]), Lighting())
                cv2.imwrite(str(args.out / f"car_{k:05d}_{v:02d}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
                poses.append([k, v, float(az[v]), float(el[v])])
    # poses are kept for evaluation only (GRAF never sees them), like GRAF's CARLA poses file
    np.savetxt(args.out.parent / f"{args.out.name}_poses.txt", np.array(poses), header="instance view azimuth elevation (rad)")


if __name__ == "__main__":
    main()
