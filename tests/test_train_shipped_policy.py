"""benchmarks/train_shipped_policy.py does not overwrite a shipped file another recipe made (a learning curve's
export, e.g. the start-sample DAgger mug); the file's record names the commands that remake it."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]


def _module():
    spec = importlib.util.spec_from_file_location("train_shipped_policy", ROOT / "benchmarks" / "train_shipped_policy.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_an_exported_shipped_file_names_its_commands_and_is_not_overwritten(monkeypatch, capsys):
    from navpose_core.policies.shipped import CHECKPOINTS

    module = _module()
    record = json.loads((CHECKPOINTS / "dagger_mug.json").read_text())
    # since session 10 the shipped dagger_mug is a learning-curve export: its record says how it was made
    assert record.get("export"), "dagger_mug.json has no export record: update this test if the file changed origin"
    commands = module.reproduce_commands(record)
    assert len(commands) == 2 and "benchmarks/learning_curve.py" in commands[0]
    assert "benchmarks/learning_curve_export.py" in commands[1]
    before = (CHECKPOINTS / "dagger_mug.ckpt").read_bytes()
    threads = torch.get_num_threads()
    monkeypatch.setattr(sys, "argv", ["train_shipped_policy.py", "mug"])
    try:
        with pytest.raises(SystemExit) as stop:
            module.main()
    finally:
        torch.set_num_threads(threads)
    assert stop.value.code == 2 and "--replace" in capsys.readouterr().err
    assert (CHECKPOINTS / "dagger_mug.ckpt").read_bytes() == before


def test_a_script_made_file_names_its_one_command():
    assert _module().reproduce_commands({"command": "python benchmarks/train_shipped_policy.py bottle"}) == [
        "python benchmarks/train_shipped_policy.py bottle"]
