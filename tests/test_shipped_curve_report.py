"""benchmarks/shipped_curve_report.py: a curve's points, its paired gains and its matched-round comparison."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _module():
    spec = importlib.util.spec_from_file_location("shipped_curve_report", ROOT / "benchmarks" / "shipped_curve_report.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _point(rounds, errors=None, ap=50.0, ci=(45.0, 55.0)):
    p = {"rounds": rounds, "labelled_samples": 1024 * rounds, "cpu_s": 10.0 * rounds, "wall_s": 30.0 * rounds,
         "load1": 5.0, "table1_mean_AP_rot": ap, "table1_mean_AP_rot_ci95": list(ci), "AP_rot10": ap,
         "AP_rot10_ci95": list(ci), "AP_rot30": ap, "AP_rot30_ci95": list(ci)}
    if errors is not None:
        p["rot_err_deg"] = errors
    return p


def _curve(points):
    return {"policy": "dagger", "checkpoint": "laptop", "seed": 0, "variant": "start0.3", "command": "python x",
            "commit": "abc", "commits": ["abc"], "settings": {}, "eval_targets": 20, "target_seed": 1234,
            "machine": {"shared": "2-core"}, "points": points}


def test_gains_are_paired_and_an_unpaired_baseline_decides_by_disjoint_intervals():
    module = _module()
    worse, better = [40.0] * 20, [5.0] * 20  # every target: 60 deg hit only -> all three thresholds
    curve = _curve([_point(0), _point(6, worse), _point(12, better, ap=90.0, ci=(85.0, 95.0))])
    base = _curve([_point(6, ap=50.0), _point(12, ap=60.0, ci=(55.0, 65.0))])
    lines, out = module.report(curve, base, "c.json", "b.json")
    (gain,) = out["gains"]
    assert (gain["from"], gain["to"]) == (6, 12) and abs(gain["difference"] - 100 * 2 / 3) < 0.01
    assert [e["rounds"] for e in out["vs_baseline"]] == [6, 12]
    assert out["vs_baseline"][1]["verdict"] == "intervals disjoint, higher" and not out["vs_baseline"][1]["paired"]
    assert out["vs_baseline"][0]["verdict"] == "intervals overlap"
    paired_base = _curve([_point(12, worse)])
    _, out = module.report(curve, paired_base, "c.json", "b.json")
    assert out["vs_baseline"][0]["paired"] and out["vs_baseline"][0]["difference"] > 60
