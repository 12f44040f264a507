"""benchmarks/learning_curve.py's multi-seed summary on synthetic curves (no training, no rendering)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def lc():
    spec = importlib.util.spec_from_file_location("learning_curve_under_test", ROOT / "benchmarks" / "learning_curve.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def _point(lc, rounds: int, errors: list[float] | None, value: float | None = None, half: float = 3.0) -> dict:
    if errors is not None:
        value = 100.0 * float(lc.table1_hits(errors).mean())
    p = {"rounds": rounds, "labelled_samples": 4096 + 1024 * rounds if rounds else 0, "cpu_s": 10.0 * rounds,
         "n": 40, "table1_mean_AP_rot": value, "table1_mean_AP_rot_ci95": [value - half, value + half]}
    if errors is not None:
        p["rot_err_deg"] = errors
    return p


def test_table1_hits_are_the_three_thresholds(lc):
    hits = lc.table1_hits([5.0, 20.0, 45.0, 90.0])
    assert hits.shape == (4, 3)
    assert hits.sum(axis=1).tolist() == [3, 2, 1, 0]


def test_paired_gain_of_a_curve_that_improves_on_every_target(lc):
    old = _point(lc, 0, [20.0] * 40)  # hits 30 and 60 deg: 66.7
    new = _point(lc, 9, [5.0] * 40)   # all three: 100
    g = lc.point_gain(new, old)
    assert g["paired"] and g["n"] == 40
    assert g["gain"] == pytest.approx(100.0 / 3.0)
    assert g["ci95"][0] > 0  # every target improved: the interval excludes 0


def test_paired_gain_of_a_flat_curve_includes_zero(lc):
    errors = [5.0, 20.0, 45.0, 90.0] * 10
    g = lc.point_gain(_point(lc, 9, errors[::-1]), _point(lc, 0, errors))
    assert g["gain"] == pytest.approx(0.0)
    assert g["ci95"][0] <= 0 <= g["ci95"][1]


def test_unpaired_gain_without_per_target_errors(lc):
    g = lc.point_gain(_point(lc, 9, None, 90.0, 2.0), _point(lc, 0, None, 86.0, 2.0))
    assert not g["paired"]
    assert g["gain"] == pytest.approx(4.0)
    assert g["ci95"] == pytest.approx([4.0 - 8 ** 0.5, 4.0 + 8 ** 0.5])


def test_seed_summary_matches_rounds_and_pairs_seeds(lc):
    a = {"policy": "dagger", "seed": 0, "commit": "a" * 40,
         "points": [_point(lc, 0, None, 20.0), _point(lc, 9, None, 80.0), _point(lc, 18, None, 90.0)]}
    b = {"policy": "dagger", "seed": 1, "commit": "b" * 40,
         "points": [_point(lc, 0, [50.0] * 40), _point(lc, 9, [20.0] * 40)]}
    c = {"policy": "dagger", "seed": 2, "commit": "b" * 40,
         "points": [_point(lc, 0, [50.0] * 40), _point(lc, 9, [5.0] * 40)]}
    sm = lc.seed_summary([c, a, b])
    assert sm["seeds"] == [0, 1, 2]
    assert [r["rounds"] for r in sm["rows"]] == [0, 9]  # round 18: seed 0 only
    row9 = sm["rows"][1]
    assert row9["values"] == pytest.approx([80.0, 200.0 / 3.0, 100.0])
    assert row9["mean"] == pytest.approx((80.0 + 200.0 / 3.0 + 100.0) / 3)
    lo, hi = row9["seed_mean_ci95"]
    assert lo < row9["mean"] < hi and hi - lo == pytest.approx(2 * 4.303 * row9["sd"] / 3 ** 0.5)
    # only seeds 1 and 2 hold per-target errors: one pair per matched round
    assert {(p["a"], p["b"], p["rounds"]) for p in sm["pairs"]} == {(1, 2, 0), (1, 2, 9)}
    pair9 = next(p for p in sm["pairs"] if p["rounds"] == 9)
    assert pair9["difference"] == pytest.approx(-100.0 / 3.0) and pair9["ci95"][1] < 0
    plateau = {e["seed"]: e for e in sm["plateau"]}
    assert plateau[0]["gain_last"]["from_rounds"] == 9 and not plateau[0]["gain_last"]["paired"]
    assert plateau[0]["gain_matched"]["rounds"] == 9  # seed 0 ran past the matched rounds
    assert plateau[2]["gain_last"]["paired"] and plateau[2]["gain_last"]["ci95"][0] > 0
    md = "\n".join(lc.seeds_markdown(sm))
    assert "seeds 0, 1, 2 together" in md and "s1 - s2" in md and "(held)" in md


def test_variant_options_and_tag(lc):
    import argparse

    default = argparse.Namespace(lr_schedule="constant", lr_schedule_rounds=40, lr_floor=0.1, round_start_fraction=0.0)
    assert lc.variant_options(default) == {} and lc.variant_tag({}) == ""  # the default recipe keeps its run names
    args = argparse.Namespace(lr_schedule="cosine", lr_schedule_rounds=39, lr_floor=0.1, round_start_fraction=0.3)
    options = lc.variant_options(args)
    assert options == {"lr_schedule": "cosine", "lr_schedule_rounds": 39, "lr_floor": 0.1, "round_start_fraction": 0.3}
    assert lc.variant_tag(options) == "cosine39f0.1_start0.3"
    assert lc._variant_label({"variant": "start0.3"}) == " (start0.3)" and lc._variant_label({}) == ""


def test_gd32_pairing_uses_the_first_k_targets_of_each_point(tmp_path):
    import json

    spec = importlib.util.spec_from_file_location("learning_curve_gd32_under_test",
                                                  ROOT / "benchmarks" / "learning_curve_gd32.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    run = {"policy": "dagger", "seed": 0, "variant": "start0.3",
           "points": [{"rounds": 0, "labelled_samples": 0},  # no per-target errors: skipped
                      {"rounds": 3, "labelled_samples": 6144, "rot_err_deg": [5.0, 20.0, 90.0, 90.0]}]}
    (tmp_path / "learning_curve_dagger_mug_s0_start0.3.json").write_text(json.dumps(run))
    rows = [{"rot_err_deg": 1.0}, {"rot_err_deg": 1.0}]  # GD-32 on the first 2 targets: all hits
    (pair,) = module.pair_curves(rows, "mug", tmp_path)
    assert pair["rounds"] == 3 and pair["n"] == 2 and pair["variant"] == "start0.3"
    assert pair["value_on_k"] == pytest.approx(100 * (3 + 2) / 6)  # 5 deg: 3 hits, 20 deg: 2 of 3
    assert pair["difference"] == pytest.approx(pair["value_on_k"] - 100.0)


def test_recipes_analysis_pairs_seeds_with_gd32_and_bins_the_misses(tmp_path):
    import numpy as np

    spec = importlib.util.spec_from_file_location("learning_curve_recipes_under_test",
                                                  ROOT / "benchmarks" / "learning_curve_recipes.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    n = 40
    low = [5.0] * 20 + [20.0] * 20  # the last 20 targets miss 10 deg
    good = [5.0] * n

    def run(seed, rounds_errors):
        pts = []
        for rd, err in rounds_errors:
            v = 100.0 * float(module.hits(err).mean())
            pts.append({"rounds": rd, "labelled_samples": 4096 + 1024 * rd, "cpu_s": 10.0 * rd, "n": n,
                        "table1_mean_AP_rot": v, "table1_mean_AP_rot_ci95": [v - 2, v + 2], "AP_rot10": 0.0,
                        "rot_err_deg": err})
        return {"policy": "dagger", "seed": seed, "variant": "start0.3", "points": pts}

    new = [run(0, [(3, low), (6, good), (9, good)]), run(1, [(3, low), (6, low)])]
    gd32 = {"gd32": {"table1_mean_AP_rot": 100.0, "table1_mean_AP_rot_ci95": [100.0, 100.0]},
            "gd32_rows": [{"target": i, "rot_err_deg": 1.0} for i in range(n)]}
    features = {f: np.linspace(lo, hi, n) for f, (lo, hi) in
                {"start_distance_deg": (0, 179), "abs_azimuth_deg": (0, 89), "elevation_deg": (0, 89),
                 "abs_inplane_deg": (0, 49), "scale": (0.9, 1.19), "abs_translation": (0.0, 0.29),
                 "latent_norm": (0.0, 2.0), "azimuth_deg": (-89, 89), "inplane_deg": (-49, 49)}.items()}
    res = module.analyse(new, [], gd32, [(3, 6)], features, error_round=3)
    assert [r["rounds"] for r in res["matched"]] == [3, 6]  # round 9: seed 0 only
    r6 = res["matched"][1]
    assert r6["per_seed"][0]["vs_gd32"]["difference"] == pytest.approx(0.0) and r6["per_seed"][0]["within_3"]
    assert r6["per_seed"][1]["vs_gd32"]["difference"] == pytest.approx(-100.0 / 6)  # 20 of 40 lose one of 3
    assert not r6["per_seed"][1]["within_3"]
    assert r6["pooled"]["vs_gd32"]["difference"] == pytest.approx(-100.0 / 12)
    assert [(e["seed"], e["rounds"]) for e in res["beyond_matched"]] == [(0, 9)]
    (gain,) = res["gains"]
    assert gain["seeds"] == [0, 1] and gain["pooled"]["difference"] == pytest.approx(100.0 / 12)
    err = res["errors"]
    assert err["rounds"] == 3 and err["miss10_targets_per_seed"] == [20, 20]
    assert len(err["missed_by_every_seed"]) == 20 and err["gd32_miss_of_these"] == 0
    el = err["bins"]["elevation_deg"]  # the misses are the high-elevation half
    assert el[0]["miss10"] == pytest.approx(0.0) and el[-1]["miss10"] == pytest.approx(100.0)
    md = "\n".join(module.markdown(res, "cmd", "c" * 40, ["a.json"]))
    assert "Which goals fail at round 3" in md and "**w3**" in md
    module.plot(res, new, [], tmp_path / "p.png", "t")
    assert (tmp_path / "p.png").stat().st_size > 0


def test_recipes_probe_summary_pools_seeds_and_splits_the_misses_by_angle():
    import numpy as np

    spec = importlib.util.spec_from_file_location("learning_curve_recipes_probe_test",
                                                  ROOT / "benchmarks" / "learning_curve_recipes.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    n = 10
    el = np.array([5.0] * 5 + [45.0] * 5)
    features = {"azimuth_deg": np.zeros(n), "elevation_deg": el, "inplane_deg": np.zeros(n)}
    # as_is: the low-elevation half misses by 20 deg of azimuth; lr=0.0001 fixes it; the control does not
    final = [[20.0, e, 0.0] if e < 15 else [0.0, e, 0.0] for e in el]
    miss = [20.0] * 5 + [2.0] * 5

    def probe(seed):
        arm = {"table1_mean_AP_rot": 0.0, "train_cpu_s": 1.0}
        return {"seed": seed, "rounds": 53, "arms": {
            "as_is": {**arm, "rot_err_deg": miss, "final_rotation_deg": final},
            "lr=0.001": {**arm, "rot_err_deg": miss, "final_rotation_deg": final},
            "lr=0.0001": {**arm, "rot_err_deg": [2.0] * n, "final_rotation_deg": final}}}

    pr = module.probe_summary([probe(0), probe(1)], features)
    assert pr["control"] == "lr=0.001" and pr["seeds"] == [0, 1]
    low = next(r for r in pr["arms"] if r["arm"] == "lr=0.0001")
    assert low["vs_lr=0.001"]["difference"] == pytest.approx(100.0 / 6)  # 5 of 10 targets gain one of 3
    comp = pr["miss_components_by_elevation"]
    assert comp[0]["misses"] == 10 and comp[0]["median_abs_deg"] == pytest.approx([20.0, 0.0, 0.0])
    assert sum(b["misses"] for b in comp[1:]) == 0
    md = "\n".join(module.markdown({"seeds": [0, 1], "gd32": {"value": 1, "ci95": [1, 1], "n": n}, "matched": [],
                                    "beyond_matched": [], "gains": [], "probe": pr}, "c", "x" * 40, []))
    assert "Probe: the round-53 checkpoints of seeds 0, 1" in md
