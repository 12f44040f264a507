"""Conformance kit for plugin authors and small models for tests."""

from navpose_core.testing.tiny_generator import TinyGenerator

__all__ = ["TinyGenerator"]
