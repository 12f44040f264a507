"""experiments/table1_compare.py: a Table 1 re-run paired per target with the file it replaces."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from experiments import table1_compare  # noqa: E402

SETTINGS = {"targets": 4, "checkpoint": "mug", "generator": "voxel", "seed": 0}


def run(errors: dict[str, list[float]], **settings: object) -> dict:
    return {"command": "t", "commit": "abc", "settings": {**SETTINGS, **settings},
            "per_target": {"simulator targets": {p: {"rot_err_deg": e, "trans_err": [0.0] * len(e)}
                                                 for p, e in errors.items()}}}


def test_paired_difference_and_same_flag() -> None:
    # Table 1 hits at 10/30/60 deg: 50 deg -> 1/3, 5 deg -> 1
    old = run({"gd": [50.0] * 4, "bc": [50.0] * 4})
    new = run({"gd": [50.0] * 4, "bc": [5.0] * 4})
    res = table1_compare.compare(old, new)["simulator targets"]
    assert res["gd"]["same_errors"] and res["gd"]["new_minus_old"][0] == pytest.approx(0.0)
    assert not res["bc"]["same_errors"] and res["bc"]["new_minus_old"][0] == pytest.approx(200 / 3)
    text = table1_compare.markdown("cmd", old, new, {"simulator targets": res}, ("o", "n"))
    assert "| bc | 33.3 | 100.0 | +66.7" in text


def test_refuses_other_targets() -> None:
    with pytest.raises(SystemExit, match="seed"):
        table1_compare.check_targets(run({"gd": [1.0]}), run({"gd": [1.0]}, seed=3))
