"""The README's main job at toy size: `navpose demo` trains, compares four policies and writes the report."""

import importlib.util
import json
from pathlib import Path

import pytest

from navpose_core.commands.main import main

_spec = importlib.util.spec_from_file_location("_quiet", Path(__file__).parent / "commands" / "test_quiet.py")
_quiet = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_quiet)


@pytest.mark.slow
def test_demo_runs_end_to_end(tmp_path, capsys):
    with _quiet.lightning_records() as lightning_says:
        code = main(["demo", "--generator", "navpose_core.testing.TinyGenerator", "--generator.image_size", "16",
                     "--generator.latent_dim", "2", "--rounds", "1", "--samples-per-round", "32", "--initial-samples",
                     "32", "--targets", "4", "--gd32-targets", "1", "--out", str(tmp_path), "--no-progress"])
    assert code == 0
    # the demo's own checkpoint is saved without Lightning's "`weights_only` was not set" notice; no accelerator
    # lines or tips (issue 19)
    assert lightning_says and not [m for m in lightning_says if "weights_only" in m or m.startswith(_quiet.NOISE)]
    out = capsys.readouterr().out
    assert "| metric | dagger | dagger+gd10 | gd | gd32 |" in out
    report = json.loads((tmp_path / "report" / "report.json").read_text())
    text = json.dumps(report)
    for name in ("dagger", "dagger+gd10", "gd", "gd32"):
        assert f'"{name}"' in text
    assert (tmp_path / "report" / "trajectories.png").is_file() and (tmp_path / "dagger.ckpt").is_file()
