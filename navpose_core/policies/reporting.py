"""Turns a policy module's test results into navpose's report (report.json, report.md, plots)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from navpose_core.metrics.records import TargetRecords
from navpose_core.metrics.thresholds import NORMALISED
from navpose_core.metrics.thresholds import TRANSLATION_THRESHOLDS as _ALL_TRANSLATION_THRESHOLDS
from navpose_core.report import PolicyEvaluation, ReportPaths, TrajectoryStrip, format_table, write_report

TRANSLATION_UNIT = NORMALISED
"""Simulator targets: translation error = |(tx, ty, s) residual| in normalised image units."""
TRANSLATION_THRESHOLDS = {TRANSLATION_UNIT: _ALL_TRANSLATION_THRESHOLDS[TRANSLATION_UNIT]}


@dataclass(frozen=True)
class PolicyReport:
    paths: ReportPaths
    table: str
    evaluation: PolicyEvaluation
    strips: list[TrajectoryStrip]

    @property
    def json(self) -> Path:
        return self.paths.json

    @property
    def markdown(self) -> Path:
        return self.paths.markdown

    @property
    def plots(self) -> list[Path]:
        p = [self.paths.rotation_plot, self.paths.translation_plot, self.paths.trajectories_plot]
        return [x for x in p if x is not None]


def evaluation_of(module: Any, values: dict[str, float], records: TargetRecords) -> PolicyEvaluation:
    gen = module._generator
    return PolicyEvaluation.from_records(module.display_name, str(gen.category), records, TRANSLATION_UNIT,
                                         symmetric=bool(module.prior.symmetric),
                                         seconds_per_image=values["seconds_per_image"],
                                         extra={"generator": type(gen).__name__, "steps": module.steps,
                                                "refine_steps": module.refine_steps})


def strips_of(grid: list[dict[str, torch.Tensor]], label: str, limit: int = 6) -> list[TrajectoryStrip]:
    strips: list[TrajectoryStrip] = []
    for chunk in grid:
        for i in range(chunk["target"].shape[0]):
            frames = [f for f in chunk["frames"][i]]
            strips.append(TrajectoryStrip(chunk["target"][i], frames, f"{label} #{len(strips)}"))
            if len(strips) >= limit:
                return strips
    return strips


def write_policy_report(module: Any, values: dict[str, float], records: TargetRecords,
                        grid: list[dict[str, torch.Tensor]], out_dir: Path) -> PolicyReport:
    evaluation = evaluation_of(module, values, records)
    strips = strips_of(grid, module.display_name)
    paths = write_report([evaluation], out_dir, translation_thresholds=TRANSLATION_THRESHOLDS,
                         trajectories=strips or None, title=f"navpose test: {module.display_name}")
    table = format_table([evaluation], translation_thresholds=TRANSLATION_THRESHOLDS)
    return PolicyReport(paths, table, evaluation, strips)
