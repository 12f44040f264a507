"""GD's machinery (``navpose_core.descent``): the loss's z-prior weight, GD from the goal (it returns its best
state), the hybrid's ``refine`` option (down to the real CLI), ``navigate(start=...)`` and an episode loop that
wastes nothing."""

from __future__ import annotations

import json

import pytest
import torch

from navpose_core.descent import GDConfig, build_loss, gradient_descent, multi_starts
from navpose_core.errors import CheckpointError, ConfigError
from navpose_core.losses import L1Loss, LOSSES, default_latent_weight
from navpose_core.policies.base import NavPolicyModule
from navpose_core.policies.gd import GDPolicy
from navpose_core.protocols import Observation
from navpose_core.state import NavState


class ZeroPolicy(NavPolicyModule):
    """A policy that never moves (the refinement alone acts)."""

    policy_name = "zero"

    def __init__(self, generator, **kwargs) -> None:
        super().__init__(generator, **kwargs)
        self.save_hyperparameters(ignore=["generator"])

    def act(self, observation: Observation, generator) -> NavState:
        return NavState.from_vector(torch.zeros_like(observation.state.as_vector()))


# ------------------------------------------------------------------------------------------ the prior weight
def test_every_loss_states_its_latent_weight_and_the_config_uses_it():
    for name, cls in LOSSES.items():
        assert isinstance(cls.latent_weight, float) and cls.latent_weight >= 0, name
    assert default_latent_weight("perceptual") == 1.0  # Chen et al.'s lambda_reg for their VGG loss
    assert default_latent_weight("ssim_l1") < 0.01  # next to SSIM+L1, 1.0 outweighs the image ~100 : 1
    assert GDConfig().latent_weight == default_latent_weight("ssim_l1")
    assert GDConfig(loss="l1").latent_weight == default_latent_weight("l1")
    assert GDConfig(latent_reg=0.25).latent_weight == 0.25
    with pytest.raises(ConfigError, match="latent_reg must be >= 0"):
        GDConfig(latent_reg=-1.0)
    with pytest.raises(ConfigError, match="unknown GD image loss 'vgg'"):
        GDConfig(loss="vgg")


def _from_the_goal(gen, seeds, config):
    """GD from the exact goal of several target batches: (goal, target, result) per seed."""
    prior = gen.prior().with_full_azimuth()
    out = []
    for seed in seeds:
        goal = prior.sample(6, gen.latent_dim, generator=torch.Generator().manual_seed(seed))
        with torch.no_grad():
            target = gen.render(goal)
        out.append((goal, target, gradient_descent(gen, target, goal, config, prior, final_image_loss=True)))
    return out


def _assert_never_worse(gen, config, seeds=(3, 11, 29)):
    loss = build_loss(config)
    worse_last = 0
    for goal, target, res in _from_the_goal(gen, seeds, config):
        with torch.no_grad():
            start = loss(gen.render(goal), target)
            again = loss(gen.render(res.state), target)
        assert float(start.max()) < 1e-4  # it did start at the goal
        assert bool((res.final_image_loss <= res.start_image_loss).all()), (res.start_image_loss, res.final_image_loss)
        assert bool((again <= start + 1e-6).all()), (start, again)  # the returned state, rendered afresh
        assert torch.allclose(res.loss, res.final_image_loss)  # weight 0: the objective is the image loss
        last = gradient_descent(gen, target, goal, config.replace(return_best=False), gen.prior().with_full_azimuth(),
                                final_image_loss=True)
        worse_last += int((last.final_image_loss > start + 1e-6).sum())
    assert worse_last > 0  # the state after the last update is worse: the test can fail without the best state


def test_gd_started_at_the_goal_never_makes_the_image_worse_voxel_mug():
    """10 GD steps from the exact goal of the shipped mug, 18 targets: the returned state's image loss is never above
    the goal's (Adam's first update at a zero-gradient optimum moves every coordinate by up to its learning rate, so
    the state after the last update is worse; GD returns its best state)."""
    voxel = pytest.importorskip("navpose_voxel.generator")
    _assert_never_worse(voxel.VoxelGenerator("mug"), GDConfig(steps=10))


def test_gd_started_at_the_goal_never_makes_the_image_worse_tiny(tiny):
    _assert_never_worse(tiny, GDConfig(steps=10))
    _assert_never_worse(tiny, GDConfig(steps=10, loss="l1", latent_reg=0.0))


def test_patch_gd_returns_the_better_of_start_and_last_on_the_full_image(tiny):
    cfg = GDConfig(steps=8, patch_size=8)
    loss = build_loss(cfg)
    for goal, target, res in _from_the_goal(tiny, (5, 7), cfg):
        with torch.no_grad():
            start = loss(tiny.render(goal), target)
        assert torch.allclose(res.start_image_loss, start, atol=1e-6)  # full image, not the first patch
        assert bool((res.final_image_loss <= res.start_image_loss).all())
    prior = tiny.prior()
    goal = prior.sample(4, tiny.latent_dim, generator=torch.Generator().manual_seed(8))
    target = tiny.render(goal)
    res = gradient_descent(tiny, target, prior.initial_state(4, tiny.latent_dim), GDConfig(steps=30, patch_size=16),
                           prior, final_image_loss=True)
    assert bool((res.final_image_loss < res.start_image_loss).all())  # from afar, the last state wins and moved


def test_chens_latent_weight_still_drags_z_and_the_image_from_the_goal():
    """Chen's weight 1.0 next to SSIM+L1: the objective falls by pulling z to 0 (mean z^2 ~1.3 -> < 0.2 of it), so
    even the best state's image is worse than the goal's (L1 ~0.02): the reason SSIM+L1's own weight is 0."""
    voxel = pytest.importorskip("navpose_voxel.generator")
    gen = voxel.VoxelGenerator("mug")
    ((goal, target, default),) = _from_the_goal(gen, (3,), GDConfig(steps=10))
    ((_, _, chen),) = _from_the_goal(gen, (3,), GDConfig(steps=10, latent_reg=1.0))
    z2_before = float((goal.latent ** 2).mean())
    assert float((chen.state.latent ** 2).mean()) < 0.2 * z2_before  # the defect this guards against
    assert float((default.state.latent ** 2).mean()) > 0.8 * z2_before
    assert bool((chen.loss <= 1e-5 + (goal.latent ** 2).mean(dim=1)).all())  # its objective did not get worse
    assert float(default.final_image_loss.mean()) < float(chen.final_image_loss.mean())
    with torch.no_grad():
        chen_l1 = L1Loss()(gen.render(chen.state), target)
    assert float(chen_l1.mean()) > 0.01, float(chen_l1.mean())


def test_best_state_loss_is_the_returned_states_objective_and_nan_never_wins(tiny):
    prior = tiny.prior()
    goal = prior.sample(3, tiny.latent_dim, generator=torch.Generator().manual_seed(12))
    target = tiny.render(goal)
    start = prior.initial_state(3, tiny.latent_dim)
    cfg = GDConfig(steps=15, latent_reg=0.3)
    res = gradient_descent(tiny, target, start, cfg, prior, final_image_loss=True)
    with torch.no_grad():
        image = build_loss(cfg)(tiny.render(res.state), target)
    assert torch.allclose(res.final_image_loss, image, atol=1e-6)
    assert torch.allclose(res.loss, image + 0.3 * (res.state.latent ** 2).mean(dim=1), atol=1e-6)
    assert res.state.as_vector().isfinite().all() and res.loss.isfinite().all()


# ---------------------------------------------------------------------------------------------- the config
def test_config_round_trips_as_plain_values_and_refuses_unknown_keys():
    cfg = GDConfig(steps=7, loss="l1", latent_reg=0.5, betas=(0.9, 0.99), loss_options={})
    plain = cfg.as_dict()
    assert plain["betas"] == [0.9, 0.99] and GDConfig.from_value(plain) == cfg
    assert GDConfig.from_value(None) == GDConfig() and GDConfig.from_value(cfg) is cfg
    with pytest.raises(ConfigError, match=r"unknown GD option\(s\) \['stepz'\]"):
        GDConfig.from_value({"stepz": 3})


def test_descent_reports_the_image_loss_before_and_after(tiny):
    prior = tiny.prior()
    goal = prior.sample(3, tiny.latent_dim, generator=torch.Generator().manual_seed(0))
    target = tiny.render(goal)
    start = prior.initial_state(3, tiny.latent_dim)
    cfg = GDConfig(steps=20, loss="l1")
    res = gradient_descent(tiny, target, start, cfg, prior, final_image_loss=True)
    loss = build_loss(cfg)
    assert torch.allclose(res.start_image_loss, loss(tiny.render(start), target))
    assert torch.allclose(res.final_image_loss, loss(tiny.render(res.state), target))
    assert bool((res.final_image_loss < res.start_image_loss).all())
    assert gradient_descent(tiny, target, start, cfg, prior).final_image_loss is None  # no extra render by default


def test_multi_starts_spread_azimuth_and_keep_the_first_latent(tiny):
    prior = tiny.prior()
    base = prior.initial_state(2, tiny.latent_dim)
    starts = multi_starts(base, prior, 4, 0.5, seed=0)
    assert starts.batch_size == 8
    lo, hi = prior.limits.azimuth
    assert torch.allclose(starts.rotation[:4, 0], torch.linspace(lo, hi, 4), atol=1e-6)
    assert torch.equal(starts.latent[0], base.latent[0]) and not torch.equal(starts.latent[1], base.latent[0])


# --------------------------------------------------------------------------------------- the refine option
def test_refine_option_carries_every_gd_option_and_refine_steps_sets_its_steps(tiny):
    cfg = GDConfig(steps=5, loss="l1", latent_reg=0.0, lr_latent=0.1)
    policy = ZeroPolicy(tiny, steps=1, refine=cfg)
    assert policy.refine_steps == 5 and policy.refine_config == cfg
    hybrid = ZeroPolicy(tiny, steps=1, refine_steps=3, refine=cfg)
    assert hybrid.refine_steps == 3 and hybrid.refine_config == cfg.replace(steps=3)
    assert hybrid.display_name == "zero+gd3"
    assert ZeroPolicy(tiny, steps=1, refine_steps=2).refine_config == GDConfig(steps=2)  # the old behaviour
    assert ZeroPolicy(tiny, steps=1).refine_config is None
    with pytest.raises(ConfigError, match="disagree"):
        ZeroPolicy(tiny, steps=1, refine_loss="mse", refine=cfg)
    with pytest.raises(CheckpointError, match="perceptual loss weights"):  # built at construction, not mid-run
        ZeroPolicy(tiny, steps=1, refine=GDConfig(loss="perceptual", loss_options={"weights_path": "/nonexistent"}))


def test_refinement_records_the_image_loss_and_the_hparams_load_weights_only(tiny, tmp_path):
    policy = ZeroPolicy(tiny, steps=1, refine=GDConfig(steps=15, loss="l1"))
    assert policy.hparams["refine"] == GDConfig(steps=15, loss="l1").as_dict()  # plain values in checkpoints
    goal = tiny.prior().sample(2, tiny.latent_dim, generator=torch.Generator().manual_seed(1))
    traj = policy.navigate(tiny.render(goal))
    before, after = traj.refine_image_loss
    assert before.shape == after.shape == (2,) and bool((after < before).all())
    path = tmp_path / "hp.pt"
    torch.save({"hyper_parameters": dict(policy.hparams)}, path)
    hp = torch.load(path, weights_only=True)["hyper_parameters"]
    assert ZeroPolicy(tiny, **hp).refine_config == policy.refine_config


def test_hybrid_through_the_real_cli_reaches_a_perceptual_refine_loss(tmp_path, capsys):
    from navpose_core.commands.main import main
    from navpose_core.losses import build_vgg_features

    weights = tmp_path / "vgg19.pt"
    torch.manual_seed(0)
    torch.save({"features." + k: v for k, v in build_vgg_features("vgg19", "conv3_3").state_dict().items()}, weights)
    tiny_args = ["--generator", "navpose_core.testing.TinyGenerator", "--generator.image_size", "16",
                 "--generator.latent_dim", "2"]
    common = ["test", *tiny_args, "--policy", "dagger+gd2", "--policy.refine.loss", "perceptual",
              "--policy.refine.latent_reg", "0.5", "--policy.hidden_dim", "8", "--policy.steps", "1",
              "--policy.allow_untrained", "true",
              "--data.num_targets", "2", "--data.batch_size", "2", "--trainer.logger", "false",
              "--trainer.enable_progress_bar", "false", "--trainer.enable_model_summary", "false"]
    missing = tmp_path / "missing.pt"
    assert main([*common, "--policy.refine.loss_options", f"{{weights_path: {missing}}}",
                 "--trainer.default_root_dir", str(tmp_path / "bad")]) == 2
    assert "perceptual loss weights" in capsys.readouterr().err  # the nested option reached the loss
    out = tmp_path / "good"
    assert main([*common, "--policy.refine.loss_options", f"{{weights_path: {weights}}}",
                 "--trainer.default_root_dir", str(out)]) == 0
    report = json.loads((out / "report.json").read_text())
    assert list(report["results"]) == ["dagger+gd2"]  # +gd2 set the steps of the perceptual refinement


# ----------------------------------------------------------------------------------------- the episode loop
def test_navigate_starts_where_asked(tiny):
    policy = ZeroPolicy(tiny, steps=2)
    target = tiny.render(tiny.prior().sample(2, tiny.latent_dim, generator=torch.Generator().manual_seed(2)))
    start = tiny.prior().sample(2, tiny.latent_dim, generator=torch.Generator().manual_seed(5))
    traj = policy.navigate(target, start=start)
    assert torch.equal(traj.states[0].as_vector(), start.as_vector())
    assert torch.equal(GDPolicy(tiny, steps=1).navigate(target, start=start).states[0].as_vector(), start.as_vector())
    first = GDPolicy(tiny, steps=1, starts=3).navigate(target, start=start).states[0]  # multi-start spreads azimuth
    assert torch.equal(first.rotation[:, 1:], start.rotation[:, 1:]) and torch.equal(first.translation, start.translation)


def test_the_episode_loop_computes_no_reward_and_checks_the_target_once(tiny, monkeypatch):
    import navpose_core.env as env
    import navpose_core.policies.base as base

    def no_reward(*args, **kwargs):
        raise AssertionError("navigation computed the eq. (3) reward")

    calls = []
    real_check = base.check_image_batch

    def counting_check(*args, **kwargs):
        calls.append(args[2] if len(args) > 2 else kwargs.get("what"))
        return real_check(*args, **kwargs)

    monkeypatch.setattr(env, "reward", no_reward)
    monkeypatch.setattr(env, "check_image_batch", counting_check)
    monkeypatch.setattr(base, "check_image_batch", counting_check)
    policy = ZeroPolicy(tiny, steps=3, refine_steps=2)
    goal = tiny.prior().sample(2, tiny.latent_dim, generator=torch.Generator().manual_seed(4))
    policy.navigate(tiny.render(goal), goal=goal)
    assert calls == ["target"]


def test_the_generator_follows_the_module_once_not_on_every_access(tiny):
    policy = ZeroPolicy(tiny, steps=1, refine=GDConfig(steps=1, loss="l1"))
    policy.to(torch.float64)
    assert all(p.dtype == torch.float64 for p in list(tiny.parameters()) + list(tiny.buffers()) if p.is_floating_point())
    policy.to(torch.float32)
    moved = []
    original = tiny.to
    tiny.to = lambda *a, **k: moved.append(a) or original(*a, **k)  # type: ignore[method-assign]
    for _ in range(3):
        assert policy.generator is tiny
    assert moved == []


# ------------------------------------------------------------------------------ schedules and the moment start
def test_translation_warmup_holds_rotation_and_z_and_decay_scales_translation(tiny):
    from navpose_core.descent import translation_lr_factor

    prior = tiny.prior()
    goal = prior.sample(2, tiny.latent_dim, generator=torch.Generator().manual_seed(21))
    target = tiny.render(goal)
    start = prior.initial_state(2, tiny.latent_dim)
    warm = gradient_descent(tiny, target, start, GDConfig(steps=4, translation_warmup=4, return_best=False), prior)
    assert torch.equal(warm.state.rotation, prior.clamp(start).rotation) and torch.equal(warm.state.latent, start.latent)
    assert not torch.equal(warm.state.translation, start.translation)
    cos = GDConfig(steps=50, translation_decay="cosine", decay_steps=20)
    assert translation_lr_factor(cos, 29) == 1.0 and translation_lr_factor(cos, 30) == 1.0
    assert translation_lr_factor(cos, 40) == pytest.approx(0.5) and translation_lr_factor(cos, 49) < 0.01
    step = cos.replace(translation_decay="step")
    assert [translation_lr_factor(step, i) for i in (29, 30, 39, 40, 49)] == [1.0, 0.3, 0.3, 0.1, 0.1]
    assert translation_lr_factor(GDConfig(), 49) == 1.0
    frozen = gradient_descent(tiny, target, start, GDConfig(steps=3, translation_decay="step", decay_steps=2,
                                                            lr_azimuth=0.0, lr_elevation=0.0, lr_inplane=0.0,
                                                            optimise_latent=False, return_best=False), prior)
    free = gradient_descent(tiny, target, start, GDConfig(steps=3, lr_azimuth=0.0, lr_elevation=0.0, lr_inplane=0.0,
                                                          optimise_latent=False, return_best=False), prior)
    assert float((frozen.state.translation - start.translation).abs().sum()) < float(
        (free.state.translation - start.translation).abs().sum())
    with pytest.raises(ConfigError, match="translation_decay"):
        GDConfig(translation_decay="linear")


def test_silhouette_moments_recover_translation_and_scale(tiny):
    from navpose_core.descent import silhouette_translation

    prior = tiny.prior()
    base = prior.initial_state(16, tiny.latent_dim)
    g = torch.Generator().manual_seed(4)
    t = torch.cat([(torch.rand(16, 2, generator=g) - 0.5) * 0.3, 0.95 + 0.2 * torch.rand(16, 1, generator=g)], 1)
    truth = NavState(base.rotation, t, base.latent)  # same rotation and z as the reference: moments are exact-ish
    target = tiny.render(truth)
    est = silhouette_translation(tiny, target, base, prior)
    err = (est.translation - t).abs()
    assert float(err[:, :2].max()) < 0.02 and float(err[:, 2].max()) < 0.04, err
    assert float((base.translation - t).abs().mean()) > 3 * float(err.mean())
    blank = torch.ones_like(target[:2])  # no foreground: the base translation stays
    assert torch.equal(silhouette_translation(tiny, blank, base.index(slice(0, 2)), prior).translation,
                       base.translation[:2])
