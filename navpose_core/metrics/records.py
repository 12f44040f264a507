"""Per-target records of one policy's evaluation: what was asked, where it ended, how far off, how long.

Convention: one row per target, sorted by ``index`` (the target's position in the comparison's goal tensor or
dataset, the same for every policy of a comparison, so two policies' records match by index); ``goal`` (N, G) the
ground-truth state vector (simulator targets: the full (az, el, ip, tx, ty, s, z...) goal; image targets: the
(az, el, ip, tx, ty, s) pose); ``final`` (N, F) the final state vector; ``rotation_error_deg`` (N,) degrees
(symmetry-aware); ``translation_error`` (N,) in the evaluation's translation unit; ``image_loss`` (N,) the image
loss (named by ``image_loss_name``) of the final state's rendering against the target;
``image_loss_before_refinement`` (N,) the same for the state the GD refinement started from (NaN without
refinement); ``seconds`` (N,) the batch's wall time divided by its size (navigation is batched).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from navpose_core.errors import InvalidInputError

FIELDS = ("index", "goal", "final", "rotation_error_deg", "translation_error", "image_loss",
          "image_loss_before_refinement", "seconds")


@dataclass
class TargetRecords:
    """Per-target results (see the module docstring)."""

    index: np.ndarray
    goal: np.ndarray
    final: np.ndarray
    rotation_error_deg: np.ndarray
    translation_error: np.ndarray
    image_loss: np.ndarray
    image_loss_before_refinement: np.ndarray
    seconds: np.ndarray
    image_loss_name: str = ""

    def __post_init__(self) -> None:
        self.index = np.asarray(self.index, dtype=np.int64).reshape(-1)
        n = len(self.index)
        for name in FIELDS[1:]:
            a = np.asarray(getattr(self, name), dtype=np.float64)
            if name in ("goal", "final"):
                a = a.reshape(n, -1) if a.size or n == 0 else np.zeros((n, 0))
            else:
                a = a.reshape(-1)
            if a.shape[0] != n:
                raise InvalidInputError(f"target records: {name} has {a.shape[0]} rows for {n} targets")
            setattr(self, name, a)
        if len(np.unique(self.index)) != n:
            raise InvalidInputError("target records: a target index appears twice; give each target once")

    @property
    def n(self) -> int:
        return int(len(self.index))

    def sorted(self) -> TargetRecords:
        return self.take(np.argsort(self.index, kind="stable"))

    def take(self, rows: np.ndarray) -> TargetRecords:
        return TargetRecords(*(getattr(self, f)[rows] for f in FIELDS), image_loss_name=self.image_loss_name)

    def subset(self, indices: np.ndarray) -> TargetRecords:
        """The records of the targets ``indices`` (each must be present), in that order."""
        pos = {int(i): k for k, i in enumerate(self.index)}
        missing = [int(i) for i in indices if int(i) not in pos]
        if missing:
            raise InvalidInputError(f"target records have no target(s) {missing[:5]}; compare on shared targets only")
        return self.take(np.array([pos[int(i)] for i in indices], dtype=np.int64))

    def to_json(self) -> list[dict[str, Any]]:
        rows = []
        for k in range(self.n):
            rows.append({"index": int(self.index[k]), "goal": self.goal[k].tolist(), "final": self.final[k].tolist(),
                         "rotation_error_deg": float(self.rotation_error_deg[k]),
                         "translation_error": float(self.translation_error[k]),
                         "image_loss": float(self.image_loss[k]),
                         "image_loss_before_refinement": float(self.image_loss_before_refinement[k]),
                         "seconds": float(self.seconds[k])})
        return rows

    @classmethod
    def from_json(cls, rows: list[dict[str, Any]], image_loss_name: str = "") -> TargetRecords:
        def col(name: str, default: float = float("nan")) -> list[Any]:
            return [default if r.get(name) is None else r[name] for r in rows]
        return cls(np.array(col("index", 0), dtype=np.int64), np.array(col("goal")), np.array(col("final")),
                   np.array(col("rotation_error_deg")), np.array(col("translation_error")), np.array(col("image_loss")),
                   np.array(col("image_loss_before_refinement")), np.array(col("seconds")), image_loss_name)


def shared_indices(*records: TargetRecords) -> np.ndarray:
    """The target indices every one of ``records`` has (sorted): the matched subset of a comparison."""
    if not records:
        return np.zeros(0, dtype=np.int64)
    common = set(int(i) for i in records[0].index)
    for r in records[1:]:
        common &= set(int(i) for i in r.index)
    return np.array(sorted(common), dtype=np.int64)
