"""Where the shared test fixtures live.

Convention: ``$NAVPOSE_FIXTURES`` if set, else ``<repo>/../shared/fixtures`` (CI places
``shared/`` beside the checkout). Tests read fixtures in place; never copy them into the repo.
"""

from __future__ import annotations

import os
from pathlib import Path


def fixtures_dir() -> Path:
    env = os.environ.get("NAVPOSE_FIXTURES")
    if env:
        return Path(env)
    repo = Path(__file__).resolve().parents[2]
    return repo.parent / "shared" / "fixtures"
