"""benchmarks/graf_car_gd32_matched.py: ``--gd32-rows-from`` reads a previous results json from a file or from the
repository's history (``git:REV:PATH``), so a re-pairing need not re-run GD-32."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _load():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    spec = importlib.util.spec_from_file_location("graf_car_gd32_matched_under_test",
                                                  ROOT / "benchmarks" / "graf_car_gd32_matched.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def test_read_spec_file_and_git(tmp_path):
    m = _load()
    f = tmp_path / "r.json"
    f.write_text(json.dumps({"gd32_rows": [{"target": 0}]}))
    assert json.loads(m.read_spec(str(f)))["gd32_rows"] == [{"target": 0}]
    try:
        has_commit = subprocess.run(["git", "cat-file", "-e", "4727a07"], cwd=ROOT,
                                    capture_output=True).returncode == 0
    except OSError:
        has_commit = False
    if not has_commit:
        pytest.skip("needs `git` on PATH and a full git checkout of navpose holding commit 4727a07 "
                    "(absent here: no git, no .git, or a shallow clone)")
    # the session-8 results (committed in 4727a07) keep GD-32's 10 per-target rows
    prev = json.loads(m.read_spec("git:4727a07:benchmarks/results/graf_car_gd32_matched.json"))
    assert [r["target"] for r in prev["gd32_rows"]] == list(range(10))
    assert all("rot_err_deg" in r and "cpu_s" in r for r in prev["gd32_rows"])
