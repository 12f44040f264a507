"""``navpose data ...``: synthesize, inspect, convert datasets and draw the instance grid.

Convention: ``main(argv)`` takes the arguments after ``navpose data`` and returns the exit status
(0 ok, 2 bad input or a dataset problem, with a one-line ``error:`` message on stderr).

    navpose data synth --category mug --instances 200 --views 100 --size 64 --out DIR
                       [--seed 0] [--split 0.8,0.1,0.1] [--purpose generator|navigation]
                       [--format navpose|chen-hdf5] [--background white|transparent] [--workers N]
    navpose data info DIR
    navpose data convert --to chen-hdf5 SRC_DIR OUT.hdf5 [--channel-order bgr|rgb]
    navpose data convert --to navpose SRC.hdf5 OUT_DIR --category mug --views-per-model 2592
    navpose data grid --out docs/images/synth_grid.png
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from navpose_core.commands.common import OneLineParser
from navpose_core.errors import NavposeError


def _split(text: str) -> tuple[float, float, float]:
    try:
        vals = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--split {text!r} must be three comma-separated numbers, e.g. 0.8,0.1,0.1") from None
    if len(vals) != 3:
        raise argparse.ArgumentTypeError(f"--split {text!r} must have three values (train, val, test)")
    return vals  # type: ignore[return-value]


def build_parser() -> OneLineParser:
    from navpose_core.data.categories import CATEGORIES, PURPOSES
    from navpose_core.data.synth import BACKGROUNDS, OUTPUT_FORMATS

    parser = OneLineParser(prog="navpose data", description="Synthetic posed category datasets.")
    sub = parser.add_subparsers(dest="command", required=True)

    s = sub.add_parser("synth", help="render procedural instances of a category into a dataset")
    s.add_argument("--category", required=True, help=f"one of: {', '.join(CATEGORIES)}")
    s.add_argument("--instances", type=int, default=200)
    s.add_argument("--views", type=int, default=100, help="views per instance")
    s.add_argument("--size", type=int, default=64, help="image side, pixels")
    s.add_argument("--out", type=Path, required=True)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--split", type=_split, default=(0.8, 0.1, 0.1), help="train,val,test fractions of the instances")
    s.add_argument("--purpose", default="generator", help=f"one of: {', '.join(PURPOSES)}")
    s.add_argument("--format", dest="output_format", default="navpose", help=f"one of: {', '.join(OUTPUT_FORMATS)}")
    s.add_argument("--background", default="white", help=f"one of: {', '.join(BACKGROUNDS)}")
    s.add_argument("--supersample", type=int, default=2, help="anti-aliasing factor (render larger, area-average)")
    s.add_argument("--lighting", type=float, default=1.0, help="lighting variation strength in [0, 1]")
    s.add_argument("--channel-order", default="bgr", help="channel order of a chen-hdf5 export (bgr as Chen et al.)")
    s.add_argument("--workers", type=int, default=1,
                   help="render processes (the dataset is bitwise the same for any number)")
    s.add_argument("--quiet", action="store_true", help="no progress bar")

    i = sub.add_parser("info", help="summarise a dataset folder")
    i.add_argument("root", type=Path)

    c = sub.add_parser("convert", help="convert between the navpose format and Chen et al.'s hdf5")
    c.add_argument("--to", required=True, choices=["chen-hdf5", "navpose"])
    c.add_argument("src", type=Path)
    c.add_argument("dst", type=Path)
    c.add_argument("--channel-order", default="bgr", help="channel order of the hdf5 images (bgr as Chen et al.)")
    c.add_argument("--category", help="category of the hdf5 (for --to navpose)")
    c.add_argument("--views-per-model", type=int, default=2592, help="contiguous views per model (for --to navpose)")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--split", type=_split, default=(0.8, 0.1, 0.1))

    g = sub.add_parser("grid", help="a picture: instances of every category at a few poses")
    g.add_argument("--out", type=Path, default=Path("docs/images/synth_grid.png"))
    g.add_argument("--instances", type=int, default=4)
    g.add_argument("--size", type=int, default=64)
    g.add_argument("--seed", type=int, default=0)
    return parser


def _run(args: argparse.Namespace) -> int:
    if args.command == "synth":
        from navpose_core.data.synth import SynthConfig, dataset_summary, synthesize

        config = SynthConfig(category=args.category, out=args.out, instances=args.instances, views=args.views,
                             size=args.size, seed=args.seed, split=args.split, purpose=args.purpose,
                             background=args.background, supersample=args.supersample, lighting=args.lighting,
                             output_format=args.output_format, channel_order=args.channel_order)
        root = synthesize(config, progress=not args.quiet, workers=args.workers)
        summary = dataset_summary(root)
        print(f"wrote {summary['images']} images of {summary['instances']} {summary['category']} instances to {root}")
        return 0
    if args.command == "info":
        from navpose_core.data.synth import dataset_summary

        print(json.dumps(dataset_summary(args.root), indent=2))
        return 0
    if args.command == "convert":
        from navpose_core.data.chen_hdf5 import chen_to_navpose, navpose_to_chen
        from navpose_core.errors import InvalidInputError

        if args.to == "chen-hdf5":
            out = navpose_to_chen(args.src, args.dst, args.channel_order)
        else:
            if not args.category:
                raise InvalidInputError("convert --to navpose needs --category (Chen's hdf5 does not store it)")
            out = chen_to_navpose(args.src, args.dst, args.category, args.views_per_model, args.channel_order,
                                  args.split, args.seed)
        print(f"wrote {out}")
        return 0
    if args.command == "grid":
        from navpose_core.data.grid import save_grid

        print(f"wrote {save_grid(args.out, instances=args.instances, size=args.size, seed=args.seed)}")
        return 0
    raise AssertionError(args.command)


def main(argv: list[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(sys.argv[1:] if argv is None else argv)
        return _run(args)
    except NavposeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted: run the same command again to resume", file=sys.stderr)
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
