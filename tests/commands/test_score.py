"""``navpose score`` on the shared NOCS fixture."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from navpose_core.commands.score import main
from navpose_core.testing.fixtures import fixtures_dir

FIX = fixtures_dir() / "nocs_metric"
pytestmark = pytest.mark.skipif(not FIX.is_dir(), reason=f"NOCS metric fixture not found at {FIX}")

def test_score_compat_writes_reference_numbers(tmp_path: Path, capsys):
    assert main([str(FIX), "--compat", "--out", str(tmp_path), "--policy-name", "fixture"]) == 0
    printed = capsys.readouterr().out
    assert "| metric | fixture |" in printed and "### mean" in printed
    doc = json.loads((tmp_path / "report.json").read_text())
    ref = json.loads((FIX / "reference.json").read_text())["per_row"]
    for cat in ("bottle", "laptop", "mean"):
        got = doc["results"]["fixture"][cat]
        for d in ("5", "10", "15", "30", "60"):
            assert got["ap_rot_pct"][d] == pytest.approx(100 * ref[cat]["rot_only_AP"][d]["value"], abs=1e-4)
        for s in ("5", "10", "15"):
            assert got["ap_trans_pct"][s] == pytest.approx(100 * ref[cat]["trans_only_AP"][s]["value"], abs=1e-4)
    assert doc["results"]["fixture"]["laptop"]["n"] == ref["laptop"]["n_iou_matched_pairs"]
    assert doc["ap_unit"] == "percent" and doc["results"]["fixture"]["laptop"]["ap_unit"] == "percent"
    for cat in ("bottle", "laptop", "mean"):  # the scorer's APs carry their bootstrap-over-images intervals
        got = doc["results"]["fixture"][cat]
        assert "bootstrap over images" in got["interval_kind"]
        for d, (lo, hi) in got["ap_rot_ci95_pct"].items():
            assert 0 <= lo <= hi <= 100 and lo <= got["ap_rot_pct"][d] + 1e-6 and got["ap_rot_pct"][d] <= hi + 1e-6
        lo, hi = got["table1_mean_ap_rot_ci95_pct"]
        assert lo <= got["table1_mean_ap_rot_pct"] <= hi
    assert (tmp_path / "report.md").is_file() and (tmp_path / "ap_rotation.png").is_file()

def test_score_default_and_categories(tmp_path: Path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main([str(FIX), "--categories", "mug", "can", "--drop-last-file"]) == 0
    out = capsys.readouterr().out
    assert "### mug" in out and "### can" in out and "### bowl" not in out and "dropped" in out
    report = tmp_path / "runs" / "score" / FIX.name / "report.json"  # the README's "the same report", by default
    assert report.is_file() and f"wrote {Path('runs') / 'score' / FIX.name / 'report.json'}" in out

def test_score_bad_folder(tmp_path: Path, capsys):
    assert main([str(tmp_path)]) == 2
    assert "no results_" in capsys.readouterr().err
