"""The evaluation report of ``navpose test`` and ``navpose score``: JSON, Markdown and plots."""

from navpose_core.report.evaluation import PolicyEvaluation, TrajectoryStrip
from navpose_core.report.writer import ReportPaths, format_table, summarize_evaluations, write_report

__all__ = ["PolicyEvaluation", "TrajectoryStrip", "ReportPaths", "format_table", "summarize_evaluations", "write_report"]
