"""The README's main job at toy size: `navpose demo` trains, compares four policies and writes the report."""

import json

import pytest

from navpose_core.commands.main import main


@pytest.mark.slow
def test_demo_runs_end_to_end(tmp_path, capsys):
    code = main(["demo", "--generator", "navpose_core.testing.TinyGenerator", "--generator.image_size", "16",
                 "--generator.latent_dim", "2", "--rounds", "1", "--samples-per-round", "32", "--initial-samples", "32",
                 "--targets", "4", "--gd32-targets", "1", "--out", str(tmp_path), "--no-progress"])
    assert code == 0
    out = capsys.readouterr().out
    assert "| metric | dagger | dagger+gd10 | gd | gd32 |" in out
    report = json.loads((tmp_path / "report" / "report.json").read_text())
    text = json.dumps(report)
    for name in ("dagger", "dagger+gd10", "gd", "gd32"):
        assert f'"{name}"' in text
    assert (tmp_path / "report" / "trajectories.png").is_file() and (tmp_path / "dagger.ckpt").is_file()
