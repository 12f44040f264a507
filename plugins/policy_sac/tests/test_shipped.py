"""The shipped SAC policies (package data of navpose_sac, ``navpose_sac/checkpoints``): safe to load, with
provenance, chosen by name (``--policy sac --policy.checkpoint mug``)."""

from __future__ import annotations

import json
import math

import pytest
import torch

from navpose_core.commands.main import main
from navpose_core.policies.shipped import resolve_checkpoint, shipped_names
from navpose_sac.policy import SACPolicy

FOLDER = SACPolicy.shipped_checkpoints
NAMES = shipped_names("sac", SACPolicy)
QUIET = ["--trainer.enable_progress_bar", "false", "--trainer.enable_model_summary", "false",
         "--trainer.logger", "false"]


def _argv(name: str, out, policy: list[str], targets: int = 3) -> list[str]:
    return ["test", "--generator", "voxel", "--generator.checkpoint", name, "--policy", "sac", *policy,
            "--data.num_targets", str(targets), "--data.batch_size", str(targets), *QUIET,
            "--trainer.default_root_dir", str(out / "run"), "--policy.report_dir", str(out)]


def test_the_voxel_generators_have_shipped_sac_policies_in_the_plugin_package():
    assert NAMES, f"no sac_*.ckpt under {FOLDER}"
    assert set(NAMES) <= {"mug", "laptop", "bottle"}
    assert FOLDER.parent.name == "navpose_sac"  # the plugin's package data (its pyproject lists checkpoints/*)


@pytest.mark.parametrize("name", NAMES)
def test_shipped_sac_file_loads_safely_is_small_without_replay_and_has_provenance(name):
    from navpose_core.policies.base import generator_identity
    from navpose_core.registry import build_plugin

    path = FOLDER / f"sac_{name}.ckpt"
    assert path.stat().st_size < 5 * 2**20
    checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    assert checkpoint["navpose"]["policy"] == "navpose_sac.policy.SACPolicy"
    assert checkpoint["hyper_parameters"]["_class_path"] == "navpose_sac.policy.SACPolicy"
    assert checkpoint["navpose_sac"]["replay"] is None  # the replay buffer stays out of the shipped file
    assert all(torch.isfinite(v).all() for v in checkpoint["state_dict"].values() if v.is_floating_point())
    provenance = json.loads(path.with_suffix(".json").read_text())
    for key in ("command", "env_steps", "wall_time_s", "cpu_time_s", "seed", "commit", "generator"):
        assert key in provenance, key
    assert provenance["env_steps"] == checkpoint["navpose_sac"]["env_steps"] >= 12000
    generator = build_plugin("generator", "voxel", [f"checkpoint={name}"])
    identity = generator_identity(generator)
    assert checkpoint["navpose"]["generator"] == identity


def test_a_sac_name_resolves_to_the_plugin_file_and_unknown_names_list_the_shipped_ones(tmp_path, capsys):
    assert resolve_checkpoint("sac", NAMES[0], SACPolicy) == str(FOLDER / f"sac_{NAMES[0]}.ckpt")
    assert main(_argv(NAMES[0], tmp_path, ["--policy.checkpoint", "teapot"])) != 0
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("error:")]
    assert len(err) == 1, err
    assert f"'teapot' is neither a shipped sac policy ({', '.join(NAMES)})" in err[0]
    assert main(_argv(NAMES[0], tmp_path, [])) != 0  # no weights: refused, naming the shipped ones
    err = capsys.readouterr().err
    assert f"--policy.checkpoint NAME (a shipped sac policy: {', '.join(NAMES)})" in err


@pytest.mark.parametrize("name", NAMES)
def test_navpose_test_runs_a_shipped_sac_policy_by_name(name, tmp_path, capsys):
    assert main(_argv(name, tmp_path, ["--policy.checkpoint", name])) == 0
    capsys.readouterr()
    report = json.loads((tmp_path / "report.json").read_text())
    (entry,) = report["results"]["sac"].values()
    assert entry["n"] == 3 and entry["n_nan"] == 0
    assert math.isfinite(entry["mean_rot_err_deg"])


def test_the_plugin_pyproject_installs_the_shipped_files_as_package_data():
    """A wheel of the plugin carries checkpoints/*.ckpt and *.json (setuptools package-data)."""
    import fnmatch
    import tomllib
    from pathlib import Path

    pyproject = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())
    patterns = pyproject["tool"]["setuptools"]["package-data"]["navpose_sac"]
    for path in sorted(FOLDER.glob("sac_*")):
        assert any(fnmatch.fnmatch(f"checkpoints/{path.name}", pattern) for pattern in patterns), path.name
