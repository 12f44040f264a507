"""A folder of tiny meshes -> ``navpose data synth --meshes`` -> voxel generator (toy size) -> ``navpose fit`` ->
``navpose test``: the whole path of a user's own category, by its name, with its pose ranges in the prior."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import pytest
import torch

from navpose_core.commands.data import main as data_main
from navpose_core.commands.main import main as navpose_main

voxel_train = pytest.importorskip("navpose_voxel.train")
from navpose_voxel.generator import VoxelGenerator  # noqa: E402

TINY = {"latent_dim": 4, "volume_size": 8, "const_channels": 8, "volume_channels": [8, 8], "proj_channels": 16,
        "decoder_channels": [8, 8], "encoder_channels": [8, 8, 8, 8], "encoder_hidden": 16}
QUIET = ["--trainer.enable_progress_bar", "false", "--trainer.enable_model_summary", "false"]


@pytest.fixture
def restore_determinism():
    """LightningCLI's ``deterministic: warn`` is process-global: give other tests their setting back."""
    enabled, warn_only = torch.are_deterministic_algorithms_enabled(), torch.is_deterministic_algorithms_warn_only_enabled()
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.use_deterministic_algorithms(enabled, warn_only=warn_only)
    torch.set_num_threads(threads)


def test_meshes_to_generator_to_policy_to_report(tmp_path: Path, tiny_meshes: Path, restore_determinism, capsys,
                                                 monkeypatch) -> None:
    common = ["--meshes", str(tiny_meshes), "--category", "thing", "--up", "+z", "--size", "32", "--supersample", "1",
              "--elevation", "10,60", "--inplane=-30,30", "--split", "0.6,0.2,0.2", "--quiet"]
    assert data_main(["synth", *common, "--views", "8", "--out", str(tmp_path / "gen")]) == 0
    assert data_main(["synth", *common, "--views", "4", "--purpose", "navigation", "--out", str(tmp_path / "nav")]) == 0
    assert "(5 mesh files skipped)" in capsys.readouterr().out

    # the voxel generator, trained with the same command as for a procedural category (no --model.category)
    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(json.dumps({"model": {"config": TINY}}))
    export = tmp_path / "generators" / "thing.pt"
    voxel_train.main(["fit", "--config", str(cfg), "--data.root", str(tmp_path / "gen"), "--data.batch_size", "8",
                      "--trainer.max_steps", "3", "--trainer.default_root_dir", str(tmp_path / "vrun"),
                      "--trainer.logger", "false", *QUIET, "--model.export_path", str(export)])
    generator = VoxelGenerator(str(export))
    prior = generator.prior()
    assert generator.category == "thing" and not prior.symmetric
    assert prior.limits.elevation == pytest.approx((math.radians(10), math.radians(60)))
    assert prior.limits.inplane == pytest.approx((math.radians(-30), math.radians(30)))
    assert prior.initial[1] == pytest.approx(math.radians(35))

    # a DAgger policy on that generator (found by its name), then its test report on held-out renders of the meshes
    monkeypatch.setenv("NAVPOSE_GENERATOR_PATH", str(export.parent))
    root = tmp_path / "runs"
    assert navpose_main(["fit", "--generator", "voxel", "--generator.checkpoint", "thing", "--policy", "dagger",
                         "--policy.samples_per_round", "16", "--policy.batch_size", "8", "--policy.hidden_dim", "16",
                         "--policy.steps", "2", "--data.num_val_targets", "4", "--data.batch_size", "4",
                         "--trainer.max_epochs", "1", *QUIET, "--trainer.default_root_dir", str(root)]) == 0
    run = root / "lightning_logs" / "version_0"
    ckpt = sorted((run / "checkpoints").glob("*.ckpt"))[-1]
    assert navpose_main(["test", "--config", str(run / "config.yaml"), "--ckpt_path", str(ckpt),
                         "--data.root", str(tmp_path / "nav"), "--data.batch_size", "4", "--trainer.logger", "false",
                         *QUIET, "--policy.report_dir", str(tmp_path / "report")]) == 0
    report = json.loads((tmp_path / "report" / "report.json").read_text())
    nav_meta = json.loads((tmp_path / "nav" / "meta.json").read_text())
    assert report["categories"] == ["thing"]
    result = report["results"]["dagger"]["thing"]
    assert result["n"] == 4 * len(nav_meta["splits"]["test"]) and result["symmetric"] is False
    assert set(result["ap_rot_pct"]) and all(0.0 <= v <= 100.0 for v in result["ap_rot_pct"].values())


def test_a_bare_name_finds_a_generator_on_the_search_path(tmp_path: Path, monkeypatch) -> None:
    from navpose_core.errors import CheckpointError
    from navpose_voxel.checkpoint import resolve_checkpoint, shipped_names

    monkeypatch.delenv("NAVPOSE_GENERATOR_PATH", raising=False)
    with pytest.raises(CheckpointError, match=r"put your own NAME.pt in a folder listed in \$NAVPOSE_GENERATOR_PATH"):
        resolve_checkpoint("kettle")
    (tmp_path / "b").mkdir()
    (tmp_path / "b" / "kettle.pt").write_bytes(b"x")
    monkeypatch.setenv("NAVPOSE_GENERATOR_PATH", f"{tmp_path / 'a'}{os.pathsep}{tmp_path / 'b'}")
    assert resolve_checkpoint("kettle") == tmp_path / "b" / "kettle.pt"
    (tmp_path / "b" / f"{shipped_names()[0]}.pt").write_bytes(b"x")  # a shipped name wins
    assert resolve_checkpoint(shipped_names()[0]).parent.name == "checkpoints"
    with pytest.raises(CheckpointError, match=r"names on \$NAVPOSE_GENERATOR_PATH are \["):
        resolve_checkpoint("teapot")


def test_default_ranges_give_the_voxel_generators_table_prior() -> None:
    from navpose_core.data.pose_ranges import PoseRanges
    from navpose_voxel.priors import category_prior

    assert PoseRanges().prior(symmetric=False) == category_prior("mug")
    assert PoseRanges().prior(symmetric=True) == category_prior("bottle")
    assert PoseRanges(azimuth=(-180, 180)).prior(symmetric=False) == category_prior("car")
