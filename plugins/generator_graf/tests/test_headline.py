"""The card's headline command, end to end with a tiny GRAF checkpoint: fit DAgger, then test it."""

from __future__ import annotations

import json

import pytest

from navpose_core.commands.main import main


@pytest.mark.slow
def test_navpose_fit_generator_graf_policy_dagger(tmp_path, tiny_checkpoint):
    common = ["--generator", "graf", "--generator.checkpoint", str(tiny_checkpoint), "--generator.image_size", "16",
              "--trainer.enable_progress_bar", "false", "--data.num_val_targets", "0",
              f"--trainer.default_root_dir={tmp_path}"]
    assert main(["fit", *common, "--policy", "dagger", "--policy.steps", "2", "--policy.samples_per_round", "16",
                 "--policy.batch_size", "8", "--policy.hidden_dim", "16", "--trainer.max_epochs", "2",
                 "--trainer.limit_val_batches", "0"]) == 0
    run = tmp_path / "lightning_logs" / "version_0"
    ckpts = sorted((run / "checkpoints").glob("*.ckpt"))
    assert ckpts, "navpose fit wrote no checkpoint"
    report = tmp_path / "report"
    assert main(["test", "--config", str(run / "config.yaml"), "--ckpt_path", str(ckpts[-1]),
                 "--data.num_targets", "4", "--data.batch_size", "4", f"--policy.report_dir={report}",
                 "--trainer.enable_progress_bar", "false", "--trainer.logger", "false"]) == 0
    data = json.loads((report / "report.json").read_text())
    assert "dagger" in json.dumps(data)


@pytest.mark.slow
def test_headline_runs_with_the_shipped_car_and_no_checkpoint_option(tmp_path):
    """`navpose fit --generator graf --policy dagger` with no checkpoint option (the shipped car), toy trainer flags."""
    common = ["--generator", "graf", "--generator.image_size", "16", "--generator.n_samples", "8",
              "--trainer.enable_progress_bar", "false", "--data.num_val_targets", "0",
              f"--trainer.default_root_dir={tmp_path}"]
    assert main(["fit", *common, "--policy", "dagger", "--policy.steps", "2", "--policy.samples_per_round", "8",
                 "--policy.batch_size", "8", "--policy.hidden_dim", "16", "--trainer.max_epochs", "1",
                 "--trainer.limit_val_batches", "0"]) == 0
    ckpts = sorted((tmp_path / "lightning_logs" / "version_0" / "checkpoints").glob("*.ckpt"))
    assert ckpts, "navpose fit wrote no checkpoint"
