"""``navpose data ...``: synthesize, inspect, convert datasets and draw the instance grid.

Convention: ``main(argv)`` takes the arguments after ``navpose data`` and returns the exit status
(0 ok, 2 bad input or a dataset problem, with a one-line ``error:`` message on stderr).

    navpose data synth --category mug --instances 200 --views 100 --size 64 --out DIR
                       [--seed 0] [--split 0.8,0.1,0.1] [--purpose generator|navigation]
                       [--format navpose|chen-hdf5] [--background white|transparent] [--workers N]
    navpose data synth --meshes DIR --category NAME --views 100 --size 64 --out DIR
                       [--up +y] [--front +x] | [--align 9 numbers] [--symmetric] [--colour R,G,B]
                       [--pose-ranges FILE.yaml] [--azimuth MIN,MAX] [--elevation MIN,MAX] [--inplane MIN,MAX]
                       [--shift MIN,MAX] [--scale MIN,MAX] [--instances N (the first N usable meshes)]
    navpose data info DIR
    navpose data convert --to chen-hdf5 SRC_DIR OUT.hdf5 [--channel-order bgr|rgb]
    navpose data convert --to navpose SRC.hdf5 OUT_DIR --category mug --views-per-model 2592
    navpose data grid --out docs/images/synth_grid.png
    navpose data grid --meshes DIR [--up ... --front ... | --align ...] --out grid.png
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


def _numbers(count: int, what: str, example: str):  # type: ignore[no-untyped-def]
    def parse(text: str) -> tuple[float, ...]:
        try:
            vals = tuple(float(x) for x in text.split(","))
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what} {text!r} must be {count} comma-separated numbers, e.g. {example}") from None
        if len(vals) != count:
            raise argparse.ArgumentTypeError(f"{what} {text!r} must have {count} values, e.g. {example}")
        return vals
    return parse


def _add_frame_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--meshes", type=Path, default=None,
                   help="a folder of your meshes (OBJ/GLB/PLY/...; one object per file, ShapeNet or NOCS layouts)")
    p.add_argument("--up", default=None, help="the meshes' axis that points up (+x,-x,+y,-y,+z,-z; default +y)")
    p.add_argument("--front", default=None,
                   help="the meshes' axis that points to the front, seen at azimuth 0 (default +x)")
    p.add_argument("--align", type=_numbers(9, "--align", "1,0,0,0,0,1,0,-1,0"), default=None,
                   help="instead of --up/--front: the 3x3 rotation file -> NOCS frame, 9 numbers row-major")
    p.add_argument("--colour", type=_numbers(3, "--colour", "0.6,0.6,0.7"), default=None,
                   help="RGB in [0, 1] for meshes without texture, vertex or material colours")


def _frame(args: argparse.Namespace):  # type: ignore[no-untyped-def]
    from navpose_core.data.meshes import MeshFrame
    from navpose_core.errors import InvalidInputError

    if args.align is not None:
        if args.up is not None or args.front is not None:
            raise InvalidInputError("give either --align or --up/--front, not both")
        return MeshFrame.from_values(args.align)
    return MeshFrame.from_axes(args.up or "+y", args.front or "+x")


def _colour(args: argparse.Namespace) -> tuple[float, float, float, float]:
    from navpose_core.data.meshes import DEFAULT_COLOUR
    from navpose_core.errors import InvalidInputError

    if args.colour is None:
        return DEFAULT_COLOUR
    if any(not 0.0 <= c <= 1.0 for c in args.colour):
        raise InvalidInputError(f"--colour {','.join(map(str, args.colour))} must be three values in [0, 1]")
    return (float(args.colour[0]), float(args.colour[1]), float(args.colour[2]), 1.0)


MESH_ONLY = ("up", "front", "align", "colour", "symmetric", "pose_ranges", "azimuth", "elevation", "inplane",
             "shift", "scale")


def _mesh_source(args: argparse.Namespace):  # type: ignore[no-untyped-def]
    """The scanned meshes of ``synth --meshes`` (each skipped file printed as one line)."""
    from navpose_core.data.meshes import check_category_name, scan_meshes
    from navpose_core.data.pose_ranges import PoseRanges, read_pose_ranges
    from navpose_core.errors import InvalidInputError

    check_category_name(args.category)  # before a long scan
    if args.instances is not None and args.instances < 1:
        raise InvalidInputError(f"--instances {args.instances} must be >= 1 (with --meshes: the first N usable meshes)")
    ranges = read_pose_ranges(args.pose_ranges) if args.pose_ranges else PoseRanges()
    ranges = ranges.updated(azimuth=args.azimuth, elevation=args.elevation, inplane=args.inplane, shift=args.shift,
                            scale=args.scale)
    source = scan_meshes(args.meshes, _frame(args), _colour(args), args.symmetric, ranges, limit=args.instances)
    for file, reason in source.skipped:
        print(f"skipped {file}: {reason}", file=sys.stderr)
    kinds: dict[str, int] = {}
    for info in source.files:
        kinds[info.appearance] = kinds.get(info.appearance, 0) + 1
    print(f"meshes: {len(source.files)} usable ({', '.join(f'{n} {k}' for k, n in sorted(kinds.items()))}), "
          f"{len(source.skipped)} skipped", file=sys.stderr)
    return source


def build_parser() -> OneLineParser:
    from navpose_core.data.categories import CATEGORIES, PURPOSES
    from navpose_core.data.synth import BACKGROUNDS, OUTPUT_FORMATS

    parser = OneLineParser(prog="navpose data", description="Synthetic posed category datasets.")
    sub = parser.add_subparsers(dest="command", required=True)

    s = sub.add_parser("synth", help="render procedural instances of a category (or your meshes) into a dataset")
    s.add_argument("--category", required=True, help=f"one of: {', '.join(CATEGORIES)}; with --meshes: your name")
    s.add_argument("--instances", type=int, default=None,
                   help="procedural instances (default 200); with --meshes: use the first N usable meshes (default all)")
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
    _add_frame_options(s)
    s.add_argument("--symmetric", action="store_true",
                   help="with --meshes: rotation about the up axis is unobservable (bottle-like objects)")
    s.add_argument("--pose-ranges", type=Path, default=None,
                   help="with --meshes: a YAML of azimuth, elevation, inplane, shift, scale ranges ([min, max])")
    for name, unit in (("azimuth", "degrees"), ("elevation", "degrees"), ("inplane", "degrees"),
                       ("shift", "normalised image units, tx and ty"), ("scale", "unitless, s > 1 shrinks")):
        s.add_argument(f"--{name}", type=_numbers(2, f"--{name}", "-30,30"), default=None,
                       help=f"with --meshes: the {name} range MIN,MAX ({unit}); wins over --pose-ranges; "
                            f"a negative MIN needs '=': --{name}=-30,30")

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
    g.add_argument("--instances", type=int, default=None,
                   help="instances per category (default 4); with --meshes: at most this many meshes (default 24)")
    g.add_argument("--size", type=int, default=64)
    g.add_argument("--seed", type=int, default=0)
    _add_frame_options(g)
    return parser


def _run(args: argparse.Namespace) -> int:
    if args.command == "synth":
        from navpose_core.data.synth import SynthConfig, dataset_summary, synthesize

        from navpose_core.errors import InvalidInputError

        source = None
        if args.meshes is not None:
            source = _mesh_source(args)
        else:
            given = [f"--{k.replace('_', '-')}" for k in MESH_ONLY if getattr(args, k) not in (None, False)]
            if given:
                raise InvalidInputError(f"{', '.join(given)} only apply with --meshes DIR; a procedural category takes "
                                        "its frame, symmetry and pose ranges from navpose's table")
        instances = len(source.files) if source is not None else (200 if args.instances is None else args.instances)
        config = SynthConfig(category=args.category, out=args.out, instances=instances, views=args.views,
                             size=args.size, seed=args.seed, split=args.split, purpose=args.purpose,
                             background=args.background, supersample=args.supersample, lighting=args.lighting,
                             output_format=args.output_format, channel_order=args.channel_order, meshes=source)
        root = synthesize(config, progress=not args.quiet, workers=args.workers)
        summary = dataset_summary(root)
        skipped = f" ({summary['skipped']} mesh files skipped)" if source is not None else ""
        print(f"wrote {summary['images']} images of {summary['instances']} {summary['category']} instances to {root}"
              f"{skipped}")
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
        from navpose_core.data.grid import save_grid, save_mesh_grid

        if args.meshes is not None:
            from navpose_core.data.meshes import scan_meshes

            source = scan_meshes(args.meshes, _frame(args), _colour(args))
            for file, reason in source.skipped:
                print(f"skipped {file}: {reason}", file=sys.stderr)
            limit = 24 if args.instances is None else args.instances
            print(f"wrote {save_mesh_grid(args.out, source, size=args.size, limit=limit)}")
            return 0
        instances = 4 if args.instances is None else args.instances
        print(f"wrote {save_grid(args.out, instances=instances, size=args.size, seed=args.seed)}")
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
