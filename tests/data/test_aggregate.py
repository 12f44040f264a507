"""The imitation aggregate: growth, trimming, render cache, epoch loaders, state dict."""

from __future__ import annotations

import pytest
import torch

from navpose_core.data.aggregate import ImitationAggregate, LoaderConfig
from navpose_core.errors import ConfigError

DIM = 6 + 2


class CountingRender:
    """Renders a state vector into a constant image of its first value, counting the samples it renders."""

    def __init__(self) -> None:
        self.rendered = 0

    def __call__(self, vectors: torch.Tensor) -> torch.Tensor:
        self.rendered += vectors.shape[0]
        return vectors[:, :1, None, None].expand(-1, 3, 2, 2).to(torch.float16).clone()


def _samples(n: int, offset: float) -> tuple[torch.Tensor, torch.Tensor]:
    goals = torch.arange(n * DIM, dtype=torch.float32).view(n, DIM) + offset
    return goals, -goals


def test_cache_renders_each_sample_once_and_follows_trimming() -> None:
    render = CountingRender()
    agg = ImitationAggregate(2, render, LoaderConfig(batch_size=4, passes=2, seed=3), max_size=6)
    agg.append(*_samples(4, 0.0))
    targets, renderings = agg.rendered()
    assert render.rendered == 8 and targets.shape == (4, 3, 2, 2)
    agg.rendered()
    assert render.rendered == 8  # cached
    goals, states = _samples(4, 1000.0)
    agg.append(goals, states, render(goals), render(states))  # images from the rollouts go straight in
    assert len(agg) == 6 and torch.equal(agg.goals[-4:], goals)
    before = render.rendered
    targets, _ = agg.rendered()
    assert render.rendered == before and torch.equal(targets[:, 0, 0, 0], agg.goals[:, 0].half())
    agg.append(*_samples(1, 5000.0))  # no images: the trimmed cache no longer matches and is rebuilt
    targets, renderings = agg.rendered()
    assert torch.equal(targets[:, 0, 0, 0], agg.goals[:, 0].half())
    assert torch.equal(renderings[:, 0, 0, 0], agg.states[:, 0].half())


def test_epoch_loaders_are_seeded_whole_passes() -> None:
    agg = ImitationAggregate(2, CountingRender(), LoaderConfig(batch_size=4, passes=2, seed=3))
    agg.append(*_samples(5, 0.0))
    first = torch.cat([b[0] for b in agg.dataloader(0)])
    assert first.shape == (10, DIM) and len(agg.dataloader(0)) == 3
    assert torch.equal(first, torch.cat([b[0] for b in agg.dataloader(0)]))
    assert not torch.equal(first, torch.cat([b[0] for b in agg.dataloader(1)]))
    assert sorted(first[:5, 0].tolist()) == sorted(agg.goals[:, 0].tolist())  # a pass is a permutation
    plain = ImitationAggregate(2, CountingRender(), cache_renderings=False)
    plain.append(*_samples(3, 0.0))
    assert len(next(iter(plain.dataloader(0)))) == 2  # (goals, states): rendered in training_step


def test_state_dict_round_trip_and_bad_config() -> None:
    agg = ImitationAggregate(2, CountingRender())
    agg.append(*_samples(3, 0.0))
    agg.round = 4
    other = ImitationAggregate(2, CountingRender())
    other.load_state_dict(agg.state_dict())
    assert other.round == 4 and torch.equal(other.goals, agg.goals) and torch.equal(other.states, agg.states)
    with pytest.raises(ConfigError, match="passes_per_round must be > 0"):
        LoaderConfig(passes=0)


def test_each_distinct_state_is_rendered_once() -> None:
    render = CountingRender()
    agg = ImitationAggregate(2, render, LoaderConfig(batch_size=4))
    goals, states = _samples(6, 0.0)
    states[1:] = states[0]  # five episode starts: one state
    agg.append(goals, states)
    targets, renderings = agg.rendered()
    assert render.rendered == 6 + 1
    assert torch.equal(targets, CountingRender()(goals)) and torch.equal(renderings, CountingRender()(states))
