"""Per-category navigation spaces of the voxel generator (vnav's limits).

Convention: radians / normalised image units as :class:`navpose_core.state.StatePrior`. Limits:
elevation 0..90 deg, azimuth -90..90 deg for non-symmetric categories, the full circle (periodic)
for symmetric ones (bottle, bowl, can) and for car; in-plane +-50 deg, s 0.9..1.2, tx, ty +-0.2,
|z| <= 3; initial pose elevation 45 deg, azimuth / in-plane / tx / ty 0, s 1.
"""

from __future__ import annotations

import math

from navpose_core.state import PoseRange, StatePrior

SYMMETRIC_CATEGORIES: frozenset[str] = frozenset({"bottle", "bowl", "can"})
FULL_CIRCLE_CATEGORIES: frozenset[str] = SYMMETRIC_CATEGORIES | {"car"}


def category_prior(category: str) -> StatePrior:
    """The state prior of ``category`` (unknown categories get the non-symmetric NOCS limits)."""
    limits = PoseRange.from_degrees(azimuth=(-90.0, 90.0), elevation=(0.0, 90.0), inplane=(-50.0, 50.0),
                                    tx=(-0.2, 0.2), ty=(-0.2, 0.2), scale=(0.9, 1.2))
    prior = StatePrior(limits=limits, targets=limits, initial=(0.0, math.pi / 4, 0.0, 0.0, 0.0, 1.0),
                       latent_limit=3.0, latent_std=1.0, symmetric=category in SYMMETRIC_CATEGORIES)
    if category in FULL_CIRCLE_CATEGORIES:
        prior = prior.with_full_azimuth()
    return prior
