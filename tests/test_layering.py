"""The core's layers (docs/architecture.md): every import points down or sideways, no module or package cycle.

Read from the source with ``ast`` (nothing is imported), function-level imports included, imports under
``if TYPE_CHECKING:`` left out (they never run). A module that is in no layer fails the test: put it in one.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import navpose_core

ROOT = Path(navpose_core.__file__).resolve().parent

# lowest first; a module may import its own layer and the layers below it
LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("leaves", ("errors", "state", "geometry", "warp", "validation", "io", "safe_pickle", "losses")),
    ("model", ("protocols", "expert", "networks", "crop_camera", "data.synth_camera", "data.categories", "data.pose_ranges",
               "metrics")),
    ("simulation", ("env", "descent", "data", "report", "testing.fixtures", "testing.tiny_generator")),
    ("policies", ("policies", "nocs", "testing.conformance")),
    ("commands", ("commands", "evaluate", "registry", "testing", "__init__", "__main__")),
)

# Known leftovers that other issue-17 branches remove. Each entry must still exist: when one is gone, delete it
# here, so that it cannot come back unnoticed.
KNOWN_CYCLES: dict[frozenset[str], str] = {
}
KNOWN_UPWARD: dict[tuple[str, str], str] = {
}
KNOWN_PACKAGE_CYCLES: dict[frozenset[str], str] = {
}


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(ROOT.rglob("*.py")):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__" and len(parts) > 1:
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def _type_checking_nodes(tree: ast.AST) -> set[int]:
    skip: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for child in node.body:
                skip.update(id(n) for n in ast.walk(child))
    return skip


def _imports(name: str, path: Path) -> set[str]:
    """Core modules that ``name`` imports (short names, e.g. ``policies.base``)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    skip = _type_checking_nodes(tree)
    package = name.split(".")[:-1] if path.name != "__init__.py" else name.split(".")
    found: set[str] = set()

    def add(full: str) -> None:
        if full == "navpose_core":
            found.add("__init__")
        elif full.startswith("navpose_core."):
            short = full[len("navpose_core."):]
            while short and short not in MODULES:
                short = short.rpartition(".")[0]
            if short:
                found.add(short)

    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            for alias in node.names:
                add(alias.name)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = ["navpose_core", *package[: len(package) - node.level + 1]]
                module = ".".join(base + ([node.module] if node.module else []))
            else:
                module = node.module or ""
            for alias in node.names:
                add(f"{module}.{alias.name}")
    found.discard(name)
    return found


GRAPH = {name: _imports(name, path) for name, path in MODULES.items()}


def layer_of(name: str) -> int:
    best, best_len = -1, -1
    for index, (_, prefixes) in enumerate(LAYERS):
        for prefix in prefixes:
            if (name == prefix or name.startswith(prefix + ".")) and len(prefix) > best_len:
                best, best_len = index, len(prefix)
    return best


def _cycles(graph: dict[str, set[str]]) -> list[frozenset[str]]:
    """Strongly connected components with more than one node (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[frozenset[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.add(w)
                if w == v:
                    break
            if len(component) > 1:
                out.append(frozenset(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def _package(name: str) -> str:
    head = name.split(".")[0]
    return head if (ROOT / head).is_dir() else name


def test_every_module_is_in_a_layer():
    missing = sorted(m for m in MODULES if layer_of(m) < 0)
    assert not missing, f"modules in no layer: {missing}; add each to LAYERS in tests/test_layering.py"


def test_imports_point_down_or_sideways():
    upward = {(a, b) for a, deps in GRAPH.items() for b in deps if layer_of(b) > layer_of(a)}
    new = sorted(upward - set(KNOWN_UPWARD))
    names = [n for n, _ in LAYERS]
    assert not new, "imports from a lower layer up: " + "; ".join(
        f"{a} ({names[layer_of(a)]}) imports {b} ({names[layer_of(b)]})" for a, b in new)
    gone = sorted(set(KNOWN_UPWARD) - upward)
    assert not gone, f"fixed, so remove from KNOWN_UPWARD: {gone}"


def test_leaves_import_only_leaves():
    bad = {m: sorted(d for d in deps if layer_of(d) != 0) for m, deps in GRAPH.items() if layer_of(m) == 0}
    bad = {m: d for m, d in bad.items() if d}
    assert not bad, f"leaf modules import above themselves: {bad}"


def test_no_module_cycle():
    cycles = set(_cycles(GRAPH))
    new = cycles - set(KNOWN_CYCLES)
    assert not new, f"import cycles: {[sorted(c) for c in new]}"
    gone = set(KNOWN_CYCLES) - cycles
    assert not gone, f"fixed, so remove from KNOWN_CYCLES: {[sorted(c) for c in gone]}"


def test_no_package_cycle():
    packages: dict[str, set[str]] = {}
    for a, deps in GRAPH.items():
        for b in deps:
            pa, pb = _package(a), _package(b)
            if pa != pb:
                packages.setdefault(pa, set()).add(pb)
    # a root module is its own node; a cycle of root modules alone is a module cycle (checked above)
    cycles = {c for c in _cycles(packages) if any((ROOT / p).is_dir() for p in c)}
    new = cycles - set(KNOWN_PACKAGE_CYCLES)
    assert not new, f"package cycles: {[sorted(c) for c in new]}"
    gone = set(KNOWN_PACKAGE_CYCLES) - cycles
    assert not gone, f"fixed, so remove from KNOWN_PACKAGE_CYCLES: {[sorted(c) for c in gone]}"


def test_the_core_never_imports_a_plugin():
    for name, path in MODULES.items():
        text = path.read_text(encoding="utf-8")
        for plugin in ("navpose_voxel", "navpose_graf", "navpose_sac", "navpose_sprite"):
            assert f"import {plugin}" not in text and f"from {plugin}" not in text, f"{name} imports {plugin}"


@pytest.mark.parametrize("source, expected", [
    ("from navpose_core.policies.gd import GDConfig", {"policies.gd"}),
    ("from navpose_core import io", {"io"}),
    ("import navpose_core.state", {"state"}),
    ("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from navpose_core.env import NavSimulator", set()),
    ("def f():\n    from navpose_core.report import write_report", {"report"}),
])
def test_the_import_reader(tmp_path, source, expected):
    path = tmp_path / "probe.py"
    path.write_text(source)
    assert _imports("probe", path) == expected


def test_the_checks_can_fail():
    assert _cycles({"a": {"b"}, "b": {"a"}, "c": {"a"}}) == [frozenset({"a", "b"})]
    assert layer_of("errors") < layer_of("env") < layer_of("policies.imitation") < layer_of("commands.main")
    assert layer_of("unknown_module") == -1
