"""Plugin registry over entry points (groups ``navpose.generators`` and ``navpose.policies``).

Listing and name resolution read package metadata only: no plugin (and no torch) is imported,
so a broken third-party plugin can never break ``navpose --help``, ``navpose fit`` with another
plugin, or ``navpose plugins list``. Only :func:`load_plugin` and :func:`check_plugin` import.

Convention: an entry point's name is the user's alias (``voxel``); its value is
``module:Class``; the jsonargparse ``class_path`` is ``module.Class``. A name with a dot is taken
as a class path as it is.
"""

from __future__ import annotations

import importlib
import re
import traceback
from dataclasses import dataclass, field
from importlib import metadata

from navpose_core.errors import PluginError

GROUPS: dict[str, str] = {"generator": "navpose.generators", "policy": "navpose.policies"}


@dataclass(frozen=True)
class PluginInfo:
    """One entry point, as read from metadata."""

    name: str
    kind: str  # "generator" | "policy"
    distribution: str
    version: str
    target: str  # "module:attr"

    @property
    def class_path(self) -> str:
        module, _, attr = self.target.partition(":")
        return f"{module}.{attr}" if attr else module


@dataclass
class Registry:
    """Everything installed, with name conflicts (same name from two distributions)."""

    plugins: list[PluginInfo] = field(default_factory=list)

    def of_kind(self, kind: str) -> list[PluginInfo]:
        return [p for p in self.plugins if p.kind == kind]

    def names(self, kind: str) -> list[str]:
        return sorted({p.name for p in self.of_kind(kind)})

    def conflicts(self) -> dict[tuple[str, str], list[PluginInfo]]:
        seen: dict[tuple[str, str], list[PluginInfo]] = {}
        for p in self.plugins:
            seen.setdefault((p.kind, p.name), []).append(p)
        return {k: v for k, v in seen.items() if len({i.distribution for i in v}) > 1}


def _normalise(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def discover() -> Registry:
    """Read every distribution's entry points for navpose's groups (metadata only)."""
    reg = Registry()
    seen_dists: set[str] = set()
    for dist in metadata.distributions():
        try:
            dist_name = dist.metadata["Name"] or "?"
        except Exception:  # a distribution with broken metadata must not break discovery
            continue
        key = _normalise(dist_name)
        if key in seen_dists:  # the same distribution twice on sys.path (editable installs): first wins
            continue
        seen_dists.add(key)
        try:
            eps = list(dist.entry_points)
        except Exception:
            continue
        for ep in eps:
            for kind, group in GROUPS.items():
                if ep.group == group:
                    reg.plugins.append(PluginInfo(ep.name, kind, dist_name, dist.version or "?", ep.value))
    reg.plugins.sort(key=lambda p: (p.kind, p.name, p.distribution))
    return reg


def resolve(kind: str, name: str, registry: Registry | None = None) -> str:
    """The class path of a plugin alias (or a dotted class path unchanged); never imports."""
    if kind not in GROUPS:
        raise PluginError(f"unknown plugin kind {kind!r}; expected one of {sorted(GROUPS)}")
    if "." in name:
        return name
    registry = registry or discover()
    matches = [p for p in registry.of_kind(kind) if p.name == name]
    if not matches:
        installed = ", ".join(registry.names(kind)) or "(none)"
        raise PluginError(
            f"unknown {kind} {name!r}. Installed {kind}s: {installed}. "
            f"Install a plugin that provides it (pip install navpose-{kind}-{name}) or give a class path "
            f"such as my_package.module.MyClass"
        )
    if len({m.distribution for m in matches}) > 1:
        options = " or ".join(m.class_path for m in matches)
        dists = ", ".join(f"{m.distribution} {m.version}" for m in matches)
        raise PluginError(
            f"{kind} name {name!r} is registered by several distributions ({dists}); use the full class path: {options}"
        )
    return matches[0].class_path


def load_plugin(kind: str, name: str, registry: Registry | None = None) -> type:
    """Import and return a plugin's class; import errors become a PluginError naming the plugin."""
    path = resolve(kind, name, registry)
    module_name, _, attr = path.rpartition(".")
    try:
        module = importlib.import_module(module_name)
        obj = getattr(module, attr)
    except Exception as exc:  # any failure inside third-party code
        raise PluginError(
            f"{kind} plugin {name!r} ({path}) failed to import: {type(exc).__name__}: {exc}. "
            "Reinstall or fix the plugin; `navpose plugins check` shows details"
        ) from exc
    if not isinstance(obj, type):
        raise PluginError(f"{kind} plugin {name!r} points to {path}, which is not a class")
    return obj


@dataclass
class CheckResult:
    """The outcome of ``navpose plugins check`` for one plugin."""

    plugin: PluginInfo
    ok: bool
    problems: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)


def check_plugin(info: PluginInfo, registry: Registry | None = None, run_conformance: bool = True) -> CheckResult:
    """Import a plugin and run the conformance kit on it; every failure is reported, none raised."""
    registry = registry or discover()
    result = CheckResult(info, ok=True)
    dup = registry.conflicts().get((info.kind, info.name))
    if dup:
        result.ok = False
        others = ", ".join(f"{d.distribution} ({d.target})" for d in dup if d is not info)
        result.problems.append(f"duplicate name {info.name!r}: also registered by {others}")
    module_name, _, attr = info.target.partition(":")
    try:
        obj = getattr(importlib.import_module(module_name), attr)
    except Exception as exc:
        result.ok = False
        result.problems.append(f"import failed: {type(exc).__name__}: {exc}")
        result.notes.append(traceback.format_exc(limit=3))
        return result
    if not isinstance(obj, type):
        result.ok = False
        result.problems.append(f"{info.target} is not a class")
        return result
    from navpose_core.testing.conformance import check_generator_class, check_policy_class

    checker = check_generator_class if info.kind == "generator" else check_policy_class
    problems, notes = checker(obj, run=run_conformance)
    result.problems.extend(problems)
    result.notes.extend(notes)
    result.ok = result.ok and not problems
    return result
