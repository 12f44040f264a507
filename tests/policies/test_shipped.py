"""The shipped DAgger and BC policies (navpose_core/policies/shipped.py): safe to load, with provenance, chosen by name."""

from __future__ import annotations

import json
import math

import pytest
import torch

from navpose_core.commands.main import main
from navpose_core.policies.shipped import CHECKPOINTS, resolve_checkpoint, shipped_names
from navpose_core.errors import CheckpointError

NAMES = shipped_names("dagger")
SHIPPED = [(policy, name) for policy in ("dagger", "bc") for name in shipped_names(policy)]
CLASSES = {"dagger": "navpose_core.policies.imitation.DAggerPolicy", "bc": "navpose_core.policies.imitation.BCPolicy"}
QUIET = ["--trainer.enable_progress_bar", "false", "--trainer.enable_model_summary", "false",
         "--trainer.logger", "false"]


@pytest.mark.parametrize("policy", ["dagger", "bc"])
def test_the_shipped_generators_have_shipped_dagger_and_bc_policies(policy):
    names = shipped_names(policy)
    assert names, f"no {policy}_*.ckpt under {CHECKPOINTS}"
    assert {"mug", "laptop", "bottle"} <= set(names) <= {"mug", "laptop", "bottle", "car"}  # car: GRAF, DAgger only


@pytest.mark.parametrize(("policy", "name"), SHIPPED)
def test_shipped_file_loads_safely_is_small_and_has_provenance(policy, name):
    from navpose_core.policies.base import generator_identity
    from navpose_core.registry import build_plugin

    path = CHECKPOINTS / f"{policy}_{name}.ckpt"
    assert path.stat().st_size < 5 * 2**20
    checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    assert checkpoint["navpose"]["policy"] == CLASSES[policy]
    assert checkpoint["imitation"]["goals"].shape[0] == 0  # the aggregate stays out of the shipped file
    assert all(torch.isfinite(v).all() for v in checkpoint["state_dict"].values() if v.is_floating_point())
    provenance = json.loads(path.with_suffix(".json").read_text())
    for key in ("command", "labelled_samples", "wall_time_s", "seed", "commit", "generator"):
        assert key in provenance, key
    plugin = provenance["generator"]["plugin"]
    if plugin == "voxel":  # a one-stage recipe; the GRAF car's DAgger records its own (quick + continuation)
        check_recipe(checkpoint, provenance)
    # the voxel files: seed 0; the GRAF car's last stage (session 9's continuation) ran with seed 1, as its file records
    assert provenance["policy"] == policy and provenance["seed"] == (0 if plugin == "voxel" else
                                                                     checkpoint["hyper_parameters"]["seed"])
    assert checkpoint["hyper_parameters"]["steps"] == (10 if policy == "dagger" else 1)
    generator = build_plugin("generator", plugin, [f"checkpoint={name}"])
    identity = generator_identity(generator)
    assert checkpoint["navpose"]["generator"] == identity
    assert {k: provenance["generator"][k] for k in identity} == identity


def check_recipe(checkpoint, provenance):
    """The record's recipe is the file's: its sizes give the labelled samples, and the checkpoint's hyper-parameters
    and round counter are the recipe's (a recipe option absent from the record is the default)."""
    recipe, hparams = provenance["recipe"], checkpoint["hyper_parameters"]
    assert provenance["labelled_samples"] == recipe["initial_samples"] + recipe["rounds"] * recipe["samples_per_round"]
    assert checkpoint["imitation"]["round"] == recipe["rounds"]
    for key in ("samples_per_round", "initial_samples", "passes_per_round", "steps", "seed"):
        assert hparams[key] == recipe[key], key
    assert hparams.get("round_start_fraction", 0.0) == recipe.get("round_start_fraction", 0.0)
    assert hparams.get("lr_schedule", "constant") == recipe.get("lr_schedule", "constant")
    if recipe.get("lr_schedule", "constant") != "constant":
        assert (hparams["lr_schedule_rounds"], hparams["lr_floor"]) == (recipe["lr_schedule_rounds"], recipe["lr_floor"])


def test_a_wrong_recipe_record_fails_the_check():
    """check_recipe catches a record that does not describe its file (rounds, sizes, start fraction)."""
    checkpoint = torch.load(CHECKPOINTS / "dagger_mug.ckpt", map_location="cpu", weights_only=True)
    provenance = json.loads((CHECKPOINTS / "dagger_mug.json").read_text())
    check_recipe(checkpoint, provenance)
    r = provenance["recipe"]
    wrong = [{**provenance, "labelled_samples": provenance["labelled_samples"] + 1024},
             {**provenance, "recipe": {**r, "rounds": r["rounds"] + 1},
              "labelled_samples": provenance["labelled_samples"] + r["samples_per_round"]},
             {**provenance, "recipe": {**r, "samples_per_round": 2 * r["samples_per_round"]}},
             {**provenance, "recipe": {**r, "round_start_fraction": r.get("round_start_fraction", 0.0) + 0.1}},
             {**provenance, "recipe": {**r, "lr_schedule": "cosine"}}]
    for record in wrong:
        with pytest.raises(AssertionError):
            check_recipe(checkpoint, record)


def test_a_name_resolves_to_the_shipped_file_and_a_path_passes_through(tmp_path):
    assert resolve_checkpoint("dagger", NAMES[0]) == str(CHECKPOINTS / f"dagger_{NAMES[0]}.ckpt")
    own = tmp_path / "mine.ckpt"
    own.write_bytes(b"x")
    assert resolve_checkpoint("dagger", str(own)) == str(own)
    with pytest.raises(CheckpointError, match=r"neither a shipped dagger policy \(.*\) nor an existing file"):
        resolve_checkpoint("dagger", "teapot")
    assert resolve_checkpoint("bc", "mug") == str(CHECKPOINTS / "bc_mug.ckpt")


@pytest.mark.parametrize("policy", ["dagger", "bc"])
def test_an_unknown_name_is_one_line_listing_the_shipped_names(policy, tmp_path, capsys):
    argv = _test_argv("mug", tmp_path, ["--policy.checkpoint", "teapot"], policy)
    assert main(argv) != 0
    err = [line for line in capsys.readouterr().err.splitlines() if line.startswith("error:")]
    assert len(err) == 1, err  # the whole message on its error line
    assert f"'teapot' is neither a shipped {policy} policy ({', '.join(shipped_names(policy))})" in err[0]


def test_a_learned_policy_without_weights_refuses_and_lists_the_shipped_names(tmp_path, capsys):
    assert main(_test_argv("mug", tmp_path, [], "bc")) != 0
    err = capsys.readouterr().err
    assert f"--policy.checkpoint NAME (a shipped bc policy: {', '.join(shipped_names('bc'))})" in err


def _plugin(kind: str, name: str) -> str:
    """The generator plugin a shipped policy was trained with (its provenance)."""
    return json.loads((CHECKPOINTS / f"{kind}_{name}.json").read_text())["generator"]["plugin"]


def _test_argv(name: str, out, policy: list[str], kind: str = "dagger", targets: int = 6) -> list[str]:
    return ["test", "--generator", _plugin(kind, name), "--generator.checkpoint", name, "--policy", kind, *policy,
            "--data.num_targets", str(targets), "--data.batch_size", str(targets), *QUIET,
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


@pytest.mark.parametrize(("policy", "name"), [pair for pair in SHIPPED if pair != ("dagger", "mug")])
def test_navpose_test_runs_every_shipped_policy_by_name(policy, name, tmp_path, capsys):
    """Every shipped file is a working policy for `navpose test` (3 targets; dagger mug: the test above)."""
    assert main(_test_argv(name, tmp_path, ["--policy.checkpoint", name], policy, targets=3)) == 0
    capsys.readouterr()
    report = json.loads((tmp_path / "report.json").read_text())
    (entry,) = report["results"][policy].values()
    assert entry["n"] == 3 and entry["n_nan"] == 0
    assert math.isfinite(entry["mean_rot_err_deg"])
