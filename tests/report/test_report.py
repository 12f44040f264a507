"""The report writer: files written, JSON valid with the numbers, PNGs decodable."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from navpose_core.errors import ConfigError, InvalidInputError
from navpose_core.metrics.ap import APGrid
from navpose_core.report import PolicyEvaluation, TrajectoryStrip, format_table, write_report


def _evs() -> list[PolicyEvaluation]:
    rng = np.random.default_rng(0)
    out = []
    for policy, scale in (("gd", 30.0), ("dagger", 8.0)):
        for cat in ("laptop", "bowl"):
            n = 30
            rot = rng.gamma(2.0, scale / 2, n)
            rot[0] = np.nan  # a failed sample
            out.append(PolicyEvaluation(policy, cat, rot, rng.gamma(2.0, 3.0, n), "cm",
                                        scores=rng.permutation(n) / n, symmetric=cat == "bowl",
                                        seconds_per_image=0.5, skipped=2 if cat == "bowl" else 0,
                                        extra={"steps": 10}))
    return out


def test_report_files_and_numbers(tmp_path: Path):
    evs = _evs()
    strips = [TrajectoryStrip(torch.rand(3, 32, 32) * 2 - 1, [torch.rand(3, 32, 32) * 2 - 1 for _ in range(8)], "laptop #0"),
              TrajectoryStrip(torch.zeros(3, 32, 32), [torch.ones(3, 32, 32)], "bowl #3")]
    paths = write_report(evs, tmp_path / "rep", trajectories=strips)
    for p in (paths.json, paths.markdown, paths.rotation_plot, paths.translation_plot, paths.trajectories_plot):
        assert p is not None and p.is_file() and p.stat().st_size > 0
    doc = json.loads(paths.json.read_text())  # strict JSON (no NaN)
    assert doc["policies"] == ["gd", "dagger"]
    assert doc["categories"] == ["laptop", "bowl", "mean"]
    lap = doc["results"]["dagger"]["laptop"]
    ev = evs[2]
    frac10 = float(np.mean(ev.rotation_error_deg <= 10))  # NaN counts as a miss
    assert lap["fraction_rot_pct"]["10"] == pytest.approx(100 * frac10)
    assert lap["n"] == 30 and lap["n_nan"] == 1 and lap["skipped"] == 0
    assert lap["mean_rot_err_deg"] == pytest.approx(np.nanmean(ev.rotation_error_deg))
    assert set(lap["ap_rot_pct"]) == {"5", "10", "15", "30", "60"} and set(lap["ap_trans_pct"]) == {"5", "10", "15"}
    assert lap["mean_ap_rot_pct"] == pytest.approx(np.mean(list(lap["ap_rot_pct"].values())))
    assert lap["table1_mean_ap_rot_pct"] == pytest.approx(np.mean([lap["ap_rot_pct"][d] for d in ("10", "30", "60")]))
    assert "10deg_10cm" in lap["joint_ap_pct"] and lap["extra"] == {"steps": 10}
    assert doc["ap_unit"] == "percent"
    for d, (lo, hi) in lap["ap_rot_ci95_pct"].items():  # every AP has its interval around it
        assert 0 <= lo <= lap["ap_rot_pct"][d] <= hi <= 100
    mean = doc["results"]["dagger"]["mean"]
    assert mean["ap_rot_pct"]["30"] == pytest.approx(
        (lap["ap_rot_pct"]["30"] + doc["results"]["dagger"]["bowl"]["ap_rot_pct"]["30"]) / 2)
    assert mean["skipped"] == 2
    assert doc["results"]["dagger"]["mean"]["ap_rot_pct"]["10"] > doc["results"]["gd"]["mean"]["ap_rot_pct"]["10"]
    md = paths.markdown.read_text()
    assert "| metric | gd | dagger |" in md and "AP 10°" in md and "mean AP trans" in md
    assert f"{lap['ap_rot_pct']['10']:.1f}" in md
    for p in (paths.rotation_plot, paths.translation_plot, paths.trajectories_plot):
        img = cv2.imread(str(p))
        assert img is not None and img.ndim == 3 and img.shape[0] > 50


def test_precomputed_grid_is_used_for_aps():
    grid = APGrid(np.array([10.0, np.inf]), np.array([5.0, np.inf]), np.array([[0.1, 0.2], [0.3, 0.4]]))
    ev = PolicyEvaluation("nocs", "mug", np.array([1.0, 50.0]), np.array([1.0, 1.0]), ap_grid=grid)
    table = format_table([ev], rotation_thresholds=(10,), translation_thresholds=(5,))
    assert "| AP 10° | 20.0 |" in table and "| AP 5 cm | 30.0 |" in table and "| fraction < 10° | 50.0 |" in table
    with pytest.raises(InvalidInputError, match="not in this AP grid"):
        format_table([ev], rotation_thresholds=(15,), translation_thresholds=(5,))


def test_bad_inputs(tmp_path: Path):
    with pytest.raises(ConfigError, match="no evaluations"):
        write_report([], tmp_path)
    ev = PolicyEvaluation("gd", "car", np.zeros(3), np.zeros(3), translation_unit="px")
    with pytest.raises(ConfigError, match="translation thresholds"):
        format_table([ev])
    assert "AP 2 px" in format_table([ev], translation_thresholds={"px": (1, 2)})
    with pytest.raises(ConfigError, match="twice|two evaluations"):
        format_table([ev, ev], translation_thresholds=(1,))
    with pytest.raises(InvalidInputError, match="samples"):
        PolicyEvaluation("gd", "car", np.zeros(3), np.zeros(2))
    with pytest.raises(InvalidInputError, match="TrajectoryStrip"):
        TrajectoryStrip(torch.zeros(32, 32), [torch.zeros(3, 32, 32)])
