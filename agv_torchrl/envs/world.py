"""The simulation state of a batch of worlds."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import torch


@dataclass(slots=True)
class World:
    """The simulation state of every world, batch-first.

    Its tensors are never written in place: each step and each reset binds new
    ones, so the env hands them out in its tensordicts without copies (and a
    plain container keeps ``nn.Module.__setattr__`` out of the step).
    """

    CLEARED: ClassVar[tuple[str, ...]] = (
        "speed",
        "steering",
        "reached",
        "collided",
        "stopped",
        "ep_steps",
        "ep_collisions",
        "ep_reward",
    )

    pos: torch.Tensor  # [B, n, 2]
    heading: torch.Tensor  # [B, n]
    speed: torch.Tensor  # [B, n]
    steering: torch.Tensor  # [B, n], bicycle only
    target: torch.Tensor  # [B, n, 2]
    reached: torch.Tensor  # [B, n] bool: parked at its target (1.0 / 0.0 in the infos)
    collided: torch.Tensor  # [B, n] bool, at the last step (1.0 / 0.0 in the infos)
    stopped: torch.Tensor  # [B, n] bool: halted by a collision ("stop" / "terminate")
    obstacles: torch.Tensor  # [B, M, 2], static then moving
    obstacle_vel: torch.Tensor  # [B, M, 2]
    ep_steps: torch.Tensor  # [B, n] float32, whole numbers: the world's step count, per AGV
    ep_collisions: torch.Tensor  # [B, n] float32, whole numbers
    ep_reward: torch.Tensor  # [B, n]
    distance: torch.Tensor  # [B, n]: to the target, at the last observation
    station: torch.Tensor  # [B, n] int64, layouts: the station of the current target
    pick: torch.Tensor  # [B, n] int64, lifelong tasks: the task's pick station
    drop: torch.Tensor  # [B, n] int64, lifelong tasks: the task's drop station
    stage: torch.Tensor  # [B, n] bool, lifelong tasks: the load is picked, on its way to the drop
    tasks_done: torch.Tensor  # [B, n] float32, whole numbers: tasks completed this episode
    hit_static: (
        torch.Tensor
    )  # [B, n] bool, layouts: the last step's collision was a shelf, wall or obstacle
    ep_static: torch.Tensor  # [B, n] float32, whole numbers: such collisions this episode
    ep_stalls: (
        torch.Tensor
    )  # [B, n] float32, whole numbers: steps without forward motion, task held
    dt: float  # the integration step (s), a constant: VMAS's ``world.dt``
