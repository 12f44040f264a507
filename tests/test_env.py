import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from navpose_core.env import EnvConfig, NavEnv, NavSimulator
from navpose_core.errors import InvalidInputError
from navpose_core.expert import expert_action, imitation_loss_per_sample, reward


def test_check_env(tiny):
    env = NavEnv(tiny, EnvConfig(horizon=4))
    check_env(env, skip_render_check=True)


def test_expert_reaches_goal_in_one_step(tiny):
    prior = tiny.prior()
    g = torch.Generator().manual_seed(0)
    for _ in range(5):
        goal = prior.sample(6, tiny.latent_dim, generator=g)
        state = prior.sample(6, tiny.latent_dim, generator=g)
        sim = NavSimulator(tiny, prior)
        sim.reset(goal=goal, initial=state)
        expert = expert_action(prior, goal, state)
        assert torch.allclose((state + expert).as_vector(),
                              goal.as_vector(), atol=1e-6)
        _, rew = sim.step(expert)
        assert torch.allclose(rew, torch.zeros_like(rew))
        assert torch.allclose(sim.state.as_vector(), goal.as_vector(), atol=1e-6)
        assert torch.allclose(sim.rendering, sim.target, atol=1e-5)


def test_reward_is_negative_loss_and_penalises_wrong_actions(tiny):
    prior = tiny.prior()
    g = torch.Generator().manual_seed(1)
    goal = prior.sample(4, 4, generator=g)
    state = prior.sample(4, 4, generator=g)
    expert = expert_action(prior, goal, state)
    zero = expert - expert
    r = reward(zero, expert)
    assert bool((r < 0).all())
    assert torch.allclose(r, -imitation_loss_per_sample(zero, expert))


def test_symmetric_loss_ignores_azimuth():
    from navpose_core.state import NavState
    a = NavState(torch.tensor([[0.5, 0.1, 0.0]]), torch.zeros(1, 3), torch.zeros(1, 2))
    b = NavState(torch.tensor([[-0.7, 0.1, 0.0]]), torch.zeros(1, 3), torch.zeros(1, 2))
    assert float(imitation_loss_per_sample(a, b, symmetric=True)) == pytest.approx(0.0, abs=1e-10)
    assert float(imitation_loss_per_sample(a, b, symmetric=False)) > 0.1


def test_env_rejects_bad_actions(tiny):
    env = NavEnv(tiny, EnvConfig(horizon=2))
    env.reset(seed=0)
    with pytest.raises(InvalidInputError, match="values"):
        env.step(np.zeros(3, dtype=np.float32))
    with pytest.raises(InvalidInputError, match="NaN"):
        env.step(np.full(10, np.nan, dtype=np.float32))
    with pytest.raises(InvalidInputError, match="horizon"):
        NavEnv(tiny, EnvConfig(horizon=0))


def test_transition_clamps_to_limits(tiny):
    env = NavEnv(tiny, EnvConfig(horizon=3))
    env.reset(seed=0)
    obs, _, _, _, _ = env.step(np.ones(10, dtype=np.float32))
    high = np.array(tiny.prior().limits.high(), dtype=np.float32)
    assert np.all(obs["state"][:6] <= high + 1e-6)
