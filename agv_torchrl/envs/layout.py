"""Warehouse layouts: the static geometry of a world (shelves and walls as rectangles, stations).

A :class:`Layout` is a floor ``[-width / 2, width / 2] x [-height / 2, height / 2]``
(metres, centred on the origin like the open arena) with axis-aligned rectangular
obstacles and pick and drop stations. Layouts come from

* :func:`warehouse`: a parametric generator (rows and columns of shelf blocks,
  aisles between the rows, cross-aisles between the columns, stations along the
  left and right edges), with the presets of :data:`LAYOUTS`;
* :func:`read_map`: a MovingAI ``.map`` grid file (the format of the path-finding
  benchmarks), whose blocked cells are merged into few rectangles
  (:func:`merge_blocked`);
* your own ``Layout(...)``.

:func:`load_layout` takes any of these (``None``, a preset's name, a path, a
layout). The geometry is batched torch: :func:`rect_gap` is the exact distance
from points to rectangles (a disc of radius ``r`` at ``p`` touches rectangle ``j``
iff ``rect_gap(p)[..., j] <= r``), and :func:`sample_free_points` draws points
clear of every rectangle, and :func:`cast_rays` is a batched range sensor
against boxes, discs and the floor's edges. See ``docs/envs/warehouse.md``.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
import os
from collections import deque
from collections.abc import Sequence
from pathlib import Path

import torch

__all__ = [
    "LAYOUTS",
    "Layout",
    "MapFormatError",
    "cast_rays",
    "draw_layout",
    "load_layout",
    "merge_blocked",
    "read_map",
    "rect_gap",
    "sample_free_points",
    "shipped_maps",
    "warehouse",
    "write_map",
]

#: the cell characters of a MovingAI map: passable, and blocked
FREE_CELLS = frozenset(".GS")
BLOCKED_CELLS = frozenset("@OTW")
#: the values of a MovingAI map's ``type`` line (the benchmarks' grids are all octile)
MAP_TYPES = ("octile",)


class MapFormatError(ValueError):
    """A ``.map`` file that does not follow the MovingAI format (the message says where)."""


@dataclasses.dataclass(frozen=True)
class Layout:
    """The static geometry of a world (host data: its tensors live on the CPU).

    Args:
        width: floor extent along x (m); the floor is centred on the origin.
        height: floor extent along y (m).
        rectangles: ``[R, 4]`` obstacles as ``(x_min, y_min, x_max, y_max)``.
        pick: ``[P, 2]`` pick stations (where loads are taken).
        drop: ``[D, 2]`` drop stations (where loads are left).
        name: a label for plots and logs.

    Examples:
        >>> lay = Layout(2.0, 1.0, rectangles=[[-0.2, -0.1, 0.2, 0.1]], name="one box")
        >>> lay.rectangles.shape, lay.bounds
        (torch.Size([1, 4]), (-1.0, -0.5, 1.0, 0.5))
    """

    width: float
    height: float
    rectangles: torch.Tensor | Sequence[Sequence[float]] = ()
    pick: torch.Tensor | Sequence[Sequence[float]] = ()
    drop: torch.Tensor | Sequence[Sequence[float]] = ()
    name: str = "layout"

    def __post_init__(self) -> None:
        for side in ("width", "height"):
            value = getattr(self, side)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"Layout {side}={value!r}: expected a positive finite number")
        for field, columns in (("rectangles", 4), ("pick", 2), ("drop", 2)):
            value = torch.as_tensor(getattr(self, field), dtype=torch.float32, device="cpu")
            if value.numel() == 0:
                value = value.reshape(0, columns)
            if value.ndim != 2 or value.shape[1] != columns:
                raise ValueError(
                    f"Layout {field}: expected shape [N, {columns}], got {list(value.shape)}"
                )
            if not torch.isfinite(value).all():
                raise ValueError(f"Layout {field}: every value must be finite")
            object.__setattr__(self, field, value)
        r = self.rectangles
        if ((r[:, 2] <= r[:, 0]) | (r[:, 3] <= r[:, 1])).any():
            bad = int(((r[:, 2] <= r[:, 0]) | (r[:, 3] <= r[:, 1])).nonzero()[0])
            raise ValueError(
                f"Layout rectangles[{bad}]={_rounded(r[bad])}: expected x_min < x_max and "
                "y_min < y_max"
            )
        x0, y0, x1, y1 = self.bounds
        for field in ("pick", "drop"):
            p = getattr(self, field)
            outside = (p[:, 0] < x0) | (p[:, 0] > x1) | (p[:, 1] < y0) | (p[:, 1] > y1)
            if outside.any():
                bad = int(outside.nonzero()[0])
                raise ValueError(
                    f"Layout {field}[{bad}]={p[bad].tolist()} lies outside the floor {self.bounds}"
                )

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """The floor as ``(x_min, y_min, x_max, y_max)``."""
        return (-self.width / 2, -self.height / 2, self.width / 2, self.height / 2)

    def to_grid(self, cell_size: float) -> torch.Tensor:
        """The ``[H, W]`` occupancy grid (``True``: blocked), row 0 at the top (largest y).

        A cell is blocked when its centre lies inside a rectangle (boundary included).
        """
        if not (cell_size > 0 and math.isfinite(cell_size)):
            raise ValueError(f"cell_size={cell_size!r}: expected a positive finite number")
        cols, rows = round(self.width / cell_size), round(self.height / cell_size)
        if cols < 1 or rows < 1:
            raise ValueError(f"cell_size={cell_size} is larger than the floor")
        x0, _, _, y1 = self.bounds
        xs = x0 + (torch.arange(cols, device="cpu") + 0.5) * cell_size
        ys = y1 - (torch.arange(rows, device="cpu") + 0.5) * cell_size
        centres = torch.stack(torch.meshgrid(xs, ys, indexing="xy"), -1)  # [rows, cols, 2]
        if not len(self.rectangles):
            return torch.zeros(rows, cols, dtype=torch.bool, device="cpu")
        return (rect_gap(centres, self.rectangles) <= 0).any(-1)


def _rounded(values: torch.Tensor) -> list[float]:
    """Values for a message: float32 printed as the number it was given as."""
    return [round(v, 6) for v in values.tolist()]


def rect_gap(points: torch.Tensor, rectangles: torch.Tensor) -> torch.Tensor:
    """Euclidean distance from each point ``[..., 2]`` to each rectangle ``[R, 4]``: ``[..., R]``.

    ``rectangles`` may also be ``[..., R, 4]``: rectangles of each point's own.

    Zero inside a rectangle and on its boundary. A disc of radius ``r`` centred
    at a point overlaps rectangle ``j`` exactly when ``gap[..., j] <= r``.

    Examples:
        >>> box = torch.tensor([[0.0, 0.0, 1.0, 1.0]])
        >>> rect_gap(torch.tensor([[0.5, 0.5], [2.0, 0.5], [4.0, 5.0]]), box).squeeze(-1)
        tensor([0., 1., 5.])
    """
    p = points.unsqueeze(-2)  # [..., 1, 2]
    low, high = rectangles[..., :2], rectangles[..., 2:]
    outside = torch.maximum(low - p, p - high).clamp_min(0.0)  # [..., R, 2]
    return torch.linalg.vector_norm(outside, dim=-1)


def cast_rays(
    origins: torch.Tensor,
    angles: torch.Tensor,
    *,
    max_range: float,
    rectangles: torch.Tensor | None = None,
    discs: torch.Tensor | None = None,
    radius: float | torch.Tensor = 0.0,
    bounds: tuple[float, float, float, float] | None = None,
) -> torch.Tensor:
    """Range readings: the distance along each ray to the first thing it meets.

    Args:
        origins: ``[..., 2]`` ray origins (the AGVs' positions).
        angles: ``[..., K]`` ray directions (rad, world frame), ``K`` per origin.
        max_range: the reading of a ray that meets nothing within it.
        rectangles: ``[R, 4]`` boxes ``(x_min, y_min, x_max, y_max)`` shared by every origin,
            or ``[..., R, 4]``: boxes of each origin's own.
        discs: ``[..., M, 2]`` disc centres per origin (obstacles, other AGVs).
        radius: the discs' radius, a number or ``[..., M]``.
        bounds: the floor ``(x_min, y_min, x_max, y_max)``; its edges are walls.

    Returns:
        ``[..., K]`` distances in ``[0, max_range]``; 0 for a ray that starts
        inside a box or a disc. Boxes use the slab test, discs the quadratic's
        smaller root, the floor the exit distance of the ray from the box.

    Examples:
        >>> box = torch.tensor([[1.0, -0.5, 2.0, 0.5]])
        >>> cast_rays(torch.zeros(2), torch.tensor([0.0, math.pi]), max_range=5.0, rectangles=box)
        tensor([1., 5.])
    """
    # x and y apart, each ray along the last dimension (not the pair of coordinates):
    # the same operations on the same numbers as the pairwise form, in fewer, wider kernels
    dx, dy = angles.cos(), angles.sin()  # [..., K]
    ox, oy = origins[..., 0:1], origins[..., 1:2]  # [..., 1]
    reading = torch.full(angles.shape, float(max_range), device=angles.device)
    # a zero component is replaced by a tiny one of the same sign: the slab bounds stay finite
    sx, sy = _nonzero(dx), _nonzero(dy)
    if rectangles is not None and rectangles.shape[-2]:
        # each box's edges [..., R, 1] against each ray [..., 1, K]: slab entries [..., R, K]
        x0, y0, x1, y1 = (rectangles[..., i].unsqueeze(-1) for i in range(4))
        bx, by, rx, ry = ox.unsqueeze(-1), oy.unsqueeze(-1), sx.unsqueeze(-2), sy.unsqueeze(-2)
        low_x, high_x = (x0 - bx) / rx, (x1 - bx) / rx
        low_y, high_y = (y0 - by) / ry, (y1 - by) / ry
        t_in = torch.maximum(torch.minimum(low_x, high_x), torch.minimum(low_y, high_y))
        t_out = torch.minimum(torch.maximum(low_x, high_x), torch.maximum(low_y, high_y))
        t_in = t_in.clamp_min(0.0)
        t = torch.where(t_out >= t_in, t_in, math.inf)
        reading = torch.minimum(reading, t.amin(-2))
    if discs is not None and discs.shape[-2]:
        rel_x, rel_y = ox - discs[..., 0], oy - discs[..., 1]  # [..., M]: origin - centre
        b = dx.unsqueeze(-1) * rel_x.unsqueeze(-2) + dy.unsqueeze(-1) * rel_y.unsqueeze(-2)
        r = torch.as_tensor(radius, dtype=rel_x.dtype, device=rel_x.device)
        c = (rel_x * rel_x + rel_y * rel_y - r * r).unsqueeze(-2)  # [..., 1, M]: < 0 inside
        disc = b * b - c  # [..., K, M]
        t = -b - disc.clamp_min(0.0).sqrt()
        hit = (disc >= 0) & ((c <= 0) | (t >= 0))
        t = torch.where(c <= 0, 0.0, t)
        reading = torch.minimum(reading, torch.where(hit, t, math.inf).amin(-1))
    if bounds is not None:
        # the edges in the origins' dtype, as numbers of it (not as Python floats)
        x_min, y_min, x_max, y_max = torch.tensor(bounds, dtype=ox.dtype, device=ox.device)
        exit_x = torch.maximum((x_min - ox) / sx, (x_max - ox) / sx)
        exit_y = torch.maximum((y_min - oy) / sy, (y_max - oy) / sy)
        reading = torch.minimum(reading, torch.minimum(exit_x, exit_y).clamp_min(0.0))
    return reading


def _nonzero(component: torch.Tensor) -> torch.Tensor:
    """``component`` with the entries below 1e-12 in size replaced by +-1e-12 (their sign)."""
    tiny = torch.where(component >= 0, 1e-12, -1e-12)
    return torch.where(component.abs() < 1e-12, tiny, component)


def merge_blocked(grid: torch.Tensor) -> list[tuple[int, int, int, int]]:
    """Covers the ``True`` cells of a ``[H, W]`` grid with disjoint rectangles of cells.

    Returns ``(row, col, rows, cols)`` tuples. Greedy, in reading order: each
    uncovered blocked cell starts a rectangle that grows right along its row,
    then down as long as the whole span stays blocked and uncovered. Shelf
    blocks and walls become one rectangle each.

    Examples:
        >>> grid = torch.tensor([[1, 1, 0], [1, 1, 0], [0, 0, 1]], dtype=torch.bool)
        >>> merge_blocked(grid)
        [(0, 0, 2, 2), (2, 2, 1, 1)]
    """
    if grid.ndim != 2:
        raise ValueError(f"grid: expected shape [H, W], got {list(grid.shape)}")
    todo = grid.to(torch.bool).tolist()
    height, width = len(todo), len(todo[0]) if todo else 0
    out = []
    for r in range(height):
        row = todo[r]
        c = 0
        while c < width:
            if not row[c]:
                c += 1
                continue
            end = c
            while end < width and row[end]:
                end += 1
            bottom = r + 1
            while bottom < height and all(todo[bottom][c:end]):
                bottom += 1
            for rr in range(r, bottom):
                todo[rr][c:end] = [False] * (end - c)
            out.append((r, c, bottom - r, end - c))
            c = end
    return out


def _grid_layout(grid: torch.Tensor, cell_size: float, name: str, pick=(), drop=()) -> Layout:
    rows, cols = grid.shape
    width, height = cols * cell_size, rows * cell_size
    rects = [
        [
            -width / 2 + c * cell_size,
            height / 2 - (r + nr) * cell_size,
            -width / 2 + (c + nc) * cell_size,
            height / 2 - r * cell_size,
        ]
        for r, c, nr, nc in merge_blocked(grid)
    ]
    return Layout(width, height, rectangles=rects, pick=pick, drop=drop, name=name)


def read_map(path: str | Path, cell_size: float = 0.1) -> Layout:
    """Reads a MovingAI ``.map`` file: a header, then ``height`` rows of ``width`` cells.

    The header is ``type octile`` (the one type of the format), ``height <H>``,
    ``width <W>`` and ``map``; ``.``, ``G`` and ``S`` cells are free, ``@``,
    ``O``, ``T`` and ``W`` are blocked. Each cell becomes a ``cell_size`` square (metres); adjacent blocked
    cells are merged into rectangles (:func:`merge_blocked`). The map has no
    stations: :func:`load_layout` places them, or pass your own
    ``dataclasses.replace(layout, pick=..., drop=...)``.

    Raises:
        MapFormatError: naming the line and what was expected there (or that the
            file is not text at all).
        ValueError: a map without a free cell, or a ``cell_size`` that is not a
            positive finite number.
    """
    if not (
        isinstance(cell_size, numbers.Real)  # numpy's floats too
        and not isinstance(cell_size, bool)
        and math.isfinite(cell_size)
        and cell_size > 0
    ):
        raise ValueError(
            f"read_map cell_size={cell_size!r}: expected a positive finite number (the side "
            "of a map cell, in metres)"
        )
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"map file {str(path)!r} does not exist")
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except UnicodeDecodeError as err:
        raise MapFormatError(
            f"{path}: not a text map (byte {err.object[err.start]:#04x} at offset {err.start} "
            "is not UTF-8 text); expected a MovingAI .map file: the lines 'type octile', "
            "'height <H>', 'width <W>', 'map', then the rows of cells"
        ) from None

    def header(i: int, key: str) -> str:
        if i >= len(lines):
            raise MapFormatError(f"{path}: the file ends before its {key!r} line")
        parts = lines[i].split()
        if not parts or parts[0].lower() != key:
            raise MapFormatError(f"{path}, line {i + 1}: expected {key!r}, got {lines[i]!r}")
        return " ".join(parts[1:])

    kind = header(0, "type")
    if kind.lower() not in MAP_TYPES:
        raise MapFormatError(
            f"{path}, line 1: type must be {' or '.join(map(repr, MAP_TYPES))}, got {lines[0]!r}"
        )
    size = {}
    for i, key in ((1, "height"), (2, "width")):
        value = header(i, key)
        if not value.isdigit() or int(value) < 1:
            raise MapFormatError(
                f"{path}, line {i + 1}: {key} must be a positive integer, got {value!r}"
            )
        size[key] = int(value)
    header(3, "map")
    rows = lines[4:]
    while rows and not rows[-1].strip():
        rows.pop()
    if len(rows) != size["height"]:
        raise MapFormatError(f"{path}: height {size['height']} but {len(rows)} rows of cells")
    grid = torch.zeros(size["height"], size["width"], dtype=torch.bool, device="cpu")
    for r, row in enumerate(rows):
        if len(row) != size["width"]:
            raise MapFormatError(
                f"{path}, line {r + 5}: width {size['width']} but {len(row)} cells"
            )
        for c, cell in enumerate(row):
            if cell in BLOCKED_CELLS:
                grid[r, c] = True
            elif cell not in FREE_CELLS:
                raise MapFormatError(
                    f"{path}, line {r + 5}, column {c + 1}: unknown cell {cell!r} (free: "
                    f"{''.join(sorted(FREE_CELLS))}, blocked: {''.join(sorted(BLOCKED_CELLS))})"
                )
    if bool(grid.all()):
        raise ValueError(f"{path}: the map has no free cell")
    return _grid_layout(grid, cell_size, name=path.stem)


def write_map(layout: Layout, path: str | Path, cell_size: float = 0.1) -> Path:
    """Writes ``layout`` as a MovingAI ``.map`` file of ``cell_size`` cells (``type octile``)."""
    grid = layout.to_grid(cell_size)
    rows = ["".join("@" if cell else "." for cell in row) for row in grid.tolist()]
    text = "\n".join(
        ["type octile", f"height {grid.shape[0]}", f"width {grid.shape[1]}", "map", *rows]
    )
    path = Path(path)
    path.write_text(text + "\n")
    return path


def warehouse(
    rows: int = 3,
    cols: int = 2,
    *,
    shelf_length: float = 1.6,
    shelf_depth: float = 0.4,
    aisle_width: float = 0.5,
    cross_aisle_width: float = 0.6,
    margin: float = 0.6,
    name: str | None = None,
) -> Layout:
    """A warehouse floor: ``rows x cols`` shelf blocks, aisles, a perimeter corridor, stations.

    Each shelf block is ``shelf_length`` (along x) by ``shelf_depth`` (along y).
    Aisles of ``aisle_width`` separate the rows, cross-aisles of
    ``cross_aisle_width`` the columns, and a corridor of ``margin`` runs around
    the floor. One pick station sits in the left corridor and one drop station
    in the right corridor at the mouth of each aisle and beside the outer rows
    (``rows + 1`` of each), in the middle of the corridor.

    Examples:
        >>> lay = warehouse(rows=2, cols=2)
        >>> len(lay.rectangles), len(lay.pick), len(lay.drop)
        (4, 3, 3)
        >>> round(lay.width, 2), round(lay.height, 2)
        (5.0, 2.5)
    """
    for key, value in (("rows", rows), ("cols", cols)):
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise ValueError(f"warehouse {key}={value!r}: expected a positive integer")
    sizes = {
        "shelf_length": shelf_length,
        "shelf_depth": shelf_depth,
        "aisle_width": aisle_width,
        "cross_aisle_width": cross_aisle_width,
        "margin": margin,
    }
    for key, value in sizes.items():
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ValueError(f"warehouse {key}={value!r}: expected a positive finite number")
    width = 2 * margin + cols * shelf_length + (cols - 1) * cross_aisle_width
    height = 2 * margin + rows * shelf_depth + (rows - 1) * aisle_width
    x0, y0 = -width / 2, -height / 2
    rects = []
    for i in range(rows):
        bottom = y0 + margin + i * (shelf_depth + aisle_width)
        for j in range(cols):
            left = x0 + margin + j * (shelf_length + cross_aisle_width)
            rects.append([left, bottom, left + shelf_length, bottom + shelf_depth])
    # the free lanes along y: below the first row, each aisle, above the last row
    lanes = [y0 + margin / 2]
    lanes += [
        y0 + margin + i * (shelf_depth + aisle_width) + shelf_depth + aisle_width / 2
        for i in range(rows - 1)
    ]
    lanes.append(-y0 - margin / 2)
    pick = [[x0 + margin / 2, y] for y in lanes]
    drop = [[-x0 - margin / 2, y] for y in lanes]
    return Layout(
        width,
        height,
        rectangles=rects,
        pick=pick,
        drop=drop,
        name=name or f"warehouse {rows}x{cols}",
    )


#: shipped layouts by name (``load_layout("warehouse_small")``); see docs/envs/warehouse.md
LAYOUTS = {
    "warehouse_small": dict(rows=3, cols=2),
    "warehouse_medium": dict(rows=4, cols=3),
    "warehouse_large": dict(rows=6, cols=4),
    "warehouse_xl": dict(rows=8, cols=6),
}

#: the ``.map`` files shipped with the package, by name
MAPS_DIR = Path(__file__).with_name("maps")


def shipped_maps() -> dict[str, Path]:
    """The ``.map`` files shipped in ``agv_torchrl/envs/maps``, by file stem."""
    return {p.stem: p for p in sorted(MAPS_DIR.glob("*.map"))}


def load_layout(spec: None | str | Path | Layout, cell_size: float = 0.1) -> Layout | None:
    """A layout from ``None`` (the open arena: returns ``None``), a name, a ``.map`` path or a layout.

    A name is one of :data:`LAYOUTS` or of the shipped maps (:func:`shipped_maps`).
    A map read from a file gets one pick station in the free cell nearest the
    middle of its left edge and one drop station nearest the middle of its right
    edge, both in the largest connected part of its free floor (a room walled
    off from it holds neither).

    Examples:
        >>> load_layout("warehouse_small").name
        'warehouse_small'
        >>> load_layout("nowhere")
        Traceback (most recent call last):
        ...
        ValueError: layout='nowhere': expected None, a path to a .map file, a Layout, or one of warehouse_large, warehouse_medium, warehouse_small, warehouse_xl, warehouse_small_grid
    """
    if spec is None or isinstance(spec, Layout):
        return spec
    if isinstance(spec, str) and spec in LAYOUTS:
        return warehouse(**LAYOUTS[spec], name=spec)
    maps = shipped_maps()
    names = ", ".join([*sorted(LAYOUTS), *maps])
    if not isinstance(spec, (str, os.PathLike)):
        raise ValueError(
            f"layout={spec!r} ({type(spec).__name__}): expected None, a path to a .map file, "
            f"a Layout, or one of {names}"
        )
    if isinstance(spec, str) and spec in maps:
        spec = maps[spec]
    path = Path(spec)
    if path.suffix == ".map":
        layout = read_map(path, cell_size)
        return dataclasses.replace(
            layout, pick=[_free_point_near(layout, -1.0)], drop=[_free_point_near(layout, 1.0)]
        )
    raise ValueError(
        f"layout={spec!r}: expected None, a path to a .map file, a Layout, or one of {names}"
    )


def _free_point_near(layout: Layout, side: float) -> list[float]:
    """The free cell centre nearest the middle of the left (``side=-1``) or right edge.

    Only the cells of the largest connected part of the free floor are candidates.
    """
    cell = min(layout.width, layout.height) / 64
    x0, y0, x1, y1 = layout.bounds
    xs = torch.arange(x0 + cell / 2, x1, cell, device="cpu")
    ys = torch.arange(y0 + cell / 2, y1, cell, device="cpu")
    points = torch.stack(torch.meshgrid(xs, ys, indexing="xy"), -1).reshape(-1, 2)
    if len(layout.rectangles):
        points = points[(rect_gap(points, layout.rectangles) > cell).all(-1)]
    if not len(points):
        raise ValueError(f"layout {layout.name!r} has no free room for a station")
    # in the largest connected part of the floor (a map's islands hold no station), so
    # that the two stations can reach each other
    region = free_regions(layout, points, cell)
    points = points[region == torch.bincount(region).argmax()]
    goal = torch.tensor([side * layout.width / 2, 0.0], device="cpu")
    return points[(points - goal).norm(dim=-1).argmin()].tolist()


def sample_free_points(
    layout: Layout,
    shape: Sequence[int],
    *,
    clearance: float,
    generator: torch.Generator,
    device: torch.device | str | None = None,
    tries: int = 32,
) -> torch.Tensor:
    """Uniform points ``[*shape, 2]`` on the floor at least ``clearance`` from walls and shelves.

    Rejection sampling, batched: ``tries`` candidates per point, the first clear
    one kept. Raises ``ValueError`` when some point found no clear candidate
    (the layout has too little free room for that clearance).
    """
    x0, y0, x1, y1 = layout.bounds
    low = torch.tensor([x0 + clearance, y0 + clearance], device=device)
    high = torch.tensor([x1 - clearance, y1 - clearance], device=device)
    if (high <= low).any():
        raise ValueError(
            f"clearance={clearance} leaves no room on the {layout.width} x {layout.height} floor"
        )
    u = torch.rand(*shape, tries, 2, generator=generator, device=device)
    candidates = low + u * (high - low)
    rects = layout.rectangles.to(candidates.device)
    clear = (rect_gap(candidates, rects) >= clearance).all(-1) if len(rects) else None
    if clear is None:
        return candidates[..., 0, :]
    if not bool(clear.any(-1).all()):
        share = float(clear.float().mean())
        raise ValueError(
            f"layout {layout.name!r}: no point clear of the shelves by clearance={clearance} "
            f"in {tries} tries ({share:.1%} of the floor is clear); lower the clearance"
        )
    first = clear.to(torch.int8).argmax(-1)  # [*shape]
    index = first[..., None, None].expand(*first.shape, 1, 2)
    return candidates.gather(-2, index).squeeze(-2)


def draw_layout(layout: Layout, ax=None):
    """Draws the floor, shelves and stations with matplotlib; returns the axes."""
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    if ax is None:
        _, ax = plt.subplots(figsize=(6, 6 * layout.height / layout.width))
    x0, y0, x1, y1 = layout.bounds
    ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, lw=1.5, color="black"))
    for xa, ya, xb, yb in layout.rectangles.tolist():
        ax.add_patch(Rectangle((xa, ya), xb - xa, yb - ya, color="#8c6d46"))
    for points, marker, label in ((layout.pick, "s", "pick"), (layout.drop, "D", "drop")):
        if len(points):
            ax.scatter(points[:, 0], points[:, 1], marker=marker, s=40, label=label, zorder=3)
    ax.set_xlim(x0 - 0.05, x1 + 0.05)
    ax.set_ylim(y0 - 0.05, y1 + 0.05)
    ax.set_aspect("equal")
    ax.set_title(layout.name)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.02), ncol=2, frameon=False)
    return ax


#: free_regions' answers, by (bounds, shelves, points, clearance): an env with a
#: layout is built several times per run (the config check, training, evaluation)
_REGIONS: dict[tuple, torch.Tensor] = {}


def free_regions(layout: Layout, points: torch.Tensor, clearance: float) -> torch.Tensor:
    """``[N]`` (int64, on the host): the connected region of the free area each point ``[N, 2]`` lies in.

    See :func:`_free_regions` (the search); the answer is kept per layout
    geometry, points and clearance (at most 64 of them), as building a
    layout's env again asks the same question.

    Examples:
        >>> lay = Layout(3.0, 1.0, rectangles=[[-0.1, -0.5, 0.1, 0.5]])  # a full-height wall
        >>> free_regions(lay, torch.tensor([[-1.0, 0.0], [-0.5, 0.2], [1.0, 0.0]]), 0.1).tolist()
        [0, 0, 1]
    """
    host = points.detach().to("cpu", torch.float64)
    key = (
        tuple(layout.bounds),
        layout.rectangles.detach().to("cpu", torch.float64).numpy().tobytes(),
        host.numpy().tobytes(),
        float(clearance),
    )
    if key not in _REGIONS:
        if len(_REGIONS) >= 64:
            _REGIONS.pop(next(iter(_REGIONS)))
        _REGIONS[key] = _free_regions(layout, host, clearance)
    return _REGIONS[key].clone()


def _free_regions(layout: Layout, points: torch.Tensor, clearance: float) -> torch.Tensor:
    """``[N]`` (int64): the connected region of the free area each point ``[N, 2]`` lies in.

    The free area is the floor's points at least ``clearance`` from shelves and
    walls. It is approximated on a grid of ``cell = clearance / 3`` cells: a
    cell is open when its centre keeps ``clearance - cell / sqrt(2)`` (so the
    cell of any point at least ``clearance`` clear is open, and a step between
    8-neighbouring open cells stays more than ``clearance / 2`` clear: no step
    crosses a shelf), and regions are 8-connected open cells. Each point, which
    should keep ``clearance`` itself, takes the region of its cell; regions are
    numbered in the order of the points that first reach them.

    Examples:
        >>> lay = Layout(3.0, 1.0, rectangles=[[-0.1, -0.5, 0.1, 0.5]])  # a full-height wall
        >>> free_regions(lay, torch.tensor([[-1.0, 0.0], [-0.5, 0.2], [1.0, 0.0]]), 0.1).tolist()
        [0, 0, 1]
    """
    if not (clearance > 0 and math.isfinite(clearance)):
        raise ValueError(f"clearance={clearance!r}: expected a positive finite number")
    cell = clearance / 3
    least = clearance - cell / math.sqrt(2.0)
    x0, y0, x1, y1 = layout.bounds
    cols, rows = max(1, math.ceil(layout.width / cell)), max(1, math.ceil(layout.height / cell))
    xs = x0 + (torch.arange(cols, dtype=torch.float64, device="cpu") + 0.5) * cell
    ys = y0 + (torch.arange(rows, dtype=torch.float64, device="cpu") + 0.5) * cell
    wall = torch.minimum(
        torch.minimum(xs - x0, x1 - xs).unsqueeze(0), torch.minimum(ys - y0, y1 - ys).unsqueeze(1)
    )  # [rows, cols], row 0 at the bottom
    shut = wall < least
    for xa, ya, xb, yb in layout.rectangles.tolist():
        # the cells whose centre can lie within ``least`` of this rectangle
        c0, c1 = (
            max(0, math.floor((xa - least - x0) / cell)),
            min(cols, math.ceil((xb + least - x0) / cell) + 1),
        )
        r0, r1 = (
            max(0, math.floor((ya - least - y0) / cell)),
            min(rows, math.ceil((yb + least - y0) / cell) + 1),
        )
        if c0 >= c1 or r0 >= r1:
            continue
        dx = torch.clamp(torch.maximum(xa - xs[c0:c1], xs[c0:c1] - xb), min=0.0)
        dy = torch.clamp(torch.maximum(ya - ys[r0:r1], ys[r0:r1] - yb), min=0.0)
        gap = torch.hypot(dx.unsqueeze(0), dy.unsqueeze(1))
        shut[r0:r1, c0:c1] |= gap < least
    points = points.detach().to("cpu", torch.float64)
    col = ((points[:, 0] - x0) / cell).floor().long().clamp(0, cols - 1)
    row = ((points[:, 1] - y0) / cell).floor().long().clamp(0, rows - 1)
    shut[row, col] = False  # a point's own cell (open already, but for rounding)
    open_ = (~shut).reshape(-1).tolist()
    label = [-1] * (rows * cols)
    steps = [(dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if dr or dc]
    regions = 0
    out = []
    for start in (row * cols + col).tolist():
        if label[start] < 0:
            label[start] = regions
            todo = deque([start])
            while todo:
                here = todo.popleft()
                r, c = divmod(here, cols)
                for dr, dc in steps:
                    rr, cc = r + dr, c + dc
                    if 0 <= rr < rows and 0 <= cc < cols:
                        there = rr * cols + cc
                        if open_[there] and label[there] < 0:
                            label[there] = regions
                            todo.append(there)
            regions += 1
        out.append(label[start])
    return torch.tensor(out, dtype=torch.int64, device="cpu")
