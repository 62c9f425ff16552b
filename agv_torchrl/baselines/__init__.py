"""Scripted controllers: they prove the scenarios solvable and give a reference."""

from agv_torchrl.baselines.potential_field import PotentialFieldPolicy

__all__ = ["PotentialFieldPolicy"]
