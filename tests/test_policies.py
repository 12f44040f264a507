import math

import lightning as L
import pytest
import torch

from navpose_core.errors import CheckpointError, ConfigError
from navpose_core.policies.base import NavPolicyModule
from navpose_core.policies.gd import GDConfig, GDPolicy, gradient_descent, vote
from navpose_core.policies.imitation import BCPolicy, DAggerPolicy
from navpose_core.expert import expert_action
from navpose_core.state import NavState
from navpose_core.testing import TinyGenerator, check_policy


def _near_start(goal: NavState, deg: float = 8.0) -> NavState:
    d = math.radians(deg)
    return NavState(goal.rotation + torch.tensor([d, -d / 2, d / 2]), goal.translation + 0.03,
                    goal.latent * 0.8)


def test_gd_converges_from_near_start(tiny):
    prior = tiny.prior()
    goal = prior.sample(6, 4, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        target = tiny.render(goal)
    init = prior.clamp(_near_start(goal))
    from navpose_core.geometry import state_rotation_error
    before = torch.rad2deg(state_rotation_error(init.rotation, goal.rotation))
    res = gradient_descent(tiny, target, init, GDConfig(steps=60, loss="ssim_l1", lr_latent=0.05, latent_reg=0.0), prior)
    final, loss = res.state, res.loss
    after = torch.rad2deg(state_rotation_error(final.rotation, goal.rotation))
    assert float(after.mean()) < 0.5 * float(before.mean())
    assert final.is_finite() and loss.shape == (6,)


def test_gd_never_writes_nan(tiny):
    prior = tiny.prior()
    goal = prior.sample(2, 4, generator=torch.Generator().manual_seed(0))
    target = tiny.render(goal).detach()
    cfg = GDConfig(steps=3, lr_azimuth=float("nan"), loss="l1")
    final = gradient_descent(tiny, target, prior.initial_state(2, 4), cfg, prior).state
    assert final.is_finite()


def test_gd_config_rejects_bad_steps():
    with pytest.raises(ConfigError, match="steps"):
        GDConfig(steps=0)


def test_vote_picks_the_largest_low_loss_cluster():
    rot = torch.tensor([[0.0, 0.5, 0.0], [2.0, 0.5, 0.0], [2.02, 0.5, 0.0], [2.04, 0.5, 0.0]])
    states = NavState(rot, torch.zeros(4, 3), torch.zeros(4, 1))
    losses = torch.tensor([0.1, 0.2, 0.3, 0.4])  # the single best start is an outlier
    picked = vote(states, losses, starts=4, symmetric=False, topk=4)
    assert float(picked.rotation[0, 0]) == pytest.approx(2.0)


def test_multistart_gd_and_conformance(tiny):
    policy = GDPolicy(tiny, steps=2, starts=4, loss="l1")
    check_policy(policy, tiny)
    target = tiny.render(tiny.prior().sample(2, 4, generator=torch.Generator().manual_seed(0)))
    traj = policy.navigate(target)
    assert traj.final.batch_size == 2


def _fit(policy, epochs: int, tmp_path, ckpt=None) -> L.Trainer:
    trainer = L.Trainer(max_epochs=epochs, reload_dataloaders_every_n_epochs=1, logger=False,
                        enable_progress_bar=False, enable_model_summary=False, default_root_dir=tmp_path,
                        limit_val_batches=0, inference_mode=False)
    trainer.fit(policy, ckpt_path=ckpt)
    return trainer


def test_dagger_aggregate_grows_and_is_used(tiny, tmp_path):
    policy = DAggerPolicy(tiny, steps=3, samples_per_round=48, batch_size=16, hidden_dim=32)
    seen: list[int] = []

    class Count(L.Callback):
        def on_train_epoch_end(self, trainer, module):
            seen.append(trainer.num_training_batches)

    trainer = L.Trainer(max_epochs=3, reload_dataloaders_every_n_epochs=1, logger=False, enable_progress_bar=False,
                        enable_model_summary=False, default_root_dir=tmp_path, callbacks=[Count()],
                        inference_mode=False)
    trainer.fit(policy)
    assert seen == [3, 6, 9]  # 48, 96, 144 samples in batches of 16: the new round is used in the next epoch
    assert policy.aggregate.round == 3 and len(policy.aggregate) == 48 * 4
    # the on-policy samples start at the mean pose
    init = tiny.prior().initial
    first_visit = policy.aggregate.states[48, :6]
    assert torch.allclose(first_visit, torch.tensor(init), atol=1e-6)


def test_dagger_checkpoint_round_trip(tiny, tmp_path):
    policy = DAggerPolicy(tiny, steps=2, samples_per_round=32, batch_size=16, hidden_dim=32)
    trainer = _fit(policy, 2, tmp_path)
    path = tmp_path / "dagger.ckpt"
    trainer.save_checkpoint(path)
    fresh = DAggerPolicy(tiny, steps=2, samples_per_round=32, batch_size=16, hidden_dim=32)
    ckpt = torch.load(path, weights_only=True)
    fresh.on_load_checkpoint(ckpt)
    assert fresh.aggregate.round == policy.aggregate.round == 2
    assert torch.equal(fresh.aggregate.goals, policy.aggregate.goals) and torch.equal(fresh.aggregate.states, policy.aggregate.states)
    # resuming continues with exactly the same data, and trains on
    resumed = DAggerPolicy(tiny, steps=2, samples_per_round=32, batch_size=16, hidden_dim=32)
    _fit(resumed, 3, tmp_path, ckpt=str(path))
    assert resumed.aggregate.round == 3
    assert torch.equal(resumed.aggregate.goals[: len(policy.aggregate)], policy.aggregate.goals)


def test_checkpoint_from_other_latent_size_is_refused(tiny, tmp_path):
    policy = BCPolicy(tiny, samples_per_round=16, batch_size=16, hidden_dim=16)
    trainer = _fit(policy, 1, tmp_path)
    path = tmp_path / "bc.ckpt"
    trainer.save_checkpoint(path)
    other = BCPolicy(TinyGenerator(image_size=32, latent_dim=6), samples_per_round=16, hidden_dim=16)
    with pytest.raises(CheckpointError, match="latent_dim=4"):
        other.on_load_checkpoint(torch.load(path, weights_only=True))


def test_bc_improves_over_untrained(tiny, tmp_path):
    torch.manual_seed(0)
    policy = BCPolicy(tiny, samples_per_round=256, batch_size=32, hidden_dim=64, lr=2e-3)
    prior = tiny.prior()
    goal = prior.sample(64, 4, generator=torch.Generator().manual_seed(9))
    target = tiny.render(goal)
    from navpose_core.expert import imitation_loss
    from navpose_core.env import initial_state

    def loss() -> float:
        policy.eval()
        with torch.no_grad():
            start = initial_state(tiny, target, prior)
            act = policy.network.act(target, tiny.render(start))
            return float(imitation_loss(act, expert_action(prior, goal, start)))

    before = loss()
    _fit(policy, 4, tmp_path)
    assert loss() < 0.8 * before


def test_expert_label_is_clipped_to_one_action_and_start_fraction(tiny):
    prior = tiny.prior()
    goal = NavState(torch.tensor([[3.0, 0.0, 0.0]]), torch.zeros(1, 3), torch.zeros(1, 4))
    state = NavState(torch.zeros(1, 3), torch.zeros(1, 3), torch.zeros(1, 4))
    clipped = expert_action(prior, goal, state, DAggerPolicy(tiny).label_clip)
    assert math.isclose(float(clipped.rotation[0, 0]), math.pi / 2, rel_tol=1e-6)  # ANGLE_ACTION_SCALE
    unclipped = expert_action(prior, goal, state, DAggerPolicy(tiny, clip_expert=False).label_clip)
    torch.testing.assert_close(unclipped.rotation, expert_action(prior, goal, state).rotation)
    start = torch.tensor(prior.initial)
    _, all_start = BCPolicy(tiny, start_fraction=1.0)._new_samples(32, salt=0, on_policy=False)
    torch.testing.assert_close(all_start[:, :6], start.expand(32, 6))
    assert (all_start[:, 6:] == 0).all()
    _, mixed = BCPolicy(tiny, start_fraction=0.5)._new_samples(400, salt=0, on_policy=False)
    share = float((mixed[:, :6] == start).all(dim=1).float().mean())
    assert 0.4 < share < 0.6
    _, random = BCPolicy(tiny, start_fraction=0.0)._new_samples(32, salt=0, on_policy=False)
    assert not (random[:, :6] == start).all(dim=1).any()
    with pytest.raises(ConfigError):
        BCPolicy(tiny, start_fraction=1.5)


class _ConstantPolicy(NavPolicyModule):
    """Always the same action (a NavState increment): for testing the navigation loop itself."""

    def __init__(self, generator, action: NavState, **kwargs):
        super().__init__(generator, **kwargs)
        self.action = action

    def act(self, observation, generator):
        return NavState.from_vector(self.action.as_vector().expand(observation.target.shape[0], -1))


def test_step_decay_scales_the_kth_action_and_select_best_keeps_the_best_state(tiny):
    prior = tiny.prior()
    start = prior.initial_state(2, 4)
    step = NavState(torch.tensor([[0.08, 0.0, 0.0]]), torch.zeros(1, 3), torch.zeros(1, 4))
    target = tiny.render(start)  # the start is the goal: every step moves away from it
    damped = _ConstantPolicy(tiny, step, steps=3, step_decay=0.5).navigate(target)
    torch.testing.assert_close(damped.final.rotation[:, 0] - start.rotation[:, 0],
                               torch.full((2,), 0.08 * (1 + 0.5 + 0.25)))
    plain = _ConstantPolicy(tiny, step, steps=3).navigate(target)
    torch.testing.assert_close(plain.final.rotation[:, 0] - start.rotation[:, 0], torch.full((2,), 0.24))
    best = _ConstantPolicy(tiny, step, steps=3, select_best=True).navigate(target, keep_frames=1)
    torch.testing.assert_close(best.final.as_vector(), start.as_vector())
    assert len(best.frames) == len(best.states)
    with pytest.raises(ConfigError):
        _ConstantPolicy(tiny, step, step_decay=0.0)


def test_imitation_rejects_bad_options(tiny):
    with pytest.raises(ConfigError):
        DAggerPolicy(tiny, samples_per_round=0)
    with pytest.raises(ConfigError):
        DAggerPolicy(tiny, beta=2.0)
    with pytest.raises(ConfigError):
        DAggerPolicy(tiny, steps=0, refine_steps=0)


def test_augmented_training_runs_and_changes_targets(tiny, tmp_path):
    policy = BCPolicy(tiny, samples_per_round=16, batch_size=16, hidden_dim=16, augment=True, augment_strength=0.6)
    images = tiny.render(tiny.prior().sample(4, 4, generator=torch.Generator().manual_seed(0)))
    out = policy._augment(images)
    assert out.shape == images.shape and not torch.allclose(out, images)
    _fit(policy, 1, tmp_path)


def test_same_seed_same_policy_and_report(tiny, tmp_path):
    import json

    from navpose_core.data.simulator import SimulatorTargets

    results = []
    for run in range(2):
        L.seed_everything(0, verbose=False)
        policy = DAggerPolicy(tiny, steps=2, samples_per_round=32, batch_size=16, hidden_dim=16, seed=3,
                              report_dir=str(tmp_path / f"r{run}"))
        trainer = L.Trainer(max_epochs=2, reload_dataloaders_every_n_epochs=1, logger=False, enable_progress_bar=False,
                            enable_model_summary=False, default_root_dir=tmp_path, inference_mode=False,
                            deterministic=True, enable_checkpointing=False)
        data = SimulatorTargets(num_targets=6, num_val_targets=0, batch_size=6)
        trainer.fit(policy, datamodule=data)
        trainer.test(policy, datamodule=data, verbose=False)
        report = json.loads((tmp_path / f"r{run}" / "report.json").read_text())
        results.append((policy.state_dict(), policy.aggregate.goals.clone(), report))
    (sd_a, goals_a, rep_a), (sd_b, goals_b, rep_b) = results
    assert all(torch.equal(sd_a[k], sd_b[k]) for k in sd_a)
    assert torch.equal(goals_a, goals_b)

    def strip(obj):
        if isinstance(obj, dict):
            return {k: strip(v) for k, v in obj.items() if "second" not in k and "time" not in k and k != "created"}
        if isinstance(obj, list):
            return [strip(v) for v in obj]
        return obj
    assert strip(rep_a) == strip(rep_b)


def test_navigation_encodes_the_target_once_and_acts_the_same(tiny):
    """Within one episode the target's encoder features are computed once (not at every step); the actions, and so
    the trajectory, are exactly those of the uncached network."""
    policy = DAggerPolicy(tiny, steps=4, samples_per_round=16, hidden_dim=16).eval()  # TargetFeatureCache
    calls = {"n": 0}
    encode_rotation = policy.network._encode_rotation

    def counting(x):
        calls["n"] += 1
        return encode_rotation(x)

    policy.network._encode_rotation = counting
    goal = tiny.prior().sample(3, tiny.latent_dim, generator=torch.Generator().manual_seed(1))
    target = tiny.render(goal)
    with torch.no_grad():
        cached = policy.navigate(target)
        assert calls["n"] == 4 + 1  # T renderings + the target once
        policy.begin_episode = lambda target: None  # switch the cache off
        calls["n"] = 0
        uncached = policy.navigate(target)
        assert calls["n"] == 2 * 4
    for a, b in zip(cached.states, uncached.states):
        assert torch.equal(a.as_vector(), b.as_vector())
    assert policy._episode_target is None  # nothing kept after the episode
