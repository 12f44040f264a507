"""Fake plugin module of the distribution ``navpose-fake-good`` (registry tests).

A conforming generator (TinyGenerator under another category) and a trivial policy that stays put.
"""

from __future__ import annotations

from navpose_core.protocols import Generator, Observation
from navpose_core.state import NavState
from navpose_core.testing import TinyGenerator


class FakeGoodGenerator(TinyGenerator):
    """A conforming generator: the TinyGenerator, 16 px by default so tests stay fast."""

    def __init__(self, image_size: int = 16, latent_dim: int = 2) -> None:
        super().__init__(image_size=image_size, latent_dim=latent_dim, category="fakegood")


class FakeStillPolicy:
    """A conforming (useless) policy: always the zero action."""

    def act(self, observation: Observation, generator: Generator) -> NavState:
        state = observation.state
        return NavState.zeros(state.batch_size, state.latent_dim, device=state.rotation.device)
