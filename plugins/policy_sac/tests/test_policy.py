"""The SAC policy: configuration errors, actor loading, Lightning training and resume, learning."""

from __future__ import annotations

import lightning as L
import pytest
import torch

from navpose_core.errors import CheckpointError, ConfigError, InvalidInputError
from navpose_core.networks import PolicyNetwork
from navpose_core.protocols import NavPolicy
from navpose_core.testing.tiny_generator import TinyGenerator
from navpose_sac.policy import SACPolicy

SMALL = dict(num_envs=4, horizon=3, batch_size=16, learning_starts=16, hidden_dim=32, buffer_size=500)


def _gen() -> TinyGenerator:
    return TinyGenerator(image_size=16, latent_dim=2)


def _trainer(tmp_path, **kw) -> L.Trainer:
    return L.Trainer(max_epochs=1, logger=False, enable_progress_bar=False, enable_model_summary=False,
                     enable_checkpointing=False, default_root_dir=tmp_path, accelerator="cpu", **kw)


@pytest.mark.parametrize("bad", [dict(horizon=0), dict(buffer_size=0), dict(buffer_size=-5), dict(num_envs=0),
                                 dict(batch_size=0), dict(gamma=0.0), dict(tau=1.5), dict(demo_fraction=1.0),
                                 dict(critic="mlp"), dict(critic_loss="huber"), dict(actor_lr=float("nan"))])
def test_bad_configuration(bad) -> None:
    with pytest.raises(ConfigError):
        SACPolicy(_gen(), **(SMALL | bad))


def test_actor_checkpoint_of_another_latent_size(tmp_path) -> None:
    other = PolicyNetwork(latent_dim=5, image_size=16, hidden_dim=32)
    torch.save(other.state_dict(), tmp_path / "policy.pt")
    with pytest.raises(CheckpointError, match="latent_dim=5"):
        SACPolicy(_gen(), actor_checkpoint=str(tmp_path / "policy.pt"), **SMALL)
    with pytest.raises(CheckpointError, match="does not exist"):
        SACPolicy(_gen(), actor_checkpoint=str(tmp_path / "none.pt"), **SMALL)
    same = PolicyNetwork(latent_dim=2, image_size=16, hidden_dim=32)
    torch.save(same.state_dict(), tmp_path / "ok.pt")
    pol = SACPolicy(_gen(), actor_checkpoint=str(tmp_path / "ok.pt"), **SMALL)
    torch.testing.assert_close(pol.network.linear1.weight, same.linear1.weight)


def test_nan_rewards_are_refused(monkeypatch) -> None:
    pol = SACPolicy(_gen(), **SMALL)
    import navpose_core.env as env

    monkeypatch.setattr(env, "reward", lambda *a, **k: torch.full((4,), float("nan")))
    with pytest.raises(InvalidInputError, match="NaN"):
        pol.collect_step()
    assert len(pol.replay) == 0


def test_lightning_fit_checkpoint_and_resume(tmp_path) -> None:
    torch.manual_seed(0)
    pol = SACPolicy(_gen(), steps_per_epoch=9, demo_fraction=0.25, **SMALL)
    assert isinstance(pol, NavPolicy)
    trainer = _trainer(tmp_path)
    trainer.fit(pol)
    assert pol.env_steps == 9 * 4 and pol.updates > 0 and len(pol.history) == 3
    assert len(pol.replay) >= 36  # own episodes plus relabelled failures
    ckpt = tmp_path / "sac.ckpt"
    trainer.save_checkpoint(ckpt)
    data = torch.load(ckpt, weights_only=True)  # safe to load
    assert data["navpose_sac"]["replay"]["size"] == len(pol.replay)

    resumed = SACPolicy(_gen(), steps_per_epoch=9, demo_fraction=0.25, **SMALL)
    trainer2 = L.Trainer(max_epochs=2, logger=False, enable_progress_bar=False, enable_model_summary=False,
                         enable_checkpointing=False, default_root_dir=tmp_path, accelerator="cpu")
    trainer2.fit(resumed, ckpt_path=ckpt)
    assert resumed.env_steps == 2 * 9 * 4
    assert len(resumed.replay) > len(pol.replay) or len(resumed.replay) == 500
    # same start: loaded weights and log-alpha
    fresh = SACPolicy(_gen(), **SMALL)
    fresh.load_state_dict(data["state_dict"])
    fresh.on_load_checkpoint(data)
    torch.testing.assert_close(fresh.loss_module.log_alpha, pol.loss_module.log_alpha)
    torch.testing.assert_close(fresh.replay.chronological()["action"], pol.replay.chronological()["action"])


def test_act_is_deterministic_eval_mode_and_navigates() -> None:
    pol = SACPolicy(_gen(), steps=2, **SMALL)
    pol.train()
    gen = pol.generator
    goal = gen.prior().sample(3, 2, generator=torch.Generator().manual_seed(0))
    target = gen.render(goal)
    a = pol.predict_states(target)
    b = pol.predict_states(target)
    torch.testing.assert_close(a.as_vector(), b.as_vector())
    assert pol.network.training  # restored
    assert pol.network.bn1.num_batches_tracked == 0  # eval-mode BatchNorm: no statistics updates


@pytest.mark.slow
def test_short_training_improves_the_return() -> None:
    """SAC on the TinyGenerator: the training episodes' return improves over its start."""
    torch.manual_seed(0)
    pol = SACPolicy(_gen(), num_envs=8, horizon=5, batch_size=32, learning_starts=64, hidden_dim=32,
                    actor_lr=1e-3, critic_lr=3e-3, alpha_lr=1e-2, alpha_init=0.1, updates_per_step=4,
                    actor_delay=60, seed=0)
    history = pol.fit_steps(8 * 5 * 16)  # 16 batches of episodes, about 300 updates
    returns = torch.tensor([h["return"] for h in history])
    start, end = returns[:3].mean(), returns[-5:].mean()
    assert end > start + 15.0, f"return did not improve: start {start:.2f}, end {end:.2f}"


def test_plugin_conformance_and_entry_point() -> None:
    from importlib.metadata import entry_points

    from navpose_core.testing.conformance import check_policy, check_policy_class

    eps = {e.name: e for e in entry_points(group="navpose.policies")}
    assert "sac" in eps and eps["sac"].load() is SACPolicy
    problems, _ = check_policy_class(SACPolicy, run=False)
    assert problems == []
    pol = SACPolicy(_gen(), **SMALL)
    check_policy(pol, pol.generator)


def test_image_critic_updates() -> None:
    """The official-layout image critic plugs into the same SAC loss (twin, vmap-safe, no BatchNorm)."""
    torch.manual_seed(0)
    pol = SACPolicy(_gen(), critic="image", **(SMALL | dict(actor_delay=0)))
    before = [p.detach().clone() for p in pol.loss_module.qvalue_network_params.values(True, True)]
    actor_before = pol.network.linear1.weight.detach().clone()
    pol.fit_steps(4 * 3 * 2)  # two episode batches: 24 + relabelled transitions >= learning_starts
    assert pol.updates > 0
    after = list(pol.loss_module.qvalue_network_params.values(True, True))
    assert any(not torch.equal(a, b) for a, b in zip(before, after))
    assert not torch.equal(actor_before, pol.network.linear1.weight)
    assert before[0].shape[0] == 2  # twin critics, stacked


def test_navigation_reuses_the_target_features_without_changing_the_trajectory() -> None:
    gen = _gen()
    policy = SACPolicy(gen, steps=3, **SMALL).eval()
    goal = gen.prior().sample(2, gen.latent_dim, generator=torch.Generator().manual_seed(3))
    target = gen.render(goal)
    encoded = []
    encode_target = policy.network.encode_target
    policy.network.encode_target = lambda t: encoded.append(t) or encode_target(t)
    with torch.no_grad():
        cached = policy.navigate(target)
        policy.begin_episode = lambda t: None  # cache off: the network encodes the target at every step
        uncached = policy.navigate(target)
    assert len(encoded) == 1 + 3  # once with the cache, then at each of the 3 steps
    for a, b in zip(cached.states, uncached.states):
        assert torch.equal(a.as_vector(), b.as_vector())
