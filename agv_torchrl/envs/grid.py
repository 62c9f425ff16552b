"""Shortest paths on a layout's occupancy grid: the global part of a warehouse planner.

:func:`distance_field` is the length of the shortest 8-connected path from every
cell to the nearest goal cell (Dijkstra with octile steps: 1 cell straight,
sqrt(2) diagonally, no cutting of a blocked corner), computed once per station.
:func:`distance_fields` computes many such fields at once in torch (one per goal,
by relaxation over the grid; the planner's fields, one per goal slot).
:func:`descend` follows it from a start cell to the goal, one neighbouring cell
at a time. :class:`~agv_torchrl.envs.routes.Routes` builds a layout's fields and follows them;
:class:`~agv_torchrl.baselines.PlannerPolicy` tracks such a path with the action table; see
``docs/envs/warehouse.md``.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Sequence

import torch

__all__ = ["MOVES", "descend", "distance_field", "distance_fields"]

_STEPS = [(-1, 0), (1, 0), (0, -1), (0, 1), (-1, -1), (-1, 1), (1, -1), (1, 1)]


def _check_cell(grid: torch.Tensor, cell: Sequence[int], what: str) -> tuple[int, int]:
    r, c = (int(v) for v in cell)
    rows, cols = grid.shape
    if not (0 <= r < rows and 0 <= c < cols):
        raise ValueError(f"{what} {(r, c)} lies outside the {rows} x {cols} grid")
    if grid[r, c]:
        raise ValueError(f"{what} {(r, c)} is a blocked cell")
    return r, c


def distance_field(
    grid: torch.Tensor, goals: Sequence[Sequence[int]], cell_size: float = 1.0
) -> torch.Tensor:
    """``[H, W]`` shortest-path lengths (metres) to the nearest goal; ``inf`` where none leads.

    Args:
        grid: ``[H, W]`` bool occupancy, ``True`` blocked (``Layout.to_grid``).
        goals: ``(row, col)`` free cells.
        cell_size: the side of a cell in metres.

    A diagonal step needs both cells beside it free (an AGV does not squeeze
    between two blocked corners). Blocked cells read ``inf``.

    Examples:
        >>> grid = torch.zeros(3, 4, dtype=torch.bool)
        >>> grid[0:2, 1] = True  # a wall with a gap at the bottom
        >>> distance_field(grid, [(0, 0)])[0, 2].item()  # around the wall's end, no corner cut
        6.0
    """
    if grid.ndim != 2 or grid.dtype != torch.bool:
        raise ValueError(
            f"grid: expected a [H, W] bool tensor, got {grid.dtype} {list(grid.shape)}"
        )
    if not len(goals):
        raise ValueError("goals: expected at least one (row, col) cell")
    blocked = grid.tolist()
    rows, cols = grid.shape
    dist = [[math.inf] * cols for _ in range(rows)]
    heap = []
    for goal in goals:
        r, c = _check_cell(grid, goal, "goal")
        dist[r][c] = 0.0
        heap.append((0.0, r, c))
    heapq.heapify(heap)
    while heap:
        d, r, c = heapq.heappop(heap)
        if d > dist[r][c]:
            continue
        for dr, dc in _STEPS:
            rr, cc = r + dr, c + dc
            if not (0 <= rr < rows and 0 <= cc < cols) or blocked[rr][cc]:
                continue
            if dr and dc and (blocked[r + dr][c] or blocked[r][c + dc]):
                continue  # no cutting of a blocked corner
            nd = d + (math.sqrt(2.0) if dr and dc else 1.0)
            if nd < dist[rr][cc]:
                dist[rr][cc] = nd
                heapq.heappush(heap, (nd, rr, cc))
    return torch.tensor(dist, dtype=torch.float32, device=grid.device) * cell_size


def descend(
    field: torch.Tensor, start: Sequence[int], cell_size: float = 1.0
) -> list[tuple[int, int]]:
    """The cells of a shortest path from ``start`` to a goal of ``field`` (``distance_field``).

    Each step goes to the neighbour whose distance plus the step's length is
    smallest (the field's ``cell_size`` gives the step's length in metres).
    Raises ``ValueError`` if no goal can be reached from ``start``.

    Examples:
        >>> grid = torch.zeros(3, 4, dtype=torch.bool)
        >>> grid[0:2, 1] = True
        >>> descend(distance_field(grid, [(0, 0)]), (0, 2))
        [(0, 2), (1, 2), (2, 2), (2, 1), (2, 0), (1, 0), (0, 0)]
    """
    rows, cols = field.shape
    r, c = (int(v) for v in start)
    if not (0 <= r < rows and 0 <= c < cols):
        raise ValueError(f"start {(r, c)} lies outside the {rows} x {cols} grid")
    if not math.isfinite(field[r, c]):
        raise ValueError(f"start {(r, c)}: no goal can be reached from it")
    values = field.tolist()
    path = [(r, c)]
    while values[r][c] > 0:
        best = None
        for dr, dc in _STEPS:
            rr, cc = r + dr, c + dc
            if 0 <= rr < rows and 0 <= cc < cols:
                if (
                    dr
                    and dc
                    and not (math.isfinite(values[r + dr][c]) and math.isfinite(values[r][c + dc]))
                ):
                    continue
                step = (math.sqrt(2.0) if dr and dc else 1.0) * cell_size
                # the neighbour on a shortest path: its distance plus the step is ours
                if best is None or values[rr][cc] + step < best[0]:
                    best = (values[rr][cc] + step, rr, cc)
        r, c = best[1], best[2]
        path.append((r, c))
    return path


#: the 8 moves of the grid, in the order of ``distance_fields(move_cost=...)``
MOVES = tuple(_STEPS)


def distance_fields(
    grid: torch.Tensor,
    goals: Sequence[Sequence[int]],
    cell_size: float = 1.0,
    move_cost: torch.Tensor | None = None,
) -> torch.Tensor:
    """``[G, H, W]``: :func:`distance_field` of each goal cell on its own, all at once.

    Bellman-Ford relaxation over the grid, batched over goals: each sweep lets
    every cell take the best of its 8 neighbours plus the step (the same moves
    and corner rule as :func:`distance_field`), until nothing changes; a sweep
    per cell of the longest shortest path. On the device of ``grid``.

    ``move_cost`` ``[8, H, W]`` (optional, >= 1) multiplies the length of move
    ``MOVES[m]`` out of each cell: directed costs, such as traffic rules.

    Examples:
        >>> grid = torch.zeros(3, 4, dtype=torch.bool)
        >>> grid[0:2, 1] = True
        >>> fields = distance_fields(grid, [(0, 0), (2, 3)])
        >>> fields.shape, fields[0, 0, 2].item(), fields[1, 2, 0].item()
        (torch.Size([2, 3, 4]), 6.0, 3.0)
    """
    if grid.ndim != 2 or grid.dtype != torch.bool:
        raise ValueError(
            f"grid: expected a [H, W] bool tensor, got {grid.dtype} {list(grid.shape)}"
        )
    if not len(goals):
        raise ValueError("goals: expected at least one (row, col) cell")
    cells = [_check_cell(grid, goal, "goal") for goal in goals]
    rows, cols = grid.shape
    free = ~grid
    dist = torch.full((len(cells), rows, cols), math.inf, device=grid.device)
    index = torch.tensor(cells, device=grid.device).reshape(-1, 2)
    dist[torch.arange(len(cells), device=grid.device), index[:, 0], index[:, 1]] = 0.0
    padded_free = torch.nn.functional.pad(free, (1, 1, 1, 1), value=False)
    if move_cost is not None and (
        move_cost.shape != (len(_STEPS), rows, cols) or not bool((move_cost >= 1).all())
    ):
        raise ValueError(
            f"move_cost: expected a [{len(_STEPS)}, {rows}, {cols}] tensor of values >= 1, got "
            f"{list(move_cost.shape)}"
        )
    moves = []
    for m, (dr, dc) in enumerate(_STEPS):
        # the neighbour (r + dr, c + dc) is free, and for a diagonal both cells beside it
        ok = padded_free[1 + dr : 1 + dr + rows, 1 + dc : 1 + dc + cols] & free
        if dr and dc:
            ok = ok & padded_free[1 + dr : 1 + dr + rows, 1 : 1 + cols]
            ok = ok & padded_free[1 : 1 + rows, 1 + dc : 1 + dc + cols]
        step = math.sqrt(2.0) if dr and dc else 1.0
        moves.append((dr, dc, ok, step if move_cost is None else step * move_cost[m]))
    while True:
        padded = torch.nn.functional.pad(dist, (1, 1, 1, 1), value=math.inf)
        best = dist
        for dr, dc, ok, step in moves:
            neighbour = padded[:, 1 + dr : 1 + dr + rows, 1 + dc : 1 + dc + cols]
            best = torch.minimum(best, torch.where(ok, neighbour + step, math.inf))
        if torch.equal(best, dist):
            return dist * cell_size
        dist = best
