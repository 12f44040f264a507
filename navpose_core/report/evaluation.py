"""What a test loop hands the report writer: per-sample errors of one policy on one category.

Convention: ``rotation_error_deg`` (N,) degrees, already under the category's symmetry rule
(``symmetric`` records that it was applied); ``translation_error`` (N,) in ``translation_unit``
(REAL275/NOCS: "cm"); ``scores`` (N,) detection confidences (NOCS AP ranks by them) or None (AP
is then the fraction under the threshold); a NaN error marks a failed sample, counted as a miss.
``skipped`` counts inputs that could not be evaluated at all (unreadable image, empty mask, ...):
they are reported, never silently dropped. ``ap_grid`` optionally carries APs computed elsewhere
(the NOCS scorer, which matches predictions to GTs within images); the report then reads its APs
from it and the fractions and error statistics from the samples. ``records`` optionally carries the per-target records
(:class:`~navpose_core.metrics.records.TargetRecords`: goal and final state, errors, image losses,
seconds), written into report.json and used to compare policies on their matched targets.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from torch import Tensor

from navpose_core.errors import InvalidInputError
from navpose_core.metrics.ap import APGrid
from navpose_core.metrics.records import TargetRecords


@dataclass
class PolicyEvaluation:
    """Per-sample results of one policy on one category (see the module docstring)."""

    policy: str
    category: str
    rotation_error_deg: np.ndarray
    translation_error: np.ndarray
    translation_unit: str = "cm"
    scores: np.ndarray | None = None
    symmetric: bool = False
    seconds_per_image: float = float("nan")
    skipped: int = 0
    extra: dict[str, Any] = field(default_factory=dict)
    ap_grid: APGrid | None = None
    records: TargetRecords | None = None

    @classmethod
    def from_records(cls, policy: str, category: str, records: TargetRecords, translation_unit: str,
                     **kwargs: Any) -> PolicyEvaluation:
        """An evaluation whose errors are those of ``records`` (the policy test loops' path)."""
        seconds = float(records.seconds.mean()) if records.n else float("nan")
        return cls(policy, category, records.rotation_error_deg, records.translation_error, translation_unit,
                   seconds_per_image=kwargs.pop("seconds_per_image", seconds), records=records, **kwargs)

    def restricted_to(self, indices: np.ndarray) -> PolicyEvaluation:
        """This evaluation on the targets ``indices`` only (needs ``records``): a comparison's matched subset."""
        if self.records is None:
            raise InvalidInputError(f"{self.policy}/{self.category} has no per-target records to restrict")
        sub = self.records.subset(indices)
        return PolicyEvaluation.from_records(self.policy, self.category, sub, self.translation_unit,
                                             symmetric=self.symmetric, skipped=self.skipped, extra=dict(self.extra))

    def __post_init__(self) -> None:
        if not self.policy or not self.category:
            raise InvalidInputError(f"policy and category must be non-empty names, got {self.policy!r}, {self.category!r}")
        self.rotation_error_deg = self._vector(self.rotation_error_deg, "rotation_error_deg")
        self.translation_error = self._vector(self.translation_error, "translation_error")
        if self.rotation_error_deg.shape != self.translation_error.shape:
            raise InvalidInputError(
                f"{self.policy}/{self.category}: rotation_error_deg has {len(self.rotation_error_deg)} samples but "
                f"translation_error has {len(self.translation_error)}; give one value per sample in each")
        if self.scores is not None:
            self.scores = self._vector(self.scores, "scores")
            if self.scores.shape != self.rotation_error_deg.shape or not np.isfinite(self.scores).all():
                raise InvalidInputError(
                    f"{self.policy}/{self.category}: scores must be finite, one per sample ({len(self.rotation_error_deg)}); "
                    "pass scores=None when there are no confidences")
        if int(self.skipped) < 0:
            raise InvalidInputError(f"skipped must be >= 0, got {self.skipped}")
        self.skipped = int(self.skipped)
        if self.records is not None:
            same = (self.records.n == len(self.rotation_error_deg)
                    and np.array_equal(self.records.rotation_error_deg, self.rotation_error_deg, equal_nan=True)
                    and np.array_equal(self.records.translation_error, self.translation_error, equal_nan=True))
            if not same:
                raise InvalidInputError(f"{self.policy}/{self.category}: records disagree with the per-sample errors")
        self.seconds_per_image = float(self.seconds_per_image)
        if not math.isnan(self.seconds_per_image) and self.seconds_per_image < 0:
            raise InvalidInputError(f"seconds_per_image must be >= 0 (or NaN if unknown), got {self.seconds_per_image}")

    @staticmethod
    def _vector(x: Any, what: str) -> np.ndarray:
        if isinstance(x, Tensor):
            x = x.detach().cpu().numpy()
        a = np.asarray(x, dtype=np.float64)
        if a.ndim != 1:
            raise InvalidInputError(f"{what} must be 1-D (one value per sample), got shape {a.shape}")
        return a

    @property
    def n(self) -> int:
        return int(len(self.rotation_error_deg))


@dataclass
class TrajectoryStrip:
    """One sample's navigation for the Fig. 4-style grid.

    Convention: ``target`` and each frame (3, H, W) RGB in [-1, 1]; ``frames`` in step order,
    ``frames[0]`` the initial rendering and ``frames[-1]`` the final one.
    """

    target: Tensor
    frames: list[Tensor]
    label: str = ""

    def __post_init__(self) -> None:
        if not self.frames:
            raise InvalidInputError("TrajectoryStrip needs at least one frame (the initial rendering)")
        for k, im in enumerate([self.target, *self.frames]):
            if not isinstance(im, Tensor) or im.ndim != 3 or im.shape[0] != 3:
                shape = tuple(im.shape) if isinstance(im, Tensor) else type(im).__name__
                raise InvalidInputError(f"TrajectoryStrip images must be (3, H, W) tensors in [-1, 1]; image {k} is {shape}")
