"""Fake plugin module of ``navpose-fake-badsig``: imports fine, but ``render`` has the wrong signature."""

from __future__ import annotations

from torch import Tensor

from navpose_core.state import StatePrior


class BadSignatureGenerator:
    latent_dim = 2
    image_size = 16
    category = "badsig"

    def prior(self) -> StatePrior:
        return StatePrior()

    def render(self, rotation: Tensor, translation: Tensor, z: Tensor) -> Tensor:  # contract: render(state)
        raise NotImplementedError
