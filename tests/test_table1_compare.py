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


def test_gd32_rows_are_paired_with_both_runs_on_their_first_targets() -> None:
    # GD-32 hits every threshold on the first 2 targets; dagger on target 0 only (its target 3 is beyond the rows)
    settings = {"targets": 4, "target_seed": 5}
    runs = {name: {**run({"dagger": [5.0, 90.0, 90.0, 5.0]}, **settings),
                   "table": {"simulator targets": {"dagger": {"cpu_seconds_per_image": 0.5}}}} for name in ("old", "new")}
    rows = {"target_seed": 5, "targets_in_table1": 4,
            "gd32_rows": [{"target": t, "rot_err_deg": 1.0, "trans_err": 0.0, "cpu_s": 100.0} for t in (1, 0)]}
    res = table1_compare.gd32_pairs(rows, runs)
    assert res["n"] == 2 and res["gd32"] == pytest.approx(100.0)
    e = res["pairs"]["dagger (new)"]
    assert e["ap"] == pytest.approx(50.0) and e["minus_gd32"][0] == pytest.approx(-50.0) and e["gd32_cpu_ratio"] == 200
    assert e["within3"].startswith("not resolved")  # 2 matched targets decide nothing
    assert "| dagger (old) | 50.0 | -50.0" in "\n".join(table1_compare.gd32_markdown(res, "rows.json"))
    with pytest.raises(SystemExit, match="target seed"):
        table1_compare.gd32_pairs({**rows, "target_seed": 0}, runs)
    with pytest.raises(SystemExit, match="first 2"):
        table1_compare.gd32_pairs({**rows, "gd32_rows": rows["gd32_rows"][:1] + [{**rows["gd32_rows"][1], "target": 3}]},
                                  runs)
