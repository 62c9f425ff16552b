"""Scripted controllers: they prove the scenarios solvable, give a reference, and teach."""

from agv_torchrl.baselines.planner import PlannerPolicy
from agv_torchrl.baselines.potential_field import PotentialFieldPolicy
from agv_torchrl.baselines.teacher import (
    TEACHER_ACTION_KEY,
    TEACHERS,
    TeacherMix,
    label_teacher_actions,
    make_teacher,
)

__all__ = [
    "TEACHERS",
    "TEACHER_ACTION_KEY",
    "PlannerPolicy",
    "PotentialFieldPolicy",
    "TeacherMix",
    "label_teacher_actions",
    "make_teacher",
]
