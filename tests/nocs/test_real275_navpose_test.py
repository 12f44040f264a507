"""`navpose test` on a REAL275-layout folder, then `navpose score` on its exported results: the same APs."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

from navpose_core.commands.main import main

_spec = importlib.util.spec_from_file_location("_real275_fixture", Path(__file__).with_name("test_real275.py"))
_fixture = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_fixture)


def _aps(report: dict) -> dict:
    text = json.dumps(report)
    data = json.loads(text)
    found = {}

    def walk(obj, path=""):
        if isinstance(obj, dict):
            for k, v in obj.items():
                walk(v, f"{path}/{k}")
        elif isinstance(obj, (int, float)) and "/AP" in path.replace("ap", "AP") and "second" not in path:
            found[path] = obj
    walk(data.get("summaries", data))
    return found


def test_navpose_test_on_real275_then_score_gives_the_same_ap(tmp_path):
    _fixture.build(tmp_path / "data")
    report = tmp_path / "report"
    code = main(["test", "--generator", "navpose_core.testing.TinyGenerator", "--generator.category", "laptop",
                 "--policy", "gd", "--policy.steps", "2", "--policy.loss", "l1",
                 "--data", "navpose_core.nocs.datamodule.Real275DataModule", f"--data.root={tmp_path / 'data'}",
                 f"--policy.report_dir={report}", "--trainer.logger", "false",
                 "--trainer.enable_progress_bar", "false"])
    assert code == 0
    results = sorted((report / "results").glob("results_*.pkl"))
    assert len(results) == 3  # every image has a result file
    tested = json.loads((report / "report.json").read_text())
    rescored_dir = tmp_path / "rescored"
    assert main(["score", str(report / "results"), "--out", str(rescored_dir), "--categories", "laptop",
                 "--policy-name", "gd"]) == 0
    rescored = json.loads((rescored_dir / "report.json").read_text())
    a, b = _aps(tested), _aps(rescored)
    assert a and a == b
