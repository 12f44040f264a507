"""benchmarks/dagger_unseen_pooled.py pairs two training seeds' per-target errors correctly and refuses unpairable
files (no benchmark is trained: the two results files are written here with known errors)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _module():
    spec = importlib.util.spec_from_file_location("dagger_unseen_pooled", ROOT / "benchmarks" / "dagger_unseen_pooled.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    return module


def _write(path: Path, errors: dict[str, dict[str, list[float]]], heldout_command: str = "synth A") -> None:
    results = {v: {t: {"rot_err_deg": e, "n": len(e)} for t, e in sets.items()} for v, sets in errors.items()}
    path.write_text(json.dumps({"command": f"run {path.stem}", "commit": "abc", "sim_targets": 4,
                                "heldout": {"command": heldout_command, "n": 4}, "results": results}))


def test_pooled_difference_is_the_seed_mean_of_per_target_hits(tmp_path: Path) -> None:
    # 4 targets; Table 1 hits at 10/30/60 deg. paper: errors 50 (hits 0,0,1) everywhere -> AP 33.3;
    # variant at seed 0: 5 deg everywhere (1,1,1) -> +66.7; at seed 1: 20 deg (0,1,1) -> +33.3; pooled +50.0
    paper = {"heldout": [50.0] * 4, "simulator": [50.0] * 4}
    _write(tmp_path / "dagger_unseen.json", {"paper": paper, "mix": {"heldout": [5.0] * 4, "simulator": [5.0] * 4}})
    _write(tmp_path / "dagger_unseen_seed1.json",
           {"paper": paper, "mix": {"heldout": [20.0] * 4, "simulator": [20.0] * 4}})
    assert _module().main(["--results", str(tmp_path)]) == 0
    out = json.loads((tmp_path / "dagger_unseen_pooled.json").read_text())["results"]["heldout"]
    assert out["paper"]["ap_pooled"] == pytest.approx(100 / 3)
    assert out["mix"]["vs_paper_seed0"][0] == pytest.approx(200 / 3)
    assert out["mix"]["vs_paper_seed1"][0] == pytest.approx(100 / 3)
    assert out["mix"]["vs_paper_pooled"][0] == pytest.approx(50.0)
    assert out["mix"]["vs_paper_seed_difference"][0] == pytest.approx(-100 / 3)
    assert out["mix"]["seeds_agree"] is False  # every target disagrees by the same amount: a zero-width interval
    assert (tmp_path / "dagger_unseen_pooled.md").read_text().count("| mix |") == 2


def test_unpairable_files_are_refused(tmp_path: Path) -> None:
    paper = {"heldout": [50.0] * 4, "simulator": [50.0] * 4}
    _write(tmp_path / "dagger_unseen.json", {"paper": paper})
    _write(tmp_path / "dagger_unseen_seed1.json", {"paper": paper}, heldout_command="synth B")
    with pytest.raises(SystemExit, match="test sets differ"):
        _module().main(["--results", str(tmp_path)])
    old = {"paper": {"heldout": {"n": 4}, "simulator": {"n": 4}}}  # a file from before per-target errors were kept
    (tmp_path / "dagger_unseen_seed1.json").write_text(json.dumps(
        {"command": "c", "commit": "x", "sim_targets": 4, "heldout": {"command": "synth A", "n": 4}, "results": old}))
    with pytest.raises(SystemExit, match="no per-target errors"):
        _module().main(["--results", str(tmp_path)])
