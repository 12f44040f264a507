"""Fake plugin module of the distribution ``navpose-fake-good`` (registry tests).

A conforming generator (TinyGenerator under another category), a conforming trivial policy that
stays put (a NavPolicyModule, as the contract asks) and the same policy as a plain class, which
``navpose fit`` cannot run and ``navpose plugins check`` must therefore fail.
"""

from __future__ import annotations

from navpose_core.policies.base import NavPolicyModule
from navpose_core.protocols import Generator, Observation
from navpose_core.state import NavState
from navpose_core.testing import TinyGenerator


class FakeGoodGenerator(TinyGenerator):
    """A conforming generator: the TinyGenerator, 16 px by default so tests stay fast."""

    def __init__(self, image_size: int = 16, latent_dim: int = 2) -> None:
        super().__init__(image_size=image_size, latent_dim=latent_dim, category="fakegood")


class FakeStillPolicy(NavPolicyModule):
    """A conforming (useless) policy: always the zero action."""

    policy_name = "fakepolicy"

    def act(self, observation: Observation, generator: Generator) -> NavState:
        state = observation.state
        return NavState.zeros(state.batch_size, state.latent_dim, device=state.rotation.device)


class FakePlainPolicy:
    """Has ``act`` but is no NavPolicyModule: the commands cannot run it, so it breaks the contract."""

    def act(self, observation: Observation, generator: Generator) -> NavState:
        state = observation.state
        return NavState.zeros(state.batch_size, state.latent_dim, device=state.rotation.device)
