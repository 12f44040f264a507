"""What every ``navpose`` command shares: input/output checks before work, checkpoint checks, plugin options.

Nothing here imports torch or Lightning at import time: the checks that catch a user's mistake
(a missing file, an output path that is a file, an unknown option) run before any heavy import,
so the error comes in well under a second and nothing is written.

Convention: every check raises a :class:`navpose_core.errors.NavposeError` with a one-line
message naming the value, the expectation and the fix; commands print it as ``error: ...`` and
exit with status 2.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import shutil
import warnings
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from navpose_core.errors import CheckpointError, ConfigError, ImageError
from navpose_core.registry import PolicySpec, Registry, discover, parse_policy_spec, resolve

EXIT_BAD_INPUT = 2
"""Exit status of every command on a bad input (argparse's convention)."""

MIN_FREE_BYTES = 200 * 1024 * 1024
"""``navpose fit`` refuses to start with less free space than this where it writes (checkpoints, logs)."""

CKPT_KEYWORDS = ("best", "last", "hpc", "registry")
"""Values of ``--ckpt_path`` that Lightning resolves itself (not file paths)."""


class OneLineParser(argparse.ArgumentParser):
    """argparse whose errors are one :class:`ConfigError` line (no usage block), naming the command's --help."""

    def error(self, message: str) -> None:  # type: ignore[override]
        raise ConfigError(f"{self.prog}: {message} (see {self.prog} --help)")


OLD_OPTION_FLAGS = {"--generator-option": "--generator", "--policy-option": "--policy"}
"""Flags of earlier versions, answered with their replacement."""


# ------------------------------------------------------------------------------- Lightning's noise
QUIET_MESSAGES = (
    r".*LightningCLI's args parameter is intended",
    r".*`tensorboardX` has been removed as a dependency",
    r".*LeafSpec.*deprecated",
    r".*is smaller than the logging interval Trainer\(log_every_n_steps",
    r".*The dirpath has changed from",  # `navpose test --ckpt_path` of a run elsewhere: nothing to reload
    # DDP: navpose logs test/* and val/* computed from the records of every rank (gathered by torchmetrics), the
    # same value on each rank, so there is nothing left to synchronise
    r".*It is recommended to use `self\.log\('(test|val)/.*sync_dist=True\)` when logging on epoch level",
    r".*torch\.distributed\.nn\.functional\.all_gather is deprecated",  # inside Lightning's all_gather (DDP)
)
"""Warnings navpose's users cannot act on (they come from how navpose drives Lightning)."""

QUIET_INFO_PREFIXES = ("GPU available:", "TPU available:", "HPU available:")
"""Lightning's info lines at every Trainer's start that navpose does not show (the chosen accelerator is in the
command line; Lightning still warns when a GPU is present but unused)."""


class _QuietTips(logging.Filter):
    """Drops Lightning's advertising ("Tip: ... litlogger / litmodels") and its accelerator lines
    (:data:`QUIET_INFO_PREFIXES`) from its info log."""

    def filter(self, record: logging.LogRecord) -> bool:
        message = str(record.getMessage())
        if message.startswith(QUIET_INFO_PREFIXES):
            return False
        return not ("Tip:" in message and ("litlogger" in message or "litmodels" in message))


@contextlib.contextmanager
def quiet_lightning() -> Iterator[None]:
    """Filter the notices in :data:`QUIET_MESSAGES`, Lightning's tips and accelerator lines for the duration of a
    command (in this process; :class:`navpose_core.commands.lightning.NavposeConsole` does the same in the
    processes that ``ddp_spawn`` starts)."""
    tips = _QuietTips()
    loggers = [logging.getLogger(name) for name in ("lightning.pytorch.utilities.rank_zero",
                                                    "lightning.fabric.utilities.rank_zero")]
    for logger in loggers:
        logger.addFilter(tips)
    with warnings.catch_warnings():
        for pattern in QUIET_MESSAGES:
            warnings.filterwarnings("ignore", message=pattern)
        try:
            yield
        finally:
            for logger in loggers:
                logger.removeFilter(tips)


# ----------------------------------------------------------------------------- inputs and outputs
def check_input_file(path: str | Path, what: str, option: str | None = None) -> Path:
    """``path`` must be an existing file (not a folder)."""
    file = Path(path)
    named = f"{what} {path}" + (f" ({option})" if option else "")
    if file.is_dir():
        raise ImageError(f"{named} is a directory; give a file") if what in ("image", "mask") else \
            ConfigError(f"{named} is a directory; give a file")
    if not file.is_file():
        error = ImageError if what in ("image", "mask") else ConfigError
        raise error(f"{named} does not exist")
    return file


def _first_existing_parent(path: Path) -> Path:
    current = path.absolute()
    while not current.exists():
        current = current.parent
    return current


def check_output_dir(path: str | Path, option: str, need_bytes: int = 0) -> Path:
    """``path`` must be a folder navpose can create or write into; checked before any work, nothing written."""
    folder = Path(path)
    if folder.exists() and not folder.is_dir():
        raise ConfigError(f"{option} {path} is a file, not a folder; give a folder path (it is created if missing)")
    parent = _first_existing_parent(folder)
    if not parent.is_dir():
        raise ConfigError(f"cannot write to the output folder {path}: {parent} is a file; give another {option}")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ConfigError(f"cannot write to the output folder {path}: {parent} is not writable; give another "
                          f"{option}")
    if need_bytes:
        free = shutil.disk_usage(parent).free
        if free < need_bytes:
            raise ConfigError(f"only {free / 2**20:.0f} MiB free on the disk of {folder}; navpose needs at least "
                              f"{need_bytes / 2**20:.0f} MiB for checkpoints and logs: free space or choose "
                              f"another {option}")
    return folder


def check_output_file(path: str | Path, option: str) -> Path:
    """``path`` must be a file navpose can (over)write: not a folder, its folder creatable and writable."""
    file = Path(path)
    if file.is_dir():
        raise ConfigError(f"{option} {path} is a directory; give a file path")
    check_output_dir(file.parent if str(file.parent) else ".", f"{option} {path}: the folder")
    if file.exists() and not os.access(file, os.W_OK):
        raise ConfigError(f"{option} {path} exists and is not writable; give another path")
    return file


# ------------------------------------------------------------------------------------ checkpoints
@dataclass(frozen=True)
class CheckpointInfo:
    """The ``navpose`` section of a policy checkpoint (``{}`` when absent or not read)."""

    path: str
    navpose: dict[str, Any] = field(default_factory=dict)


def check_checkpoint_file(path: str, allow_pickles: bool = False, policy_class: str | None = None,
                          registry: Registry | None = None) -> CheckpointInfo:
    """Raise :class:`CheckpointError` naming ``path`` unless it is a readable, complete navpose checkpoint.

    Lightning reads ``--ckpt_path`` deep inside LightningCLI (a truncated file surfaces as a bare
    ``OSError: [Errno 22]`` from torch's zip reader); checking first gives an error that names the
    file. The checkpoint's contract version must be this navpose's, and, when ``policy_class`` is
    given, the checkpoint must hold that policy (a DAgger checkpoint is refused by ``--policy bc``).
    """
    if path in CKPT_KEYWORDS or path.startswith("registry:") or "://" in path:
        return CheckpointInfo(path)
    file = Path(path)
    if file.is_dir():
        raise CheckpointError(f"--ckpt_path {path} is a directory; give a checkpoint file "
                              "(e.g. runs/lightning_logs/version_0/checkpoints/last.ckpt)")
    if not file.is_file():
        raise CheckpointError(f"--ckpt_path {path} does not exist; give the path of a .ckpt file written by "
                              "`navpose fit` (or best/last)")
    checkpoint: Any = None
    if zipfile.is_zipfile(file):  # torch.save's format: check every member's CRC, no unpickling
        try:
            with zipfile.ZipFile(file) as archive:
                bad = archive.testzip()
        except (zipfile.BadZipFile, OSError, EOFError, RuntimeError) as exc:
            bad = f"{type(exc).__name__}: {exc}"
        if bad is None and allow_pickles:
            return CheckpointInfo(path)
        if bad is None:
            import pickle

            import torch

            try:  # complete: now make sure it holds only tensors and plain data (nothing that runs code)
                checkpoint = torch.load(file, map_location="cpu", weights_only=True)
            except pickle.UnpicklingError as exc:
                raise CheckpointError(
                    f"checkpoint {path} asks to unpickle objects other than tensors and plain data, which navpose "
                    f"refuses to load (it could run code): {str(exc).splitlines()[0][:200]}. Use a checkpoint "
                    "written by `navpose fit`; pass --weights_only false only for a file you trust"
                ) from exc
        else:
            _unreadable(path, f"corrupt member {bad}")
    else:
        try:
            import torch

            checkpoint = torch.load(file, map_location="cpu", weights_only=True)
        except Exception as exc:  # any failure of torch's reader means the file is unusable
            _unreadable(path, f"{type(exc).__name__}: {exc}")
    info = checkpoint.get("navpose") if isinstance(checkpoint, dict) else None
    if not isinstance(info, dict):
        return CheckpointInfo(path)
    check_checkpoint_identity(path, info, policy_class, registry)
    return CheckpointInfo(path, info)


def _unreadable(path: str, reason: str) -> None:
    raise CheckpointError(
        f"checkpoint {path} cannot be read ({reason}): it is truncated or not a torch checkpoint; "
        "re-copy it or give another checkpoint (a run's checkpoints/ folder holds one per saved epoch)"
    )


def check_checkpoint_identity(path: str, info: dict[str, Any], policy_class: str | None,
                              registry: Registry | None = None) -> None:
    """The contract version and the policy class recorded in a checkpoint's ``navpose`` section."""
    from navpose_core.protocols import CONTRACT_VERSION

    version = info.get("contract_version")
    if version is not None and int(version) != CONTRACT_VERSION:
        raise CheckpointError(f"checkpoint {path} was written under navpose plugin contract version {version}, "
                              f"this navpose implements version {CONTRACT_VERSION}: use the navpose version that "
                              "wrote it, or retrain with `navpose fit`")
    saved = info.get("policy")
    if not policy_class or not isinstance(saved, str):
        return
    if saved.rpartition(".")[2] != policy_class.rpartition(".")[2]:
        name = _alias_of(saved, registry)
        wanted = _alias_of(policy_class, registry)
        raise CheckpointError(f"checkpoint {path} holds a {name} policy ({saved}) but --policy asks for {wanted} "
                              f"({policy_class}): pass --policy {name} (or {name}+gd for the hybrid), or the "
                              f"checkpoint of a {wanted} run")


def _alias_of(class_path: str, registry: Registry | None) -> str:
    registry = registry or discover()
    short = class_path.rpartition(".")[2]
    for plugin in registry.of_kind("policy"):
        if plugin.class_path == class_path or plugin.class_path.rpartition(".")[2] == short:
            return plugin.name
    return short


# ---------------------------------------------------------------------------------- learned weights
def is_learned(policy_class: type) -> bool:
    """A policy with something to train (it overrides ``training_step``): gd is not, bc/dagger/sac are."""
    from navpose_core.policies.base import NavPolicyModule

    return getattr(policy_class, "training_step", None) is not NavPolicyModule.training_step


def require_weights(policy: Any, has_weights: bool, command: str, name: str) -> None:
    """Refuse a learned policy without trained weights unless ``allow_untrained`` is set."""
    if has_weights or not is_learned(type(policy)) or getattr(policy, "allow_untrained", False):
        return
    hparams = getattr(policy, "hparams", None) or {}
    if hparams.get("actor_checkpoint"):  # SAC started from a given actor's weights
        return
    from navpose_core.policies.shipped import describe_shipped

    shipped = describe_shipped(shipped_prefix(name), type(policy))
    raise ConfigError(
        f"policy {name} is a learned policy and no weights were given: `navpose {command}` would run it with "
        f"random weights. Pass {shipped + ', ' if shipped else ''}--ckpt_path CKPT (a checkpoint written by "
        f"`navpose fit --policy {name}`), or --policy.allow_untrained true to run it untrained on purpose"
    )


def shipped_prefix(policy: str) -> str:
    """The shipped-file prefix of a policy name: ``dagger`` for ``dagger`` and the hybrid ``dagger+gd``."""
    return policy.rpartition(".")[2].split("+")[0].lower()


def shipped_policy_class(policy: str) -> type | None:
    """The installed class of policy ``policy`` (``dagger+gd``: dagger's), whose ``shipped_checkpoints`` folder
    holds a plugin's shipped files; None when no such policy is installed (the lookup error lists no names then)."""
    from navpose_core.errors import PluginError
    from navpose_core.registry import load_plugin

    try:
        return load_plugin("policy", shipped_prefix(policy))
    except PluginError:
        return None


def take_policy_checkpoint(options: list[str], policy: str, ckpt_path: str | None) -> str | None:
    """Remove ``checkpoint=NAME|PATH`` (``--policy.checkpoint``) from ``options``; the file it names, else ``ckpt_path``.

    A shipped name (:mod:`navpose_core.policies.shipped`) or a path; giving it with ``--ckpt_path`` is refused.
    """
    values = [o.split("=", 1)[1] for o in options if o.split("=", 1)[0] == "checkpoint"]
    if not values:
        return ckpt_path
    options[:] = [o for o in options if o.split("=", 1)[0] != "checkpoint"]
    if ckpt_path:
        raise ConfigError("give the policy's weights once: --policy.checkpoint NAME|PATH or --ckpt_path CKPT, "
                          "not both")
    from navpose_core.policies.shipped import resolve_checkpoint

    return resolve_checkpoint(shipped_prefix(policy), values[-1], shipped_policy_class(policy))


# --------------------------------------------------------------------------------- plugin options
@dataclass
class PluginArgs:
    """``--generator``/``--policy`` and their dotted options, taken out of a command line.

    Convention: ``options[kind]`` are ``KEY=VALUE`` tokens without the ``--kind.`` prefix, in the order
    given (a later one wins); ``help[kind]`` is the name asked for with ``--kind.help NAME``.
    """

    rest: list[str]
    names: dict[str, str] = field(default_factory=dict)
    options: dict[str, list[str]] = field(default_factory=dict)
    help: dict[str, str] = field(default_factory=dict)


def split_plugin_args(argv: list[str], kinds: tuple[str, ...] = ("generator", "policy")) -> PluginArgs:
    """Take ``--generator NAME``, ``--policy SPEC``, ``--K.key value``, ``--K.help NAME`` out of ``argv``."""
    out = PluginArgs(rest=[])
    i = 0
    while i < len(argv):
        token = argv[i]
        old = next((flag for flag in OLD_OPTION_FLAGS if token == flag or token.startswith(flag + "=")), None)
        if old is not None:
            new = OLD_OPTION_FLAGS[old]
            raise ConfigError(f"{old} KEY=VALUE is now {new}.KEY VALUE (e.g. {new}.steps 10); "
                              f"{new}.help NAME lists the options")
        kind = next((k for k in kinds if token == f"--{k}" or token.startswith((f"--{k}=", f"--{k}."))), None)
        if kind is None:
            out.rest.append(token)
            i += 1
            continue
        flag, eq, value = token.partition("=")
        key = flag[len(kind) + 3:]  # after "--kind."
        if not eq:
            if i + 1 >= len(argv) or (argv[i + 1].startswith("--") and argv[i + 1] != "--"):
                raise ConfigError(f"{flag} needs a value" + ("" if key else " (a plugin name or a class path)"))
            value = argv[i + 1]
            i += 1
        i += 1
        if not key:
            out.names[kind] = value
        elif key == "help":
            out.help[kind] = value
        else:
            out.options.setdefault(kind, []).append(f"{key}={value}")
    return out


def plugin_help(kind: str, name: str, skip: set[str] | frozenset[str] = frozenset(),
                registry: Registry | None = None) -> str:
    """The options of plugin ``name`` as ``--kind.KEY`` lines (jsonargparse's help of its constructor)."""
    from navpose_core.registry import load_plugin, plugin_parser

    spec = parse_policy_spec(name) if kind == "policy" else PolicySpec(name)
    cls = load_plugin(kind, spec.name, registry)
    parser = plugin_parser(cls, skip, nested_key=kind)
    parser.prog = ""
    text = parser.format_help()
    body = text.split("\n", 1)[1] if text.startswith("usage") else text
    lines = [ln for ln in body.splitlines() if ln.strip()]
    while lines and not lines[0].lstrip().startswith(f"--{kind}."):  # the header and "--kind CONFIG"
        lines = lines[1:]
    title = f"options of {kind} {spec.name} ({resolve(kind, spec.name, registry)}), as --{kind}.KEY VALUE:"
    return "\n".join([title, *lines])
