"""Conformance kit for plugin authors (``check_generator``, ``check_policy``) and small models for tests."""

from navpose_core.testing.conformance import (
    ConformanceError,
    check_generator,
    check_policy,
    generator_problems,
    policy_problems,
)
from navpose_core.testing.fixtures import fixtures_dir
from navpose_core.testing.tiny_generator import TinyGenerator

__all__ = [
    "ConformanceError",
    "TinyGenerator",
    "check_generator",
    "check_policy",
    "fixtures_dir",
    "generator_problems",
    "policy_problems",
]
