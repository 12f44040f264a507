"""``navpose fit|validate|test``: LightningCLI over navpose policy modules and data modules.

The command line is prepared before Lightning sees it: ``--generator NAME`` / ``--policy NAME[+gdN]``
are resolved through the entry points (on the command line and in YAML files given with
``--config``), ``--generator.KEY`` / ``--policy.KEY`` become the model's options, ``--data.root DIR``
alone selects the dataset-folder data module, ``--K.help NAME`` prints a plugin's options, and the
checkpoint, output folders and option values are checked so that a mistake is one ``error:`` line
before any work. Lightning's notices that a navpose user cannot act on are filtered here.

Convention: internal keys (``model.init_args.steps``) are shown to the user as the options they
type (``--policy.steps``); exit status 2 on a bad input, 143 on SIGTERM, 130 on Ctrl-C.
"""

from __future__ import annotations

import atexit
import contextlib
import io
import os
import signal
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import lightning as L
from lightning.pytorch.cli import LightningCLI

from navpose_core.commands.common import (
    MIN_FREE_BYTES,
    _alias_of,
    check_checkpoint_file,
    check_output_dir,
    is_learned,
    plugin_help,
    quiet_lightning,
    require_weights,
    take_policy_checkpoint,
)
from navpose_core.errors import ConfigError, NavposeError
from navpose_core.policies.base import NavPolicyModule
from navpose_core.registry import (
    Registry,
    check_finite_option,
    discover,
    one_line_parser_error,
    parse_policy_spec,
    resolve,
)

TRAINER_DEFAULTS: dict[str, Any] = {
    "max_epochs": 10,
    "reload_dataloaders_every_n_epochs": 1,  # DAgger/BC rounds: the grown aggregate is used in the next epoch
    "inference_mode": False,  # gradient descent differentiates through the generator at test time
    "log_every_n_steps": 10,
    "default_root_dir": "runs",
    "deterministic": "warn",
    "use_distributed_sampler": False,  # DAgger data is per rank; simulator targets shard themselves by rank
}

SIMULATOR_DATA = "navpose_core.data.simulator.SimulatorTargets"
FOLDER_DATA = "navpose_core.data.datamodule.NavposeDataModule"
DATA_ALIASES = {"simulator": SIMULATOR_DATA, "folder": FOLDER_DATA,
                "real275": "navpose_core.nocs.datamodule.Real275DataModule"}
"""Short names for ``--data``; ``--data.root DIR`` alone means ``folder``."""

LIMIT_KEYS = ("limit_train_batches", "limit_val_batches", "limit_test_batches", "limit_predict_batches")

class Terminated(BaseException):
    """SIGTERM arrived: stop the loop now (a BaseException, so no ``except Exception`` swallows it)."""


@contextlib.contextmanager
def stop_on_sigterm() -> Iterator[None]:
    """Turn SIGTERM into :class:`Terminated` in the main thread (Lightning chains this handler after its own)."""
    try:
        previous = signal.signal(signal.SIGTERM, _raise_terminated)
    except ValueError:  # not the main thread: leave signals alone
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _raise_terminated(signum: int, frame: Any) -> None:
    raise Terminated()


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
    spec = parse_policy_spec(value)
    tokens = [f"--model={resolve('policy', spec.name, registry)}"]
    if spec.refine_steps is not None:
        tokens.append(f"--model.refine_steps={spec.refine_steps}")
    return tokens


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
        if key:  # an option of the generator / policy: --generator.checkpoint mug, --policy.refine.loss l1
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


def _data_alias(argv: list[str]) -> list[str]:
    """``--data folder|simulator|real275`` as class paths; ``--data.root DIR`` alone selects the folder data module."""
    out: list[str] = []
    chosen = False
    i = 0
    while i < len(argv):
        token = argv[i]
        if token == "--data" and i + 1 < len(argv):
            out += ["--data", DATA_ALIASES.get(argv[i + 1], argv[i + 1])]
            chosen = True
            i += 2
            continue
        if token.startswith("--data="):
            out.append("--data=" + DATA_ALIASES.get(token[7:], token[7:]))
            chosen = True
        else:
            out.append(token)
        i += 1
    uses_root = any(t == "--data.root" or t.startswith("--data.root=") for t in out)
    if uses_root and not chosen:
        at = next(k for k, t in enumerate(out) if t == "--data.root" or t.startswith("--data.root="))
        out.insert(at, f"--data={FOLDER_DATA}")
    return out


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
            spec = parse_policy_spec(policy)
            if spec.refine_steps is not None:
                model["init_args"] = {**dict(model.get("init_args") or {}), **spec.options()}
            model["class_path"] = spec.name
        elif isinstance(policy, dict):
            model = {**model, **policy}
    if "generator" in cfg:
        init = dict(model.get("init_args") or {})
        init["generator"] = cfg.pop("generator")
        model["init_args"] = init
    if model:
        cp = model.get("class_path")
        if isinstance(cp, str) and "." not in cp:
            spec = parse_policy_spec(cp)
            if spec.refine_steps is not None:
                init = dict(model.get("init_args") or {})
                init.setdefault("refine_steps", spec.refine_steps)
                model["init_args"] = init
            model["class_path"] = resolve("policy", spec.name, registry)
        init = model.get("init_args")
        if isinstance(init, dict) and "generator" in init:
            gen = init["generator"]
            if isinstance(gen, str):
                gen = {"class_path": gen}
            if isinstance(gen, dict) and isinstance(gen.get("class_path"), str):
                gen = {**gen, "class_path": resolve("generator", gen["class_path"], registry)}
            model["init_args"] = {**init, "generator": gen}
        cfg["model"] = model
    data = cfg.get("data")
    if isinstance(data, str):
        cfg["data"] = {"class_path": DATA_ALIASES.get(data, data)}
    elif isinstance(data, dict) and isinstance(data.get("class_path"), str):
        cfg["data"] = {**data, "class_path": DATA_ALIASES.get(data["class_path"], data["class_path"])}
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


def _policy_checkpoint(argv: list[str], command: str, policy_class: str | None, registry: Registry) -> list[str]:
    """``--policy.checkpoint NAME|PATH`` (a shipped policy or a file) as ``--ckpt_path FILE``; fit is refused."""
    options: list[str] = []
    rest: list[str] = []
    i = 0
    while i < len(argv):
        token = argv[i]
        if token == "--model.checkpoint" and i + 1 < len(argv):
            options.append(f"checkpoint={argv[i + 1]}")
            i += 2
            continue
        if token.startswith("--model.checkpoint="):
            options.append(f"checkpoint={token.split('=', 1)[1]}")
        else:
            rest.append(token)
        i += 1
    if not options:
        return argv
    if command == "fit":
        raise ConfigError("--policy.checkpoint chooses trained weights for test/validate/predict/demo; "
                          "`navpose fit` resumes a run with --ckpt_path CKPT")
    if not policy_class:
        raise ConfigError("--policy.checkpoint needs --policy NAME (e.g. --policy dagger --policy.checkpoint mug)")
    ckpt = take_policy_checkpoint(options, _alias_of(policy_class, registry), _option_value(rest, "--ckpt_path"))
    return [*rest, "--ckpt_path", str(ckpt)]


def _option_value(argv: list[str], name: str) -> str | None:
    """The last value of option ``name`` on the command line (LightningCLI's rule: the last one wins)."""
    found = None
    for i, token in enumerate(argv):
        if token == name and i + 1 < len(argv):
            found = argv[i + 1]
        elif token.startswith(name + "="):
            found = token.split("=", 1)[1]
    return found


def _chosen_classes(argv: list[str]) -> tuple[str | None, str | None]:
    """The (policy, generator) class paths chosen by the (rewritten) command line or its config files."""
    import yaml

    policy: str | None = None
    generator: str | None = None
    for i, token in enumerate(argv):
        if token in ("--config", "-c") and i + 1 < len(argv):
            try:
                cfg = yaml.safe_load(Path(argv[i + 1]).read_text()) or {}
            except (OSError, yaml.YAMLError):
                continue
            model = cfg.get("model") if isinstance(cfg, dict) else None
            if isinstance(model, dict) and isinstance(model.get("class_path"), str):
                policy = model["class_path"]
            gen = (model.get("init_args") or {}).get("generator") if isinstance(model, dict) else None
            if isinstance(gen, dict) and isinstance(gen.get("class_path"), str):
                generator = gen["class_path"]
        elif token.startswith("--model=") and not token[8:].lstrip().startswith(("{", "[")):
            policy = token[8:]
        elif token.startswith("--model.generator=") and not token[18:].lstrip().startswith(("{", "[")):
            generator = token[18:]
    return policy, generator


def _check_chosen_classes(policy: str | None, generator: str | None, registry: Registry) -> None:
    """Import the chosen plugins (contract version checked) and refuse a policy that is no NavPolicyModule."""
    from navpose_core.protocols import POLICY_BASE
    from navpose_core.registry import load_plugin

    if generator:
        load_plugin("generator", generator, registry)
    if policy:
        cls = load_plugin("policy", policy, registry)
        if not issubclass(cls, NavPolicyModule):
            raise ConfigError(f"policy {policy} is not a subclass of {POLICY_BASE}, so navpose cannot run it "
                              f"(`navpose plugins check` lists what the policy contract asks)")


# -------------------------------------------------------------------------------------- the CLI
class NavposeCLI(LightningCLI):
    """LightningCLI over navpose policy modules and data modules (simulator targets by default)."""

    def parse_arguments(self, parser: Any, args: Any) -> None:
        """Parse ``args`` (navpose always passes them; Lightning's notice about sys.argv does not apply)."""
        self._navpose_args = list(args)
        self.config = parser.parse_args(args)

    def _parse_ckpt_path(self) -> None:
        """Checkpoint hyper-parameters fill what the command line leaves unset; the command line wins.

        (Lightning applies the checkpoint's hyper-parameters over the command line, which would silently
        drop e.g. ``--policy dagger+gd``'s refine steps or ``--policy.report_dir``.)
        """
        super()._parse_ckpt_path()
        args = getattr(self, "_navpose_args", None)
        subcommand = self.config.get("subcommand")
        if not args or not subcommand or not self.config[subcommand].get("ckpt_path"):
            return
        tokens = list(args)
        model_tokens: list[str] = []
        for i, token in enumerate(tokens):
            if token.startswith("--model"):
                model_tokens.append(token)
                if "=" not in token and i + 1 < len(tokens) and not tokens[i + 1].startswith("--"):
                    model_tokens.append(tokens[i + 1])
        if model_tokens:  # only the policy/generator options: trainer lists (callbacks+=...) must not repeat
            self.config = self.parser.parse_args([subcommand, *model_tokens], namespace=self.config)

    def add_arguments_to_parser(self, parser: Any) -> None:
        parser.set_defaults({"data": {"class_path": SIMULATOR_DATA}})

    def _add_subcommands(self, parser: Any, **kwargs: Any) -> None:
        super()._add_subcommands(parser, **kwargs)
        for name, sub in self._subcommand_parsers.items():
            try:  # --ckpt_path files are loaded safely (no arbitrary unpickling) unless the user says otherwise
                sub.set_defaults({"weights_only": True})
            except Exception:  # a Lightning without the option
                pass

    # ----------------------------------------------------------------------------- checks first
    def before_instantiate_classes(self) -> None:
        """Values and output paths, checked before anything is built or run."""
        subcommand = self.config["subcommand"]
        config = self.config[subcommand]
        model = config.get("model")
        init = model.get("init_args") if model is not None else None
        if init is not None:
            values = init.as_dict() if hasattr(init, "as_dict") else dict(init)
            for key, value in values.items():
                if key != "generator":
                    check_finite_option(f"--policy.{key}", value)
            gen = values.get("generator")
            if isinstance(gen, dict):
                for key, value in dict(gen.get("init_args") or {}).items():
                    check_finite_option(f"--generator.{key}", value)
            report_dir = values.get("report_dir")
            if report_dir:
                check_output_dir(report_dir, "--policy.report_dir")
        trainer = config.get("trainer")
        if trainer is not None:
            for key in ("max_epochs", "max_steps", "min_epochs", "log_every_n_steps", "check_val_every_n_epoch"):
                value = trainer.get(key)
                if isinstance(value, int) and value < -1:
                    raise ConfigError(f"--trainer.{key} is {value}: give a number >= 0 (or -1 for no limit)")
            for key in ("max_epochs", "max_steps", "devices", "num_nodes"):
                check_finite_option(f"--trainer.{key}", trainer.get(key))
            self._integer_limits(trainer)
            root = trainer.get("default_root_dir")
            if root and subcommand != "fit":
                check_output_dir(root, "--trainer.default_root_dir")

    def _integer_limits(self, trainer: Any) -> None:
        """``--trainer.limit_test_batches 1`` means one batch (jsonargparse reads ``1`` as the fraction 1.0)."""
        args = getattr(self, "_navpose_args", [])
        self._batch_limits: dict[str, int] = {}
        for key in LIMIT_KEYS:
            text = _option_value(args, f"--trainer.{key}")
            if text is not None and text.strip().lstrip("+").isdigit():
                self._batch_limits[key] = int(text)

    def instantiate_trainer(self, **kwargs: Any) -> Any:
        return super().instantiate_trainer(**{**getattr(self, "_batch_limits", {}), **kwargs})

    def _name(self) -> str:
        return _alias(type(self.model))

    def before_fit(self) -> None:
        if not is_learned(type(self.model)):
            raise ConfigError(f"policy {self._name()} has nothing to train: `navpose fit` trains the learned "
                              f"policies (bc, dagger, sac); evaluate {self._name()} with `navpose test --policy "
                              f"{self._name()}`")

    def _check_evaluation(self, subcommand: str) -> None:
        ckpt = self.config[subcommand].get("ckpt_path")
        require_weights(self.model, bool(ckpt), subcommand, self._name())
        if ckpt and Path(ckpt).is_file() and isinstance(self.model, NavPolicyModule):  # before anything is written
            import torch

            info = torch.load(ckpt, map_location="cpu", weights_only=True, mmap=True).get("navpose")
            if isinstance(info, dict):
                self.model.check_checkpoint_generator(info)
        _check_data_size(self.datamodule, self.model)

    def before_test(self) -> None:
        self._check_evaluation("test")

    def before_validate(self) -> None:
        self._check_evaluation("validate")

    def after_fit(self) -> None:
        callback = self.trainer.checkpoint_callback
        if not self.trainer.is_global_zero or callback is None:
            return
        best = getattr(callback, "best_model_path", "") or getattr(callback, "last_model_path", "")
        if best:
            print(f"\ncheckpoint: {best}\n  test it: navpose test --config {Path(best).parents[1] / 'config.yaml'} "
                  f"--ckpt_path {best}")


class NavposeConsole(L.Callback):
    """What ``navpose fit|validate|test`` shows, in whichever process is rank 0 (every launcher: one process,
    ``ddp``, ``ddp_spawn``/``ddp_fork``, torchrun, SLURM).

    Each process runs with navpose's filters of Lightning's notices (:func:`quiet_lightning`): the processes that
    ``ddp_spawn`` starts get them when they unpickle this callback, before Lightning's first notice. At the end
    of a test, rank 0 prints the report's table and files after Lightning's table (under ``ddp_spawn`` the
    launching process never sees the policy's results: the rank-0 process, which wrote them, prints them).
    """

    def __init__(self) -> None:
        self._quiet: contextlib.ExitStack | None = None

    def __getstate__(self) -> dict[str, Any]:
        return {}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self._quiet = None
        self._be_quiet()  # a process of ddp_spawn: Lightning speaks before the first hook

    def _be_quiet(self) -> None:
        if self._quiet is None:
            self._quiet = contextlib.ExitStack()
            self._quiet.enter_context(quiet_lightning())

    def setup(self, trainer: L.Trainer, pl_module: L.LightningModule, stage: str) -> None:
        self._be_quiet()

    def teardown(self, trainer: L.Trainer, pl_module: L.LightningModule, stage: str) -> None:
        if stage == "test" and trainer.is_global_zero:
            print_report(getattr(pl_module, "last_report_paths", None))
        if self._quiet is not None:
            self._quiet.close()
            self._quiet = None


def print_report(paths: Any) -> None:
    """The report's table and files (``paths``: a policy's ``last_report_paths``; nothing when None)."""
    table = getattr(paths, "table", None) if paths is not None else None
    if not table:
        return
    print()
    print(table)
    print("\n(AP values in percent; report.json holds the same APs in percent, *_pct keys, with 95 % intervals)")
    print(f"\nreport: {paths.json}\n        {paths.markdown}")
    for plot in getattr(paths, "plots", []):
        print(f"        {plot}")
    sys.stdout.flush()


def _alias(policy_class: type) -> str:
    path = f"{policy_class.__module__}.{policy_class.__qualname__}"
    for plugin in discover().of_kind("policy"):
        if plugin.class_path == path:
            return plugin.name
    return getattr(policy_class, "policy_name", policy_class.__name__)


def _check_data_size(datamodule: Any, model: Any) -> None:
    """A dataset folder whose images differ from the generator's size: say which option resizes them."""
    from navpose_core.data.datamodule import NavposeDataModule

    if not isinstance(datamodule, NavposeDataModule) or datamodule.image_size is not None:
        return
    size = datamodule.dataset_image_size()
    wanted = int(model.generator.image_size)
    if size != wanted:
        raise ConfigError(f"dataset {datamodule.root} holds {size}x{size} images but the generator renders "
                          f"{wanted}x{wanted}: add --data.image_size {wanted} to resize them as they are read")


def run_lightning_cli(argv: list[str]) -> NavposeCLI:
    parser_kwargs: dict[str, Any] = {"exit_on_error": False}
    parser_kwargs.update({name: {"exit_on_error": False} for name in ("fit", "validate", "test")})
    return NavposeCLI(
        model_class=NavPolicyModule,
        datamodule_class=L.LightningDataModule,
        subclass_mode_model=True,
        subclass_mode_data=True,
        trainer_defaults={**TRAINER_DEFAULTS, "callbacks": [NavposeConsole()]},
        save_config_kwargs={"overwrite": True},
        auto_configure_optimizers=False,
        seed_everything_default=0,
        parser_kwargs=parser_kwargs,
        args=argv,
    )


# ---------------------------------------------------------------------------------------- help
HELP_HEADER = """usage: navpose {command} --generator NAME --policy NAME[+gdN] [--generator.KEY VALUE] [--policy.KEY VALUE]
                    [--trainer.KEY VALUE] [--data.KEY VALUE] [--config FILE] [--ckpt_path CKPT]

  --generator NAME      the generator plugin (navpose plugins list): {generators}
  --policy NAME[+gdN]   the policy plugin: {policies}; NAME+gd adds 10 gradient-descent steps after
                        the policy (the paper's hybrid), NAME+gdN adds N
  --generator.KEY VALUE / --policy.KEY VALUE
                        an option of the chosen plugin; list them with --generator.help NAME /
                        --policy.help NAME, or add --generator NAME --policy NAME to --help
  --data.root DIR       evaluate/train on a dataset folder (navpose data synth) instead of simulator
                        targets; --data.image_size N resizes its images to the generator's N px
"""


def _print_help(command: str, argv: list[str], registry: Registry) -> int:
    """LightningCLI's help, preceded by navpose's options and followed by the chosen plugins' options."""
    names = {"generator": _option_value(argv, "--generator"), "policy": _option_value(argv, "--policy")}
    header = HELP_HEADER.format(command=command, generators=", ".join(registry.names("generator")),
                                policies=", ".join(registry.names("policy")))
    rest = [t for t in argv[1:] if t not in ("-h", "--help")]
    captured = io.StringIO()
    try:
        with contextlib.redirect_stdout(captured), quiet_lightning():
            run_lightning_cli([command, *rewrite_aliases(_data_alias(rest), registry), "--help"])
    except SystemExit:
        pass
    lightning_help = captured.getvalue()
    lightning_help = lightning_help.split("\n\n", 1)[1] if lightning_help.startswith("usage") else lightning_help
    print(header)
    for kind in ("generator", "policy"):
        if names[kind]:
            print(plugin_help(kind, names[kind], {"generator"} if kind == "policy" else set(), registry))
            print()
    print(f"Lightning's options of `navpose {command}` (trainer, data, checkpoints):\n")
    print(lightning_help)
    return 0


def _plugin_help_request(argv: list[str]) -> tuple[str, str] | None:
    """``--policy.help NAME``, ``--model.help NAME`` or ``--generator.help NAME`` (a name or a class path)."""
    for flag, kind in (("--policy.help", "policy"), ("--model.help", "policy"), ("--generator.help", "generator"),
                       ("--model.generator.help", "generator")):
        value = _option_value(argv, flag)
        if value:
            return kind, value
    return None


# ---------------------------------------------------------------------------------------- main
def lightning_main(argv: list[str]) -> int:
    """Run ``navpose fit|validate|test ARGS`` (``argv[0]`` is the subcommand); returns the exit status."""
    command = argv[0]
    registry = discover()
    request = _plugin_help_request(argv)
    if request is not None:
        kind, name = request
        print(plugin_help(kind, name, {"generator"} if kind == "policy" else set(), registry))
        return 0
    if any(t in ("-h", "--help") for t in argv[1:]):
        return _print_help(command, argv, registry)
    printing = any(t == "--print_config" or t.startswith("--print_config=") for t in argv)
    argv = rewrite_config_files(argv, registry)
    argv = [command, *rewrite_aliases(_data_alias(argv[1:]), registry)]
    policy_class, generator_class = _chosen_classes(argv)
    _check_chosen_classes(policy_class, generator_class, registry)
    if command == "fit" and not printing:  # nothing is created here: Lightning makes the folder when it starts
        check_output_dir(_option_value(argv, "--trainer.default_root_dir") or "runs", "--trainer.default_root_dir",
                         MIN_FREE_BYTES)
    argv = _policy_checkpoint(argv, command, policy_class, registry)
    ckpt = _option_value(argv, "--ckpt_path")
    trusted = any(t in ("--weights_only=false", "--weights_only=False") for t in argv) or any(
        a == "--weights_only" and b.lower() == "false" for a, b in zip(argv, argv[1:]))
    if ckpt:
        check_checkpoint_file(ckpt, allow_pickles=trusted, policy_class=policy_class, registry=registry)
    from jsonargparse import ArgumentError
    from lightning.fabric.utilities.exceptions import MisconfigurationException

    try:
        with quiet_lightning(), stop_on_sigterm():
            run_lightning_cli(argv)
    except Terminated:
        print(f"\nstopped by SIGTERM: `navpose {command}` did not finish and wrote no report", file=sys.stderr)
        return 143
    except NavposeError:
        raise
    except ArgumentError as exc:
        raise ConfigError(f"{one_line_parser_error(str(exc))} (see navpose {command} --help)") from None
    except MisconfigurationException as exc:
        raise ConfigError(f"invalid trainer setting: {str(exc).splitlines()[0]}") from None
    except Exception as exc:
        # jsonargparse wraps errors raised while building the model/data ("Does not validate against any of
        # the Union subtypes ..."), burying e.g. "samples_per_round must be > 0" in a long trace: unwrap it.
        cause = _navpose_cause(exc)
        if cause is not None:
            raise cause from None
        misconfigured = _cause_of_type(exc, MisconfigurationException)
        if misconfigured is not None:
            raise ConfigError(f"invalid trainer setting: {str(misconfigured).splitlines()[0]}") from None
        raise
    return 0


def _navpose_cause(exc: BaseException) -> NavposeError | None:
    """The first navpose error in ``exc``'s cause/context chain, if any."""
    found = _cause_of_type(exc, NavposeError)
    return found if isinstance(found, NavposeError) else None


def _cause_of_type(exc: BaseException, kind: type[BaseException]) -> BaseException | None:
    seen: set[int] = set()
    current: BaseException | None = exc
    while current is not None and id(current) not in seen:
        if isinstance(current, kind):
            return current
        seen.add(id(current))
        current = current.__cause__ or current.__context__
    return None
