"""LightningCLI for ``navpose fit|validate|test`` (the arguments arrive with plugin aliases resolved)."""

from __future__ import annotations

from typing import Any

import lightning as L
from lightning.pytorch.cli import LightningCLI

from navpose_core.policies.base import NavPolicyModule

TRAINER_DEFAULTS: dict[str, Any] = {
    "max_epochs": 10,
    "reload_dataloaders_every_n_epochs": 1,  # DAgger/BC rounds: the grown aggregate is used in the next epoch
    "inference_mode": False,  # gradient descent differentiates through the generator at test time
    "log_every_n_steps": 10,
    "default_root_dir": "runs",
    "deterministic": "warn",
    "use_distributed_sampler": False,  # DAgger data is per rank; simulator targets shard themselves by rank
}


class NavposeCLI(LightningCLI):
    """LightningCLI over navpose policy modules and data modules (simulator targets by default)."""

    def parse_arguments(self, parser: Any, args: Any) -> None:
        self._navpose_args = args
        super().parse_arguments(parser, args)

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
        parser.set_defaults({"data": {"class_path": "navpose_core.data.simulator.SimulatorTargets"}})

    def _add_subcommands(self, parser: Any, **kwargs: Any) -> None:
        super()._add_subcommands(parser, **kwargs)
        for name, sub in self._subcommand_parsers.items():
            try:  # --ckpt_path files are loaded safely (no arbitrary unpickling) unless the user says otherwise
                sub.set_defaults({"weights_only": True})
            except Exception:  # a Lightning without the option
                pass

    def after_test(self) -> None:
        model = self.model
        paths = getattr(model, "last_report_paths", None)
        table = getattr(paths, "table", None) if paths is not None else None
        if table and self.trainer.is_global_zero:
            print()
            print(table)
            print(f"\nreport: {paths.json}\n        {paths.markdown}")
            for plot in getattr(paths, "plots", []):
                print(f"        {plot}")


def run_lightning_cli(argv: list[str]) -> NavposeCLI:
    return NavposeCLI(
        model_class=NavPolicyModule,
        datamodule_class=L.LightningDataModule,
        subclass_mode_model=True,
        subclass_mode_data=True,
        trainer_defaults=TRAINER_DEFAULTS,
        save_config_kwargs={"overwrite": True},
        auto_configure_optimizers=False,
        seed_everything_default=0,
        args=argv,
    )
