"""The benchmark scripts (benchmarks/*.py) name the commit they ran on through one lookup, ``benchmarks/_provenance``.

Read from the source with ``ast`` (no benchmark is run): no script asks git for its commit itself, and every script
that records a commit takes it from ``_provenance.git_commit`` or ``experiments.common.git_commit`` (the same
function). The lookup itself is checked against this checkout's HEAD.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BENCHMARKS = sorted(p for p in (ROOT / "benchmarks").glob("*.py") if p.name != "_provenance.py")
GIT_COMMIT_QUERIES = ("rev-parse", "describe")


def _string_constants(tree: ast.AST) -> set[str]:
    return {n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, str)}


def _uses_shared_lookup(tree: ast.AST) -> bool:
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module in ("_provenance", "experiments.common"):
            if any(a.name == "git_commit" for a in node.names):
                return True
        if isinstance(node, ast.Attribute) and node.attr == "git_commit" and isinstance(node.value, ast.Name) \
                and node.value.id == "common":
            return True
    return False


def test_there_are_benchmarks_to_check():
    assert len(BENCHMARKS) >= 10 and any(p.name == "latent_prior.py" for p in BENCHMARKS)


@pytest.mark.parametrize("path", BENCHMARKS, ids=lambda p: p.name)
def test_no_benchmark_has_its_own_commit_lookup(path: Path):
    tree = ast.parse(path.read_text())
    own = sorted(q for q in GIT_COMMIT_QUERIES if q in _string_constants(tree))
    assert not own, f"{path.name} asks git for its commit itself ({own}): use `from _provenance import git_commit`"
    defined = {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)}
    assert "git_commit" not in defined, f"{path.name} defines its own git_commit: use _provenance's"
    if '"commit"' in path.read_text():
        assert _uses_shared_lookup(tree), f"{path.name} records a commit without _provenance.git_commit"


def test_the_shared_lookup_names_this_checkouts_head():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import _provenance
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True,
                              cwd=ROOT).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("needs `git` on PATH and a git checkout (.git) of navpose: absent here")
    commit = _provenance.git_commit()
    assert commit.removesuffix("+dirty") == head and len(head) == 40, (commit, head)
