"""Analysis of finished runs from their saved files only: the sweep report and its figures."""

from agv_torchrl.analysis.report import convergence, find_runs, mean_ci, write_report

__all__ = ["convergence", "find_runs", "mean_ci", "write_report"]
