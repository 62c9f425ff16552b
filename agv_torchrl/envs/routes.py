"""Shortest routes to every goal slot of a warehouse floor, and the waypoints along them.

:class:`Routes` is built once per layout: the occupancy grid is inflated (a
cell is blocked when its centre is within ``inflation`` of a shelf or a wall),
and a distance field is computed for every goal slot of the stations
(:func:`~agv_torchrl.envs.grid.distance_fields`: 8-connected shortest paths,
no corner cutting; a blocked cell costs a metre more than its best neighbour,
so that the way down the field leads out of a shelf's margin). Traffic keeps
right: a move on the left half of its corridor (the cell is nearer the
obstacle to the left of the move than the one to its right) costs
``1 + lane_penalty`` times its length, so that routes run in two lanes.

:meth:`Routes.waypoints` follows the field from any points, batched. The
warehouse planner (:class:`~agv_torchrl.baselines.PlannerPolicy`) tracks these
waypoints; ``AGVEnv(path_hint=True)`` writes the next one into each AGV's
observation, as learned path finders such as Follower give their policy the
route a search planner would take.
"""

from __future__ import annotations

import math

import torch

from agv_torchrl.envs.floor import Floor
from agv_torchrl.envs.grid import MOVES, distance_fields
from agv_torchrl.envs.layout import rect_gap

__all__ = ["Routes"]


class Routes:
    """Distance fields to a floor's goal slots on its inflated grid, and waypoints along them.

    Args:
        floor: the env's :class:`~agv_torchrl.envs.floor.Floor`.
        cell_size: the occupancy grid's cell (m).
        inflation: cells whose centre is this close to a shelf or wall are blocked.
        lane_penalty: the extra cost of a move on the left half of a corridor.
        horizon: how many cells along its route a waypoint may lie.
        device: where the fields live (the grid is worked out on the host, once).

    Examples:
        >>> from agv_torchrl.envs import AGVEnv
        >>> env = AGVEnv(num_envs=2, n_agents=4, n_obstacles=0, n_moving_obstacles=0,
        ...              layout="warehouse_small", tasks="lifelong", seed=0)
        >>> routes = Routes(env.floor, inflation=0.14)
        >>> w = env._world
        >>> routes.waypoints(w.pos, routes.goal_of(w.target)).shape
        torch.Size([2, 4, 2])
    """

    def __init__(
        self,
        floor: Floor,
        *,
        cell_size: float = 0.1,
        inflation: float,
        lane_penalty: float = 3.0,
        horizon: int = 8,
        device: torch.device | str | None = None,
    ) -> None:
        for name, value in (("cell_size", cell_size), ("inflation", inflation)):
            if not (value > 0 and math.isfinite(value)):
                raise ValueError(f"{name}={value!r}: expected a positive finite number")
        if not (isinstance(horizon, int) and horizon >= 1):
            raise ValueError(f"horizon={horizon!r}: expected an integer >= 1")
        if not (lane_penalty >= 0 and math.isfinite(lane_penalty)):
            raise ValueError(f"lane_penalty={lane_penalty!r}: expected a finite value >= 0")
        dev = torch.device(device) if device is not None else floor.goal_slots.device
        self.floor = floor
        self.cell = float(cell_size)
        self.inflation = float(inflation)
        self.lane_penalty = float(lane_penalty)
        self.horizon = horizon
        layout = floor.layout
        x0, _, _, y1 = layout.bounds
        self.cols, self.rows = round(layout.width / cell_size), round(layout.height / cell_size)
        host = torch.device("cpu")
        xs = x0 + (torch.arange(self.cols, device=host) + 0.5) * cell_size
        ys = y1 - (torch.arange(self.rows, device=host) + 0.5) * cell_size
        centres = torch.stack(torch.meshgrid(xs, ys, indexing="xy"), -1)  # [rows, cols, 2]
        gap = floor.wall_gap(centres.to(dev)).cpu()
        if len(layout.rectangles):
            gap = torch.minimum(gap, rect_gap(centres, layout.rectangles).amin(-1))
        blocked = gap <= inflation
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
        #: ``[G, rows, cols]`` route lengths (m) to each goal slot
        self.fields = torch.where(torch.isfinite(fields), fields, worst).to(dev)
        self.origin = torch.tensor([x0, y1], device=dev)
        self.blocked = blocked.reshape(-1).to(dev)
        self.goal_slots = floor.goal_slots.to(dev)
        self.sight_clearance = 0.75 * inflation
        steps = [(dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1)]  # staying put included
        self._dr = torch.tensor([dr for dr, _ in steps], device=dev)
        self._dc = torch.tensor([dc for _, dc in steps], device=dev)
        self._sight = torch.tensor([0.25, 0.5, 0.75, 1.0], device=dev)
        #: ``[G * rows * cols, horizon]`` the next ``horizon`` cells down each goal's field
        #: from each cell (steepest descent, see :meth:`waypoints`), worked out once
        self.paths = self._descent_paths()
        self._centres: dict[torch.dtype, torch.Tensor] = {}  # [rows * cols, 2] per dtype
        self._last: tuple | None = None  # see waypoints_to

    @staticmethod
    def _lane_costs(floor: Floor, centres: torch.Tensor, penalty: float) -> torch.Tensor:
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

    def _descent_paths(self) -> torch.Tensor:
        """``[G * rows * cols, horizon]`` (int32): each cell's next ``horizon`` cells to each goal.

        A step goes to the neighbouring cell (or the cell itself: the nine of
        ``_dr, _dc`` in order) of the smallest distance to the goal, the first
        of equal ones; from a free cell only free cells, from a blocked one the
        way out.
        """
        rows, cols, dev = self.rows, self.cols, self.fields.device
        row = torch.arange(rows, device=dev).repeat_interleave(cols).unsqueeze(-1)  # [C, 1]
        col = torch.arange(cols, device=dev).repeat(rows).unsqueeze(-1)
        rr = (row + self._dr).clamp(0, rows - 1)
        cc = (col + self._dc).clamp(0, cols - 1)
        around = rr * cols + cc  # [C, 9]
        into = self.blocked[around] & ~self.blocked.unsqueeze(-1)
        fields = self.fields.view(self.fields.shape[0], -1)  # [G, C]
        value = fields[:, around].masked_fill(into, math.inf)  # [G, C, 9]
        step = around.gather(-1, value.argmin(-1).T).T  # [G, C]: the next cell
        step = step + torch.arange(len(fields), device=dev).unsqueeze(-1) * (rows * cols)
        step = step.reshape(-1)  # flat [G * C], into the same flat index
        path = [step]
        for _ in range(self.horizon - 1):
            path.append(step[path[-1]])
        cells = torch.stack(path, -1) % (rows * cols)  # the cell within its goal's field
        return cells.to(torch.int32)

    def _centres_of(self, dtype: torch.dtype) -> torch.Tensor:
        """``[rows * cols, 2]`` the cells' centres in ``dtype`` (computed as the walk did)."""
        if dtype not in self._centres:
            cell = torch.arange(self.rows * self.cols, device=self.fields.device)
            row, col = cell // self.cols, cell % self.cols
            self._centres[dtype] = torch.stack(
                (
                    self.origin[0] + (col.to(dtype) + 0.5) * self.cell,
                    self.origin[1] - (row.to(dtype) + 0.5) * self.cell,
                ),
                -1,
            )
        return self._centres[dtype]

    def goal_of(self, target: torch.Tensor) -> torch.Tensor:
        """``[...]`` the index of the goal slot nearest each target ``[..., 2]``."""
        return torch.cdist(target, self.goal_slots).argmin(-1)

    def waypoints_to(self, points: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """``waypoints(points, goal_of(target))``, worked out once per state.

        An env with ``path_hint`` and the planner that drives it ask for the
        waypoints of the same state once per step each: the planner reads the
        positions and targets the step handed out, the same tensor objects. The
        last call's result is kept with those tensors and their version counters,
        and returned again while they are the ones asked for and none of the
        three changed in place; any other tensor (even one with the same
        values), or one changed in place, is worked out anew.
        """
        last = self._last
        kept = last is not None and last[0] is points and last[1] is target
        if kept and last[3] == _versions(points, target, last[2]):
            return last[2]
        result = self.waypoints(points, self.goal_of(target))
        versions = _versions(points, target, result)
        self._last = None if versions is None else (points, target, result, versions)
        return result

    def waypoints(self, points: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """``[..., 2]``: the farthest point within ``horizon`` cells along each route that is in sight.

        The route is followed down the goal's distance field from the point's
        cell, a neighbouring cell at a time (the one of the smallest distance:
        steepest descent, which stays at the goal's cell; it enters no blocked
        cell, and leads out of one it starts in). Of its next ``horizon``
        cells, the farthest whose centre is in sight (the straight segment to
        it keeps more than three quarters of the inflation from shelves and
        walls, checked at four points) is the waypoint, the first one if none
        is; the goal itself once its cell is in sight.
        """
        col = ((points[..., 0] - self.origin[0]) / self.cell).floor().long()
        row = ((self.origin[1] - points[..., 1]) / self.cell).floor().long()
        col = col.clamp(0, self.cols - 1)  # a point off the grid starts from the edge cell
        row = row.clamp(0, self.rows - 1)
        base = goal * (self.rows * self.cols)
        cells = self.paths[base + row * self.cols + col].long()  # [..., H]
        centre = self._centres_of(points.dtype)[cells]  # [..., H, 2]
        at_goal = (self.fields.view(-1)[base.unsqueeze(-1) + cells] <= 0).unsqueeze(-1)
        path = torch.where(at_goal, self.goal_slots[goal].unsqueeze(-2), centre)  # [..., H, 2]
        along = self._sight.view(-1, *([1] * path.dim()))  # [S, 1, ..., 1]
        samples = points.unsqueeze(-2) + along * (path - points.unsqueeze(-2))  # [S, ..., H, 2]
        clear = self.floor.static_gap(samples) > self.sight_clearance  # [S, ..., H]
        seen = clear.all(0)
        # the farthest cell in sight, else the first
        rank = torch.arange(1, self.horizon + 1, device=points.device) * seen
        pick = rank.argmax(-1, keepdim=True)
        return path.gather(-2, pick.unsqueeze(-1).expand(*pick.shape, 2)).squeeze(-2)


def _versions(*tensors: torch.Tensor) -> tuple[int, ...] | None:
    """The tensors' version counters (bumped by every in-place change); ``None`` for inference tensors."""
    if any(t.is_inference() for t in tensors):
        return None
    return tuple(t._version for t in tensors)
