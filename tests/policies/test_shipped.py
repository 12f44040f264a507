"""The shipped DAgger policies (navpose_core/policies/shipped.py): safe to load, with provenance, chosen by name."""

from __future__ import annotations

import json
import math

import pytest
import torch

from navpose_core.commands.main import main
from navpose_core.policies.shipped import CHECKPOINTS, resolve_checkpoint, shipped_names
from navpose_core.errors import CheckpointError

NAMES = shipped_names("dagger")
QUIET = ["--trainer.enable_progress_bar", "false", "--trainer.enable_model_summary", "false",
         "--trainer.logger", "false"]


def test_the_voxel_generators_have_shipped_dagger_policies():
    assert NAMES, f"no dagger_*.ckpt under {CHECKPOINTS}"
    assert set(NAMES) <= {"mug", "laptop", "bottle"}


@pytest.mark.parametrize("name", NAMES)
def test_shipped_file_loads_safely_is_small_and_has_provenance(name):
    from navpose_core.policies.base import generator_identity
    from navpose_core.registry import build_plugin

    path = CHECKPOINTS / f"dagger_{name}.ckpt"
    assert path.stat().st_size < 5 * 2**20
    checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    assert checkpoint["navpose"]["policy"] == "navpose_core.policies.imitation.DAggerPolicy"
    assert checkpoint["imitation"]["goals"].shape[0] == 0  # the aggregate stays out of the shipped file
    assert all(torch.isfinite(v).all() for v in checkpoint["state_dict"].values() if v.is_floating_point())
    provenance = json.loads(path.with_suffix(".json").read_text())
    for key in ("command", "labelled_samples", "wall_time_s", "seed", "commit", "generator"):
        assert key in provenance, key
    assert provenance["labelled_samples"] == 4096 + 6 * 1024
    generator = build_plugin("generator", "voxel", [f"checkpoint={name}"])
    identity = generator_identity(generator)
    assert checkpoint["navpose"]["generator"] == identity
    assert {k: provenance["generator"][k] for k in identity} == identity


def test_a_name_resolves_to_the_shipped_file_and_a_path_passes_through(tmp_path):
    assert resolve_checkpoint("dagger", NAMES[0]) == str(CHECKPOINTS / f"dagger_{NAMES[0]}.ckpt")
    own = tmp_path / "mine.ckpt"
    own.write_bytes(b"x")
    assert resolve_checkpoint("dagger", str(own)) == str(own)
    with pytest.raises(CheckpointError, match=r"neither a shipped dagger policy \(.*\) nor an existing file"):
        resolve_checkpoint("dagger", "teapot")


def _test_argv(name: str, out, policy: list[str]) -> list[str]:
    return ["test", "--generator", "voxel", "--generator.checkpoint", name, "--policy", "dagger", *policy,
            "--data.num_targets", "6", "--data.batch_size", "6", *QUIET,
            "--trainer.default_root_dir", str(out / "run"), "--policy.report_dir", str(out)]


@pytest.mark.parametrize("name", NAMES[:1] if "mug" not in NAMES else ["mug"])
def test_navpose_test_runs_a_shipped_policy_by_name_and_it_beats_an_untrained_one(name, tmp_path, capsys):
    assert main(_test_argv(name, tmp_path / "shipped", ["--policy.checkpoint", name])) == 0
    assert main(_test_argv(name, tmp_path / "untrained", ["--policy.allow_untrained", "true"])) == 0
    capsys.readouterr()

    def result(folder):
        report = json.loads((tmp_path / folder / "report.json").read_text())
        (entry,) = report["results"]["dagger"].values()
        return entry

    shipped, untrained = result("shipped"), result("untrained")
    assert shipped["n"] == 6 and shipped["n_nan"] == 0
    assert math.isfinite(shipped["mean_rot_err_deg"])
    assert shipped["mean_rot_err_deg"] < untrained["mean_rot_err_deg"]
