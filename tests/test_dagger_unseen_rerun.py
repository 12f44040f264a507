"""benchmarks/dagger_unseen_rerun.py pairs a re-run with the run it replaces per target and refuses unpairable
files (no benchmark is trained: both results files are written here with known errors)."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _module():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    spec = importlib.util.spec_from_file_location("dagger_unseen_rerun", ROOT / "benchmarks" / "dagger_unseen_rerun.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    return module


def _write(path: Path, errors: dict[str, dict[str, list[float]]], heldout_command: str = "synth A") -> None:
    results = {v: {t: {"rot_err_deg": e, "n": len(e)} for t, e in sets.items()} for v, sets in errors.items()}
    path.write_text(json.dumps({"command": f"run {path.stem}", "commit": "abc", "sim_targets": 4,
                                "heldout": {"command": heldout_command, "n": 4}, "results": results}))


def test_rerun_difference_is_paired_per_target(tmp_path: Path) -> None:
    # Table 1 hits at 10/30/60 deg: 50 deg -> (0,0,1) = 33.3, 20 deg -> (0,1,1) = 66.7, 5 deg -> (1,1,1) = 100
    paper = {"heldout": [50.0] * 4, "simulator": [50.0] * 4}
    _write(tmp_path / "old.json", {"paper": paper, "mix": {"heldout": [20.0] * 4, "simulator": [20.0] * 4}})
    _write(tmp_path / "new.json", {"paper": paper, "mix": {"heldout": [5.0] * 4, "simulator": [50.0] * 4}})
    m = _module()
    assert m.main(["--old", str(tmp_path / "old.json"), "--new", str(tmp_path / "new.json"),
                   "--results", str(tmp_path), "--name", "r"]) == 0
    out = json.loads((tmp_path / "r.json").read_text())["results"]
    assert out["heldout"]["paper"]["new_minus_old"][0] == pytest.approx(0.0)
    assert out["heldout"]["mix"]["new_minus_old"][0] == pytest.approx(100 / 3)
    assert out["heldout"]["mix"]["vs_paper_new"][0] == pytest.approx(200 / 3)
    assert out["simulator"]["mix"]["vs_paper_change"][0] == pytest.approx(-100 / 3)
    assert "| mix |" in (tmp_path / "r.md").read_text()


def test_refuses_other_test_sets(tmp_path: Path) -> None:
    errs = {"paper": {"heldout": [5.0] * 4, "simulator": [5.0] * 4}}
    _write(tmp_path / "old.json", errs)
    _write(tmp_path / "new.json", errs, heldout_command="synth B")
    with pytest.raises(SystemExit, match="not pairable"):
        _module().main(["--old", str(tmp_path / "old.json"), "--new", str(tmp_path / "new.json"),
                        "--results", str(tmp_path)])
