"""The floor of a warehouse world: what :class:`~agv_torchrl.envs.AGVEnv` steps against with a layout.

A :class:`Floor` turns a :class:`~agv_torchrl.envs.layout.Layout` into tensors on
the env's device, computed once:

* the rectangles, and for every cell of a coarse lookup grid the indices of
  the rectangles within the sensor's range of it (padded with a far-away
  dummy), so that collisions and rays are computed against a handful of
  rectangles per AGV, not against every shelf of the floor;
* spawn slots: a lattice of points ``spacing`` apart that keep ``clearance``
  from every shelf and wall (AGVs start on distinct slots, so they never start
  inside a shelf or on top of each other);
* station slots: the slots within ``station_radius`` of each pick and drop
  station, where the tasks' goals lie (starts are never station slots).

A layout whose stations cannot all be reached is refused, naming the stations
cut off: every goal slot must lie in the region of the free area (the points
``clearance`` clear of shelves and walls, where the spawn slots lie) that holds
most goal slots (:func:`~agv_torchrl.envs.layout.free_regions`, on a grid of
``clearance / 3`` cells).
Spawn slots in other regions (pockets with no station) are left out of the
starts, with a warning.

Every query is batched over worlds and AGVs. See ``docs/envs/warehouse.md``.
"""

from __future__ import annotations

import logging
import math

import torch

from agv_torchrl.envs.layout import Layout, cast_rays, free_regions, rect_gap

__all__ = ["Floor"]

log = logging.getLogger(__name__)

#: a rectangle far outside any floor: the padding of the lookup of nearby rectangles
_FAR = (1.0e4, 1.0e4, 1.0e4 + 1.0, 1.0e4 + 1.0)


class Floor:
    """The static geometry of a layout as tensors (see the module).

    Args:
        layout: the layout.
        clearance: least distance of a spawn slot from shelves and walls.
        spacing: distance between neighbouring slots (``min_separation``).
        sensor_range: how far rays reach; the lookup keeps the rectangles
            within this distance of each cell.
        station_radius: the slots within this distance of a station are its
            goals (a station with none gets its nearest slot).
        device: where the tensors live.
        lookup_cell: side of a cell of the lookup grid (m).

    Raises:
        ValueError: a floor without room for slots, without a pick or a drop
            station, or with stations that cannot be reached (see the module).

    Examples:
        >>> from agv_torchrl.envs.layout import load_layout
        >>> floor = Floor(load_layout("warehouse_small"), clearance=0.1, spacing=0.2,
        ...               sensor_range=1.0, station_radius=0.35, device=torch.device("cpu"))
        >>> floor.n_stations, floor.n_pick
        (8, 4)
        >>> bool((floor.static_gap(floor.slots) >= 0.1 - 1e-6).all())
        True
    """

    def __init__(
        self,
        layout: Layout,
        *,
        clearance: float,
        spacing: float,
        sensor_range: float,
        station_radius: float,
        device: torch.device,
        lookup_cell: float = 0.25,
    ) -> None:
        self.layout = layout
        self.device = device
        x0, y0, x1, y1 = layout.bounds
        self.bounds = layout.bounds
        self.lo = torch.tensor([x0, y0], device=device)
        self.hi = torch.tensor([x1, y1], device=device)
        rects = layout.rectangles
        self.n_rectangles = len(rects)

        # the lookup of nearby rectangles
        self.cell = float(lookup_cell)
        self.cols = max(1, math.ceil(layout.width / self.cell))
        self.rows = max(1, math.ceil(layout.height / self.cell))
        # the geometry is worked out once on the host, then moved to ``device``
        host = torch.device("cpu")
        xs = x0 + (torch.arange(self.cols, device=host) + 0.5) * self.cell
        ys = y0 + (torch.arange(self.rows, device=host) + 0.5) * self.cell
        centres = torch.stack(torch.meshgrid(xs, ys, indexing="xy"), -1).reshape(-1, 2)
        far = torch.tensor([_FAR], device=host)
        padded = torch.cat((rects, far)) if len(rects) else far
        if len(rects):
            reach = sensor_range + self.cell * math.sqrt(0.5)
            near = rect_gap(centres, rects) <= reach  # [cells, R]
            width = max(1, int(near.sum(-1).max()))
            # the near rectangles first, in index order; the rest point at the dummy
            order = (~near).to(torch.int8).argsort(dim=-1, stable=True)[:, :width]
            index = torch.where(near.gather(-1, order), order, len(rects))
        else:
            index = torch.zeros(len(centres), 1, dtype=torch.int64, device=host)
        self.rectangles = padded.to(device)  # [R + 1, 4], the dummy last
        self.near = index.to(device)  # [cells, width]
        # the near rectangles of each cell themselves: one lookup per query; and the same
        # as [cells, 4, width] (x_min, y_min, x_max, y_max rows) for static_gap
        self._near_rectangles = self.rectangles[self.near]  # [cells, width, 4]
        self._near_edges = self._near_rectangles.transpose(1, 2).contiguous()

        # spawn slots and station slots
        if not (x1 - x0 > 2 * clearance and y1 - y0 > 2 * clearance):
            raise ValueError(
                f"layout {layout.name!r}: its {layout.width} x {layout.height} floor leaves no "
                f"room {clearance} m clear of the walls"
            )
        gx = torch.arange(x0 + clearance, x1 - clearance + 1e-6, spacing, device=host)
        gy = torch.arange(y0 + clearance, y1 - clearance + 1e-6, spacing, device=host)
        lattice = torch.stack(torch.meshgrid(gx, gy, indexing="xy"), -1).reshape(-1, 2)
        if len(rects):
            lattice = lattice[(rect_gap(lattice, rects) >= clearance).all(-1)]
        if not len(lattice):
            raise ValueError(
                f"layout {layout.name!r} has no free cell: no point of its floor keeps "
                f"{clearance} m from the shelves and walls"
            )
        stations = torch.cat((layout.pick, layout.drop))
        self.n_pick, self.n_stations = len(layout.pick), len(stations)
        if self.n_stations == 0 or self.n_pick == 0 or len(layout.drop) == 0:
            raise ValueError(
                f"layout {layout.name!r} has {len(layout.pick)} pick and {len(layout.drop)} drop "
                "stations: expected at least one of each"
            )
        to_station = torch.cdist(lattice, stations)  # [S, stations]
        near_station = to_station <= station_radius
        nearest = to_station.argmin(0)
        near_station[nearest, torch.arange(self.n_stations, device=host)] = (
            True  # one slot each at least
        )
        is_goal = near_station.any(-1)
        self.start_slots = lattice[~is_goal].to(device)  # [S0, 2]
        self.goal_slots = lattice[is_goal].to(device)  # [G, 2]
        member = near_station[is_goal]  # [G, stations]
        counts = member.sum(0)  # slots per station
        order = (~member.T).to(torch.int8).argsort(dim=-1, stable=True)[:, : int(counts.max())]
        self.station_slots = order.to(device)  # [stations, Kmax] indices into goal_slots
        self.station_counts = counts.to(device)
        self.goal_station = to_station[is_goal].argmin(-1).to(device)  # [G]: its nearest station
        self.stations = stations.to(device)
        self.slots = lattice.to(device)
        self._check_reachable(lattice[~is_goal], lattice[is_goal], member, stations, clearance)

    def _check_reachable(
        self,
        starts: torch.Tensor,
        goals: torch.Tensor,
        member: torch.Tensor,
        stations: torch.Tensor,
        clearance: float,
    ) -> None:
        """Refuses stations with a goal slot outside the free region of most goal slots.

        The stations' goal slots must all lie in one connected part of the free
        floor (the one that holds most of them); spawn slots outside it (a pocket
        of the floor from which no station could be reached) are then left out
        of ``start_slots``, with a warning that says how many and where.
        """
        region = free_regions(self.layout, torch.cat((starts, goals)), clearance)
        start_region, goal_region = region[: len(starts)], region[len(starts) :]
        main = int(torch.bincount(goal_region).argmax())
        off = goal_region != main  # [G]
        if bool(off.any()):
            cut = member[off].any(0).nonzero().flatten().tolist()  # the stations of those slots
            named = []
            for s in cut:
                kind, index = ("pick", s) if s < self.n_pick else ("drop", s - self.n_pick)
                x, y = (round(v, 6) for v in stations[s].tolist())
                slots = int(member[:, s].sum())
                lost = int((member[:, s] & off).sum())
                share = "" if lost == slots else f" ({lost} of its {slots} goal slots)"
                named.append(f"{kind} station {index} at ({x}, {y}){share}")
            raise ValueError(
                f"layout {self.layout.name!r}: {', '.join(named)} cannot be reached from the "
                f"part of the floor that holds the other stations ({int((~off).sum())} of the "
                f"{len(goals)} goal slots): no path keeps {clearance:g} m from the shelves and "
                "walls, so no task between them could be completed; open a passage or move "
                "the stations"
            )
        stray = start_region != main  # [S0]
        if bool(stray.any()):
            x, y = (round(v, 6) for v in starts[stray][0].tolist())
            log.warning(
                "layout %r: %d of its %d spawn slots (e.g. at (%s, %s)) lie in parts of the "
                "floor that no station can be reached from; AGVs start only in the %d others",
                self.layout.name,
                int(stray.sum()),
                len(starts),
                x,
                y,
                int((~stray).sum()),
            )
            self.start_slots = starts[~stray].to(self.device)

    # ------------------------------------------------------------- queries
    def near_rectangles(self, points: torch.Tensor) -> torch.Tensor:
        """The rectangles near each point ``[..., 2]``: ``[..., width, 4]`` (padding far away)."""
        return self._lookup(self._near_rectangles, points)

    def _cell_index(self, points: torch.Tensor) -> torch.Tensor:
        """``[...]`` the lookup cell of each point ``[..., 2]``."""
        cell = ((points - self.lo) / self.cell).floor().long()
        # a point off the floor (an AGV that drove through a wall) looks up the nearest cell
        col = cell[..., 0].clamp(0, self.cols - 1)
        row = cell[..., 1].clamp(0, self.rows - 1)
        return row * self.cols + col

    def _lookup(self, table: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
        """``table``'s row ``[cells, ...]`` of the lookup cell of each point ``[..., 2]``."""
        # index_select of whole rows: the same copy as table[index], a fraction of its cost
        index = self._cell_index(points).reshape(-1)
        return table.index_select(0, index).view(*points.shape[:-1], *table.shape[1:])

    def wall_gap(self, points: torch.Tensor) -> torch.Tensor:
        """Distance ``[...]`` from each point to the nearest floor edge (negative outside)."""
        return torch.minimum(points - self.lo, self.hi - points).amin(-1)

    def static_gap(self, points: torch.Tensor) -> torch.Tensor:
        """Distance ``[...]`` from each point to the nearest shelf or wall (0 inside a shelf).

        ``rect_gap`` to the near rectangles, with x and y apart until the norm:
        the same operations on the same numbers (the same bits, tested), in
        wider kernels than on ``(x, y)`` pairs.
        """
        edges = self._lookup(self._near_edges, points)  # [..., 4, width]
        x, y = points[..., 0:1], points[..., 1:2]
        out_x = torch.maximum(edges[..., 0, :] - x, x - edges[..., 2, :]).clamp_min(0.0)
        out_y = torch.maximum(edges[..., 1, :] - y, y - edges[..., 3, :]).clamp_min(0.0)
        gap = torch.linalg.vector_norm(torch.stack((out_x, out_y), -1), dim=-1).amin(-1)
        return torch.minimum(gap, self.wall_gap(points))

    def rays(
        self,
        origins: torch.Tensor,
        angles: torch.Tensor,
        *,
        max_range: float,
        discs: torch.Tensor | None = None,
        radius: float | torch.Tensor = 0.0,
    ) -> torch.Tensor:
        """Range readings ``[..., K]`` against the near shelves, the walls and ``discs``."""
        return cast_rays(
            origins,
            angles,
            max_range=max_range,
            rectangles=self.near_rectangles(origins),
            discs=discs,
            radius=radius,
            bounds=self.bounds,
        )

    # ------------------------------------------------------------- drawing
    def draw_starts(self, count: int, n: int, generator: torch.Generator) -> torch.Tensor:
        """``[count, n, 2]`` starts on distinct start slots."""
        if n > len(self.start_slots):
            raise ValueError(
                f"layout {self.layout.name!r} has {len(self.start_slots)} spawn slots off the "
                f"stations, fewer than the {n} AGVs (and obstacles) to place: use fewer AGVs, "
                "a smaller min_separation or a larger layout"
            )
        u = torch.rand(count, len(self.start_slots), generator=generator, device=self.device)
        return self.start_slots[u.topk(n, dim=-1).indices]

    def draw_station_goals(
        self, count: int, n: int, generator: torch.Generator
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``n`` distinct goal slots per world: ``[count, n, 2]`` and their stations ``[count, n]``."""
        if n > len(self.goal_slots):
            raise ValueError(
                f"layout {self.layout.name!r} has {len(self.goal_slots)} goal slots at its "
                f"stations, fewer than the {n} AGVs of single tasks: use fewer AGVs, a larger "
                "station_radius or tasks='lifelong'"
            )
        u = torch.rand(count, len(self.goal_slots), generator=generator, device=self.device)
        pick = u.topk(n, dim=-1).indices
        return self.goal_slots[pick], self.goal_station[pick]

    def goal_at(self, station: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        """A goal slot ``[..., 2]`` of each ``station`` ``[...]``, chosen by ``u`` in ``[0, 1)``."""
        count = self.station_counts[station]
        k = (u * count).long().clamp_max(count - 1)  # u < 1: k < count already, kept for 1 - ulp
        return self.goal_slots[self.station_slots[station, k]]
