"""``navpose score DIR``: score a folder of NOCS ``results_*.pkl`` files and report like ``navpose test``.

Prints the Markdown table (Table 1 shape) and, with ``--out``, writes report.json, report.md and
the AP plots there. APs are the NOCS scorer's (fixed mode by default; ``--compat`` reproduces the
reference scorer's numbers and defects; ``--drop-last-file`` also reproduces vnav's
``nocs/eval.py``, which skips the last file). Fractions and error statistics are those of the
3D-IoU-matched (prediction, GT) pairs.

Convention: rotation in degrees, translation in cm; exit code 0 on success, 2 on bad input.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from navpose_core.errors import NavposeError
from navpose_core.metrics.nocs_scorer import CATEGORIES, SYMMETRIC_CATEGORIES, NocsScore, score_folder
from navpose_core.metrics.thresholds import ROTATION_THRESHOLDS_DEG as ROTATION_THRESHOLDS
from navpose_core.metrics.thresholds import TRANSLATION_THRESHOLDS
from navpose_core.report import PolicyEvaluation, format_table, write_report

TRANSLATION_THRESHOLDS_CM = TRANSLATION_THRESHOLDS["cm"]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="navpose score", description=__doc__.split("\n\n")[0])
    p.add_argument("dir", type=Path, help="folder holding results_*.pkl (NOCS layout with pred_RTs_ours)")
    p.add_argument("--compat", action="store_true",
                   help="reproduce the reference NOCS scorer exactly, defects included (8-D box IoU, NaN errors match)")
    p.add_argument("--drop-last-file", action="store_true",
                   help="also skip the last file in sorted order, as vnav/nof nocs/eval.py do")
    p.add_argument("--out", type=Path, default=None, help="write report.json, report.md and plots to this folder")
    p.add_argument("--categories", nargs="+", default=list(CATEGORIES), choices=list(CATEGORIES), metavar="CAT",
                   help=f"categories to report (default: all of {' '.join(CATEGORIES)})")
    p.add_argument("--policy-name", default=None, help="column name in the report (default: the folder name)")
    p.add_argument("--pose-key", default="pred_RTs_ours",
                   help="which poses to score (default pred_RTs_ours; pred_RTs scores NOCS's own RGB-D poses)")
    return p


def evaluations_from_score(score: NocsScore, policy: str, categories: list[str]) -> list[PolicyEvaluation]:
    """One PolicyEvaluation per category: the IoU-matched pairs' errors plus the scorer's AP grid."""
    out = []
    for cat in categories:
        pairs = score.category_pairs(cat)
        out.append(PolicyEvaluation(
            policy=policy, category=cat,
            rotation_error_deg=np.array([p.rot_err_deg for p in pairs], dtype=np.float64),
            translation_error=np.array([p.trans_err_cm for p in pairs], dtype=np.float64),
            translation_unit="cm",
            scores=np.array([p.score for p in pairs], dtype=np.float64),
            symmetric=cat in SYMMETRIC_CATEGORIES,
            skipped=0,
            extra={"n_gt": score.n_gt[cat], "n_pred": score.n_pred[cat], "n_iou_matched_pairs": len(pairs),
                   "compat": score.compat},
            ap_grid=score.ap_grid(cat),
        ))
    return out


def main(argv: list[str]) -> int:
    args = build_parser().parse_args(argv)
    try:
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
        if args.out is not None:
            paths = write_report(evaluations, args.out, ROTATION_THRESHOLDS, TRANSLATION_THRESHOLDS_CM,
                                 title=f"NOCS score of {policy}",
                                 meta={"source": str(args.dir), "compat": args.compat, "files": score.files,
                                       "dropped_files": score.dropped_files, "pose_key": args.pose_key,
                                       "notes": score.notes})
            print(f"wrote {paths.json}, {paths.markdown}, {paths.rotation_plot}, {paths.translation_plot}")
    except NavposeError as exc:
        print(f"navpose score: error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main(sys.argv[1:]))
