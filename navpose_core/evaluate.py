"""Evaluate several policies on ONE target set and write one combined report on their matched targets.

Every policy runs Lightning's test loop on the same data module (the same seeded goal tensor); a costly policy
(GD with 32 starts) may be limited to a prefix of that tensor (``limits={"gd32": 6}``: its first 6 targets,
exactly the others' first 6). Each policy writes its own report under ``out_dir/<policy>/``. The combined report
(the paper's Table 1 shape, one column per policy, with paired differences) goes to ``out_dir`` and holds every
policy on the matched subset only (the targets all of them saw); when some policies saw more, a second combined
report of those policies on their full (shared) set goes to ``out_dir/all_targets/``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import lightning as L

from navpose_core.errors import ConfigError
from navpose_core.metrics.records import shared_indices
from navpose_core.policies.base import NavPolicyModule
from navpose_core.policies.reporting import TRANSLATION_THRESHOLDS
from navpose_core.report import PolicyEvaluation, ReportPaths, TrajectoryStrip, format_table, write_report


@dataclass(frozen=True)
class Comparison:
    """``evaluations`` (every policy on the matched targets), ``paths``/``table`` of that report;
    ``full_*`` the policies that saw the whole set, on it (None when every policy saw the same targets)."""

    evaluations: list[PolicyEvaluation]
    paths: ReportPaths
    table: str
    full_evaluations: list[PolicyEvaluation] | None = None
    full_paths: ReportPaths | None = None
    full_table: str | None = None

    @property
    def matched_targets(self) -> int:
        return self.evaluations[0].n if self.evaluations else 0


def _limited(data: L.LightningDataModule, limit: int | None) -> L.LightningDataModule:
    if limit is None:
        return data
    with_limit = getattr(data, "with_limit", None)
    if with_limit is None:
        raise ConfigError(f"{type(data).__name__} cannot evaluate a prefix of its targets (no with_limit); "
                          "drop the limit or use SimulatorTargets")
    return with_limit(limit)


def evaluate_policies(policies: Sequence[NavPolicyModule], data: L.LightningDataModule, out_dir: str | Path,
                      title: str = "navpose comparison", progress: bool = True, accelerator: str = "auto",
                      limits: Mapping[str, int] | None = None) -> Comparison:
    """Test every policy on ``data`` (``limits``: display name -> number of leading targets) and report."""
    if isinstance(data, Sequence):
        raise ConfigError("evaluate_policies takes ONE data module: every policy of a comparison sees the same "
                          "targets (use limits={name: k} to test a costly policy on the first k of them)")
    limits = dict(limits or {})
    unknown = sorted(set(limits) - {p.display_name for p in policies})
    if unknown:
        raise ConfigError(f"limits name no policy of this comparison: {unknown}; policies: "
                          f"{[p.display_name for p in policies]}")
    out = Path(out_dir)
    evaluations: list[PolicyEvaluation] = []
    strips: list[TrajectoryStrip] = []
    for policy in policies:
        policy.report_dir = str(out / policy.display_name)
        trainer = L.Trainer(logger=False, enable_progress_bar=progress, enable_model_summary=False,
                            inference_mode=False, accelerator=accelerator, devices=1,
                            default_root_dir=str(out))
        trainer.test(policy, datamodule=_limited(data, limits.get(policy.display_name)), verbose=False)
        report = policy.last_report_paths
        evaluations.append(report.evaluation)
        strips.extend(report.strips[:2])
    records = [ev.records for ev in evaluations]
    if any(r is None for r in records):
        raise ConfigError("a policy's report has no per-target records; the comparison needs them to match targets")
    matched = shared_indices(*records)  # type: ignore[arg-type]
    if len(matched) == 0:
        raise ConfigError("the policies of this comparison share no target; give them the same data module")
    on_matched = [ev.restricted_to(matched) for ev in evaluations]
    paths = write_report(on_matched, out, translation_thresholds=TRANSLATION_THRESHOLDS,
                         trajectories=strips or None, title=f"{title} ({len(matched)} matched targets)")
    table = format_table(on_matched, translation_thresholds=TRANSLATION_THRESHOLDS)
    full = [ev for ev in evaluations if ev.n > len(matched)]
    if not full:
        return Comparison(on_matched, paths, table)
    full_shared = shared_indices(*(ev.records for ev in full))  # type: ignore[misc]
    full = [ev.restricted_to(full_shared) for ev in full]
    full_paths = write_report(full, out / "all_targets", translation_thresholds=TRANSLATION_THRESHOLDS,
                              title=f"{title} ({len(full_shared)} targets; policies limited to fewer left out)")
    full_table = format_table(full, translation_thresholds=TRANSLATION_THRESHOLDS)
    return Comparison(on_matched, paths, table, full, full_paths, full_table)
