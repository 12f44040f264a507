"""The ``navpose`` command.

``fit``, ``validate`` and ``test`` are LightningCLI subcommands (YAML configs, ``--print_config``,
``--ckpt_path``, loggers, progress bars). ``--generator NAME`` and ``--policy NAME`` are resolved
through the entry points (``navpose.generators``, ``navpose.policies``) before parsing, from
metadata only, on the command line and in YAML files given with ``--config``; a dotted class path
works too. ``--policy NAME+gd[T]`` is the paper's hybrid: the policy followed by T (default 10)
gradient-descent steps. ``plugins``, ``score``, ``data`` and ``predict`` are navpose's own commands.

This module imports neither torch nor Lightning at import time, so ``navpose plugins list`` and
``navpose --help`` stay fast and immune to broken plugins.
"""

from __future__ import annotations

import argparse
import atexit
import os
import re
import sys
import tempfile
import zipfile
from pathlib import Path
from typing import Any

from navpose_core.errors import CheckpointError, ConfigError, NavposeError, PluginError
from navpose_core.registry import Registry, check_plugin, discover, resolve

USAGE = """usage: navpose <command> [options]

Category-level object pose estimation by analysis-by-synthesis, as visual navigation.

commands:
  demo       the quick-start job: DAgger on the shipped voxel mug vs GD and GD-32 (minutes on a CPU)
  fit        train a navigation policy in the simulator   (navpose fit --generator voxel --policy dagger)
  test       evaluate a policy and write report.json/report.md/plots
                                                         (navpose test --generator voxel --policy gd)
  validate   run the validation loop of a policy
  predict    poses for images given with a mask or a box (JSON, optional overlays)
  score      score a folder of NOCS results_*.pkl files   (navpose score DIR)
  data       synthesize, inspect and convert datasets     (navpose data synth --category mug ...)
  plugins    list installed generators/policies, check them (navpose plugins list | check [NAME])

Run `navpose <command> --help` for the options of a command.
"""

HYBRID = re.compile(r"^(?P<base>[^+\s]+)\+gd(?P<steps>\d*)$")
DEFAULT_HYBRID_STEPS = 10


# ------------------------------------------------------------------------------------ aliases
def _split_option(token: str, names: tuple[str, ...]) -> tuple[str, str, str | None] | None:
    """``--generator.k=v`` -> ("generator", ".k", "v"); ``--policy`` -> ("policy", "", None)."""
    for name in names:
        flag = f"--{name}"
        if token == flag:
            return name, "", None
        if token.startswith(flag + "="):
            return name, "", token[len(flag) + 1:]
        if token.startswith(flag + "."):
            rest = token[len(flag):]
            key, eq, value = rest.partition("=")
            return name, key, value if eq else None
    return None


def _policy_tokens(value: str, registry: Registry) -> list[str]:
    match = HYBRID.match(value)
    if match:
        steps = int(match.group("steps") or DEFAULT_HYBRID_STEPS)
        return [f"--model={resolve('policy', match.group('base'), registry)}", f"--model.refine_steps={steps}"]
    return [f"--model={resolve('policy', value, registry)}"]


def rewrite_aliases(argv: list[str], registry: Registry | None = None) -> list[str]:
    """Turn ``--generator``/``--policy`` (and ``--model.generator``) aliases into LightningCLI arguments."""
    registry = registry or discover()
    head: list[str] = []
    tail: list[str] = []
    i = 0
    while i < len(argv):
        token = argv[i]
        parsed = _split_option(token, ("generator", "policy", "model.generator", "model"))
        if parsed is None:
            tail.append(token)
            i += 1
            continue
        name, key, value = parsed
        takes_value = value is None and i + 1 < len(argv) and not argv[i + 1].startswith("--")
        if key:  # an option of the generator / policy: --generator.checkpoint mug
            prefix = "--model.generator" if name in ("generator", "model.generator") else "--model"
            tail.append(f"{prefix}{key}" + (f"={value}" if value is not None else ""))
            i += 1
            continue
        if value is None:
            if not takes_value:
                raise ConfigError(f"--{name} needs a value (a plugin name or a class path)")
            value = argv[i + 1]
            i += 1
        i += 1
        if name in ("generator", "model.generator"):
            path = value if value.lstrip().startswith(("{", "[")) else resolve("generator", value, registry)
            tail.append(f"--model.generator={path}")
        else:
            if value.lstrip().startswith(("{", "[")):
                head.append(f"--model={value}")
            else:
                head.extend(_policy_tokens(value, registry))
    return head + tail


def _rewrite_config_tree(cfg: Any, registry: Registry) -> Any:
    if not isinstance(cfg, dict):
        raise ConfigError(f"a navpose config file must hold a mapping at the top level, got {type(cfg).__name__}")
    cfg = dict(cfg)
    model = cfg.get("model")
    if model is not None and not isinstance(model, dict):
        model = {"class_path": model}
    model = dict(model or {})
    if "policy" in cfg:
        policy = cfg.pop("policy")
        if isinstance(policy, str):
            match = HYBRID.match(policy)
            if match:
                model.setdefault("init_args", {})
                model["init_args"] = {**model["init_args"], "refine_steps": int(match.group("steps") or 10)}
                policy = match.group("base")
            model["class_path"] = policy
        elif isinstance(policy, dict):
            model = {**model, **policy}
    if "generator" in cfg:
        init = dict(model.get("init_args") or {})
        init["generator"] = cfg.pop("generator")
        model["init_args"] = init
    if model:
        cp = model.get("class_path")
        if isinstance(cp, str) and "." not in cp:
            match = HYBRID.match(cp)
            if match:
                init = dict(model.get("init_args") or {})
                init.setdefault("refine_steps", int(match.group("steps") or 10))
                model["init_args"] = init
                cp = match.group("base")
            model["class_path"] = resolve("policy", cp, registry)
        init = model.get("init_args")
        if isinstance(init, dict) and "generator" in init:
            gen = init["generator"]
            if isinstance(gen, str):
                gen = {"class_path": gen}
            if isinstance(gen, dict) and isinstance(gen.get("class_path"), str):
                gen = {**gen, "class_path": resolve("generator", gen["class_path"], registry)}
            model["init_args"] = {**init, "generator": gen}
        cfg["model"] = model
    return cfg


def _remove_quietly(path: str) -> None:
    try:
        os.unlink(path)
    except OSError:
        pass


def rewrite_config_files(argv: list[str], registry: Registry | None = None) -> list[str]:
    """Resolve plugin aliases inside YAML files passed with ``--config``/``-c`` (temp copies, originals untouched)."""
    import yaml

    registry = registry or discover()
    out: list[str] = []
    i = 0
    while i < len(argv):
        token = argv[i]
        path: str | None = None
        if token in ("--config", "-c") and i + 1 < len(argv):
            path = argv[i + 1]
            i += 2
        elif token.startswith("--config="):
            path = token.split("=", 1)[1]
            i += 1
        else:
            out.append(token)
            i += 1
            continue
        file = Path(path)
        if file.is_dir():
            raise ConfigError(f"--config {path} is a directory; give a YAML file")
        if not file.is_file():
            raise ConfigError(f"config file {path} does not exist")
        try:
            cfg = yaml.safe_load(file.read_text())
        except yaml.YAMLError as exc:
            raise ConfigError(f"malformed YAML in {path}: {exc}".replace("\n", " ")) from exc
        cfg = _rewrite_config_tree(cfg or {}, registry)
        fd, tmp = tempfile.mkstemp(prefix="navpose_config_", suffix=".yaml")
        atexit.register(_remove_quietly, tmp)
        with os.fdopen(fd, "w") as f:
            yaml.safe_dump(cfg, f, sort_keys=False)
        out.extend(["--config", tmp])
    return out


# ----------------------------------------------------------------------------------- plugins
def plugins_main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="navpose plugins", description="installed navpose plugins")
    sub = parser.add_subparsers(dest="action", required=True)
    sub.add_parser("list", help="list plugins from package metadata (imports nothing)")
    check = sub.add_parser("check", help="import plugins and run the conformance kit")
    check.add_argument("name", nargs="?", help="a plugin name (default: all)")
    check.add_argument("--kind", choices=["generator", "policy"], help="restrict to one kind")
    check.add_argument("--no-run", action="store_true", help="import and check signatures only")
    args = parser.parse_args(argv)
    registry = discover()
    if args.action == "list":
        rows = [("NAME", "KIND", "DISTRIBUTION", "VERSION", "TARGET")]
        conflicts = registry.conflicts()
        for p in registry.plugins:
            flag = "  (DUPLICATE)" if (p.kind, p.name) in conflicts else ""
            rows.append((p.name, p.kind, p.distribution, p.version, p.target + flag))
        widths = [max(len(r[c]) for r in rows) for c in range(4)]
        for r in rows:
            print("  ".join(r[c].ljust(widths[c]) for c in range(4)) + "  " + r[4])
        return 0
    chosen = [p for p in registry.plugins if (args.name is None or p.name == args.name)
              and (args.kind is None or p.kind == args.kind)]
    if not chosen:
        print(f"error: no installed plugin named {args.name!r}; installed: "
              f"{', '.join(sorted({p.name for p in registry.plugins}))}", file=sys.stderr)
        return 2
    failed = 0
    for info in chosen:
        result = check_plugin(info, registry, run_conformance=not args.no_run)
        status = "OK" if result.ok else "BROKEN"
        print(f"{status:6s} {info.kind:9s} {info.name:12s} {info.distribution} {info.version} ({info.target})")
        for problem in result.problems:
            print(f"         - {problem}")
        for note in result.notes:
            if result.ok:
                print(f"         . {note}")
        failed += 0 if result.ok else 1
    return 1 if failed else 0


# -------------------------------------------------------------------------------- lightning
CKPT_KEYWORDS = ("best", "last", "hpc", "registry")
"""Values of ``--ckpt_path`` that Lightning resolves itself (not file paths)."""


def check_checkpoint_file(path: str, allow_pickles: bool = False) -> None:
    """Raise :class:`CheckpointError` naming ``path`` unless it is a readable, complete torch checkpoint.

    Lightning reads ``--ckpt_path`` deep inside LightningCLI (a truncated file surfaces as a bare
    ``OSError: [Errno 22]`` from torch's zip reader); checking first gives an error that names the file.
    """
    if path in CKPT_KEYWORDS or path.startswith("registry:") or "://" in path:
        return
    file = Path(path)
    if file.is_dir():
        raise CheckpointError(f"--ckpt_path {path} is a directory; give a checkpoint file "
                              "(e.g. lightning_logs/version_0/checkpoints/last.ckpt)")
    if not file.is_file():
        raise CheckpointError(f"--ckpt_path {path} does not exist; give the path of a .ckpt file written by "
                              "`navpose fit` (or best/last)")
    if zipfile.is_zipfile(file):  # torch.save's format: check every member's CRC, no unpickling
        try:
            with zipfile.ZipFile(file) as archive:
                bad = archive.testzip()
        except (zipfile.BadZipFile, OSError, EOFError, RuntimeError) as exc:
            bad = f"{type(exc).__name__}: {exc}"
        if bad is None and allow_pickles:
            return
        if bad is None:
            import pickle

            import torch

            try:  # complete: now make sure it holds only tensors and plain data (nothing that runs code)
                torch.load(file, map_location="cpu", weights_only=True)
                return
            except pickle.UnpicklingError as exc:
                raise CheckpointError(
                    f"checkpoint {path} asks to unpickle objects other than tensors and plain data, which navpose "
                    f"refuses to load (it could run code): {str(exc).splitlines()[0][:200]}. Use a checkpoint "
                    "written by `navpose fit`; pass --weights_only false only for a file you trust"
                ) from exc
        reason = f"corrupt member {bad}"
    else:
        try:
            import torch

            torch.load(file, map_location="cpu", weights_only=True)
            return
        except Exception as exc:  # any failure of torch's reader means the file is unusable
            reason = f"{type(exc).__name__}: {exc}"
    raise CheckpointError(
        f"checkpoint {path} cannot be read ({reason}): it is truncated or not a torch checkpoint; "
        "re-copy it or give another checkpoint (a run's checkpoints/ folder holds one per saved epoch)"
    )


def _ckpt_path_arg(argv: list[str]) -> str | None:
    """The last ``--ckpt_path`` value on the command line (LightningCLI's rule: the last one wins)."""
    found: str | None = None
    for i, token in enumerate(argv):
        if token == "--ckpt_path" and i + 1 < len(argv):
            found = argv[i + 1]
        elif token.startswith("--ckpt_path="):
            found = token.split("=", 1)[1]
    return found


MIN_FREE_BYTES = 200 * 1024 * 1024
"""``navpose fit`` refuses to start with less free space than this where it writes (checkpoints, logs)."""


def _option_value(argv: list[str], name: str) -> str | None:
    found = None
    for i, token in enumerate(argv):
        if token == name and i + 1 < len(argv):
            found = argv[i + 1]
        elif token.startswith(name + "="):
            found = token.split("=", 1)[1]
    return found


def check_output_dir(path: str, need_bytes: int = MIN_FREE_BYTES) -> None:
    """Fail before any work when the run's output folder cannot be written or its disk is (nearly) full."""
    import shutil

    folder = Path(path)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = tempfile.NamedTemporaryFile(dir=folder, prefix=".navpose_write_test_", delete=True)
        probe.write(b"ok")
        probe.close()
    except OSError as exc:
        raise ConfigError(f"cannot write to the output folder {folder} ({type(exc).__name__}: {exc}); "
                          "give a writable --trainer.default_root_dir") from exc
    free = shutil.disk_usage(folder).free
    if free < need_bytes:
        raise ConfigError(f"only {free / 2**20:.0f} MiB free on the disk of {folder}; navpose fit needs at least "
                          f"{need_bytes / 2**20:.0f} MiB for checkpoints and logs: free space or choose another "
                          "--trainer.default_root_dir")


def lightning_main(argv: list[str]) -> int:
    if argv and argv[0] == "fit" and not any(t in ("-h", "--help", "--print_config") or t.startswith("--print_config")
                                             for t in argv):
        check_output_dir(_option_value(argv, "--trainer.default_root_dir") or "runs")
    ckpt = _ckpt_path_arg(argv)
    trusted = any(t in ("--weights_only=false", "--weights_only=False") for t in argv) or any(
        a == "--weights_only" and b.lower() == "false" for a, b in zip(argv, argv[1:]))
    if ckpt:
        check_checkpoint_file(ckpt, allow_pickles=trusted)
    registry = discover()
    argv = rewrite_config_files(argv, registry)
    argv = [argv[0], *rewrite_aliases(argv[1:], registry)]
    from navpose_core.lightning_cli import run_lightning_cli

    try:
        run_lightning_cli(argv)
    except NavposeError:
        raise
    except Exception as exc:
        # jsonargparse wraps errors raised while building the model/data ("Does not validate against any of
        # the Union subtypes ..."), burying e.g. "samples_per_round must be > 0" in a long trace: unwrap it.
        cause = _navpose_cause(exc)
        if cause is None:
            raise
        raise cause from None
    return 0


def _navpose_cause(exc: BaseException) -> NavposeError | None:
    """The first navpose error in ``exc``'s cause/context chain, if any."""
    seen: set[int] = set()
    current: BaseException | None = exc
    while current is not None and id(current) not in seen:
        if isinstance(current, NavposeError):
            return current
        seen.add(id(current))
        current = current.__cause__ or current.__context__
    return None


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(USAGE)
        return 0
    if argv[0] in ("-V", "--version"):
        from navpose_core import __version__

        print(f"navpose {__version__}")
        return 0
    command, rest = argv[0], argv[1:]
    try:
        if command == "plugins":
            return plugins_main(rest)
        if command == "score":
            from navpose_core.metrics.score_cli import main as score_main

            return int(score_main(rest) or 0)
        if command == "data":
            from navpose_core.data.cli import main as data_main

            return int(data_main(rest) or 0)
        if command == "predict":
            from navpose_core.predict import main as predict_main

            return int(predict_main(rest) or 0)
        if command == "demo":
            from navpose_core.demo import main as demo_main

            return int(demo_main(rest) or 0)
        if command in ("fit", "validate", "test"):
            return lightning_main(argv)
    except PluginError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except NavposeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"error: unknown command {command!r}\n\n{USAGE}", file=sys.stderr)
    return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
