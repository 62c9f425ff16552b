"""A one-step safety shield: which rows of the action table lead to a collision-free pose.

For every AGV and every action ``a`` of the table, the next pose is predicted
with the env's own motion model; the action is *safe* when that pose keeps
more than the collision distance from

* every static obstacle (exact: they do not move), and with a layout every
  shelf and the floor's walls (exact: the distance to their surface),
* every moving obstacle at its next position (``position + velocity dt``: a
  bounce off the arena wall within the step is not predicted),
* every other AGV at its predicted next position (its current speed along its
  current heading; a parked AGV stays where it is).

When no action is safe (an AGV already touching something, or boxed in by
moving bodies), the actions that keep clear of the static obstacles are
allowed; if none does either, the actions that leave the most room to the
nearest static obstacle. So the mask never forbids every action (TorchRL's
masked distributions need at least one), and it never allows an action into
a static obstacle while a safe one exists.

What it cannot prevent: a collision caused by another AGV's (or a moving
obstacle's) change of course within the step, contacts between poses (the
check is at the end of the step, not along the path; at 0.5 m/s and
``dt = 0.1`` a step is 0.05 m, shorter than the default 0.07 m collision
distance, so a body cannot be jumped over), and situations in which every
action collides.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING

import torch

from agv_torchrl.envs.dynamics import bicycle_step, unicycle_step

if TYPE_CHECKING:
    from agv_torchrl.envs.agv_env import AGVEnv
    from agv_torchrl.envs.floor import Floor

#: Device types on which a branch may read a tensor on the host (cheap there);
#: elsewhere the shield computes what such a branch would skip.
HOST_BRANCHES = ("cpu",)


def safe_action_mask_of(env: AGVEnv) -> torch.Tensor:
    """:func:`safe_action_mask` for the current state of ``env``'s worlds ``[B, n, A]``.

    ``AGVEnv(action_mask=True)`` publishes it as ``("agents", "action_mask")``.

    Examples:
        >>> from agv_torchrl.envs import AGVEnv
        >>> env = AGVEnv(num_envs=4, n_agents=2, seed=0, action_mask=True)
        >>> mask = env.reset()["agents", "action_mask"]
        >>> mask.shape, mask.dtype, bool(mask.any(-1).all())
        (torch.Size([4, 2, 10]), torch.bool, True)
    """
    w = env._world
    return safe_action_mask(
        position=w.pos,
        heading=w.heading,
        speed=w.speed,
        parked=w.reached,
        obstacles=w.obstacles,
        obstacle_velocity=w.obstacle_vel,
        n_static=env.n_obstacles,
        action_table=env.action_table,
        dt=env.dt,
        collision_distance=env.collision_distance,
        agent_collision_distance=env.agent_collision_distance,
        kinematics=env.kinematics,
        steering=w.steering,
        wheelbase=env.wheelbase,
        max_steering=env.max_steering,
        floor=env.floor,
    )


def safe_action_mask(
    *,
    position: torch.Tensor,
    heading: torch.Tensor,
    speed: torch.Tensor,
    parked: torch.Tensor,
    obstacles: torch.Tensor,
    obstacle_velocity: torch.Tensor,
    n_static: int,
    action_table: torch.Tensor,
    dt: float,
    collision_distance: float,
    agent_collision_distance: float,
    kinematics: str = "unicycle",
    steering: torch.Tensor | None = None,
    wheelbase: float = 0.25,
    max_steering: float = 0.785,
    floor: Floor | None = None,
) -> torch.Tensor:
    """``[B, n, A]`` bool: the actions whose next pose is collision-free (see the module).

    Args:
        position: ``[B, n, 2]`` AGV positions.
        heading: ``[B, n]`` headings.
        speed: ``[B, n]`` current speeds (to predict the other AGVs).
        parked: ``[B, n]`` bool, AGVs parked at their targets (every action allowed:
            the env keeps them still).
        obstacles: ``[B, M, 2]`` obstacle positions, the ``n_static`` static ones first.
        obstacle_velocity: ``[B, M, 2]`` their velocities.
        n_static: how many of the obstacles are static.
        action_table: ``[A, 2]`` (speed, angular velocity or steering rate) rows.
        dt: step length.
        collision_distance: AGV-obstacle centre distance of a collision.
        agent_collision_distance: AGV-AGV centre distance of a collision.
        kinematics: ``"unicycle"`` or ``"bicycle"`` (then ``steering`` is needed).
        floor: the shelves and walls of a layout (:class:`~agv_torchrl.envs.floor.Floor`),
            static obstacles as well.

    Examples:
        >>> table = torch.tensor([[0.5, 0.0], [0.0, 1.0]])   # ahead, or turn on the spot
        >>> mask = safe_action_mask(
        ...     position=torch.zeros(1, 1, 2), heading=torch.zeros(1, 1), speed=torch.zeros(1, 1),
        ...     parked=torch.zeros(1, 1, dtype=torch.bool),
        ...     obstacles=torch.tensor([[[0.1, 0.0]]]), obstacle_velocity=torch.zeros(1, 1, 2),
        ...     n_static=1, action_table=table, dt=0.1,
        ...     collision_distance=0.07, agent_collision_distance=0.07)
        >>> mask.tolist()  # driving ahead ends 0.05 m from the obstacle
        [[[False, True]]]
    """
    return safe_action_masks(
        position=position,
        heading=heading,
        speed=speed,
        parked=parked,
        obstacles=obstacles,
        obstacle_velocity=obstacle_velocity,
        n_static=n_static,
        action_table=action_table,
        dt=dt,
        collision_distance=collision_distance,
        agent_collision_distances=(agent_collision_distance,),
        kinematics=kinematics,
        steering=steering,
        wheelbase=wheelbase,
        max_steering=max_steering,
        floor=floor,
    )[0]


def safe_action_masks(
    *,
    position: torch.Tensor,
    heading: torch.Tensor,
    speed: torch.Tensor,
    parked: torch.Tensor,
    obstacles: torch.Tensor,
    obstacle_velocity: torch.Tensor,
    n_static: int,
    action_table: torch.Tensor,
    dt: float,
    collision_distance: float,
    agent_collision_distances: Sequence[float],
    kinematics: str = "unicycle",
    steering: torch.Tensor | None = None,
    wheelbase: float = 0.25,
    max_steering: float = 0.785,
    floor: Floor | None = None,
) -> list[torch.Tensor]:
    """:func:`safe_action_mask` for each of several AGV-AGV collision distances, at once.

    The next poses, the distances to the static and moving obstacles, the
    shelves and walls and the other AGVs are worked out once; each mask is
    bit for bit the one ``safe_action_mask`` gives for its distance (tested).
    (:class:`~agv_torchrl.baselines.planner.PlannerPolicy` asks for two: the
    collision distance, and with a step of margin.) The arguments are
    :func:`safe_action_mask`'s, with ``agent_collision_distances`` in place of
    its one ``agent_collision_distance``; one mask per distance, in order.
    """
    B, n = heading.shape
    table = action_table.to(position.dtype)
    v, w = table[:, 0], table[:, 1]  # [A]
    pos, th = position.unsqueeze(-2), heading.unsqueeze(-1)  # [B, n, 1, 2], [B, n, 1]
    if kinematics == "unicycle":
        nxt, _ = unicycle_step(pos, th, v, w, dt)  # [B, n, A, 2]
    else:
        nxt, _, _ = bicycle_step(pos, th, steering.unsqueeze(-1), v, w, dt, wheelbase, max_steering)
    nxt = nxt.expand(B, n, table.shape[0], 2)

    static = obstacles[:, :n_static]
    static_gap = _gaps(nxt, static)  # [B, n, A, S]
    if floor is not None:  # shelves and walls count as one more static obstacle
        static_gap = torch.cat((static_gap, floor.static_gap(nxt).unsqueeze(-1)), -1)
    clear_static = (static_gap > collision_distance).all(-1)
    moving = obstacles[:, n_static:] + obstacle_velocity[:, n_static:] * dt
    clear_moving = (_gaps(nxt, moving) > collision_distance).all(-1)
    safe = clear_static & clear_moving
    gap = None
    if n > 1:
        others, _ = unicycle_step(position, heading, speed.masked_fill(parked, 0.0), 0 * speed, dt)
        gap = _gaps(nxt, others)  # [B, n, A, n]
        gap = gap.masked_fill(torch.eye(n, dtype=torch.bool, device=gap.device)[:, None], torch.inf)
    masks = []
    for distance in agent_collision_distances:
        mask = safe if gap is None else safe & (gap > distance).all(-1)
        masks.append(_with_fallback(mask, static_gap, clear_static) | parked.unsqueeze(-1))
    return masks


def _with_fallback(
    safe: torch.Tensor, static_gap: torch.Tensor, clear_static: torch.Tensor
) -> torch.Tensor:
    """``safe``, with at least one action allowed per AGV (see the module)."""
    # on the CPU only when needed, on a GPU always (the same result, without a host
    # round trip)
    none = ~safe.any(-1, keepdim=True)
    if safe.device.type not in HOST_BRANCHES or bool(none.any()):
        room = (
            static_gap.amin(-1)
            if static_gap.shape[-1]
            else torch.full(safe.shape, torch.inf, device=safe.device)
        )
        best = room >= room.amax(-1, keepdim=True)
        fallback = torch.where(clear_static.any(-1, keepdim=True), clear_static, best)
        safe = torch.where(none, fallback, safe)
    return safe


def _gaps(points: torch.Tensor, bodies: torch.Tensor) -> torch.Tensor:
    """Distances ``[B, n, A, K]`` from candidate poses ``[B, n, A, 2]`` to bodies ``[B, K, 2]``."""
    if bodies.shape[1] == 0:
        return points.new_full((*points.shape[:-1], 0), torch.inf)
    diff = points.unsqueeze(-2) - bodies[:, None, None]
    return diff.norm(dim=-1)
