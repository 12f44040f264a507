"""Bad inputs at the core's edges: each raises navpose's error type with a message naming value, expectation, fix."""

from __future__ import annotations

import math
import re
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from navpose_core.commands.common import check_checkpoint_file
from navpose_core.commands.lightning import rewrite_config_files
from navpose_core.commands.main import main
from navpose_core.env import EnvConfig, NavEnv, NavSimulator
from navpose_core.errors import (
    CheckpointError,
    ConfigError,
    ImageError,
    InvalidInputError,
    NavposeError,
    PluginError,
)
from navpose_core.policies.gd import GDConfig, GDPolicy
from navpose_core.policies.imitation import BCPolicy, DAggerPolicy
from navpose_core.registry import resolve
from navpose_core.expert import expert_action
from navpose_core.state import NavState, PoseRange, StatePrior
from navpose_core.testing import TinyGenerator
from navpose_core.validation import check_image_batch

SIZE = 16


def _gen(latent_dim: int = 2) -> TinyGenerator:
    return TinyGenerator(image_size=SIZE, latent_dim=latent_dim)


def _image(*shape: int, value: float = 0.0, dtype: torch.dtype = torch.float32) -> torch.Tensor:
    return torch.full(shape, value, dtype=dtype)


def _nan_image() -> torch.Tensor:
    image = _image(1, 3, SIZE, SIZE)
    image[0, 1, 2, 3] = math.nan
    return image


def _state(latent_dim: int = 2, nan_at: tuple[str, int] | None = None) -> NavState:
    state = _gen(latent_dim).prior().initial_state(1, latent_dim)
    if nan_at is not None:
        part, col = nan_at
        getattr(state, part)[0, col] = math.nan
    return state


def _sim_reset(**kwargs: object) -> None:
    NavSimulator(_gen()).reset(**kwargs)  # type: ignore[arg-type]


def _yaml(tmp_path: Path, text: str) -> list[str]:
    path = tmp_path / "config.yaml"
    path.write_text(text)
    return rewrite_config_files(["fit", "--config", str(path)])


def _checkpoint_from_latent(latent_dim: int) -> dict:
    checkpoint: dict = {}
    DAggerPolicy(_gen(latent_dim), samples_per_round=4, hidden_dim=8).on_save_checkpoint(checkpoint)
    return checkpoint


def _load_foreign_checkpoint() -> None:
    policy = DAggerPolicy(_gen(3), samples_per_round=4, hidden_dim=8)
    policy.on_load_checkpoint(_checkpoint_from_latent(2))


def _aggregate_of_wrong_size() -> None:
    checkpoint = _checkpoint_from_latent(2)
    checkpoint["navpose"]["generator"].pop("latent_dim")  # an old checkpoint without the identity field
    checkpoint["imitation"]["goals"] = torch.zeros(4, 9)
    DAggerPolicy(_gen(2), samples_per_round=4, hidden_dim=8).on_load_checkpoint(checkpoint)


def _truncated_checkpoint(tmp_path: Path) -> None:
    full = tmp_path / "full.ckpt"
    torch.save({"state_dict": {"w": torch.arange(512.0)}}, full)
    cut = tmp_path / "cut.ckpt"
    cut.write_bytes(full.read_bytes()[: full.stat().st_size // 2])
    check_checkpoint_file(str(cut))


def _corrupt_zip_member(tmp_path: Path) -> None:
    path = tmp_path / "flipped.ckpt"
    torch.save({"state_dict": {"w": torch.arange(512.0)}}, path)
    data = bytearray(path.read_bytes())
    start = data.index(bytes(np.arange(8, dtype=np.float32)[1:3].tobytes()))  # inside the tensor's storage
    data[start] ^= 0xFF
    path.write_bytes(bytes(data))
    check_checkpoint_file(str(path))


def _env_step_wrong_length() -> None:
    env = NavEnv(_gen())
    env.reset(seed=0)
    env.step(np.zeros(3, dtype=np.float32))


# (id, callable(tmp_path), error type, message regex)
CASES: list[tuple[str, Callable[[Path], object], type[Exception], str]] = [
    ("image-not-a-tensor", lambda t: check_image_batch(np.zeros((1, 3, SIZE, SIZE))), ImageError,
     r"image must be a torch\.Tensor \(B, 3, H, W\), got ndarray"),
    ("image-no-batch-dim", lambda t: check_image_batch(_image(3, SIZE, SIZE)), ImageError,
     r"shape \(3, 16, 16\): expected a batch .* image\.unsqueeze\(0\)"),
    ("image-5d", lambda t: check_image_batch(_image(1, 1, 3, SIZE, SIZE)), ImageError,
     r"must have 4 dimensions \(B, 3, H, W\), got shape \(1, 1, 3, 16, 16\)"),
    ("image-channels-last", lambda t: check_image_batch(_image(1, SIZE, SIZE, 3)), ImageError,
     r"3 channels \(RGB\) in dim 1, got 16 \(channels last\? use image\.permute\(0, 3, 1, 2\)\)"),
    ("image-rgba", lambda t: check_image_batch(_image(1, 4, SIZE, SIZE)), ImageError,
     r"got 4 \(RGBA\? drop alpha with image\[:, :3\]\)"),
    ("image-grey", lambda t: check_image_batch(_image(2, 1, SIZE, SIZE)), ImageError, r"3 channels .* got 1$"),
    ("image-uint8", lambda t: check_image_batch(_image(1, 3, SIZE, SIZE, dtype=torch.uint8)), ImageError,
     r"dtype torch\.uint8: expected float in \[-1, 1\]; convert uint8 with x\.float\(\) / 127\.5 - 1"),
    ("image-range-255", lambda t: check_image_batch(_image(1, 3, SIZE, SIZE, value=200.0)), ImageError,
     r"values span \[200, 200\], expected \[-1, 1\] \(looks like \[0, 255\]: use x / 127\.5 - 1\)"),
    ("image-range-slightly-over", lambda t: check_image_batch(_image(1, 3, SIZE, SIZE, value=1.5)), ImageError,
     r"values span \[1\.5, 1\.5\], expected \[-1, 1\] \(looks like \[0, 1\]\? use 2x - 1\)"),
    ("image-nan", lambda t: check_image_batch(_nan_image()), ImageError, r"image contains NaN or inf values"),
    ("image-wrong-size", lambda t: check_image_batch(_image(1, 3, 20, 20), size=SIZE), ImageError,
     r"image is 20x20 but the generator renders 16x16; resize or crop it to 16x16"),
    ("reset-target-wrong-size", lambda t: _sim_reset(target=_image(1, 3, 32, 32)), ImageError,
     r"target is 32x32 but the generator renders 16x16"),
    ("reset-target-channels-last", lambda t: _sim_reset(target=_image(1, SIZE, SIZE, 3)), ImageError,
     r"target must have 3 channels .*got 16 \(channels last\?"),
    ("reset-target-nan", lambda t: _sim_reset(target=_nan_image()), ImageError, r"target contains NaN or inf"),
    ("reset-nothing", lambda t: _sim_reset(), InvalidInputError, r"reset needs a goal state or a target image"),
    ("reset-goal-nan", lambda t: _sim_reset(goal=_state(nan_at=("translation", 1))), InvalidInputError,
     r"goal state contains NaN or inf \(sample 0, component\(s\) ty\); states must be finite"),
    ("reset-goal-wrong-latent", lambda t: _sim_reset(goal=_state(latent_dim=5)), InvalidInputError,
     r"goal latent has 5 values, generator TinyGenerator expects 2"),
    ("state-nan-latent", lambda t: _state(nan_at=("latent", 1)).check_finite(), InvalidInputError,
     r"state contains NaN or inf \(sample 0, component\(s\) z\[1\]\)"),
    ("state-rotation-shape", lambda t: NavState(torch.zeros(2, 2), torch.zeros(2, 3), torch.zeros(2, 1)),
     InvalidInputError, r"rotation must have shape \(B, 3\) \(azimuth, elevation, in-plane\), got \(2, 2\)"),
    ("state-batch-mismatch", lambda t: NavState(torch.zeros(2, 3), torch.zeros(3, 3), torch.zeros(2, 1)),
     InvalidInputError, r"disagree on the batch size: rotation 2, translation 3, latent 2"),
    ("render-wrong-latent", lambda t: _gen(4).render(_state(latent_dim=3)), InvalidInputError,
     r"TinyGenerator expects z of length 4, got 3"),
    ("pose-range-impossible",
     lambda t: PoseRange((0.0, 1.0), (0.0, 1.0), (0.0, 1.0), (0.0, 1.0), (0.3, -0.3), (0.9, 1.2)),
     InvalidInputError, r"PoseRange\.ty is impossible: min 0\.3 > max -0\.3; give \(min, max\) with min <= max"),
    ("pose-range-infinite",
     lambda t: PoseRange((0.0, math.inf), (0.0, 1.0), (0.0, 1.0), (0.0, 1.0), (0.0, 1.0), (0.9, 1.2)),
     InvalidInputError, r"PoseRange\.azimuth must be finite, got \(0\.0, inf\)"),
    ("prior-targets-outside-limits",
     lambda t: StatePrior(targets=PoseRange.from_degrees((-180, 180), (0, 90), (-50, 50), (-.2, .2), (-.2, .2),
                                                         (.9, 1.2))),
     InvalidInputError, r"targets must lie inside StatePrior\.limits"),
    ("unknown-plugin", lambda t: resolve("generator", "nosuch"), PluginError,
     r"unknown generator 'nosuch'\. Installed generators: .*pip install navpose-generator-nosuch"),
    ("unknown-plugin-kind", lambda t: resolve("dataset", "x"), PluginError,
     r"unknown plugin kind 'dataset'; expected one of \['generator', 'policy'\]"),
    ("yaml-malformed", lambda t: _yaml(t, "policy: [gd\ngenerator: : x\n"), ConfigError,
     r"malformed YAML in .*config\.yaml"),
    ("yaml-config-is-directory", lambda t: rewrite_config_files(["fit", "--config", str(t)]), ConfigError,
     r"--config .* is a directory; give a YAML file"),
    ("env-horizon-zero", lambda t: NavEnv(_gen(), EnvConfig(horizon=0)), InvalidInputError,
     r"NavEnv horizon must be > 0, got 0"),
    ("env-horizon-negative", lambda t: NavEnv(_gen(), EnvConfig(horizon=-3)), InvalidInputError,
     r"horizon must be > 0, got -3"),
    ("env-action-wrong-length", lambda t: _env_step_wrong_length(), InvalidInputError,
     r"NavEnv action must have 8 values, got 3"),
    ("gd-config-steps-zero", lambda t: GDConfig(steps=0), ConfigError, r"GD steps must be > 0, got 0"),
    ("gd-policy-steps-negative", lambda t: GDPolicy(_gen(), steps=-1), ConfigError, r"GD steps must be > 0, got -1"),
    ("dagger-samples-per-round-zero", lambda t: DAggerPolicy(_gen(), samples_per_round=0), ConfigError,
     r"samples_per_round must be > 0, got 0"),
    ("bc-batch-size-negative", lambda t: BCPolicy(_gen(), batch_size=-4), ConfigError,
     r"batch_size must be > 0, got -4"),
    ("dagger-beta-above-one", lambda t: DAggerPolicy(_gen(), beta=1.5), ConfigError,
     r"beta \(1\.5\) and beta_decay \(0\.5\) must lie in \[0, 1\]"),
    ("checkpoint-other-latent-size", lambda t: _load_foreign_checkpoint(), CheckpointError,
     r"trained with a generator of latent_dim=2 .*current generator has latent_dim=3.*pass the matching --generator"),
    ("checkpoint-aggregate-size", lambda t: _aggregate_of_wrong_size(), CheckpointError,
     r"aggregate has states of size 9, the generator needs 8 \(6 \+ latent 2\)"),
    ("checkpoint-not-navpose", lambda t: DAggerPolicy(_gen(), hidden_dim=8).on_load_checkpoint({"state_dict": {}}),
     CheckpointError, r"no 'navpose' section: it was not written by a navpose policy"),
    ("checkpoint-truncated", _truncated_checkpoint, CheckpointError,
     r"checkpoint .*cut\.ckpt cannot be read .*truncated or not a torch checkpoint"),
    ("checkpoint-corrupt-member", _corrupt_zip_member, CheckpointError,
     r"checkpoint .*flipped\.ckpt cannot be read \(corrupt member .*\)"),
    ("checkpoint-is-directory", lambda t: check_checkpoint_file(str(t)), CheckpointError,
     r"--ckpt_path .* is a directory; give a checkpoint file"),
]


@pytest.mark.parametrize(("make", "error", "message"), [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_raises_a_clear_navpose_error(tmp_path, make, error, message):
    with pytest.raises(error) as info:
        make(tmp_path)
    assert isinstance(info.value, NavposeError)
    assert re.search(message, str(info.value)), f"{str(info.value)!r} does not match {message!r}"


def test_truncated_checkpoint_through_navpose_test_exits_naming_the_file(tmp_path, capsys):
    full = tmp_path / "full.ckpt"
    torch.save({"state_dict": {"w": torch.arange(512.0)}}, full)
    cut = tmp_path / "epoch=3-step=40.ckpt"
    cut.write_bytes(full.read_bytes()[:-200])
    rc = main(["test", "--generator", "navpose_core.testing.TinyGenerator", "--policy", "dagger",
               "--ckpt_path", str(cut)])
    err = capsys.readouterr().err
    assert rc == 2
    assert f"checkpoint {cut} cannot be read" in err and "Traceback" not in err


def test_a_valid_checkpoint_passes_the_file_check(tmp_path):
    path = tmp_path / "ok.ckpt"
    torch.save({"state_dict": {"w": torch.zeros(3)}}, path)
    check_checkpoint_file(str(path))
    for keyword in ("last", "best"):  # resolved by Lightning, not files
        check_checkpoint_file(keyword)


# ------------------------------------------------------------------------------ numeric edges (hypothesis)
_finite = st.floats(min_value=-50.0, max_value=50.0, allow_nan=False, allow_infinity=False)


def _range(draw: st.DrawFn, width_max: float) -> tuple[float, float]:
    lo = draw(st.floats(min_value=-3.0, max_value=3.0))
    return lo, lo + draw(st.floats(min_value=0.0, max_value=width_max))


@st.composite
def priors(draw: st.DrawFn) -> StatePrior:
    limits = PoseRange(*(_range(draw, 3.0) for _ in range(6)))
    return StatePrior(limits=limits, targets=limits, latent_limit=draw(st.floats(min_value=0.1, max_value=5.0)),
                      periodic_azimuth=draw(st.booleans()))


@settings(max_examples=60, deadline=None, database=None)
@given(prior=priors(), values=st.lists(_finite, min_size=8, max_size=8))
def test_clamp_always_lands_inside_the_limits_and_is_idempotent(prior, values):
    state = NavState.from_vector(torch.tensor([values], dtype=torch.float64))
    clamped = prior.clamp(state)
    low = torch.tensor(prior.limits.low(), dtype=torch.float64)
    high = torch.tensor(prior.limits.high(), dtype=torch.float64)
    pose = clamped.pose[0]
    first = 1 if prior.periodic_azimuth else 0  # a periodic azimuth wraps to [-pi, pi) instead
    assert bool(((pose[first:] >= low[first:]) & (pose[first:] <= high[first:])).all())
    if prior.periodic_azimuth:
        assert -math.pi <= float(pose[0]) < math.pi
    assert float(clamped.latent.abs().max()) <= prior.latent_limit
    assert torch.equal(prior.clamp(clamped).as_vector(), clamped.as_vector())


@settings(max_examples=60, deadline=None, database=None)
@given(prior=priors(), seed=st.integers(min_value=0, max_value=2**16), values=st.lists(_finite, min_size=8,
                                                                                      max_size=8))
def test_one_expert_step_reaches_any_goal_inside_the_limits(prior, seed, values):
    goal = prior.sample(1, 2, generator=torch.Generator().manual_seed(seed), dtype=torch.float64)
    state = prior.clamp(NavState.from_vector(torch.tensor([values], dtype=torch.float64)))
    reached = prior.clamp(state + expert_action(prior, goal, state))
    diff = (reached - goal).as_vector()
    if prior.periodic_azimuth:  # same angle up to a full turn
        diff[:, 0] = torch.remainder(diff[:, 0] + math.pi, 2 * math.pi) - math.pi
    # 1e-6, not 1e-12: sample() clamps z to latent_limit in float32 before casting, so a float64 goal's z can
    # sit ~1e-8 outside the float64 limit, and the step lands on the limit itself
    assert float(diff.abs().max()) < 1e-6


def test_fit_refuses_an_unwritable_output_folder(tmp_path, capsys):
    from navpose_core.commands.main import main

    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    code = main(["fit", "--generator", "navpose_core.testing.TinyGenerator", "--policy", "dagger",
                 f"--trainer.default_root_dir={blocker / 'runs'}"])
    assert code == 2
    assert "cannot write to the output folder" in capsys.readouterr().err


def test_fit_refuses_a_full_disk(tmp_path, capsys, monkeypatch):
    import shutil
    from collections import namedtuple

    from navpose_core.commands.main import main

    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda _p: usage(10**9, 10**9 - 10**6, 10**6))
    code = main(["fit", "--generator", "navpose_core.testing.TinyGenerator", "--policy", "dagger",
                 f"--trainer.default_root_dir={tmp_path / 'runs'}"])
    assert code == 2
    assert "MiB free" in capsys.readouterr().err


# ---------------------------------------------------------------- the commands: one line, exit 2, nothing written
TINY = "navpose_core.testing.TinyGenerator"
TINY_ARGS = ["--generator", TINY, "--generator.image_size", "16", "--generator.latent_dim", "2"]
QUIET = ["--trainer.enable_progress_bar", "false", "--trainer.enable_model_summary", "false",
         "--trainer.logger", "false"]


def _png(path: Path, height: int, width: int) -> str:
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    image = np.full((height, width, 3), 255, np.uint8)
    image[height // 4: 3 * height // 4, width // 4: 3 * width // 4] = (40, 90, 200)
    cv2.imwrite(str(path), image)
    return str(path)


def _policy_checkpoint(path: Path, policy_cls: type = DAggerPolicy, contract: int | None = None) -> str:
    policy = policy_cls(_gen(), samples_per_round=4, hidden_dim=8)
    checkpoint: dict = {"state_dict": policy.state_dict()}
    policy.on_save_checkpoint(checkpoint)
    if contract is not None:
        checkpoint["navpose"]["contract_version"] = contract
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(checkpoint, path)
    return str(path)


def _a_file(path: Path) -> str:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("a file, not a folder")
    return str(path)


def _nan_yaml(path: Path) -> str:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(f"policy: dagger\ngenerator:\n  class_path: {TINY}\n  init_args: {{image_size: 16, latent_dim: 2}}\n"
                    "model:\n  init_args: {lr: .nan}\n")
    return str(path)


def _dataset_64(root: Path) -> str:
    from navpose_core.data.synth import SynthConfig, synthesize

    return str(synthesize(SynthConfig(category="mug", out=root, instances=3, views=2, size=64, seed=0),
                          progress=False))


# (id, argv built from (inputs folder, outputs folder), regex of the one-line message)
COMMAND_CASES: list[tuple[str, Callable[[Path, Path], list[str]], str]] = [
    ("unknown-policy-option", lambda i, o: ["test", *TINY_ARGS, "--policy", "gd", "--policy.stepz", "3"],
     r"^error: --policy\.stepz is not an option \(GDPolicy\)"),
    ("unknown-trainer-option", lambda i, o: ["test", *TINY_ARGS, "--policy", "gd", "--trainer.bogus", "1"],
     r"^error: unrecognized arguments: --trainer\.bogus 1"),
    ("misspelt-policy", lambda i, o: ["fit", "--policy", "dager"],
     r"unknown policy 'dager' \(did you mean dagger\?\)\. Installed policies: "),
    ("hybrid-syntax", lambda i, o: ["test", *TINY_ARGS, "--policy", "dagger+gdx"],
     r"--policy 'dagger\+gdx' is not a policy: give NAME, NAME\+gd"),
    ("fit-gd", lambda i, o: ["fit", *TINY_ARGS, "--policy", "gd", *QUIET, "--trainer.default_root_dir", str(o)],
     r"policy gd has nothing to train: `navpose fit` trains the learned policies"),
    ("test-untrained-dagger", lambda i, o: ["test", *TINY_ARGS, "--policy", "dagger", *QUIET,
                                            "--trainer.default_root_dir", str(o)],
     r"policy dagger is a learned policy and no weights were given.*--ckpt_path CKPT.*"
     r"--policy\.allow_untrained true"),
    ("dagger-checkpoint-as-bc", lambda i, o: ["test", *TINY_ARGS, "--policy", "bc", "--ckpt_path",
                                              _policy_checkpoint(i / "dagger.ckpt"), *QUIET,
                                              "--trainer.default_root_dir", str(o)],
     r"holds a dagger policy \(navpose_core\.policies\.imitation\.DAggerPolicy\) but --policy asks for bc "
     r"\(navpose_core\.policies\.imitation\.BCPolicy\): pass --policy dagger"),
    ("checkpoint-other-contract", lambda i, o: ["test", *TINY_ARGS, "--policy", "dagger", "--ckpt_path",
                                                _policy_checkpoint(i / "v99.ckpt", contract=99), *QUIET,
                                                "--trainer.default_root_dir", str(o)],
     r"written under navpose plugin contract version 99, this navpose implements version 1"),
    ("report-dir-is-a-file", lambda i, o: ["test", *TINY_ARGS, "--policy", "gd", "--policy.report_dir",
                                           _a_file(i / "afile"), *QUIET, "--trainer.default_root_dir", str(o)],
     r"--policy\.report_dir .*afile is a file, not a folder"),
    ("trainer-negative-epochs", lambda i, o: ["fit", *TINY_ARGS, "--policy", "dagger", "--trainer.max_epochs", "-5",
                                              "--trainer.default_root_dir", str(o / "runs")],
     r"--trainer\.max_epochs is -5: give a number >= 0"),
    ("trainer-option-type", lambda i, o: ["test", *TINY_ARGS, "--policy", "gd", "--trainer.max_epochs", "abc"],
     r"--trainer\.max_epochs expects int or None, got 'abc'"),
    ("nan-lr-in-yaml", lambda i, o: ["fit", "--config", _nan_yaml(i / "nan.yaml"),
                                     "--trainer.default_root_dir", str(o / "runs")],
     r"--policy\.lr is nan: give a finite number"),
    ("data-size-mismatch", lambda i, o: ["test", *TINY_ARGS, "--policy", "gd", "--data.root",
                                         _dataset_64(i / "mug64"), *QUIET, "--trainer.default_root_dir", str(o)],
     r"holds 64x64 images but the generator renders 16x16: add --data\.image_size 16"),
    ("predict-missing-image", lambda i, o: ["predict", str(i / "nope.png"), "--generator", TINY,
                                            "--out", str(o / "p.json")],
     r"image .*nope\.png does not exist"),
    ("predict-untrained-dagger", lambda i, o: ["predict", _png(i / "a.png", 40, 40), "--cropped", *TINY_ARGS,
                                               "--policy", "dagger", "--out", str(o / "p.json")],
     r"policy dagger is a learned policy and no weights were given.*--policy\.allow_untrained true"),
    ("predict-option-type", lambda i, o: ["predict", _png(i / "a.png", 40, 40), "--cropped", *TINY_ARGS,
                                          "--policy.steps", "many", "--out", str(o / "p.json")],
     r"--policy\.steps expects int, got 'many' \(GDPolicy\)"),
    ("predict-unknown-option", lambda i, o: ["predict", _png(i / "a.png", 40, 40), "--cropped", *TINY_ARGS,
                                             "--policy.stepz", "3", "--out", str(o / "p.json")],
     r"--policy\.stepz is not an option \(GDPolicy\); list the options with --policy\.help gd"),
    ("predict-tiny-image", lambda i, o: ["predict", _png(i / "tiny.png", 3, 3), "--generator", TINY,
                                         "--out", str(o / "p.json")],
     r"tiny\.png is 3x3 px: too small to hold an object"),
    ("predict-huge-image", lambda i, o: ["predict", _png(i / "huge.png", 20, 6000), "--generator", TINY,
                                         "--out", str(o / "p.json")],
     r"huge\.png is 6000x20 px: larger than 4096 px a side; downscale it"),
    ("predict-box-past-the-edge", lambda i, o: ["predict", _png(i / "a.png", 40, 60), "--boxes", "10,10,50,30",
                                                "--generator", TINY, "--out", str(o / "p.json")],
     r"box 10,10,50,30 reaches past the edge of .*a\.png \(60x40 px\)"),
    ("predict-out-is-a-directory", lambda i, o: ["predict", _png(i / "a.png", 40, 40), "--cropped",
                                                 "--generator", TINY, "--out", str(i)],
     r"--out .* is a directory; give a file path"),
    ("predict-overlays-is-a-file", lambda i, o: ["predict", _png(i / "a.png", 40, 40), "--cropped", "--generator",
                                                 TINY, "--out", str(o / "p.json"), "--overlays", _a_file(i / "f")],
     r"--overlays .*f is a file, not a folder"),
    ("score-out-is-a-file", lambda i, o: ["score", str(i), "--out", _a_file(i / "report")],
     r"--out .*report is a file, not a folder"),
    ("predict-old-option-flag", lambda i, o: ["predict", _png(i / "a.png", 40, 40), "--generator", TINY,
                                              "--policy-option", "stepz=3", "--out", str(o / "p.json")],
     r"--policy-option KEY=VALUE is now --policy\.KEY VALUE"),
    ("predict-unknown-flag", lambda i, o: ["predict", "a.png", "--generator", TINY, "--bogus", "1"],
     r"navpose predict: unrecognized arguments: --bogus 1 \(see navpose predict --help\)"),
    ("data-unknown-subcommand", lambda i, o: ["data", "bogus"], r"navpose data: argument command: invalid choice"),
    ("score-no-folder", lambda i, o: ["score", str(i / "nope"), "--out", str(o)], r"nope is not a folder"),
    ("validate-untrained-bc", lambda i, o: ["validate", *TINY_ARGS, "--policy", "bc", *QUIET,
                                            "--trainer.default_root_dir", str(o)],
     r"policy bc is a learned policy and no weights were given"),
    ("demo-zero-rounds", lambda i, o: ["demo", "--rounds", "0", "--out", str(o)], r"--rounds must be >= 1, got 0"),
    ("shipped-policy-other-generator", lambda i, o: ["test", "--generator", "voxel", "--generator.checkpoint",
                                                     "laptop", "--policy", "dagger", "--policy.checkpoint", "mug",
                                                     "--data.num_targets", "2", *QUIET,
                                                     "--trainer.default_root_dir", str(o)],
     r"trained with a generator of category='mug' \(navpose_voxel\..*\), but the current generator has "
     r"category='laptop'"),
    ("shipped-policy-unknown-name", lambda i, o: ["test", *TINY_ARGS, "--policy", "dagger", "--policy.checkpoint",
                                                  "teapot", *QUIET, "--trainer.default_root_dir", str(o)],
     r"--policy\.checkpoint 'teapot' is neither a shipped dagger policy \(.*mug.*\) nor an existing file"),
    ("shipped-policy-and-ckpt-path", lambda i, o: ["test", *TINY_ARGS, "--policy", "dagger", "--policy.checkpoint",
                                                   "mug", "--ckpt_path", "x.ckpt", *QUIET,
                                                   "--trainer.default_root_dir", str(o)],
     r"give the policy's weights once: --policy\.checkpoint NAME\|PATH or --ckpt_path CKPT, not both"),
    ("shipped-policy-in-fit", lambda i, o: ["fit", *TINY_ARGS, "--policy", "dagger", "--policy.checkpoint", "mug",
                                            "--trainer.default_root_dir", str(o / "runs")],
     r"--policy\.checkpoint chooses trained weights for test/validate/predict/demo"),
    ("untrained-dagger-lists-shipped", lambda i, o: ["test", *TINY_ARGS, "--policy", "dagger+gd", *QUIET,
                                                     "--trainer.default_root_dir", str(o)],
     r"no weights were given.*--policy\.checkpoint NAME \(a shipped dagger policy: .*mug.*\)"),
    ("predict-shipped-unknown-name", lambda i, o: ["predict", _png(i / "a.png", 40, 40), "--cropped", *TINY_ARGS,
                                                   "--policy", "dagger", "--policy.checkpoint", "teapot",
                                                   "--out", str(o / "p.json")],
     r"--policy\.checkpoint 'teapot' is neither a shipped dagger policy"),
    ("predict-shipped-other-generator", lambda i, o: ["predict", _png(i / "a.png", 40, 40), "--cropped",
                                                      "--generator", "voxel", "--generator.checkpoint", "laptop",
                                                      "--policy", "dagger", "--policy.checkpoint", "mug",
                                                      "--out", str(o / "p.json")],
     r"trained with a generator of category='mug' .* but the current generator has category='laptop'"),
    ("demo-shipped-other-generator", lambda i, o: ["demo", "--generator.checkpoint", "laptop", "--policy.checkpoint",
                                                   "mug", "--targets", "2", "--out", str(o)],
     r"trained with a generator of category='mug' .* but the current generator has category='laptop'"),
    ("demo-out-is-a-file", lambda i, o: ["demo", "--out", _a_file(i / "demo")], r"--out .*demo is a file"),
]


def _files(root: Path) -> set[Path]:
    return {p for p in root.rglob("*")}


@pytest.mark.parametrize(("make_argv", "message"), [c[1:] for c in COMMAND_CASES], ids=[c[0] for c in COMMAND_CASES])
def test_command_mistake_is_one_line_exit_2_and_writes_nothing(tmp_path, capsys, monkeypatch, make_argv, message,
                                                                restore_determinism):
    inputs, outputs = tmp_path / "in", tmp_path / "out"
    inputs.mkdir()
    monkeypatch.chdir(inputs)  # a default output (runs/, predictions.json) would land here and be seen
    argv = make_argv(inputs, outputs)
    before = _files(tmp_path)
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, f"not one line: {err!r}"
    assert re.search(message, err), f"{err!r} does not match {message!r}"
    assert "Traceback" not in err
    assert _files(tmp_path) == before, f"written: {sorted(_files(tmp_path) - before)}"


@pytest.fixture
def restore_determinism():
    """LightningCLI's ``deterministic: warn`` is process-global: give other tests their setting back."""
    enabled, warn_only = torch.are_deterministic_algorithms_enabled(), torch.is_deterministic_algorithms_warn_only_enabled()
    yield
    torch.use_deterministic_algorithms(enabled, warn_only=warn_only)
