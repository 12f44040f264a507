"""Where the shared test fixtures live.

Convention: ``$NAVPOSE_FIXTURES`` if set, else ``<repo>/../shared/fixtures`` (CI places
``shared/`` beside the checkout). Tests read fixtures in place; never copy them into the repo.
"""

from __future__ import annotations

import os
from pathlib import Path

FIXTURES_HINT = ("set NAVPOSE_FIXTURES=/path/to/shared/fixtures (or place shared/fixtures beside the checkout) "
                 "to run them")
"""How to enable the tests that need the shared fixtures (named in every such skip)."""


def fixtures_dir() -> Path:
    env = os.environ.get("NAVPOSE_FIXTURES")
    if env:
        return Path(env)
    repo = Path(__file__).resolve().parents[2]
    return repo.parent / "shared" / "fixtures"


def fixtures_skip(reason: str) -> bool:
    """Whether a skip reason is a missing shared fixture (the test files' reasons all say "fixture")."""
    return "fixture" in reason.lower()
