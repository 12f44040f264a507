"""navpose: category-level object pose estimation by analysis-by-synthesis as visual navigation.

Importing this package is cheap (no torch): the public names below load on first use, so
``navpose plugins list`` and ``navpose --help`` work without importing torch or any plugin.
"""

from __future__ import annotations

import importlib
from typing import Any

__version__ = "0.1.0"

_EXPORTS = {
    "CONTRACT_VERSION": "navpose_core.protocols",
    "Generator": "navpose_core.protocols",
    "LatentEncoder": "navpose_core.protocols",
    "NavPolicy": "navpose_core.protocols",
    "Observation": "navpose_core.protocols",
    "PointRenderer": "navpose_core.protocols",
    "Action": "navpose_core.state",
    "NavState": "navpose_core.state",
    "PoseRange": "navpose_core.state",
    "StatePrior": "navpose_core.state",
}

__all__ = [*sorted(_EXPORTS), "__version__"]


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'navpose_core' has no attribute {name!r}")
