"""Analysis of finished runs from their saved files only: the sweep report and its figures."""

from agv_torchrl.analysis.marl_eval import marl_eval_data, write_marl_eval
from agv_torchrl.analysis.report import convergence, find_runs, mean_ci, write_report
from agv_torchrl.analysis.rliable_stats import compute_stats

__all__ = [
    "compute_stats",
    "convergence",
    "find_runs",
    "marl_eval_data",
    "mean_ci",
    "write_marl_eval",
    "write_report",
]
