"""Fake plugin module of ``navpose-fake-broken``: importing it fails, like a plugin missing a dependency."""

raise ImportError("navpose_fake_broken needs libfakegpu>=9, which is not installed")
