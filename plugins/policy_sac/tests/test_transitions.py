"""Reward, hindsight relabelling and the replay buffer of the SAC plugin."""

from __future__ import annotations

import math

import pytest
import torch

from navpose_core.env import NavSimulator
from navpose_core.errors import ConfigError, InvalidInputError
from navpose_core.expert import expert_action, reward
from navpose_core.networks import ActionMapping
from navpose_core.state import NavState
from navpose_core.testing.tiny_generator import TinyGenerator
from navpose_core.io import signed_to_uint8, uint8_to_signed
from navpose_sac.replay import NavReplayBuffer
from navpose_sac.transitions import (
    EpisodeBatch,
    episode_rewards,
    hindsight_relabel,
    to_transitions,
)

MAPPING = ActionMapping(latent_scale=3.0)


def _episode(b: int = 3, horizon: int = 3, seed: int = 0, expert_first: bool = False) -> tuple[EpisodeBatch, TinyGenerator]:
    gen = TinyGenerator(image_size=16, latent_dim=2)
    prior = gen.prior()
    g = torch.Generator().manual_seed(seed)
    goal = prior.sample(b, gen.latent_dim, generator=g)
    sim = NavSimulator(gen, prior)
    obs = sim.reset(goal=goal)
    states, renders, actions, rewards = [obs.state.as_vector()], [obs.rendering], [], []
    for _ in range(horizon):
        raw = (torch.rand(b, 8, generator=g) * 2 - 1) * 0.3
        if expert_first:
            raw[0] = MAPPING.from_action(expert_action(sim.prior, sim.goal, sim.state), clamp=False)[0]
        obs, r = sim.step(MAPPING.to_action(raw))
        states.append(obs.state.as_vector())
        renders.append(obs.rendering)
        actions.append(raw)
        rewards.append(r)
    ep = EpisodeBatch(sim.target, goal.as_vector(), torch.stack(states), torch.stack(renders), torch.stack(actions),
                      torch.stack(rewards))
    return ep, gen


def test_reward_is_eq3_and_zero_for_the_expert() -> None:
    ep, gen = _episode()
    prior = gen.prior()
    recomputed = episode_rewards(ep, ep.goal, prior, MAPPING)
    torch.testing.assert_close(recomputed, ep.rewards)
    assert (ep.rewards < 0).all()
    # eq. (3) by hand for one transition: -(10 mse(q) + 5 mse(t) + 1 mse(z)) of action vs residual
    st = NavState.from_vector(ep.states[0, :1])
    gl = NavState.from_vector(ep.goal[:1])
    act = MAPPING.to_action(ep.actions[0, :1])
    res = gl - st
    from navpose_core.geometry import euler_to_quaternion

    q = ((euler_to_quaternion(res.rotation) - euler_to_quaternion(act.rotation)) ** 2).mean()
    t = ((res.translation - act.translation) ** 2).mean()
    z = ((res.latent - act.latent) ** 2).mean()
    assert math.isclose(float(ep.rewards[0, 0]), -float(10 * q + 5 * t + z), rel_tol=1e-5)
    expert_ep, _ = _episode(expert_first=True)
    assert abs(float(expert_ep.rewards[0, 0])) < 1e-6  # the expert's action earns the best reward, 0


def test_hindsight_relabelling_targets_and_rewards() -> None:
    ep, gen = _episode(b=4, horizon=3)
    prior = gen.prior()
    relabelled = hindsight_relabel(ep, prior, MAPPING, success_threshold_deg=10.0)
    failed = ep.final_rotation_error_deg(prior.symmetric) > 10.0
    assert relabelled is not None and relabelled.batch_size == int(failed.sum()) > 0
    # the target is the final rendering of the failed trial, the goal its final state
    torch.testing.assert_close(relabelled.target, ep.renderings[-1, failed])
    torch.testing.assert_close(relabelled.goal, ep.states[-1, failed])
    torch.testing.assert_close(relabelled.actions, ep.actions[:, failed])
    # rewards recomputed against the relabelled goal; the relabelled trial succeeds
    expected = torch.stack([
        reward(MAPPING.to_action(ep.actions[t, failed]),
               NavState.from_vector(ep.states[-1, failed]) - NavState.from_vector(ep.states[t, failed]))
        for t in range(3)
    ])
    torch.testing.assert_close(relabelled.rewards, expected)
    assert not torch.allclose(relabelled.rewards, ep.rewards[:, failed])
    assert (relabelled.final_rotation_error_deg(prior.symmetric) < 1e-3).all()
    # with unclamped moves the last relabelled step is exactly the expert's: reward 0
    inside = (ep.states[-1, failed] - ep.states[-2, failed] - torch.cat(
        [MAPPING.to_action(ep.actions[-1, failed]).as_vector()], 1)).abs().amax(1) < 1e-6
    assert torch.all(relabelled.rewards[-1, inside].abs() < 1e-5)
    # the stored transitions of the relabelled trial carry its target, goal and rewards
    td = to_transitions(relabelled)
    n = relabelled.batch_size
    torch.testing.assert_close(td["goal"], relabelled.goal.repeat(3, 1))
    torch.testing.assert_close(uint8_to_signed(td["target"][:n]), relabelled.target, atol=1 / 127.5, rtol=0)
    torch.testing.assert_close(td["next", "reward"].view(3, n), relabelled.rewards)
    # nothing to relabel when every trial succeeded
    assert hindsight_relabel(ep, prior, MAPPING, success_threshold_deg=360.0) is None


def test_transitions_layout() -> None:
    ep, _ = _episode(b=2, horizon=3)
    td = to_transitions(ep)
    assert td.batch_size == torch.Size([6])
    assert td["target"].dtype == torch.uint8 and td["rendering"].shape == (6, 3, 16, 16)
    torch.testing.assert_close(uint8_to_signed(td["next", "rendering"][2 + 1]), ep.renderings[2, 1], atol=1 / 127.5, rtol=0)
    torch.testing.assert_close(td["next", "reward"].view(3, 2), ep.rewards)
    assert td["next", "done"].view(3, 2)[-1].all() and not td["next", "done"].view(3, 2)[:-1].any()
    assert not td["next", "terminated"].any()
    x = torch.rand(2, 3, 4, 4) * 2 - 1
    assert (uint8_to_signed(signed_to_uint8(x)) - x).abs().max() <= 0.5 / 127.5 + 1e-6


def test_replay_buffer_rejects_nan_and_round_trips() -> None:
    with pytest.raises(ConfigError, match="> 0"):
        NavReplayBuffer(0)
    ep, _ = _episode(b=2, horizon=3)
    buf = NavReplayBuffer(10)
    bad = to_transitions(ep)
    bad["next", "reward"][1] = float("nan")
    with pytest.raises(InvalidInputError, match="reward is NaN"):
        buf.add(bad)
    assert len(buf) == 0
    for seed in range(3):  # 18 transitions into 10 slots: wraps
        buf.add(to_transitions(_episode(b=2, horizon=3, seed=seed)[0]))
    assert len(buf) == 10
    chrono = buf.chronological()
    last = to_transitions(_episode(b=2, horizon=3, seed=2)[0])
    torch.testing.assert_close(chrono["action"][-6:], last["action"])
    again = NavReplayBuffer(10)
    state = buf.state_dict()
    part = NavReplayBuffer(1000)
    part.add(to_transitions(_episode(b=2, horizon=3, seed=5)[0]))
    saved = part.state_dict()["data"]["target"]
    assert saved.untyped_storage().nbytes() == saved.numel()  # only the filled part goes into a checkpoint
    again.load_state_dict(state)
    torch.testing.assert_close(again.chronological()["action"], chrono["action"])
    sample = again.sample(4)
    assert sample["target"].dtype == torch.float32 and sample["target"].min() >= -1
    torch.testing.assert_close(sample["next", "target"], sample["target"])
    torch.testing.assert_close(sample["next", "goal"], sample["goal"])
    assert torch.isfinite(sample["next", "reward"]).all()
