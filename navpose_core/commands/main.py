"""The ``navpose`` command: dispatch to the subcommands.

``fit``, ``validate`` and ``test`` are LightningCLI subcommands (:mod:`navpose_core.commands.lightning`);
``predict``, ``demo``, ``score``, ``data`` and ``plugins`` are navpose's own. Every subcommand takes
``--generator NAME`` and ``--policy NAME`` (``NAME+gd[N]`` for the hybrid, parsed by
:func:`navpose_core.registry.parse_policy_spec`) with the chosen plugin's options as
``--generator.KEY VALUE`` / ``--policy.KEY VALUE``.

This module imports neither torch nor Lightning at import time, so ``navpose plugins list`` and
``navpose --help`` stay fast and immune to broken plugins.

Convention: exit status 0 on success, 2 on a bad input (one ``error:`` line on stderr, nothing
written), 130/143 when interrupted (Ctrl-C / SIGTERM).
"""

from __future__ import annotations

import os
import sys

from navpose_core.commands.common import OneLineParser
from navpose_core.errors import NavposeError
from navpose_core.registry import check_plugin, discover

USAGE = """usage: navpose <command> [options]

Category-level object pose estimation by analysis-by-synthesis, as visual navigation.

commands:
  demo       the quick-start job: DAgger on the shipped voxel mug vs GD and GD-32 (minutes on a CPU)
  fit        train a navigation policy in the simulator   (navpose fit --generator voxel --policy dagger)
  test       evaluate a policy and write report.json/report.md/plots
                                                         (navpose test --generator voxel --policy gd)
  validate   run the validation loop of a policy
  predict    poses for images given with a mask or a box (JSON, optional overlays)
  score      score a folder of NOCS results_*.pkl files   (navpose score DIR)
  data       synthesize, inspect and convert datasets     (navpose data synth --category mug ...)
  plugins    list installed generators/policies, check them (navpose plugins list | check [NAME])

Run `navpose <command> --help` for the options of a command; add --generator NAME --policy NAME to see
the options of those plugins (e.g. `navpose fit --generator voxel --policy dagger --help`).
"""


def plugins_main(argv: list[str]) -> int:
    parser = OneLineParser(prog="navpose plugins", description="installed navpose plugins")
    sub = parser.add_subparsers(dest="action", required=True)
    sub.add_parser("list", help="list plugins from package metadata (imports nothing)")
    check = sub.add_parser("check", help="import plugins and run the conformance kit")
    check.add_argument("name", nargs="?", help="a plugin name (default: all)")
    check.add_argument("--kind", choices=["generator", "policy"], help="restrict to one kind")
    check.add_argument("--no-run", action="store_true", help="import and check signatures only")
    args = parser.parse_args(argv)
    registry = discover()
    if args.action == "list":
        rows = [("NAME", "KIND", "DISTRIBUTION", "VERSION", "TARGET")]
        conflicts = registry.conflicts()
        for p in registry.plugins:
            flag = "  (DUPLICATE)" if (p.kind, p.name) in conflicts else ""
            rows.append((p.name, p.kind, p.distribution, p.version, p.target + flag))
        widths = [max(len(r[c]) for r in rows) for c in range(4)]
        for r in rows:
            print("  ".join(r[c].ljust(widths[c]) for c in range(4)) + "  " + r[4])
        return 0
    chosen = [p for p in registry.plugins if (args.name is None or p.name == args.name)
              and (args.kind is None or p.kind == args.kind)]
    if not chosen:
        print(f"error: no installed plugin named {args.name!r}; installed: "
              f"{', '.join(sorted({p.name for p in registry.plugins}))}", file=sys.stderr)
        return 2
    failed = 0
    for info in chosen:
        result = check_plugin(info, registry, run_conformance=not args.no_run)
        status = "OK" if result.ok else "BROKEN"
        print(f"{status:6s} {info.kind:9s} {info.name:12s} {info.distribution} {info.version} ({info.target})")
        for problem in result.problems:
            print(f"         - {problem}")
        for note in result.notes:
            if result.ok:
                print(f"         . {note}")
        failed += 0 if result.ok else 1
    return 1 if failed else 0


def _dispatch(command: str, argv: list[str], rest: list[str]) -> int:
    if command == "plugins":
        return plugins_main(rest)
    if command == "score":
        from navpose_core.commands.score import main as score_main

        return int(score_main(rest) or 0)
    if command == "data":
        from navpose_core.commands.data import main as data_main

        return int(data_main(rest) or 0)
    if command == "predict":
        from navpose_core.commands.predict import main as predict_main

        return int(predict_main(rest) or 0)
    if command == "demo":
        from navpose_core.commands.demo import main as demo_main

        return int(demo_main(rest) or 0)
    if command in ("fit", "validate", "test"):
        from navpose_core.commands.lightning import lightning_main

        return lightning_main(argv)
    print(f"error: unknown command {command!r}; commands: demo, fit, test, validate, predict, score, data, "
          "plugins (navpose --help)", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    try:
        if not argv or argv[0] in ("-h", "--help", "help"):
            print(USAGE)
            return 0
        if argv[0] in ("-V", "--version"):
            from navpose_core import __version__

            print(f"navpose {__version__}")
            return 0
        try:
            return _dispatch(argv[0], argv, argv[1:])
        except NavposeError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            print("interrupted: nothing more was written; run the same command again to start over "
                  "(`navpose fit --ckpt_path last` resumes a training run)", file=sys.stderr)
            return 130
    except BrokenPipeError:  # `navpose --help | head -3`: the reader left; say nothing more
        _silence_stdout()
        return 0


def _silence_stdout() -> None:
    """Point stdout at /dev/null so Python's exit-time flush of a closed pipe raises nothing."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):  # stdout is not a real file (captured): nothing to silence
        pass


def console_main() -> None:
    """The ``navpose`` console script."""
    try:
        code = main()
        sys.stdout.flush()  # a closed pipe shows here, not in Python's exit-time flush
    except BrokenPipeError:
        _silence_stdout()
        code = 0
    sys.exit(code)


if __name__ == "__main__":  # pragma: no cover
    console_main()
