"""Shared fixtures of the core's tests."""

from __future__ import annotations

import pytest
import torch

from navpose_core.testing import TinyGenerator


@pytest.fixture(autouse=True)
def _single_thread() -> None:
    torch.set_num_threads(1)


@pytest.fixture
def tiny() -> TinyGenerator:
    return TinyGenerator(image_size=32, latent_dim=4)
