"""Fake plugin module of ``navpose-fake-twin``: registers ``twin``, a name ``navpose-fake-good`` registers too."""

from __future__ import annotations

from navpose_core.testing import TinyGenerator


class TwinGenerator(TinyGenerator):
    def __init__(self, image_size: int = 16, latent_dim: int = 2) -> None:
        super().__init__(image_size=image_size, latent_dim=latent_dim, category="twin")
