import math

import pytest
import torch

from navpose_core.errors import InvalidInputError
from navpose_core.expert import expert_action
from navpose_core.state import NavState, PoseRange, StatePrior, wrap_angle


def test_vector_round_trip():
    v = torch.randn(5, 6 + 3)
    s = NavState.from_vector(v)
    assert torch.equal(s.as_vector(), v)
    assert s.batch_size == 5 and s.latent_dim == 3


@pytest.mark.parametrize("shape", [(2, 2), (2, 4), (3,)])
def test_bad_rotation_shape(shape):
    with pytest.raises(InvalidInputError, match="rotation must have shape"):
        NavState(torch.zeros(shape), torch.zeros(2, 3), torch.zeros(2, 1))


def test_batch_mismatch():
    with pytest.raises(InvalidInputError, match="batch size"):
        NavState(torch.zeros(2, 3), torch.zeros(3, 3), torch.zeros(2, 1))


def test_nan_state_named():
    s = NavState(torch.tensor([[0.0, float("nan"), 0.0]]), torch.zeros(1, 3), torch.zeros(1, 2))
    with pytest.raises(InvalidInputError, match="elevation"):
        s.check_finite()


def test_impossible_range():
    with pytest.raises(InvalidInputError, match="min 1.0 > max 0.5"):
        PoseRange((1.0, 0.5), (0, 1), (0, 1), (0, 1), (0, 1), (0, 1))


def test_clamp_and_sample_inside_limits():
    prior = StatePrior()
    g = torch.Generator().manual_seed(0)
    s = prior.sample(256, 4, generator=g)
    low, high = torch.tensor(prior.targets.low()), torch.tensor(prior.targets.high())
    assert bool((s.pose >= low - 1e-6).all() and (s.pose <= high + 1e-6).all())
    big = NavState(torch.full((1, 3), 10.0), torch.full((1, 3), 10.0), torch.full((1, 4), 10.0))
    c = prior.clamp(big)
    assert torch.allclose(c.pose[0], torch.tensor(prior.limits.high()))
    assert float(c.latent.max()) == prior.latent_limit


def test_periodic_residual_takes_short_way():
    prior = StatePrior().with_full_azimuth()
    a = NavState(torch.tensor([[math.radians(170), 0.5, 0.0]]), torch.tensor([[0.0, 0.0, 1.0]]), torch.zeros(1, 1))
    b = NavState(torch.tensor([[math.radians(-170), 0.5, 0.0]]), torch.tensor([[0.0, 0.0, 1.0]]), torch.zeros(1, 1))
    r = expert_action(prior, b, a)
    assert math.isclose(math.degrees(float(r.rotation[0, 0])), 20.0, abs_tol=1e-4)
    reached = prior.clamp(a + r)
    assert torch.allclose(wrap_angle(reached.rotation - b.rotation), torch.zeros(1, 3), atol=1e-5)


def test_same_seed_same_samples():
    prior = StatePrior()
    a = prior.sample(8, 2, generator=torch.Generator().manual_seed(3))
    b = prior.sample(8, 2, generator=torch.Generator().manual_seed(3))
    assert torch.equal(a.as_vector(), b.as_vector())
