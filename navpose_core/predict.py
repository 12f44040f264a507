"""``navpose predict``: object poses for images given with a mask or a box (or already cropped).

Each image is cropped the way the reference code prepares its targets (mask with white
background, box padded to a square, resized to the generator's size), the policy navigates to the
final state, and the state is converted to a camera-frame pose with the intrinsics and the
category's mean scale. Output: JSON (state, R, t per image); optional overlays (the final rendering
blended over the crop and the object's axes drawn on the input).

Convention: images are read as 8-bit colour files (RGB after decoding); masks as single-channel
files, non-zero = object; boxes as ``y1,x1,y2,x2`` pixels; intrinsics as ``fx,fy,cx,cy`` pixels
(default: NOCS REAL275); R, t are the object pose in the OpenCV camera frame, t in metres.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

from navpose_core.errors import CheckpointError, ConfigError, ImageError, NavposeError
from navpose_core.io import atomic_write_json, read_image, tensor_to_image


def _read_mask(path: str, shape: tuple[int, int]) -> np.ndarray:
    m = read_image(path, "gray")
    if m.shape[:2] != shape:
        raise ImageError(f"mask {path} is {m.shape[1]}x{m.shape[0]} but its image is {shape[1]}x{shape[0]}; "
                         "give the mask of that image")
    return m > 0


def _parse_box(text: str) -> tuple[int, int, int, int]:
    try:
        y1, x1, y2, x2 = (int(round(float(v))) for v in text.split(","))
    except ValueError as exc:
        raise ConfigError(f"box {text!r} must be four numbers y1,x1,y2,x2") from exc
    return y1, x1, y2, x2


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="navpose predict", description=__doc__.split("\n\n")[0])
    p.add_argument("images", nargs="+", help="image files")
    p.add_argument("--generator", required=True, help="generator plugin name or class path (e.g. voxel)")
    p.add_argument("--generator-option", action="append", default=[], metavar="KEY=VALUE",
                   help="generator constructor option, e.g. checkpoint=mug (repeatable)")
    p.add_argument("--policy", default="gd", help="policy name (gd, bc, dagger, sac, X+gd) or class path")
    p.add_argument("--policy-option", action="append", default=[], metavar="KEY=VALUE",
                   help="policy constructor option, e.g. steps=10 (repeatable)")
    p.add_argument("--ckpt_path", help="a trained policy checkpoint (navpose fit output)")
    p.add_argument("--masks", nargs="*", default=None, help="one mask file per image")
    p.add_argument("--boxes", nargs="*", default=None, help="one box y1,x1,y2,x2 per image")
    p.add_argument("--cropped", action="store_true", help="images are already object crops")
    p.add_argument("--intrinsics", default=None, help="fx,fy,cx,cy in pixels (default: NOCS REAL275)")
    p.add_argument("--mean-scale", type=float, default=None, help="category mean size in metres")
    p.add_argument("--out", default="predictions.json", help="JSON output file")
    p.add_argument("--overlays", default=None, help="folder for overlay images")
    return p


def _options(pairs: list[str]) -> dict[str, Any]:
    import yaml

    out: dict[str, Any] = {}
    for pair in pairs:
        key, eq, value = pair.partition("=")
        if not eq or not key:
            raise ConfigError(f"option {pair!r} must look like KEY=VALUE")
        out[key] = yaml.safe_load(value)
    return out


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    try:
        return _run(args)
    except NavposeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


def _run(args: argparse.Namespace) -> int:
    import cv2
    import torch

    from navpose_core.crop_camera import CATEGORY_MEAN_SCALES, REAL275_INTRINSICS, crop_object, crop_state_to_camera_pose
    from navpose_core.cli import HYBRID
    from navpose_core.registry import load_plugin

    n = len(args.images)
    for name, values in (("--masks", args.masks), ("--boxes", args.boxes)):
        if values is not None and len(values) not in (0, n):
            raise ConfigError(f"{name} has {len(values)} entries for {n} images; give one per image")
    generator = load_plugin("generator", args.generator)(**_options(args.generator_option))
    policy_name = args.policy
    policy_opts = _options(args.policy_option)
    match = HYBRID.match(policy_name)
    if match:
        policy_name = match.group("base")
        policy_opts.setdefault("refine_steps", int(match.group("steps") or 10))
    policy = load_plugin("policy", policy_name)(generator=generator, **policy_opts)
    if args.ckpt_path:
        path = Path(args.ckpt_path)
        if not path.is_file():
            raise CheckpointError(f"policy checkpoint {path} does not exist")
        try:
            ckpt = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:
            raise CheckpointError(f"policy checkpoint {path} cannot be read ({type(exc).__name__}: {exc}); "
                                  "is it truncated or not a navpose checkpoint?") from exc
        policy.on_load_checkpoint(ckpt)
        policy.load_state_dict(ckpt["state_dict"])
    policy.eval()
    if args.intrinsics:
        fx, fy, cx, cy = (float(v) for v in args.intrinsics.split(","))
        K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dtype=np.float64)
    else:
        K = np.asarray(REAL275_INTRINSICS, dtype=np.float64)
    mean_scale = args.mean_scale or CATEGORY_MEAN_SCALES.get(generator.category, 1.0)
    crops, infos, originals = [], [], []
    for i, path in enumerate(args.images):
        image = read_image(path, "rgb")
        if args.cropped:
            image = cv2.resize(image, (generator.image_size, generator.image_size), interpolation=cv2.INTER_AREA)
            mask, box = None, (0, 0, image.shape[0], image.shape[1])
            crop, info = crop_object(image, None, box, size=generator.image_size, margin=0)
        else:
            mask = _read_mask(args.masks[i], image.shape[:2]) if args.masks else None
            box = _parse_box(args.boxes[i]) if args.boxes else None
            crop, info = crop_object(image, mask, box, size=generator.image_size)
        crops.append(crop)
        infos.append(info)
        originals.append(image)
    target = torch.stack(crops)
    states = policy.predict_states(target)
    R, t = crop_state_to_camera_pose(states, infos, K, mean_scale)
    records = []
    for i, path in enumerate(args.images):
        vec = states.as_vector()[i].tolist()
        records.append({
            "image": str(path),
            "state": {"azimuth": vec[0], "elevation": vec[1], "inplane": vec[2], "tx": vec[3], "ty": vec[4],
                      "scale": vec[5], "latent": vec[6:]},
            "R": R[i].tolist(), "t": t[i].tolist(), "category": generator.category, "policy": policy.display_name,
        })
    out = Path(args.out)
    atomic_write_json(out, {"intrinsics": K.tolist(), "mean_scale": mean_scale, "predictions": records}, sort_keys=False)
    print(f"wrote {len(records)} predictions to {out}")
    if args.overlays:
        _write_overlays(Path(args.overlays), args.images, originals, target, generator, states, R, t, K, mean_scale)
    return 0


def _write_overlays(folder: Path, paths: list[str], originals: list[np.ndarray], target: Any, generator: Any,
                    states: Any, R: Any, t: Any, K: np.ndarray, mean_scale: float) -> None:
    import cv2
    import torch

    folder.mkdir(parents=True, exist_ok=True)
    with torch.no_grad():
        render = generator.render(states)
    for i, path in enumerate(paths):
        crop, ren = tensor_to_image(target[i]), tensor_to_image(render[i])
        blend = cv2.addWeighted(crop, 0.5, ren, 0.5, 0)
        image = originals[i].copy()
        axes = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=np.float64) * 0.5 * mean_scale
        cam = axes @ R[i].cpu().numpy().T + t[i].cpu().numpy()
        if np.all(cam[:, 2] > 1e-6):
            uv = cam @ K.T
            uv = uv[:, :2] / uv[:, 2:]
            origin = tuple(int(v) for v in uv[0])
            for k, colour in zip(range(1, 4), [(255, 0, 0), (0, 255, 0), (0, 0, 255)]):
                cv2.line(image, origin, tuple(int(v) for v in uv[k]), colour, 2)
        stem = Path(path).stem
        cv2.imwrite(str(folder / f"{stem}_render.png"), np.concatenate([crop, ren, blend], 1)[:, :, ::-1])
        cv2.imwrite(str(folder / f"{stem}_axes.png"), image[:, :, ::-1])
    print(f"wrote overlays to {folder}")
