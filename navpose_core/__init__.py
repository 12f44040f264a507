"""navpose: category-level object pose estimation by analysis-by-synthesis as visual navigation.

Importing this package is cheap: heavy modules (Lightning, plugins) load on use.
"""

from navpose_core.protocols import CONTRACT_VERSION, Generator, LatentEncoder, NavPolicy, Observation, PointRenderer
from navpose_core.state import Action, NavState, PoseRange, StatePrior

__version__ = "0.1.0"

__all__ = [
    "CONTRACT_VERSION",
    "Action",
    "Generator",
    "LatentEncoder",
    "NavPolicy",
    "NavState",
    "Observation",
    "PointRenderer",
    "PoseRange",
    "StatePrior",
    "__version__",
]
