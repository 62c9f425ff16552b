"""Scripted controllers: they prove the scenarios solvable and give a reference."""

from agv_torchrl.baselines.planner import PlannerPolicy
from agv_torchrl.baselines.potential_field import PotentialFieldPolicy

__all__ = ["PlannerPolicy", "PotentialFieldPolicy"]
