"""Render a generator-training set (navpose dataset format v1) of procedural instances.

Usage: ``python plugins/generator_voxel/scripts/synth_data.py --category mug --out data/mug --train 48
--val 4 --test 8 --views 150 --size 64 --seed 0``

Uses the core's procedural shapes and pybullet TinyRenderer (``navpose_core.data.shapes`` /
``navpose_core.data.render``) and follows ``docs/dataset_format.md``: centred renders (in-plane = tx =
ty = 0, s = 1), azimuth uniform over the category's generator range (full circle), elevation 0..90
deg, white background, split by instance. Use ``navpose data synth`` instead once it exists.

Convention: ``state`` = [azimuth, elevation, 0, 0, 0, 1] radians; ``R`` = state_rotation_matrix(state);
``t`` = (0, 0, distance) in bounding-box diagonals (meta ``unit``: "bbox_diagonal").
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
from pathlib import Path

import numpy as np
import torch
from PIL import Image
from tqdm import tqdm

from navpose_core.data.synth_camera import Intrinsics
from navpose_core.data.categories import category_spec
from navpose_core.data.render import PyBulletRenderer
from navpose_core.data.shapes import make_instance
from navpose_core.geometry import state_rotation_matrix


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--category", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--train", type=int, default=48)
    ap.add_argument("--val", type=int, default=4)
    ap.add_argument("--test", type=int, default=8)
    ap.add_argument("--views", type=int, default=150)
    ap.add_argument("--test_views", type=int, default=30)
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()

    spec = category_spec(args.category)
    out = Path(args.out)
    tmp = out.with_name(out.name + ".partial")
    if tmp.exists():
        shutil.rmtree(tmp)
    (tmp / "images").mkdir(parents=True)
    (tmp / "masks").mkdir()
    intr = Intrinsics.chen(args.size)
    n_total = args.train + args.val + args.test
    ids = list(range(n_total))
    splits = {"train": ids[:args.train], "val": ids[args.train:args.train + args.val],
              "test": ids[args.train + args.val:]}
    rng = np.random.default_rng(args.seed)
    seeds = np.random.SeedSequence(args.seed).spawn(n_total)
    az_lo, az_hi = (math.radians(v) for v in spec.azimuth_generator)
    el_lo, el_hi = (math.radians(v) for v in spec.elevation)
    records = []
    with PyBulletRenderer(intr, spec.distance) as renderer:
        for inst in tqdm(ids, desc=f"rendering {args.category}"):
            renderer.load(make_instance(args.category, seeds[inst]))
            n_views = args.test_views if inst in splits["test"] else args.views
            for v in range(n_views):
                az, el = float(rng.uniform(az_lo, az_hi)), float(rng.uniform(el_lo, el_hi))
                rgb, alpha = renderer.render_centred(az, el)
                name = f"{inst:05d}_{v:04d}.png"
                Image.fromarray(rgb).save(tmp / "images" / name)
                Image.fromarray((alpha * 255).round().astype(np.uint8)).save(tmp / "masks" / name)
                state = [az, el, 0.0, 0.0, 0.0, 1.0]
                rot = state_rotation_matrix(torch.tensor([[az, el, 0.0]], dtype=torch.float64))[0]
                records.append({"image": f"images/{name}", "mask": f"masks/{name}", "instance": inst, "view": v,
                                "state": state, "R": rot.tolist(), "t": [0.0, 0.0, spec.distance]})
    meta = {"format": "navpose-dataset", "version": 1, "category": args.category, "image_size": args.size,
            "intrinsics": intr.matrix(), "background": "white", "pose_convention": "navpose-v1",
            "unit": "bbox_diagonal", "splits": splits, "seed": args.seed,
            "generator": "plugins/generator_voxel/scripts/synth_data.py (navpose_core.data shapes, pybullet TinyRenderer)"}
    (tmp / "meta.json").write_text(json.dumps(meta, indent=1))
    with open(tmp / "records.jsonl", "w") as f:
        for r in records:
            f.write(json.dumps(r) + "\n")
    (tmp / "COMPLETE").touch()
    if out.exists():
        shutil.rmtree(out)
    os.replace(tmp, out)
    print(f"wrote {len(records)} images of {n_total} instances to {out}")


if __name__ == "__main__":
    main()
