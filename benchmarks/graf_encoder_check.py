"""Quick check of GRAF z encoders: masked PSNR / SSIM of ``G(true pose, encoder z)`` on the unseen test cars.

Usage::

    python benchmarks/graf_encoder_check.py runs/car_step11500_enc.pt runs/car_step11500_enc_real.pt

For every checkpoint: the 240 views of the 10 test cars of ``--data`` (default ``runs/car_gen32``, the shipped car's
training set; its test split holds cars the field never saw), z from the checkpoint's encoder, the metrics of
``benchmarks/graf_quality.py``; the first checkpoint also with z = 0 (the prior's mean: what an encoder must beat).
Prints one line per row (no results file: the comparison is reported in ``benchmarks/results/graf_quality.md``).

Convention: images in [-1, 1]; metrics on [0, 1] colours inside the target's object mask (and whole image).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from graf_quality import metrics, render_batched  # noqa: E402
from navpose_graf.generator import GrafGenerator  # noqa: E402
from navpose_graf.train_posed import load_posed_views  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoints", nargs="+")
    ap.add_argument("--data", default="runs/car_gen32")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    for k, path in enumerate(args.checkpoints):
        gen = GrafGenerator(path)
        data = load_posed_views(args.data, gen.image_size, "test", 0, gen.config)
        images = data.images * 2 - 1
        z = gen.encode(images)
        print(path, "encoder", metrics(render_batched(gen, data.azimuth, data.elevation, z), images, data.masks),
              flush=True)
        if k == 0:
            zero = torch.zeros_like(z)
            print(path, "z=0", metrics(render_batched(gen, data.azimuth, data.elevation, zero), images, data.masks),
                  flush=True)


if __name__ == "__main__":
    main()
