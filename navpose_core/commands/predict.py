"""``navpose predict``: object poses for images given with a mask or a box (or already cropped).

    navpose predict img.png --masks mask.png --generator voxel --generator.checkpoint mug \
                    --policy dagger+gd --ckpt_path dagger.ckpt --overlays out/

Each image is cropped the way the reference code prepares its targets (mask with white
background, box padded to a square, resized to the generator's size), the policy navigates to the
final state, and the state is converted to a camera-frame pose with the intrinsics and the
category's mean scale. Output: JSON (state, R, t per image); optional overlays (the final rendering
blended over the crop and the object's axes drawn on the input).

Convention: images are read as 8-bit colour files (RGB after decoding); masks as single-channel
files, non-zero = object; boxes as ``y1,x1,y2,x2`` pixels; intrinsics as ``fx,fy,cx,cy`` pixels
(default: NOCS REAL275); R, t are the object pose in the OpenCV camera frame, t in metres. Images
must be 16 to 4096 pixels a side; boxes must lie inside their image.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from navpose_core.commands.common import (
    OneLineParser,
    PluginArgs,
    check_checkpoint_file,
    check_input_file,
    check_output_dir,
    check_output_file,
    plugin_help,
    require_weights,
    split_plugin_args,
    take_policy_checkpoint,
)
from navpose_core.errors import ConfigError, ImageError, NavposeError
from navpose_core.registry import build_plugin, parse_policy_spec, resolve

MIN_IMAGE_SIDE = 16
"""Smallest image side accepted (an object crop needs pixels to be matched against a rendering)."""

MAX_IMAGE_SIDE = 4096
"""Largest image side accepted: the crop is resized to the generator's size anyway; downscale larger photos."""


def _read_image(path: str) -> Any:
    import cv2

    check_input_file(path, "image")
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ImageError(f"image {path} cannot be decoded (not an image, or a format OpenCV cannot read)")
    height, width = bgr.shape[:2]
    if min(height, width) < MIN_IMAGE_SIDE:
        raise ImageError(f"image {path} is {width}x{height} px: too small to hold an object; give images of at least "
                         f"{MIN_IMAGE_SIDE}x{MIN_IMAGE_SIDE} px")
    if max(height, width) > MAX_IMAGE_SIDE:
        raise ImageError(f"image {path} is {width}x{height} px: larger than {MAX_IMAGE_SIDE} px a side; downscale it "
                         "(the object crop is resized to the generator's size anyway)")
    return bgr[:, :, ::-1].copy()


def _read_mask(path: str, shape: tuple[int, int]) -> Any:
    import cv2

    m = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if m is None:
        raise ImageError(f"mask {path} cannot be decoded")
    if m.ndim == 3:
        m = m[..., 0]
    if m.shape[:2] != shape:
        raise ImageError(f"mask {path} is {m.shape[1]}x{m.shape[0]} but its image is {shape[1]}x{shape[0]}; "
                         "give the mask of that image")
    return m > 0


def _parse_box(text: str) -> tuple[int, int, int, int]:
    try:
        y1, x1, y2, x2 = (int(round(float(v))) for v in text.split(","))
    except ValueError as exc:
        raise ConfigError(f"box {text!r} must be four numbers y1,x1,y2,x2") from exc
    if y2 <= y1 or x2 <= x1:
        raise ConfigError(f"box {text!r} is empty: boxes are y1,x1,y2,x2 pixels with y2 > y1 and x2 > x1")
    return y1, x1, y2, x2


def _check_box_inside(box: tuple[int, int, int, int], shape: tuple[int, int], image: str) -> None:
    y1, x1, y2, x2 = box
    height, width = shape
    if y1 < 0 or x1 < 0 or y2 > height or x2 > width:
        raise ImageError(f"box {y1},{x1},{y2},{x2} reaches past the edge of {image} ({width}x{height} px): give "
                         f"0 <= y1 < y2 <= {height} and 0 <= x1 < x2 <= {width}")


def _parse_intrinsics(text: str) -> tuple[float, float, float, float]:
    try:
        fx, fy, cx, cy = (float(v) for v in text.split(","))
    except ValueError as exc:
        raise ConfigError(f"--intrinsics {text!r} must be four numbers fx,fy,cx,cy (pixels)") from exc
    if fx <= 0 or fy <= 0:
        raise ConfigError(f"--intrinsics {text!r}: the focal lengths fx, fy must be > 0")
    return fx, fy, cx, cy


def build_parser() -> OneLineParser:
    p = OneLineParser(prog="navpose predict", description=__doc__.split("\n\n")[0], add_help=False,
                                epilog="Options of the chosen plugins: add --generator NAME --policy NAME to --help, "
                                       "or --generator.help NAME / --policy.help NAME.")
    p.add_argument("-h", "--help", action="store_true", help="show this help (and the chosen plugins' options)")
    p.add_argument("images", nargs="*", help="image files")
    p.add_argument("--generator", help="generator plugin name or class path (e.g. voxel); its options follow as "
                                       "--generator.KEY VALUE (e.g. --generator.checkpoint mug)")
    p.add_argument("--policy", default="gd", help="policy: gd, bc, dagger, sac, NAME+gd[N] (the hybrid) or a class "
                                                  "path; its options follow as --policy.KEY VALUE "
                                                  "(e.g. --policy.steps 10)")
    p.add_argument("--ckpt_path", help="a trained policy checkpoint (navpose fit output); or --policy.checkpoint "
                                       "NAME for a shipped one (e.g. --policy dagger --policy.checkpoint mug)")
    p.add_argument("--masks", nargs="*", default=None, help="one mask file per image")
    p.add_argument("--boxes", nargs="*", default=None, help="one box y1,x1,y2,x2 per image")
    p.add_argument("--cropped", action="store_true", help="images are already object crops")
    p.add_argument("--intrinsics", default=None, help="fx,fy,cx,cy in pixels (default: NOCS REAL275)")
    p.add_argument("--mean-scale", type=float, default=None, help="category mean size in metres")
    p.add_argument("--out", default="predictions.json", help="JSON output file")
    p.add_argument("--overlays", default=None, help="folder for overlay images")
    return p


def main(argv: list[str]) -> int:
    """Run ``navpose predict``: 0 on success, 2 with one ``error:`` line on a bad input (nothing written)."""
    try:
        return _main(argv)
    except NavposeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


def _main(argv: list[str]) -> int:
    plugins = split_plugin_args(list(argv))
    parser = build_parser()
    args = parser.parse_args(plugins.rest)
    args.policy = plugins.names.get("policy", args.policy)
    args.generator = plugins.names.get("generator", args.generator)
    args.ckpt_path = take_policy_checkpoint(plugins.options.get("policy", []), args.policy, args.ckpt_path)
    if plugins.help:
        for kind, name in plugins.help.items():
            print(plugin_help(kind, name, {"generator"} if kind == "policy" else set()))
        return 0
    if args.help:
        parser.print_help()
        for kind in ("generator", "policy"):
            name = getattr(args, kind)
            if name and (kind == "generator" or "generator" in plugins.names or "policy" in plugins.names):
                print()
                print(plugin_help(kind, name, {"generator"} if kind == "policy" else set()))
        return 0
    images = _check_arguments(args)
    return _run(args, plugins, images)


def _check_arguments(args: argparse.Namespace) -> list[Any]:
    """Everything that can be checked without torch: files, counts, boxes, output paths; the decoded images."""
    if not args.images:
        raise ConfigError("navpose predict needs at least one image file (navpose predict img.png --masks mask.png "
                          "--generator voxel ...)")
    if not args.generator:
        raise ConfigError("navpose predict needs --generator NAME (navpose plugins list shows the installed ones)")
    n = len(args.images)
    for name, values in (("--masks", args.masks), ("--boxes", args.boxes)):
        if values is not None and len(values) not in (0, n):
            raise ConfigError(f"{name} has {len(values)} entries for {n} images; give one per image")
    for path in args.images:
        check_input_file(path, "image")
    for path in args.masks or []:
        check_input_file(path, "mask", "--masks")
    for box in args.boxes or []:
        _parse_box(box)
    if args.intrinsics:
        _parse_intrinsics(args.intrinsics)
    if args.mean_scale is not None and not args.mean_scale > 0:
        raise ConfigError(f"--mean-scale must be > 0 (metres), got {args.mean_scale}")
    if args.ckpt_path:
        check_input_file(args.ckpt_path, "policy checkpoint", "--ckpt_path")
    check_output_file(args.out, "--out")
    if args.overlays:
        check_output_dir(args.overlays, "--overlays")
    images = [_read_image(path) for path in args.images]
    for i, box in enumerate(args.boxes or []):
        _check_box_inside(_parse_box(box), images[i].shape[:2], args.images[i])
    return images


def _run(args: argparse.Namespace, plugins: PluginArgs, images: list[Any]) -> int:
    import cv2
    import numpy as np
    import torch

    from navpose_core.crop_camera import CATEGORY_MEAN_SCALES, REAL275_INTRINSICS, crop_object, crop_state_to_camera_pose
    from navpose_core.io import atomic_write_json

    spec = parse_policy_spec(args.policy)
    info = None
    if args.ckpt_path:
        info = check_checkpoint_file(args.ckpt_path, policy_class=resolve("policy", spec.name))
    generator = build_plugin("generator", args.generator, plugins.options.get("generator", []))
    options = [f"{k}={v}" for k, v in spec.options().items()] + plugins.options.get("policy", [])
    policy = build_plugin("policy", spec.name, options, generator=generator)
    require_weights(policy, info is not None, "predict", args.policy)
    if args.ckpt_path:
        ckpt = torch.load(args.ckpt_path, map_location="cpu", weights_only=True)
        policy.on_load_checkpoint(ckpt)
        policy.load_state_dict(ckpt["state_dict"])
    policy.eval()
    if args.intrinsics:
        fx, fy, cx, cy = _parse_intrinsics(args.intrinsics)
        K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dtype=np.float64)
    else:
        K = np.asarray(REAL275_INTRINSICS, dtype=np.float64)
    mean_scale = args.mean_scale or CATEGORY_MEAN_SCALES.get(generator.category, 1.0)
    crops, infos, originals = [], [], []
    for i, image in enumerate(images):
        if args.cropped:
            image = cv2.resize(image, (generator.image_size, generator.image_size), interpolation=cv2.INTER_AREA)
            mask, box = None, (0, 0, image.shape[0], image.shape[1])
            crop, crop_info = crop_object(image, None, box, size=generator.image_size, margin=0)
        else:
            mask = _read_mask(args.masks[i], image.shape[:2]) if args.masks else None
            box = _parse_box(args.boxes[i]) if args.boxes else None
            crop, crop_info = crop_object(image, mask, box, size=generator.image_size)
        crops.append(crop)
        infos.append(crop_info)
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


def _write_overlays(folder: Path, paths: list[str], originals: list[Any], target: Any, generator: Any,
                    states: Any, R: Any, t: Any, K: Any, mean_scale: float) -> None:
    import cv2
    import numpy as np
    import torch

    from navpose_core.io import tensor_to_image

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
