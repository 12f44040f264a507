"""``navpose score DIR``: score a folder of NOCS ``results_*.pkl`` files and report like ``navpose test``.

Prints the Markdown table (Table 1 shape) and writes report.json, report.md and the AP plots to
``--out`` (default ``runs/score/<DIR's name>``). APs are the NOCS scorer's (fixed mode by default;
``--compat`` reproduces the reference scorer's numbers and defects; ``--drop-last-file`` also
reproduces vnav's ``nocs/eval.py``, which skips the last file). Fractions and error statistics are
those of the 3D-IoU-matched (prediction, GT) pairs.

Convention: rotation in degrees, translation in cm; the console table gives APs in percent,
report.json in percent too (``*_pct`` keys); exit code 0 on success, 2 on bad input.
"""

from __future__ import annotations

import sys
from pathlib import Path

from navpose_core.commands.common import OneLineParser, check_output_dir
from navpose_core.errors import ConfigError, NavposeError
from navpose_core.metrics.nocs_scorer import CATEGORIES
from navpose_core.metrics.thresholds import ROTATION_THRESHOLDS_DEG as ROTATION_THRESHOLDS
from navpose_core.metrics.thresholds import TRANSLATION_THRESHOLDS

TRANSLATION_THRESHOLDS_CM = TRANSLATION_THRESHOLDS["cm"]


def build_parser() -> OneLineParser:
    p = OneLineParser(prog="navpose score", description=__doc__.split("\n\n")[0])
    p.add_argument("dir", type=Path, help="folder holding results_*.pkl (NOCS layout with pred_RTs_ours)")
    p.add_argument("--compat", action="store_true",
                   help="reproduce the reference NOCS scorer exactly, defects included (8-D box IoU, NaN errors match)")
    p.add_argument("--drop-last-file", action="store_true",
                   help="also skip the last file in sorted order, as vnav/nof nocs/eval.py do")
    p.add_argument("--out", type=Path, default=None,
                   help="folder for report.json, report.md and plots (default: runs/score/<DIR's name>)")
    p.add_argument("--categories", nargs="+", default=list(CATEGORIES), choices=list(CATEGORIES), metavar="CAT",
                   help=f"categories to report (default: all of {' '.join(CATEGORIES)})")
    p.add_argument("--policy-name", default=None, help="column name in the report (default: the folder name)")
    p.add_argument("--pose-key", default="pred_RTs_ours",
                   help="which poses to score (default pred_RTs_ours; pred_RTs scores NOCS's own RGB-D poses)")
    return p


def main(argv: list[str]) -> int:
    try:
        args = build_parser().parse_args(argv)
        if not args.dir.is_dir():
            raise ConfigError(f"{args.dir} is not a folder; give the folder holding the results_*.pkl files")
        out = args.out if args.out is not None else Path("runs") / "score" / (args.dir.resolve().name or "results")
        check_output_dir(out, "--out")
        from navpose_core.metrics.nocs_scorer import score_folder
        from navpose_core.nocs.evaluations import evaluations_from_score
        from navpose_core.report import format_table, write_report

        score = score_folder(args.dir, compat=args.compat, drop_last_file=args.drop_last_file, pose_key=args.pose_key)
        policy = args.policy_name or args.dir.resolve().name
        categories = list(dict.fromkeys(args.categories))
        evaluations = evaluations_from_score(score, policy, categories)
        mode = "compat (reference scorer, defects included)" if args.compat else "fixed (default)"
        print(f"NOCS scorer, {mode}: {len(score.files)} files"
              + (f", dropped {score.dropped_files}" if score.dropped_files else ""))
        for note in score.notes:
            print(f"note: {note}")
        print(format_table(evaluations, ROTATION_THRESHOLDS, TRANSLATION_THRESHOLDS_CM))
        print("(AP values in percent; report.json holds the same APs in percent, with 95 % intervals)")
        paths = write_report(evaluations, out, ROTATION_THRESHOLDS, TRANSLATION_THRESHOLDS_CM,
                             title=f"NOCS score of {policy}",
                             meta={"source": str(args.dir), "compat": args.compat, "files": score.files,
                                   "dropped_files": score.dropped_files, "pose_key": args.pose_key,
                                   "notes": score.notes})
        print(f"wrote {paths.json}, {paths.markdown}, {paths.rotation_plot}, {paths.translation_plot}")
    except NavposeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main(sys.argv[1:]))
