"""A classical warehouse planner: global paths on the occupancy grid, tracked with the action table.

:class:`PlannerPolicy` is what a warehouse engineer would compare a learned
fleet against. It is built once per layout and runs batched over worlds and AGVs:

1. **Global paths** (:class:`~agv_torchrl.envs.routes.Routes`, shared with the
   env's ``path_hint``). The layout's occupancy grid is inflated (a cell is
   blocked when its centre is within ``inflation``, twice the collision
   distance by default, of a shelf or a wall), and a distance field is computed for every goal slot of the stations
   (:func:`~agv_torchrl.baselines.grid.distance_fields`: 8-connected shortest
   paths, no corner cutting; a blocked cell costs a metre more than its best
   neighbour, so that the way down the field leads out of a shelf's margin).
   Traffic keeps right: a move on the left half of its corridor (the cell is
   nearer the obstacle to the left of the move than the one to its right)
   costs ``1 + lane_penalty`` times its length, so that paths run in two lanes
   and AGVs meeting in an aisle are already on their own sides.
2. **Tracking** (pure pursuit). Each AGV's waypoint is the farthest of the
   next ``horizon`` cells of its path (down its goal's field) that it can see
   (the straight segment keeps clear of shelves and walls). For
   every row of the action table the next pose is predicted, and the action
   scores the time still to go from there (the distance to the waypoint at top
   speed plus the bearing to it at the top turn rate), plus a repulsion from
   the other AGVs within ``influence_radius`` of the next pose.
3. **Avoidance.** Actions are restricted to the safety shield's mask
   (:func:`~agv_torchrl.envs.shield.safe_action_mask`: no next pose within the
   collision distance of a shelf, a wall, an obstacle or another AGV's
   predicted pose, and where possible a step at top speed more from the other
   AGVs, which may start moving towards it), and AGVs yield by priority: an AGV whose best move ends
   within ``yield_radius`` of a higher-priority AGV (lower index) that is
   moving turns on the spot instead, which breaks the symmetric stand-offs of
   two AGVs meeting head-on. An AGV the shield leaves only turns on the spot
   turns to where a step at top speed would keep the most room from shelves
   and walls, which gets it out of the corners pursuit can lead into.

It reads the ground truth the env writes (``("agents", "info")`` and
``("obstacles", "position")``): it is a centralised planner that knows where
every AGV is, as a fleet manager does. It plans for goal slots only (the
targets of ``AGVEnv(layout=...)``), and handles the unicycle model.
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

from agv_torchrl.envs.agv_env import AGVEnv
from agv_torchrl.envs.dynamics import unicycle_step
from agv_torchrl.envs.routes import Routes
from agv_torchrl.envs.shield import safe_action_masks

__all__ = ["PlannerPolicy"]


class PlannerPolicy(TensorDictModuleBase):
    """Grid distance fields to the goal slots, tracked under the safety shield (see the module).

    Args:
        env: an :class:`~agv_torchrl.envs.AGVEnv` with a layout, discrete actions,
            unicycle kinematics.
        cell_size: the occupancy grid's cell (m).
        inflation: cells whose centre is this close to a shelf or wall are
            blocked for the paths (default: twice the collision distance, so that
            paths keep clear of shelf corners).
        horizon: how many cells along its path an AGV looks for its waypoint.
        influence_radius: other AGVs nearer than this to the next pose repel.
        repulsion_weight: weight of that repulsion (metres of path per unit).
        yield_radius: a lower-priority AGV does not move within this distance
            of a moving higher-priority one.
        keep_right: with another AGV within ``pass_radius`` ahead, the waypoint
            moves right by this share of its distance.
        pass_radius: see ``keep_right``.
        lane_penalty: the extra cost of a move on the left half of a corridor.
        action_key: where the action is written.

    Examples:
        >>> from agv_torchrl.envs import AGVEnv
        >>> env = AGVEnv(num_envs=8, n_agents=1, n_obstacles=0, n_moving_obstacles=0,
        ...              layout="warehouse_small", max_steps=150, seed=0,
        ...              terminate_on_completion=False)
        >>> td = env.rollout(150, PlannerPolicy(env), break_when_any_done=False)
        >>> td["next", "agents", "info", "reached"][:, -1].mean().item()  # every AGV arrived
        1.0
    """

    def __init__(
        self,
        env: AGVEnv,
        *,
        cell_size: float = 0.1,
        inflation: float | None = None,
        horizon: int = 8,
        influence_radius: float = 0.2,
        repulsion_weight: float = 0.5,
        yield_radius: float = 0.15,
        keep_right: float = 0.5,
        pass_radius: float = 0.4,
        lane_penalty: float = 3.0,
        action_key: NestedKey = ("agents", "action"),
    ) -> None:
        super().__init__()
        if env.floor is None:
            raise ValueError(
                "PlannerPolicy plans on a layout's grid: build the env with layout=... "
                "(PotentialFieldPolicy drives the open arena)"
            )
        if env.continuous_actions:
            raise ValueError("continuous_actions=True: PlannerPolicy picks table rows")
        if env.kinematics != "unicycle":
            raise ValueError(f"kinematics={env.kinematics!r}: PlannerPolicy models the unicycle")
        for name, value in (
            ("cell_size", cell_size),
            ("influence_radius", influence_radius),
            ("yield_radius", yield_radius),
        ):
            if not (value > 0 and math.isfinite(value)):
                raise ValueError(f"{name}={value!r}: expected a positive finite number")
        self.env_floor = env.floor
        self.in_keys = [("agents", "info"), ("obstacles", "position")]
        self.out_keys = [action_key]
        self.table = env.action_table
        self.dt = env.dt
        self.categorical = env.categorical_actions
        self.collision_distance = env.collision_distance
        self.agent_collision_distance = env.agent_collision_distance
        self.agent_margin = (
            env.agent_collision_distance + float(env.action_table[:, 0].max()) * env.dt
        )
        self.n_static = env.n_obstacles
        if not (isinstance(horizon, int) and horizon >= 1):
            raise ValueError(f"horizon={horizon!r}: expected an integer >= 1")
        self.horizon = horizon
        self.max_speed = float(env.action_table[:, 0].max())
        self.max_angular_speed = float(env.action_table[:, 1].abs().max())
        self.influence_radius = influence_radius
        self.repulsion_weight = repulsion_weight
        self.yield_radius = yield_radius
        self.keep_right = keep_right
        self.pass_radius = pass_radius

        inflate = inflation if inflation is not None else 2 * env.collision_distance
        shared = env.routes  # the path hint's routes: the same ones if built alike
        if shared is not None and (
            shared.cell,
            shared.inflation,
            shared.lane_penalty,
            shared.horizon,
        ) == (float(cell_size), float(inflate), float(lane_penalty), horizon):
            self.routes = shared
        else:
            self.routes = Routes(
                env.floor,
                cell_size=cell_size,
                inflation=inflate,
                lane_penalty=lane_penalty,
                horizon=horizon,
                device=env.device,
            )

    def waypoints(self, points: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """``[..., 2]``: each AGV's waypoint on its goal's route (:meth:`Routes.waypoints`)."""
        return self.routes.waypoints(points, goal)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        info = tensordict.get(("agents", "info"))
        obstacles = tensordict.get(("obstacles", "position"))
        pos, heading, speed = info.get("position"), info.get("heading"), info.get("speed")
        target = info.get("target")
        parked = info.get("reached") > 0.5
        batch = pos.shape[:-2]
        if len(batch) != 1:  # a single world, or a [B, T] batch: flattened to [B', n]
            flat = tensordict.reshape(-1) if len(batch) else tensordict.unsqueeze(0)
            self.forward(flat)
            action = flat.get(self.out_keys[0])
            tensordict.set(self.out_keys[0], action.reshape(*batch, *action.shape[1:]))
            return tensordict
        # the env's path hint asked for the same state's waypoints: worked out once
        waypoint = self.routes.waypoints_to(pos, target)  # [B, n, 2]
        n = pos.shape[-2]
        if n > 1 and self.keep_right:
            # keep right: with another AGV near and ahead, steer a little to the right of
            # the waypoint, so that two AGVs meeting pass each other on their right
            rel = pos[:, None, :, :] - pos[:, :, None, :]  # [B, i, j, 2]: j seen from i
            ahead = rel[..., 0] * heading.cos()[..., None] + rel[..., 1] * heading.sin()[..., None]
            close = rel.norm(dim=-1) < self.pass_radius
            close = close & (ahead > 0) & ~torch.eye(n, dtype=torch.bool, device=pos.device)
            meet = close.any(-1, keepdim=True)  # [B, n, 1]
            offset = waypoint - pos
            right = torch.stack((offset[..., 1], -offset[..., 0]), -1)
            waypoint = torch.where(meet, waypoint + self.keep_right * right, waypoint)
        waypoint = waypoint.unsqueeze(-2)  # [B, n, 1, 2]
        v, w = self.table[:, 0], self.table[:, 1]
        nxt, nxt_heading = unicycle_step(pos.unsqueeze(-2), heading.unsqueeze(-1), v, w, self.dt)
        # time to go from the next pose: drive the distance, turn the bearing
        offset = waypoint - nxt
        bearing = torch.atan2(offset[..., 1], offset[..., 0]) - nxt_heading
        bearing = torch.atan2(bearing.sin(), bearing.cos())
        score = offset.norm(dim=-1) / self.max_speed + bearing.abs() / self.max_angular_speed

        if n > 1:
            gaps = (nxt.unsqueeze(-2) - pos[:, None, None]).norm(dim=-1)  # [B, n, A, n]
            eye = torch.eye(n, dtype=torch.bool, device=pos.device)[:, None]
            gaps = gaps.masked_fill(eye, math.inf)
            R = self.influence_radius
            push = ((R - gaps).clamp_min(0) / R) ** 2
            score = score + self.repulsion_weight * push.sum(-1)
        shield = dict(
            position=pos,
            heading=heading,
            speed=speed,
            parked=parked,
            obstacles=obstacles,
            obstacle_velocity=torch.zeros_like(obstacles),
            n_static=self.n_static,
            action_table=self.table,
            dt=self.dt,
            collision_distance=self.collision_distance,
            floor=self.env_floor,
        )
        # the shield predicts the other AGVs at their current speed; one that starts moving
        # towards this one closes a step more: keep that step of margin where possible
        mask, wide = safe_action_masks(
            **shield, agent_collision_distances=(self.agent_collision_distance, self.agent_margin)
        )
        mask = torch.where((wide & mask).any(-1, keepdim=True), wide & mask, mask)
        if n > 1:
            # priority: an AGV yields (turns on the spot) where its move would end near a
            # moving AGV of lower index
            moving = (speed > 0) & ~parked
            higher = torch.ones(n, n, dtype=torch.bool, device=pos.device).tril(-1)  # j < i
            near = (gaps <= self.yield_radius) & (higher[:, None] & moving[:, None, None, :])
            still = v == 0
            yields = near.any(-1) & ~still  # [B, n, A]: moves that would not yield
            mask = torch.where((mask & ~yields).any(-1, keepdim=True), mask & ~yields, mask)
        # boxed in (no move allowed, only turns on the spot): turn to where a step at
        # top speed would keep the most room from shelves and walls
        moves = v > 0
        boxed = ~(mask & moves).any(-1, keepdim=True)
        probe = nxt + self.max_speed * self.dt * torch.stack(
            (nxt_heading.cos(), nxt_heading.sin()), -1
        )
        score = torch.where(boxed, -self.env_floor.static_gap(probe), score)
        choice = score.masked_fill(~mask, math.inf).argmin(-1)
        if self.categorical:
            action = choice
        else:
            action = torch.nn.functional.one_hot(choice, self.table.shape[0]).to(pos.dtype)
        tensordict.set(self.out_keys[0], action)
        return tensordict
