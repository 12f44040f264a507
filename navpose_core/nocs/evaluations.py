"""NOCS scores as report rows: one :class:`PolicyEvaluation` per category (``navpose score`` and REAL275 tests).

Convention: rotation errors in degrees, translation errors in cm, of the 3D-IoU-matched
(prediction, ground truth) pairs; the AP grid is the NOCS scorer's.
"""

from __future__ import annotations

import numpy as np

from navpose_core.metrics.nocs_scorer import SYMMETRIC_CATEGORIES, NocsScore
from navpose_core.report import PolicyEvaluation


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
