"""benchmarks/measure_shipped_policies.py's pairing of a shipped file against the one it replaced (``--old``)."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _module():
    spec = importlib.util.spec_from_file_location("measure_shipped_policies",
                                                  ROOT / "benchmarks" / "measure_shipped_policies.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_pair_is_shipped_minus_old_per_target():
    module = _module()
    new = {"rot_err_deg": [1.0, 1.0, 20.0, 90.0] * 5}
    old = {"rot_err_deg": [20.0, 1.0, 40.0, 90.0] * 5}
    d = module.pair(new, old)
    assert d["AP_rot10"]["n"] == 20 and abs(d["AP_rot10"]["difference"] - 25.0) < 0.01
    assert abs(d["AP_rot30"]["difference"] - 25.0) < 0.01
    assert abs(d["table1_mean_AP_rot"]["difference"] - 100 * (2 / 12)) < 0.01  # 10/30/60: +1 +1 +0 of 3 per 4
    lo, hi = d["AP_rot10"]["ci95"]
    assert lo <= 25.0 <= hi
    same = module.pair(new, new)["table1_mean_AP_rot"]
    assert same["difference"] == 0.0 and same["ci95"] == [0.0, 0.0]
