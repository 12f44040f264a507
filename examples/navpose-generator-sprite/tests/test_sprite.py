"""The sprite generator against navpose's public contract (protocol + conformance kit only)."""

from __future__ import annotations

from importlib import metadata

import pytest
import torch

from navpose_core import Generator, NavState, StatePrior
from navpose_core.errors import InvalidInputError
from navpose_core.testing import check_generator
from navpose_sprite import SpriteGenerator


@pytest.fixture(autouse=True)
def _one_thread() -> None:
    torch.set_num_threads(1)


def _goal(gen: SpriteGenerator, n: int = 4, seed: int = 0) -> NavState:
    return gen.prior().sample(n, gen.latent_dim, generator=torch.Generator().manual_seed(seed))


@pytest.mark.parametrize("kwargs", [{}, {"image_size": 16, "latent_dim": 1}, {"image_size": 24, "latent_dim": 6}],
                         ids=["default", "16px-z1", "24px-z6"])
def test_conforms_to_the_generator_contract(kwargs):
    gen = SpriteGenerator(**kwargs)
    check_generator(gen, batch_size=3)
    assert isinstance(gen, Generator) and isinstance(gen.prior(), StatePrior)


def test_registered_under_the_entry_point_sprite():
    eps = metadata.entry_points(group="navpose.generators")
    assert {ep.name: ep.value for ep in eps}.get("sprite") == "navpose_sprite.generator:SpriteGenerator"


def test_the_card_is_visible_at_the_initial_state_and_background_is_white():
    gen = SpriteGenerator()
    image = gen.render(gen.prior().initial_state(1, gen.latent_dim))
    covered = (image < 0.95).any(dim=1)
    assert 0.2 < float(covered.float().mean()) < 0.8
    assert torch.all(image[..., 0, 0] == 1.0) and torch.all(image[..., -1, -1] == 1.0)  # corners: background


def test_sign_of_azimuth_and_elevation_is_observable():
    gen = SpriteGenerator()
    base = gen.prior().initial_state(1, gen.latent_dim)
    for col in (0, 1):
        rot_pos, rot_neg = base.rotation.clone(), base.rotation.clone()
        rot_pos[0, col] += 0.4
        rot_neg[0, col] -= 0.4
        pos = gen.render(NavState(rot_pos, base.translation, base.latent))
        neg = gen.render(NavState(rot_neg, base.translation, base.latent))
        assert float((pos - neg).abs().mean()) > 0.02, f"rotation component {col}: +/- look the same"


@pytest.mark.parametrize("component", range(3))
def test_every_latent_component_changes_the_image(component):
    gen = SpriteGenerator(latent_dim=3)
    base = gen.prior().initial_state(1, 3)
    latent = base.latent.clone()
    latent[0, component] = 1.5
    changed = gen.render(NavState(base.rotation, base.translation, latent))
    assert float((changed - gen.render(base)).abs().mean()) > 1e-3


def test_batch_agnostic_and_dtype_follows_the_generator():
    gen = SpriteGenerator(image_size=16)
    goal = _goal(gen, 5)
    batch = gen.render(goal)
    single = torch.cat([gen.render(goal.index(i)) for i in range(5)])
    torch.testing.assert_close(batch, single)
    assert gen.render(goal.to(dtype=torch.float64)).dtype == torch.float32


def test_gradient_descent_through_the_renderer_recovers_a_shift():
    gen = SpriteGenerator(image_size=24)
    goal = _goal(gen, 2, seed=3)
    target = gen.render(goal).detach()
    start = goal.translation.clone()
    start[:, :2] += 0.08
    translation = start.clone().requires_grad_(True)
    optim = torch.optim.Adam([translation], lr=0.01)
    for _ in range(40):
        optim.zero_grad()
        loss = (gen.render(NavState(goal.rotation, translation, goal.latent)) - target).abs().mean()
        loss.backward()
        optim.step()
    before = (start - goal.translation)[:, :2].norm(dim=1)
    after = (translation.detach() - goal.translation)[:, :2].norm(dim=1)
    assert torch.all(after < 0.5 * before), (before, after)


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"image_size": 4}, "image_size must be an int >= 8, got 4"),
    ({"latent_dim": 0}, "latent_dim must be an int >= 1, got 0"),
    ({"distance": 0.5}, "distance > 1"),
], ids=["tiny-image", "no-latent", "camera-inside-card"])
def test_bad_options_are_clear_errors(kwargs, message):
    with pytest.raises(InvalidInputError, match=message):
        SpriteGenerator(**kwargs)


def test_wrong_latent_length_is_refused():
    gen = SpriteGenerator(latent_dim=3)
    with pytest.raises(InvalidInputError, match="expects z of length 3, got 2"):
        gen.render(gen.prior().initial_state(1, 2))
