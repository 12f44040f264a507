"""Turns a policy's test results into the report files (report.json, report.md, plots)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch


@dataclass
class PolicyReportPaths:
    json: Path
    markdown: Path
    plots: list[Path] = field(default_factory=list)
    table: str = ""


def write_policy_report(module: Any, summary: dict[str, float], rot: np.ndarray, trans: np.ndarray,
                        grid: list[dict[str, torch.Tensor]], out_dir: Path) -> PolicyReportPaths:
    out_dir.mkdir(parents=True, exist_ok=True)
    name = module.display_name
    gen = module._generator
    payload = {"policy": name, "category": gen.category, "generator": type(gen).__name__, "summary": summary}
    json_path = out_dir / "report.json"
    json_path.write_text(json.dumps(payload, indent=2))
    keys = [k for k in summary if k.startswith("AP_") or k.startswith("mean_AP")]
    table = "| metric | " + name + " |\n|---|---|\n" + "\n".join(f"| {k} | {summary[k]:.1f} |" for k in keys)
    md_path = out_dir / "report.md"
    md_path.write_text(table + "\n")
    return PolicyReportPaths(json_path, md_path, [], table)
