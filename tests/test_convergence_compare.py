"""experiments/convergence_compare.py: a convergence re-run set against the file it replaces."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from experiments import convergence_compare  # noqa: E402

ANGLES = [10, 40, 120, 180]


def run(hits: list[list[int]], finding: str | None = None, per_target: bool = True) -> dict:
    n = len(hits[0])
    ap = [100.0 * sum(h) / n for h in hits]
    r = {"angles_deg": ANGLES, "settings": {"targets": n, "seed": 0, "checkpoint": "mug", "generator": "voxel"},
         "curves": {"dagger": {"AP30": ap, "AP10": ap}}, "commit": "abcdef0",
         "findings": [finding] if finding else []}
    if per_target:
        r["per_target_hits"] = {"dagger": {"AP30": hits, "AP10": hits}}
    return r


def test_paired_when_both_keep_hits() -> None:
    old = run([[1] * 10 + [0] * 10, [1] * 10 + [0] * 10, [0] * 20, [0] * 20])
    new = run([[1] * 10 + [0] * 10, [1] * 10 + [0] * 10, [1] * 10 + [0] * 10, [1] * 10 + [0] * 10])
    text = "\n".join(convergence_compare.compare(old, new, "old", "new"))
    assert "far 0.0 -> 50.0" in text
    assert "new - old far +50.0" in text and "(paired on 20 targets)" in text
    assert "change of near - far -50.0" in text


def test_normal_approximation_without_hits_and_equal_curves() -> None:
    f = "dagger stays flat (paper: ...): AP30 50 at <= 40 deg vs 0 at >= 120 deg; near - far +50.0 points [+30.0, +70.0] on 20 matched targets -> **not held**"
    hits = [[1] * 10 + [0] * 10, [1] * 10 + [0] * 10, [0] * 20, [0] * 20]
    text = "\n".join(convergence_compare.compare(run(hits, f, per_target=False), run(hits, f), "old", "new"))
    assert "+50.0 [+30.0, +70.0] -> +50.0 [+30.0, +70.0]" in text
    assert "normal approximation" in text and "change of near - far +0.0 [-28.3, +28.3]" in text
    assert "equal at every angle" in text


def test_refuses_other_targets() -> None:
    hits = [[1, 0]] * 4
    other = run(hits)
    other["settings"]["seed"] = 5
    with pytest.raises(SystemExit, match="other targets"):
        convergence_compare.compare(run(hits), other, "old", "new")
