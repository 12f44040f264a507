"""The ``navpose`` command: alias rewriting, YAML configs, error exits, saved configs, fit -> test."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml

from navpose_core.commands.lightning import rewrite_aliases, rewrite_config_files
from navpose_core.commands.main import main
from navpose_core.errors import ConfigError, PluginError
from navpose_core.registry import PluginInfo, Registry, discover

VOXEL = "navpose_voxel.generator.VoxelGenerator"
GD = "navpose_core.policies.gd.GDPolicy"
DAGGER = "navpose_core.policies.imitation.DAggerPolicy"
TINY = "navpose_core.testing.TinyGenerator"
# tiny, fast runs: 16 px TinyGenerator (the policy network's encoders end at 1x1 there), 2-d latent
TINY_ARGS = ["--generator", TINY, "--generator.image_size", "16", "--generator.latent_dim", "2"]
QUIET = ["--trainer.enable_progress_bar", "false", "--trainer.enable_model_summary", "false"]


@pytest.fixture
def registry() -> Registry:
    """An in-memory registry: the unit tests do not depend on which plugins are installed."""
    return Registry([
        PluginInfo("voxel", "generator", "navpose-generator-voxel", "0.1.0", "navpose_voxel.generator:VoxelGenerator"),
        PluginInfo("gd", "policy", "navpose", "0.1.0", "navpose_core.policies.gd:GDPolicy"),
        PluginInfo("dagger", "policy", "navpose", "0.1.0", "navpose_core.policies.imitation:DAggerPolicy"),
    ])


@pytest.fixture
def restore_determinism():
    """LightningCLI's ``deterministic: warn`` is process-global: give other tests their setting back."""
    enabled, warn_only = torch.are_deterministic_algorithms_enabled(), torch.is_deterministic_algorithms_warn_only_enabled()
    yield
    torch.use_deterministic_algorithms(enabled, warn_only=warn_only)


# ----------------------------------------------------------------------------------- rewrite_aliases
@pytest.mark.parametrize(("argv", "expected"), [
    (["--generator", "voxel"], [f"--model.generator={VOXEL}"]),
    (["--generator=voxel"], [f"--model.generator={VOXEL}"]),
    (["--model.generator", "voxel"], [f"--model.generator={VOXEL}"]),
    (["--generator.checkpoint", "mug"], ["--model.generator.checkpoint", "mug"]),
    (["--generator.checkpoint=mug"], ["--model.generator.checkpoint=mug"]),
    (["--policy", "gd"], [f"--model={GD}"]),
    (["--policy=dagger"], [f"--model={DAGGER}"]),
    (["--policy", "dagger+gd"], [f"--model={DAGGER}", "--model.refine_steps=10"]),
    (["--policy", "dagger+gd5"], [f"--model={DAGGER}", "--model.refine_steps=5"]),
    (["--policy.steps", "5"], ["--model.steps", "5"]),
    (["--policy.refine.loss", "perceptual"], ["--model.refine.loss", "perceptual"]),
    (["--generator", "my_pkg.gen.MyGen"], ["--model.generator=my_pkg.gen.MyGen"]),
    (["--policy", "my_pkg.pol.MyPolicy"], ["--model=my_pkg.pol.MyPolicy"]),
    (["--trainer.max_epochs", "3", "--data.num_targets", "8"], ["--trainer.max_epochs", "3", "--data.num_targets", "8"]),
], ids=["generator-space", "generator-equals", "model.generator", "generator-option", "generator-option-equals",
        "policy", "policy-equals", "hybrid-default-10", "hybrid-5", "policy-option", "nested-policy-option", "dotted-generator",
        "dotted-policy", "other-options-untouched"])
def test_rewrite_aliases(registry, argv, expected):
    assert rewrite_aliases(argv, registry) == expected


def test_policy_tokens_come_first_so_its_options_apply_to_the_chosen_class(registry):
    argv = ["--trainer.max_epochs", "3", "--policy.steps", "5", "--generator", "voxel", "--policy", "dagger+gd2"]
    assert rewrite_aliases(argv, registry) == [
        f"--model={DAGGER}", "--model.refine_steps=2",
        "--trainer.max_epochs", "3", "--model.steps", "5", f"--model.generator={VOXEL}",
    ]


def test_parse_policy_spec_is_the_one_place_of_the_hybrid_syntax():
    from navpose_core.registry import DEFAULT_HYBRID_STEPS, PolicySpec, parse_policy_spec

    assert parse_policy_spec("dagger") == PolicySpec("dagger")
    assert parse_policy_spec("dagger+gd") == PolicySpec("dagger", DEFAULT_HYBRID_STEPS) == PolicySpec("dagger", 10)
    assert parse_policy_spec("sac+gd3").options() == {"refine_steps": 3}
    assert parse_policy_spec("my_pkg.mod.MyPolicy+gd2") == PolicySpec("my_pkg.mod.MyPolicy", 2)
    for bad in ("dagger+gd0", "dagger+sac", ""):
        with pytest.raises(ConfigError):
            parse_policy_spec(bad)


def test_rewrite_aliases_errors(registry):
    with pytest.raises(PluginError, match=r"unknown generator 'nosuch'\. Installed generators: voxel"):
        rewrite_aliases(["--generator", "nosuch"], registry)
    with pytest.raises(PluginError, match=r"unknown policy 'sack'\. Installed policies: dagger, gd"):
        rewrite_aliases(["--policy", "sack+gd"], registry)
    with pytest.raises(ConfigError, match="--policy needs a value"):
        rewrite_aliases(["--policy", "--trainer.max_epochs", "3"], registry)
    with pytest.raises(ConfigError, match="--generator needs a value"):
        rewrite_aliases(["--generator"], registry)


@pytest.mark.parametrize("kind", ["generator", "policy"])
def test_unknown_name_exits_nonzero_listing_installed_names(kind, capsys):
    assert main(["fit", f"--{kind}", "nosuch"]) == 2
    err = capsys.readouterr().err
    assert f"unknown {kind} 'nosuch'" in err
    names = discover().names(kind)
    assert all(name in err for name in names), err
    if kind == "policy":
        assert {"gd", "bc", "dagger"} <= set(names)  # the core registers its own policies


# ------------------------------------------------------------------------------------ YAML configs
def _rewritten(tmp_path: Path, text: str, registry: Registry) -> dict:
    path = tmp_path / "config.yaml"
    path.write_text(text)
    argv = rewrite_config_files(["fit", "--config", str(path), "--trainer.max_epochs", "1"], registry)
    assert argv[0] == "fit" and argv[1] == "--config" and argv[3:] == ["--trainer.max_epochs", "1"]
    assert path.read_text() == text  # the user's file is untouched
    return yaml.safe_load(Path(argv[2]).read_text())


def test_yaml_aliases_for_generator_and_policy(tmp_path, registry):
    cfg = _rewritten(tmp_path, "generator: voxel\npolicy: dagger\ntrainer: {max_epochs: 2}\n", registry)
    assert cfg["model"] == {"class_path": DAGGER, "init_args": {"generator": {"class_path": VOXEL}}}
    assert cfg["trainer"] == {"max_epochs": 2}


def test_yaml_model_class_path_alias_and_hybrid(tmp_path, registry):
    cfg = _rewritten(tmp_path, "model:\n  class_path: gd\n  init_args: {steps: 3}\n", registry)
    assert cfg["model"] == {"class_path": GD, "init_args": {"steps": 3}}
    cfg = _rewritten(tmp_path, "policy: dagger+gd3\ngenerator:\n  class_path: voxel\n  init_args: {checkpoint: mug}\n",
                     registry)
    assert cfg["model"]["class_path"] == DAGGER
    assert cfg["model"]["init_args"] == {"refine_steps": 3, "generator": {"class_path": VOXEL,
                                                                          "init_args": {"checkpoint": "mug"}}}


def test_yaml_unknown_alias_is_a_plugin_error(tmp_path, registry):
    path = tmp_path / "c.yaml"
    path.write_text("policy: dagger\ngenerator: nosuch\n")
    with pytest.raises(PluginError, match="unknown generator 'nosuch'"):
        rewrite_config_files(["fit", f"--config={path}"], registry)


@pytest.mark.parametrize(("content", "message"), [
    ("model: [unclosed\n  policy: : :\n", "malformed YAML in"),
    ("- just\n- a list\n", "must hold a mapping at the top level, got list"),
], ids=["malformed", "not-a-mapping"])
def test_bad_config_file_exits_with_a_clear_error(tmp_path, capsys, content, message):
    path = tmp_path / "bad.yaml"
    path.write_text(content)
    assert main(["fit", "--config", str(path)]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    if message.startswith("malformed"):
        assert str(path) in err


def test_config_that_is_a_directory_or_missing_exits_with_a_clear_error(tmp_path, capsys):
    assert main(["test", "--config", str(tmp_path)]) == 2
    assert f"--config {tmp_path} is a directory; give a YAML file" in capsys.readouterr().err
    assert main(["test", "-c", str(tmp_path / "nope.yaml")]) == 2
    assert "does not exist" in capsys.readouterr().err


@pytest.mark.parametrize(("yaml_text", "extra", "key"), [
    ("model:\n  init_args: {steps: many}\n", [], "--policy.steps expects int, got 'many' (GDPolicy)"),
    ("trainer: {max_epochs: abc}\n", [], "--trainer.max_epochs expects int or None, got 'abc'"),
    ("", ["--data.num_targets", "lots"], "--data.num_targets expects int, got 'lots' (SimulatorTargets)"),
], ids=["model-int-as-word", "trainer-int-as-word", "cli-data-int-as-word"])
def test_wrong_types_exit_nonzero_with_a_parser_error(tmp_path, capsys, yaml_text, extra, key):
    path = tmp_path / "c.yaml"
    path.write_text("policy: gd\ngenerator: navpose_core.testing.TinyGenerator\n" + yaml_text)
    assert main(["test", "--config", str(path), *extra]) == 2
    err = capsys.readouterr().err
    # one line naming the option as the user types it, the value and the expected type
    assert err.count("\n") == 1 and err.startswith(f"error: {key}") and "Traceback" not in err


def test_out_of_range_value_is_a_config_error_not_a_trace(tmp_path, capsys, restore_determinism):
    assert main(["fit", *TINY_ARGS, "--policy", "dagger", "--policy.samples_per_round", "0",
                 "--trainer.default_root_dir", str(tmp_path)]) == 2
    assert "samples_per_round must be > 0, got 0" in capsys.readouterr().err


# ------------------------------------------------------------------------ saved configs, fit -> test
def test_print_config_of_an_alias_yaml_reloads_in_a_fresh_process(tmp_path, capsys):
    alias_cfg = tmp_path / "alias.yaml"
    alias_cfg.write_text("policy: gd\ngenerator:\n  class_path: navpose_core.testing.TinyGenerator\n"
                         "  init_args: {image_size: 16, latent_dim: 2}\nmodel:\n  init_args: {steps: 2, loss: l1}\n")
    with pytest.raises(SystemExit) as info:
        main(["test", "--config", str(alias_cfg), "--data.num_targets", "4", "--print_config"])
    assert info.value.code == 0
    printed = capsys.readouterr().out
    saved = yaml.safe_load(printed)
    assert saved["model"]["class_path"] == GD  # serialised with full class paths, never aliases
    assert saved["model"]["init_args"]["generator"]["class_path"] == TINY
    saved_path = tmp_path / "saved.yaml"
    saved_path.write_text(printed)
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    proc = subprocess.run(
        [sys.executable, "-m", "navpose_core", "test", "--config", str(saved_path), "--trainer.logger", "false",
         *QUIET, "--trainer.default_root_dir", str(tmp_path / "run"), "--model.report_dir", str(tmp_path / "rep")],
        capture_output=True, text=True, timeout=240, env=env, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = json.loads((tmp_path / "rep" / "report.json").read_text())
    assert report["results"]["gd"]["tiny"]["n"] == 4


def test_fit_dagger_then_test_from_the_saved_run(tmp_path, capsys, restore_determinism, recwarn, caplog):
    root = tmp_path / "runs"
    caplog.set_level("INFO")
    assert main(["fit", *TINY_ARGS, "--policy", "dagger", "--policy.samples_per_round", "32",
                 "--policy.batch_size", "16", "--policy.hidden_dim", "16", "--policy.steps", "2",
                 "--data.num_val_targets", "4", "--data.batch_size", "4", "--trainer.max_epochs", "2",
                 "--trainer.log_every_n_steps", "1", *QUIET, "--trainer.default_root_dir", str(root)]) == 0
    run = root / "lightning_logs" / "version_0"
    ckpts = sorted((run / "checkpoints").glob("*.ckpt"))
    assert [c.name for c in ckpts] == ["epoch=1-step=6.ckpt"]  # rounds of 32, 64 samples: 2 + 4 batches of 16
    assert f"checkpoint: {ckpts[0]}" in capsys.readouterr().out  # fit says where its checkpoint went
    # Lightning's notices a navpose user cannot act on are silenced (issue 18): the args notice, the tensorboardX
    # fallback, the litlogger/litmodels tips, torch's LeafSpec deprecation, the log_every_n_steps warning
    noise = ("args parameter is intended", "tensorboardX", "LeafSpec", "log_every_n_steps", "litlogger", "litmodels")
    seen = [str(w.message) for w in recwarn] + [r.getMessage() for r in caplog.records]
    assert not [m for m in seen if any(n in m for n in noise)], seen
    saved = yaml.safe_load((run / "config.yaml").read_text())
    assert saved["model"]["class_path"] == DAGGER
    ckpt = torch.load(ckpts[0], map_location="cpu", weights_only=False)
    assert ckpt["imitation"]["round"] == 2 and ckpt["imitation"]["goals"].shape == (96, 8)

    capsys.readouterr()
    assert main(["test", "--config", str(run / "config.yaml"), "--ckpt_path", str(ckpts[0]),
                 "--data.num_targets", "4", "--data.batch_size", "4", "--trainer.logger", "false", *QUIET,
                 "--trainer.default_root_dir", str(tmp_path / "test")]) == 0
    out = capsys.readouterr().out
    assert "report:" in out
    report = json.loads((tmp_path / "test" / "report.json").read_text())
    assert report["results"]["dagger"]["tiny"]["n"] == 4


def test_truncated_checkpoint_names_the_file(tmp_path, capsys):
    bad = tmp_path / "epoch=0-step=1.ckpt"
    good = tmp_path / "full.ckpt"
    torch.save({"state_dict": {"w": torch.zeros(256)}, "navpose": {}}, good)
    bad.write_bytes(good.read_bytes()[:300])
    assert main(["test", *TINY_ARGS, "--policy", "dagger", "--ckpt_path", str(bad)]) == 2
    err = capsys.readouterr().err
    assert f"checkpoint {bad} cannot be read" in err and "truncated" in err and "Traceback" not in err
    assert main(["test", *TINY_ARGS, "--policy", "dagger", f"--ckpt_path={tmp_path / 'missing.ckpt'}"]) == 2
    assert "missing.ckpt does not exist" in capsys.readouterr().err


# Lightning 2.6's LightningCLI._parse_ckpt_path lets checkpoint hparams override --model.* options
# (Lightning-AI/pytorch-lightning PR #21455); navpose's CLI re-applies the command line on top.
def test_command_line_model_options_win_over_checkpoint_hparams(tmp_path, restore_determinism):
    root = tmp_path / "runs"
    assert main(["fit", *TINY_ARGS, "--policy", "bc", "--policy.samples_per_round", "16", "--policy.batch_size", "16",
                 "--policy.hidden_dim", "8", "--data.num_val_targets", "0", "--trainer.max_epochs", "1", *QUIET,
                 "--trainer.logger", "false", "--trainer.default_root_dir", str(root)]) == 0
    ckpt = next(root.glob("**/*.ckpt"))
    assert main(["test", *TINY_ARGS, "--policy", "bc", "--ckpt_path", str(ckpt), "--data.num_targets", "2",
                 "--trainer.logger", "false", *QUIET, "--trainer.default_root_dir", str(tmp_path / "t"),
                 "--model.report_dir", str(tmp_path / "wanted")]) == 0
    assert (tmp_path / "wanted" / "report.json").is_file()


# ----------------------------------------------------------------------- the newcomer's path (issue 18)
def _quick_test(tmp_path: Path, *extra: str) -> list[str]:
    return ["test", *TINY_ARGS, "--data.num_targets", "4", "--data.batch_size", "2", "--trainer.logger", "false",
            *QUIET, "--trainer.default_root_dir", str(tmp_path / "run"), "--policy.report_dir", str(tmp_path / "rep"),
            *extra]


def test_allow_untrained_runs_a_learned_policy_on_purpose(tmp_path, restore_determinism):
    assert main(_quick_test(tmp_path, "--policy", "dagger", "--policy.hidden_dim", "8", "--policy.steps", "1",
                            "--policy.allow_untrained", "true")) == 0
    assert json.loads((tmp_path / "rep" / "report.json").read_text())["results"]["dagger"]["tiny"]["n"] == 4


def test_limit_test_batches_1_means_one_batch_and_reports_get_normal_permissions(tmp_path, restore_determinism,
                                                                                 capsys):
    old = os.umask(0o022)
    try:
        assert main(_quick_test(tmp_path, "--policy", "gd", "--policy.steps", "2", "--policy.loss", "l1",
                                "--trainer.limit_test_batches", "1")) == 0
    finally:
        os.umask(old)
    report = tmp_path / "rep" / "report.json"
    assert json.loads(report.read_text())["results"]["gd"]["tiny"]["n"] == 2  # one batch of 2, not all 4 targets
    assert report.stat().st_mode & 0o777 == 0o644
    assert "AP values in percent; report.json holds the same APs in percent" in capsys.readouterr().out


def test_sigterm_stops_navpose_test_cleanly(tmp_path, monkeypatch, capsys, restore_determinism):
    import signal

    from navpose_core.policies.gd import GDPolicy

    def terminated_mid_batch(self, batch, batch_idx):
        os.kill(os.getpid(), signal.SIGTERM)  # as `kill PID` would, while the first batch is evaluated

    monkeypatch.setattr(GDPolicy, "test_step", terminated_mid_batch)
    assert main(_quick_test(tmp_path, "--policy", "gd", "--policy.steps", "2")) == 143
    assert "stopped by SIGTERM" in capsys.readouterr().err
    assert not (tmp_path / "rep" / "report.json").exists()
    from navpose_core.commands.lightning import _raise_terminated

    assert signal.getsignal(signal.SIGTERM) is not _raise_terminated


def test_fit_help_lists_the_aliases_and_the_chosen_plugins_options(capsys):
    assert main(["fit", "--generator", TINY, "--policy", "dagger", "--help"]) == 0
    out = capsys.readouterr().out
    assert "--generator NAME" in out and "--policy NAME[+gdN]" in out
    assert "--policy.samples_per_round" in out and "--policy.allow_untrained" in out  # the chosen policy's options
    assert "--generator.image_size" in out and "--trainer.max_epochs" in out


@pytest.mark.parametrize("flag", ["--model.help", "--policy.help"])
def test_plugin_help_by_name(flag, capsys):
    assert main(["fit", flag, "dagger"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("options of policy dagger (navpose_core.policies.imitation.DAggerPolicy)")
    assert "--policy.samples_per_round" in out and "--policy.generator" not in out


def test_predict_takes_dotted_plugin_options_and_lists_them_in_help(tmp_path, capsys):
    import cv2
    import numpy as np

    image = tmp_path / "img.png"
    cv2.imwrite(str(image), np.full((40, 40, 3), 200, np.uint8))
    out = tmp_path / "p.json"
    assert main(["predict", str(image), "--cropped", *TINY_ARGS, "--policy", "gd", "--policy.steps", "2",
                 "--policy.loss", "l1", "--out", str(out)]) == 0
    assert json.loads(out.read_text())["predictions"][0]["policy"] == "gd"
    capsys.readouterr()
    assert main(["predict", "--generator", TINY, "--policy", "dagger+gd", "--help"]) == 0
    text = capsys.readouterr().out
    assert "--policy.samples_per_round" in text and "--generator.image_size" in text


def test_navpose_help_into_a_closed_pipe_is_quiet(tmp_path):
    proc = subprocess.run(f"{sys.executable} -m navpose_core --help | head -3", shell=True, capture_output=True,
                          text=True, timeout=120)
    assert proc.stdout.startswith("usage: navpose") and proc.stderr == ""


def test_a_missing_image_is_reported_before_torch_is_imported(tmp_path):
    code = ("import sys; from navpose_core.commands.main import main; "
            "rc = main(['predict', 'nope.png', '--generator', 'voxel']); "
            "assert rc == 2 and 'torch' not in sys.modules and 'lightning' not in sys.modules, sorted(sys.modules)")
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stderr.strip() == "error: image nope.png does not exist"


def test_test_on_a_dataset_folder_resized_to_the_generator(tmp_path, restore_determinism):
    from navpose_core.data.synth import SynthConfig, synthesize

    root = synthesize(SynthConfig(category="mug", out=tmp_path / "mug64", instances=10, views=2, size=64, seed=0),
                      progress=False)
    assert main(["test", *TINY_ARGS, "--policy", "gd", "--policy.steps", "2", "--policy.loss", "l1",
                 "--data.root", str(root), "--data.image_size", "16", "--data.batch_size", "4",
                 "--trainer.logger", "false", *QUIET, "--trainer.default_root_dir", str(tmp_path / "run"),
                 "--policy.report_dir", str(tmp_path / "rep")]) == 0
    report = json.loads((tmp_path / "rep" / "report.json").read_text())
    assert report["results"]["gd"]["tiny"]["n"] == 2  # the test split: 1 instance x 2 views


def test_skipped_fixture_tests_say_how_to_enable_them(tmp_path):
    env = dict(os.environ, NAVPOSE_FIXTURES=str(tmp_path / "absent"))
    repo = Path(__file__).resolve().parents[1]
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-rs", "-p", "no:randomly",
                           "tests/networks/test_policy_network.py", "-k", "official"],
                          capture_output=True, text=True, timeout=300, env=env, cwd=repo)
    assert "NAVPOSE_FIXTURES" in proc.stdout and "skipped" in proc.stdout, proc.stdout[-2000:]
