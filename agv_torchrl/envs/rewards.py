"""The shaped reward of Eq. 7-12, read as continuous functions (see ``docs/envs/agv.md``).

Per AGV and step, with ``d`` its distance to its target, ``d'`` the same before
the step, and ``o`` the distance to its nearest obstacle or other AGV:

.. code-block:: text

    r = arrival_reward                              if it arrives this step (d <= goal_radius)
      - distance_weight * min(d, pre_arrival_radius)                        (Eq. 9)
      + progress_weight * (d' - d)                                          (departure)
      - collision_penalty                           if o <= collision distance (Eq. 11)
      - proximity_weight * clip((R - o) / (R - c), 0, 1)                    (Eq. 12)

with ``R = pre_collision_radius`` and ``c`` the collision distance. AGVs that
reached their target earlier are parked and get zero reward.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class RewardWeights:
    """Every weight and radius of the reward; the defaults are this package's.

    Examples:
        >>> RewardWeights().arrival_reward
        100.0
    """

    arrival_reward: float = 100.0
    distance_weight: float = 1.0
    pre_arrival_radius: float = 2.0
    progress_weight: float = 10.0
    collision_penalty: float = 10.0
    proximity_weight: float = 1.0
    pre_collision_radius: float = 0.15

    def __post_init__(self) -> None:
        for name in (
            "arrival_reward",
            "distance_weight",
            "progress_weight",
            "collision_penalty",
            "proximity_weight",
        ):
            value = getattr(self, name)
            if not (value >= 0.0 and value < float("inf")):
                raise ValueError(f"{name}={value!r}: expected a finite value >= 0")
        for name in ("pre_arrival_radius", "pre_collision_radius"):
            value = getattr(self, name)
            if not (value > 0.0 and value < float("inf")):
                raise ValueError(f"{name}={value!r}: expected a finite radius > 0")


def agv_reward(
    *,
    distance: torch.Tensor,
    previous_distance: torch.Tensor,
    arrived: torch.Tensor,
    parked: torch.Tensor,
    collided: torch.Tensor,
    nearest_body: torch.Tensor,
    collision_distance: float,
    weights: RewardWeights,
) -> torch.Tensor:
    """Per-AGV reward ``[..., n]`` of one step.

    Args:
        distance: distance to target after the step.
        previous_distance: distance to target before the step.
        arrived: bool, the AGV reached its target at this step.
        parked: bool, the AGV had reached its target before this step.
        collided: bool, the AGV touches an obstacle or another AGV after the step.
        nearest_body: distance to the nearest obstacle or other AGV.
        collision_distance: centre distance at which bodies collide.
        weights: the reward weights.

    Examples:
        >>> z = torch.zeros(1)
        >>> f = torch.zeros(1, dtype=torch.bool)
        >>> r = agv_reward(distance=torch.tensor([0.05]), previous_distance=torch.tensor([0.1]),
        ...                arrived=~f, parked=f, collided=f, nearest_body=torch.tensor([1.0]),
        ...                collision_distance=0.07, weights=RewardWeights())
        >>> round(r.item(), 2)  # 100 - 0.05 + 10 * 0.05
        100.45
    """
    w = weights
    # in place on fresh tensors: a handful of kernels per step
    reward = distance.clamp(max=w.pre_arrival_radius).mul_(-w.distance_weight)
    reward.add_(previous_distance - distance, alpha=w.progress_weight)
    reward.add_(arrived, alpha=w.arrival_reward)
    reward.add_(collided, alpha=-w.collision_penalty)
    # (R - o) / (R - c), clipped to [0, 1]
    ramp = nearest_body.sub(w.pre_collision_radius).div_(
        -max(w.pre_collision_radius - collision_distance, 1e-6)
    )
    reward.add_(ramp.clamp_(0.0, 1.0), alpha=-w.proximity_weight)
    return reward.masked_fill_(parked, 0.0)
