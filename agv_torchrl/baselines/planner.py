"""A classical warehouse planner: global paths on the occupancy grid, tracked with the action table.

:class:`PlannerPolicy` is what a warehouse engineer would compare a learned
fleet against. It is built once per layout and runs batched over worlds and AGVs:

1. **Global paths.** The layout's occupancy grid is inflated (a cell is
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

from agv_torchrl.baselines.grid import MOVES, distance_fields
from agv_torchrl.envs.agv_env import AGVEnv
from agv_torchrl.envs.dynamics import unicycle_step
from agv_torchrl.envs.layout import rect_gap
from agv_torchrl.envs.shield import safe_action_mask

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
        self.cell = float(cell_size)

        floor, dev = env.floor, env.device
        layout = floor.layout
        x0, _, _, y1 = layout.bounds
        self.cols, self.rows = round(layout.width / cell_size), round(layout.height / cell_size)
        host = torch.device("cpu")  # the grid is worked out on the host, once
        xs = x0 + (torch.arange(self.cols, device=host) + 0.5) * cell_size
        ys = y1 - (torch.arange(self.rows, device=host) + 0.5) * cell_size
        centres = torch.stack(torch.meshgrid(xs, ys, indexing="xy"), -1)  # [rows, cols, 2]
        inflate = inflation if inflation is not None else 2 * env.collision_distance
        gap = floor.wall_gap(centres.to(dev)).cpu()
        if len(layout.rectangles):
            gap = torch.minimum(gap, rect_gap(centres, layout.rectangles).amin(-1))
        blocked = gap <= inflate
        goals = floor.goal_slots.cpu()
        # each goal's cell: the free cell whose centre is nearest the goal
        free_centres = centres[~blocked]  # [F, 2]
        free_cells = (~blocked).nonzero()  # [F, 2] (row, col)
        nearest = torch.cdist(goals, free_centres).argmin(-1)
        cost = (
            self._lane_costs(floor, centres.to(dev), lane_penalty).cpu() if lane_penalty else None
        )
        fields = distance_fields(blocked, free_cells[nearest].tolist(), cell_size, cost)
        # a blocked cell costs its best neighbour plus a metre: from the blocked margin of
        # a shelf, the way down the field leads out to the free cells first
        for _ in range(8):
            padded = torch.nn.functional.pad(fields, (1, 1, 1, 1), value=math.inf)
            around = torch.stack(
                [
                    padded[:, 1 + dr : 1 + dr + self.rows, 1 + dc : 1 + dc + self.cols]
                    for dr in (-1, 0, 1)
                    for dc in (-1, 0, 1)
                ]
            ).amin(0)
            fields = torch.where(blocked, torch.minimum(fields, around + 1.0), fields)
        # cells still without a value: a cost above any path, so that bilinear values stay finite
        worst = fields[torch.isfinite(fields)].max() + layout.width + layout.height
        self.fields = torch.where(torch.isfinite(fields), fields, worst).to(dev)  # [G, rows, cols]
        self.origin = torch.tensor([x0, y1], device=dev)
        self._blocked = blocked.reshape(-1).to(dev)
        self.sight_clearance = 0.75 * inflate
        steps = [(dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1)]  # staying put included
        self._dr = torch.tensor([dr for dr, _ in steps], device=dev)
        self._dc = torch.tensor([dc for _, dc in steps], device=dev)
        self._sight = torch.tensor([0.25, 0.5, 0.75, 1.0], device=dev)

    @staticmethod
    def _lane_costs(floor, centres: torch.Tensor, penalty: float) -> torch.Tensor:
        """``[8, rows, cols]`` move costs of right-hand traffic: ``1 + penalty`` on the left half.

        A move out of a cell is on the left half of its corridor when the cell is
        nearer the obstacle to the left of the move's direction than the one to
        its right (clearances by the range sensor's rays, up to 2 m).
        """
        cost = []
        for dr, dc in MOVES:
            angle = math.atan2(-dr, dc)  # row -1 is up (+y)
            sides = torch.tensor([angle + math.pi / 2, angle - math.pi / 2], device=centres.device)
            left, right = floor.rays(
                centres, sides.expand(*centres.shape[:-1], 2), max_range=2.0
            ).unbind(-1)
            cost.append(1.0 + penalty * (left < right - 0.02).float())
        return torch.stack(cost)

    def waypoints(self, points: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """``[..., 2]``: the farthest point within ``horizon`` cells along each path that is in sight.

        The path is followed down the goal's distance field from the point's
        cell, a neighbouring cell at a time (the one of the smallest distance:
        steepest descent, which stays at the goal's cell; it enters no blocked
        cell, and leads out of one it starts in). Of its next
        ``horizon`` cells, the farthest whose centre is in sight (the straight
        segment to it keeps more than three quarters of the inflation from
        shelves and walls, checked at four points) is the waypoint, the first one if none
        is; the goal itself once its cell is in sight.
        """
        col = ((points[..., 0] - self.origin[0]) / self.cell).floor().long()
        row = ((self.origin[1] - points[..., 1]) / self.cell).floor().long()
        col = col.clamp(0, self.cols - 1)  # a point off the grid starts from the edge cell
        row = row.clamp(0, self.rows - 1)
        flat = self.fields.view(-1)
        base = goal * (self.rows * self.cols)
        target = self.env_floor.goal_slots[goal]
        path = []
        for _ in range(self.horizon):
            rr = (row.unsqueeze(-1) + self._dr).clamp(0, self.rows - 1)
            cc = (col.unsqueeze(-1) + self._dc).clamp(0, self.cols - 1)
            # steepest descent: the neighbour of the smallest distance (the cell itself at the goal)
            # from a free cell only free cells; from a blocked one, the way out
            cell = rr * self.cols + cc
            into = self._blocked[cell] & ~self._blocked[row * self.cols + col].unsqueeze(-1)
            value = flat[base.unsqueeze(-1) + cell].masked_fill(into, math.inf)
            best = value.argmin(-1, keepdim=True)
            row, col = rr.gather(-1, best).squeeze(-1), cc.gather(-1, best).squeeze(-1)
            centre = torch.stack(
                (
                    self.origin[0] + (col.to(points.dtype) + 0.5) * self.cell,
                    self.origin[1] - (row.to(points.dtype) + 0.5) * self.cell,
                ),
                -1,
            )
            at_goal = (flat[base + row * self.cols + col] <= 0).unsqueeze(-1)
            path.append(torch.where(at_goal, target, centre))
        path = torch.stack(path, -2)  # [..., H, 2]
        along = self._sight.view(-1, *([1] * path.dim()))  # [S, 1, ..., 1]
        samples = points.unsqueeze(-2) + along * (path - points.unsqueeze(-2))  # [S, ..., H, 2]
        clear = self.env_floor.static_gap(samples) > self.sight_clearance  # [S, ..., H]
        seen = clear.all(0)
        # the farthest cell in sight, else the first
        rank = torch.arange(1, self.horizon + 1, device=points.device) * seen
        pick = rank.argmax(-1, keepdim=True)
        return path.gather(-2, pick.unsqueeze(-1).expand(*pick.shape, 2)).squeeze(-2)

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
        goal = torch.cdist(target, self.env_floor.goal_slots).argmin(-1)  # [B, n]
        waypoint = self.waypoints(pos, goal)  # [B, n, 2]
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
        mask = safe_action_mask(**shield, agent_collision_distance=self.agent_collision_distance)
        wide = safe_action_mask(**shield, agent_collision_distance=self.agent_margin)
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
