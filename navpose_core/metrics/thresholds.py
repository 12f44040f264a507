"""The AP thresholds of navpose, defined once (reports, ``navpose test``, SAC evaluation, demo, experiments).

Two rotation means are in use and are named apart everywhere:

* the *report* mean, ``mean_ap_rot``: over every report threshold, :data:`ROTATION_THRESHOLDS_DEG`
  (5/10/15/30/60 degrees, the NOCS protocol's list);
* the *Table 1* mean, ``table1_mean_ap_rot``: over the three rotation thresholds of the paper's Table 1 for
  REAL275 and Cars, :data:`TABLE1_ROTATION_THRESHOLDS_DEG` (10/30/60 degrees; the paper's Faces rows use
  5/15/30, its "Mean AP_rot" row averages every dataset's three).

Translation means are over each unit's three thresholds (the same set in the report and in Table 1).

Convention: rotation thresholds in degrees; translation thresholds per unit: ``"normalised"`` is the norm of the
(tx, ty, s) residual in normalised image units (simulator targets and posed renders), ``"cm"`` and ``"m"`` are
camera-frame translation errors (REAL275 / NOCS).
"""

from __future__ import annotations

from navpose_core.errors import ConfigError

ROTATION_THRESHOLDS_DEG: tuple[float, ...] = (5.0, 10.0, 15.0, 30.0, 60.0)
TABLE1_ROTATION_THRESHOLDS_DEG: tuple[float, ...] = (10.0, 30.0, 60.0)
NORMALISED = "normalised"
TRANSLATION_THRESHOLDS: dict[str, tuple[float, ...]] = {
    NORMALISED: (0.02, 0.05, 0.1),
    "cm": (5.0, 10.0, 15.0),
    "m": (0.05, 0.10, 0.15),
}


def translation_thresholds(unit: str) -> tuple[float, ...]:
    """The translation thresholds of ``unit`` (a key of :data:`TRANSLATION_THRESHOLDS`)."""
    if unit not in TRANSLATION_THRESHOLDS:
        raise ConfigError(
            f"no default translation thresholds for unit {unit!r} (known: {sorted(TRANSLATION_THRESHOLDS)}); "
            f"pass translation_thresholds={{'{unit}': (...)}}")
    return TRANSLATION_THRESHOLDS[unit]
