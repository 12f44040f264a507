"""Plugin registry over entry points (groups ``navpose.generators`` and ``navpose.policies``).

Listing and name resolution read package metadata only: no plugin (and no torch) is imported,
so a broken third-party plugin can never break ``navpose --help``, ``navpose fit`` with another
plugin, or ``navpose plugins list``. Only :func:`load_plugin` and :func:`check_plugin` import.

Convention: an entry point's name is the user's alias (``voxel``); its value is
``module:Class``; the jsonargparse ``class_path`` is ``module.Class``. A name with a dot is taken
as a class path as it is.
"""

from __future__ import annotations

import difflib
import importlib
import math
import re
import traceback
from dataclasses import dataclass, field
from importlib import metadata
from typing import Any

from navpose_core.errors import ConfigError, PluginError

GROUPS: dict[str, str] = {"generator": "navpose.generators", "policy": "navpose.policies"}
PLURALS: dict[str, str] = {"generator": "generators", "policy": "policies"}

DEFAULT_HYBRID_STEPS = 10
"""GD steps of the hybrid ``X+gd`` when no number follows (the paper's 10)."""

_HYBRID = re.compile(r"^(?P<base>[^+\s]+)\+gd(?P<steps>\d*)$")


@dataclass(frozen=True)
class PolicySpec:
    """A parsed ``--policy`` value: ``dagger``, ``dagger+gd`` (10 GD steps after the policy) or ``dagger+gd5``.

    Convention: ``refine_steps`` is None for a plain policy; for a hybrid it is the number of
    gradient-descent steps after the policy's own steps (``NavPolicyModule``'s ``refine_steps``).
    """

    name: str
    refine_steps: int | None = None

    def options(self) -> dict[str, Any]:
        """The policy options the spec implies (``{"refine_steps": N}`` for a hybrid, else nothing)."""
        return {} if self.refine_steps is None else {"refine_steps": self.refine_steps}


def parse_policy_spec(spec: str) -> PolicySpec:
    """Parse ``NAME`` or ``NAME+gd[N]`` (the one place that knows the hybrid syntax)."""
    text = spec.strip()
    if not text:
        raise ConfigError("--policy needs a value: a policy name (gd, bc, dagger, sac), NAME+gd[N] or a class path")
    match = _HYBRID.match(text)
    if match:
        steps = int(match.group("steps")) if match.group("steps") else DEFAULT_HYBRID_STEPS
        if steps < 1:
            raise ConfigError(f"--policy {spec}: the hybrid needs at least one GD step (NAME+gd or NAME+gd5)")
        return PolicySpec(match.group("base"), steps)
    if "+" in text:
        raise ConfigError(f"--policy {spec!r} is not a policy: give NAME, NAME+gd (10 GD steps) or NAME+gdN "
                          "(e.g. dagger+gd5)")
    return PolicySpec(text)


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
        names = registry.names(kind)
        installed = ", ".join(names) or "(none)"
        close = difflib.get_close_matches(name, names, n=1, cutoff=0.6)
        hint = f" (did you mean {close[0]}?)" if close else ""
        raise PluginError(
            f"unknown {kind} {name!r}{hint}. Installed {PLURALS[kind]}: {installed}. "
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
    check_contract(obj, f"{kind} plugin {name!r} ({path})")
    return obj


def contract_of(obj: Any) -> int | None:
    """The contract version a plugin class (or its module) declares with ``NAVPOSE_CONTRACT_VERSION``, if any."""
    declared = getattr(obj, "NAVPOSE_CONTRACT_VERSION", None)
    if declared is None:
        module = importlib.import_module(obj.__module__) if getattr(obj, "__module__", None) else None
        declared = getattr(module, "NAVPOSE_CONTRACT_VERSION", None)
    return None if declared is None else int(declared)


def check_contract(obj: Any, what: str) -> None:
    """Raise :class:`PluginError` when ``obj`` declares a contract version other than this navpose's.

    A plugin without a declaration is taken to follow the current contract.
    """
    from navpose_core.protocols import CONTRACT_VERSION

    declared = contract_of(obj)
    if declared is not None and declared != CONTRACT_VERSION:
        raise PluginError(
            f"{what} was written for navpose plugin contract version {declared}, this navpose implements "
            f"version {CONTRACT_VERSION}: install a version of the plugin made for it (or of navpose for the plugin)"
        )


def build_plugin(kind: str, name: str, options: dict[str, Any] | list[str] | None = None,
                 registry: Registry | None = None, **fixed: Any) -> Any:
    """Resolve, import and instantiate a plugin: the one builder behind every command.

    ``options`` are the user's constructor options: a mapping (YAML) or command-line tokens without
    the prefix (``["checkpoint=mug", "refine.loss=l1"]`` from ``--generator.checkpoint mug``). They are
    validated against the class signature by jsonargparse, so a wrong key, type or a non-finite number
    is one :class:`ConfigError` naming the option; nested dataclass options (``refine.loss``) are
    built. ``fixed`` are arguments the command supplies itself (a policy's ``generator``).
    """
    cls = load_plugin(kind, name, registry)
    kwargs = plugin_options(cls, options or {}, skip=set(fixed), prefix=f"--{kind}", name=name)
    try:
        return cls(**fixed, **kwargs)
    except TypeError as exc:  # a signature jsonargparse could not see through (**kwargs)
        raise ConfigError(f"{kind} {name!r}: {exc}; list its options with --{kind}.help {name}") from exc


def plugin_parser(cls: type, skip: set[str] | frozenset[str] = frozenset(), nested_key: str = "init") -> Any:
    """A jsonargparse parser holding ``cls``'s constructor options under ``nested_key``."""
    from jsonargparse import ArgumentParser

    parser = ArgumentParser(exit_on_error=False, prog="", add_help=False)
    parser.add_class_arguments(cls, nested_key, skip=set(skip), fail_untyped=False, instantiate=False)
    return parser


def plugin_options(cls: type, options: dict[str, Any] | list[str], skip: set[str] | frozenset[str] = frozenset(),
                   prefix: str = "--option", name: str | None = None) -> dict[str, Any]:
    """Validate ``options`` against ``cls``'s constructor; the keyword arguments the user set (nested classes built)."""
    from jsonargparse import Namespace

    parser = plugin_parser(cls, skip)
    try:
        if isinstance(options, dict):
            given = set(options)
            cfg = parser.parse_object({"init": options})
        else:
            given = {token.split("=", 1)[0].split(".")[0] for token in options}
            cfg = parser.parse_args([f"--init.{token}" for token in options])
        cfg = parser.instantiate_classes(cfg)
    except Exception as exc:  # jsonargparse's ArgumentError: one line naming the key
        how = f"; list the options with {prefix}.help {name or cls.__name__}"
        raise ConfigError(f"{one_line_parser_error(str(exc), prefix)} ({cls.__name__}){how}") from exc
    init = cfg.get("init")
    values = {key: init[key] for key in given if init is not None and key in init}
    for key, value in values.items():
        check_finite_option(f"{prefix}.{key}", value.as_dict() if isinstance(value, Namespace) else value)
    return values


def check_finite_option(key: str, value: Any) -> None:
    """Raise :class:`ConfigError` when an option holds NaN or inf (a YAML ``.nan``, ``--lr inf``)."""
    if isinstance(value, float) and not math.isfinite(value):
        raise ConfigError(f"{key} is {value}: give a finite number")
    if isinstance(value, dict):
        for k, v in value.items():
            check_finite_option(f"{key}.{k}", v)
    elif isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            check_finite_option(f"{key}[{i}]", v)


KEY_NAMES: tuple[tuple[str, str], ...] = (
    ("model.init_args.generator.init_args.", "generator."), ("model.generator.init_args.", "generator."),
    ("model.generator.", "generator."), ("model.init_args.", "policy."), ("model.", "policy."),
    ("data.init_args.", "data."),
)
"""How LightningCLI's internal keys read as the options a user types (``--policy.steps``)."""


def user_key(key: str, prefix: str = "") -> str:
    """``model.init_args.steps`` -> ``--policy.steps``; ``init.steps`` (a plugin parser) -> ``{prefix}.steps``."""
    key = key.strip().lstrip("-")
    if key.startswith("init.") and prefix:
        return f"{prefix}.{key[5:]}"
    if key == "init" and prefix:
        return prefix
    for internal, shown in KEY_NAMES:
        if key.startswith(internal):
            return "--" + shown + key[len(internal):]
    if key == "model":
        return "--policy"
    return "--" + key


def one_line_parser_error(message: str, prefix: str = "") -> str:
    """jsonargparse's (often multi-line, nested) error as one line naming the option as the user typed it."""
    return _condense(message, "", prefix)


def _joined(base: str, key: str) -> str:
    return f"{base}.{key}" if base else key


def _condense(text: str, base: str, prefix: str) -> str:
    flat = " ".join(text.split())
    m = re.search(r"Group '([^']+)' does not accept (?:nested key|option) '([^']+)'", flat)
    if m:
        return f"{user_key(_joined(base, m.group(1) + '.' + m.group(2)), prefix)} is not an option"
    m = re.search(r"[Uu]nrecognized arguments: (.*)", flat)
    if m and prefix and all(w.startswith("--init.") for w in m.group(1).split()):  # a plugin parser's KEY=VALUE
        names = [user_key(w.split("=", 1)[0], prefix) for w in m.group(1).split()]
        return f"{', '.join(names)} {'is not an option' if len(names) == 1 else 'are not options'}"
    if m:
        words = [user_key(w, prefix) if w.startswith("--") else w for w in m.group(1).split()]
        return f"unrecognized arguments: {' '.join(words)}"
    m = re.search(r'(?:Parser key|Key) "([^"]+)":?', text)
    if m is None:
        m2 = re.search(r"Option '([^']+)' is not accepted", flat)
        if m2:
            return f"{user_key(_joined(base, m2.group(1)), prefix)} is not an option"
        return flat[:400]
    key = _joined(base, m.group(1))
    after = text[m.end():]
    problem = re.search(r"Problem with given class_path '([^']+)':", after)
    if problem:  # a plugin's own option: recurse into its class's message
        inner = after[problem.end():]
        cut = inner.rfind("- Expected a <class 'NoneType'>")
        inner = inner[:cut] if cut > 0 else inner
        owner = problem.group(1).rpartition(".")[2]
        found = _condense(inner, key + ".init_args", prefix)
        return found if found.endswith(")") else f"{found} ({owner})"
    shown_key = user_key(key, prefix)
    leaf = " ".join(after.split())
    got = re.search(r"(?:Got value|Given value): (.*?)(?: Given value type|$)", leaf)
    shown = got.group(1).strip() if got else None
    sub = re.search(r"Subtypes: \[([^\]]*)\]", leaf)
    expected = re.findall(r"Expected a <class '([^']+)'>", leaf)
    if sub:
        expected = [t.replace("NoneType", "None") for t in re.findall(r"<class '([^']+)'>", sub.group(1))]
    if expected:
        kinds = " or ".join(dict.fromkeys(expected))
        return f"{shown_key} expects {kinds}, got {shown!r}" if shown is not None else f"{shown_key} expects {kinds}"
    return f"{shown_key}: {leaf[:300]}"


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
    try:
        check_contract(obj, f"{info.kind} plugin {info.name!r}")
    except PluginError as exc:
        result.ok = False
        result.problems.append(str(exc))
        return result
    from navpose_core.testing.conformance import check_generator_class, check_policy_class

    checker = check_generator_class if info.kind == "generator" else check_policy_class
    problems, notes = checker(obj, run=run_conformance)
    result.problems.extend(problems)
    result.notes.extend(notes)
    result.ok = result.ok and not problems
    return result
