"""Evaluate several policies on the same targets and write one combined report.

Each policy runs Lightning's test loop on the same data module (same seeded targets), writes its
own report under ``out_dir/<policy>/``, and the combined report (the paper's Table 1 shape, one
column per policy) goes to ``out_dir``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import lightning as L

from navpose_core.policies.base import NavPolicyModule
from navpose_core.policies.reporting import TRANSLATION_THRESHOLDS
from navpose_core.report import PolicyEvaluation, ReportPaths, TrajectoryStrip, format_table, write_report


@dataclass(frozen=True)
class Comparison:
    evaluations: list[PolicyEvaluation]
    paths: ReportPaths
    table: str


def evaluate_policies(policies: Sequence[NavPolicyModule], datamodules: Sequence[L.LightningDataModule],
                      out_dir: str | Path, title: str = "navpose comparison", progress: bool = True,
                      accelerator: str = "auto") -> Comparison:
    """Test every policy on its data module (one per policy, or one shared) and write a combined report."""
    out = Path(out_dir)
    if len(datamodules) == 1:
        datamodules = list(datamodules) * len(policies)
    evaluations: list[PolicyEvaluation] = []
    strips: list[TrajectoryStrip] = []
    for policy, data in zip(policies, datamodules, strict=True):
        policy.report_dir = str(out / policy.display_name)
        trainer = L.Trainer(logger=False, enable_progress_bar=progress, enable_model_summary=False,
                            inference_mode=False, accelerator=accelerator, devices=1,
                            default_root_dir=str(out))
        trainer.test(policy, datamodule=data, verbose=False)
        report = policy.last_report_paths
        evaluations.append(report.evaluation)
        strips.extend(report.strips[:2])
    paths = write_report(evaluations, out, translation_thresholds=TRANSLATION_THRESHOLDS,
                         trajectories=strips or None, title=title)
    table = format_table(evaluations, translation_thresholds=TRANSLATION_THRESHOLDS)
    return Comparison(evaluations, paths, table)
