"""Where imitation samples come from: the beta schedule, off-policy draws, rollouts through NavSimulator."""

from __future__ import annotations

import pytest
import torch

from navpose_core.errors import ConfigError
from navpose_core.expert import expert_action
from navpose_core.networks import ActionMapping
from navpose_core.policies.rollouts import BetaSchedule, RolloutCollector, off_policy_samples
from navpose_core.state import NavState


def test_beta_schedule() -> None:
    schedule = BetaSchedule(0.5, 0.5)
    assert [schedule(r) for r in range(3)] == [0.5, 0.25, 0.125]
    with pytest.raises(ConfigError, match=r"beta \(1.5\) and beta_decay \(0.5\) must lie in \[0, 1\]"):
        BetaSchedule(1.5, 0.5)


def test_off_policy_samples_start_fraction(tiny) -> None:
    prior = tiny.prior()
    goals, states = off_policy_samples(prior, tiny.latent_dim, 64, torch.Generator().manual_seed(0), 1.0)
    assert goals.shape == states.shape == (64, 6 + tiny.latent_dim)
    torch.testing.assert_close(states[:, :6], torch.tensor(prior.initial).expand(64, 6))
    again, _ = off_policy_samples(prior, tiny.latent_dim, 64, torch.Generator().manual_seed(0), 1.0)
    assert torch.equal(goals, again)


def test_collector_with_beta_one_follows_the_clipped_expert(tiny) -> None:
    prior = tiny.prior()
    clip = ActionMapping(angle_scale=0.1, latent_scale=0.1)
    collector = RolloutCollector(tiny, prior, steps=3, clip_to=clip)

    def never(observation, k):  # the learner must not be followed when beta = 1
        return NavState.from_vector(torch.full_like(observation.state.as_vector(), float("nan")))

    out = collector.collect(7, never, beta=1.0, rng=torch.Generator().manual_seed(1))
    assert out.goals.shape == out.states.shape == (7, 6 + tiny.latent_dim)
    assert out.targets.shape == out.renderings.shape == (7, 3, tiny.image_size, tiny.image_size)
    assert out.renderings.dtype == torch.float16
    episodes = 3  # ceil(7 / 3); sample i is episode i % 3 at step i // 3
    goal, first, second = (NavState.from_vector(v) for v in (out.goals[:episodes], out.states[:episodes],
                                                             out.states[episodes:2 * episodes]))
    expected = prior.clamp(first + expert_action(prior, goal, first, clip))
    torch.testing.assert_close(second.as_vector(), expected.as_vector())
    torch.testing.assert_close(out.renderings[:episodes].float(), tiny.render(first), atol=2e-3, rtol=0)
    torch.testing.assert_close(out.targets[:episodes].float(), tiny.render(goal), atol=2e-3, rtol=0)


def test_collector_with_beta_zero_follows_the_learner(tiny) -> None:
    prior = tiny.prior()
    collector = RolloutCollector(tiny, prior, steps=2)
    seen = []

    def still(observation, k):
        seen.append(k)
        return NavState.from_vector(torch.zeros_like(observation.state.as_vector()))

    out = collector.collect(4, still, beta=0.0, rng=torch.Generator().manual_seed(2))
    assert seen == [0, 1] and torch.equal(out.states[:2], out.states[2:])
    with pytest.raises(ConfigError, match="rollout_steps must be > 0"):
        RolloutCollector(tiny, prior, steps=0)


def _reference_collect(generator, prior, steps, n, learner, beta, rng, clip=None):
    """The collector as it was before the throughput work: episodes through NavSimulator (reward, final render)."""
    from navpose_core.env import NavSimulator

    episodes = max(1, -(-n // steps))
    goal = prior.sample(episodes, generator.latent_dim, generator=rng)
    sim = NavSimulator(generator, prior)
    obs = sim.reset(goal=goal)
    goals, states, renderings = [], [], []
    for k in range(steps):
        goals.append(goal.as_vector())
        states.append(obs.state.as_vector())
        renderings.append(obs.rendering.to(torch.float16))
        action = learner(obs, k)
        expert = expert_action(prior, goal, obs.state, clip)
        use_expert = torch.rand(episodes, 1, generator=rng) < beta
        obs, _ = sim.step(NavState.from_vector(torch.where(use_expert, expert.as_vector(), action.as_vector())))
    targets = obs.target.to(torch.float16).repeat(steps, 1, 1, 1)
    return torch.cat(goals)[:n], torch.cat(states)[:n], targets[:n], torch.cat(renderings)[:n]


def test_collector_gives_exactly_what_the_simulator_episodes_gave(tiny) -> None:
    """The direct transition (no reward, no final render, one start rendering) is a pure speed-up."""
    prior = tiny.prior()
    clip = ActionMapping(angle_scale=0.3, latent_scale=0.3)
    weight = torch.randn(3 * 32 * 32 * 2, 6 + tiny.latent_dim, generator=torch.Generator().manual_seed(5)) * 1e-3
    targets_seen = []

    def learner(observation, k):  # deterministic in the images, so both paths must see the same ones
        targets_seen.append(observation.target)
        x = torch.cat([observation.target.flatten(1), observation.rendering.flatten(1)], dim=1)
        return NavState.from_vector(torch.tanh(x @ weight) * 0.5 ** k)

    new = RolloutCollector(tiny, prior, steps=4, clip_to=clip).collect(
        22, learner, beta=0.5, rng=torch.Generator().manual_seed(7))
    assert all(t is targets_seen[0] for t in targets_seen)  # one target tensor per episode: features cacheable
    old = _reference_collect(tiny, prior, 4, 22, learner, 0.5, torch.Generator().manual_seed(7), clip)
    for got, want in zip((new.goals, new.states, new.targets, new.renderings), old):
        assert torch.equal(got, want)


def test_collector_refuses_a_non_finite_rendering(tiny) -> None:
    prior = tiny.prior()

    def broken(vectors):
        return torch.full((vectors.shape[0], 3, tiny.image_size, tiny.image_size), float("nan"))

    with pytest.raises(Exception, match="NaN"):
        RolloutCollector(tiny, prior, steps=2, render=broken).collect(
            4, lambda o, k: NavState.from_vector(torch.zeros_like(o.state.as_vector())), 0.0,
            torch.Generator().manual_seed(0))


def test_rollouts_towards_rendered_targets_label_the_pose_only(tiny) -> None:
    from navpose_core.data.rendered_targets import RenderedTargets

    prior = tiny.prior()
    poses = prior.sample(5, tiny.latent_dim, generator=torch.Generator().manual_seed(3))
    images = tiny.render(poses).to(torch.float16)
    bank = RenderedTargets(images, poses.pose.float())

    def still(observation, k):
        return NavState.from_vector(torch.zeros_like(observation.state.as_vector()))

    out = RolloutCollector(tiny, prior, steps=3).collect(
        12, still, beta=1.0, rng=torch.Generator().manual_seed(4), rendered=bank, rendered_fraction=0.5)
    episodes = 4
    sources = out.sources[:episodes]
    assert sources.tolist()[2:] == [-1, -1] and bool((sources[:2] >= 0).all())
    assert torch.equal(out.sources, sources.repeat(3))
    torch.testing.assert_close(out.goals[:2, :6], bank.poses[sources[:2]])
    assert torch.equal(out.targets[:2], bank.images[sources[:2]])
    # the expert (beta = 1) moved every pose; z only where the goal's z is known (generator targets)
    later = out.states[2 * episodes:3 * episodes]
    assert not torch.equal(later[:2, :6], out.states[:2, :6])
    assert torch.equal(later[:2, 6:], out.states[:2, 6:]) and not torch.equal(later[2:, 6:], out.states[2:4, 6:])
