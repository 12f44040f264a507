"""The commit a benchmark ran on: the one lookup every script under ``benchmarks/`` uses.

It is :func:`experiments.common.git_commit` (HEAD of this checkout, ``+dirty`` with uncommitted changes to tracked
files, ``unknown`` outside a git checkout; read once per process), re-exported here so that a benchmark run as
``python benchmarks/NAME.py`` imports it with ``from _provenance import git_commit``. Call it when the run starts
(the code it imported), not when it writes its results: a long run would otherwise name whatever was committed while
it ran.

Convention: the full 40-hex commit, ``+dirty`` appended when the working tree differs from it.
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from experiments.common import git_commit  # noqa: E402

__all__ = ["ROOT", "git_commit"]
