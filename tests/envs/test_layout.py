"""Warehouse layouts: rectangles, the generator, MovingAI maps, free-space sampling."""

from __future__ import annotations

import dataclasses
import itertools
import math
from pathlib import Path

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from agv_torchrl.envs.layout import (
    LAYOUTS,
    Layout,
    MapFormatError,
    cast_rays,
    load_layout,
    merge_blocked,
    read_map,
    rect_gap,
    sample_free_points,
    shipped_maps,
    warehouse,
    write_map,
)

TINY = Path(__file__).with_name("maps") / "tiny.map"
coord = st.floats(-3, 3, allow_nan=False, width=32)


def brute_force_gap(point: torch.Tensor, rect: list[float], n: int = 401) -> float:
    """Distance from ``point`` to a dense set of points of the rectangle (its boundary and inside)."""
    x0, y0, x1, y1 = rect
    xs, ys = torch.linspace(x0, x1, n), torch.linspace(y0, y1, n)
    inside = x0 <= point[0] <= x1 and y0 <= point[1] <= y1
    if inside:
        return 0.0
    boundary = torch.cat(
        [
            torch.stack((xs, torch.full_like(xs, y0)), -1),
            torch.stack((xs, torch.full_like(xs, y1)), -1),
            torch.stack((torch.full_like(ys, x0), ys), -1),
            torch.stack((torch.full_like(ys, x1), ys), -1),
        ]
    )
    return float((boundary - point).norm(dim=-1).min())


class TestRectGap:
    @given(px=coord, py=coord, x0=coord, y0=coord, w=st.floats(0.05, 2), h=st.floats(0.05, 2))
    @settings(max_examples=150, deadline=None)
    def test_matches_a_brute_force_oracle(self, px, py, x0, y0, w, h):
        rect = [x0, y0, x0 + w, y0 + h]
        point = torch.tensor([px, py])
        gap = float(rect_gap(point.unsqueeze(0), torch.tensor([rect]))[0, 0])
        # the oracle's sampling of the boundary is finer than max(w, h) / 400
        assert gap == pytest.approx(brute_force_gap(point, rect), abs=2 * max(w, h) / 400 + 1e-5)

    def test_a_disc_touches_a_rectangle_exactly_at_its_radius(self):
        box = torch.tensor([[0.0, 0.0, 1.0, 1.0]])
        corner = torch.tensor([[1.3, 1.4]])  # 0.5 from the corner (1, 1)
        gap = rect_gap(corner, box)
        assert torch.allclose(gap, torch.tensor([[0.5]]))
        assert bool(gap <= 0.5 + 1e-6) and not bool(gap <= 0.49)

    def test_batched_over_points_and_rectangles(self):
        lay = warehouse(rows=2, cols=2)
        points = torch.zeros(7, 3, 2)
        assert rect_gap(points, lay.rectangles).shape == (7, 3, 4)


class TestMergeBlocked:
    @given(
        rows=st.integers(1, 9),
        cols=st.integers(1, 9),
        seed=st.integers(0, 2**16),
        density=st.floats(0, 1),
    )
    @settings(max_examples=60, deadline=None)
    def test_rectangles_cover_exactly_the_blocked_cells_once(self, rows, cols, seed, density):
        g = torch.Generator().manual_seed(seed)
        grid = torch.rand(rows, cols, generator=g) < density
        cover = torch.zeros(rows, cols, dtype=torch.int64)
        for r, c, nr, nc in merge_blocked(grid):
            assert nr >= 1 and nc >= 1
            cover[r : r + nr, c : c + nc] += 1
        assert torch.equal(cover, grid.long())  # every blocked cell once, no free cell

    def test_shelf_blocks_become_one_rectangle_each(self):
        grid = warehouse(rows=3, cols=2).to_grid(0.1)
        assert len(merge_blocked(grid)) == 6


class TestMaps:
    def test_tiny_map_reads_into_merged_rectangles(self):
        lay = read_map(TINY, cell_size=0.5)
        assert (lay.width, lay.height) == (4.0, 3.0)
        assert len(lay.rectangles) == 3  # the @ block, the T block, the O row
        # the @ block: rows 1-2, columns 1-2 of a 6-row map centred on the origin
        assert lay.rectangles[0].tolist() == [-1.5, 0.0, -0.5, 1.0]
        assert torch.equal(lay.to_grid(0.5), _grid_of(TINY))

    def test_round_trip_through_a_file(self, tmp_path):
        lay = read_map(TINY, cell_size=0.5)
        again = read_map(write_map(lay, tmp_path / "again.map", cell_size=0.5), cell_size=0.5)
        assert torch.equal(again.rectangles, lay.rectangles)
        assert (again.width, again.height) == (lay.width, lay.height)

    def test_a_generated_warehouse_survives_the_map_format(self, tmp_path):
        lay = warehouse(rows=2, cols=3)
        back = read_map(write_map(lay, tmp_path / "w.map", cell_size=0.1), cell_size=0.1)
        assert torch.allclose(in_order(back.rectangles), in_order(lay.rectangles), atol=1e-5)

    @pytest.mark.parametrize(
        "text, named",
        [
            ("", "ends before its 'type' line"),
            ("type octile\nwidth 3\nheight 2\nmap\n...\n...\n", "line 2: expected 'height'"),
            ("type octile\nheight two\nwidth 3\nmap\n", "height must be a positive integer"),
            ("type octile\nheight 2\nwidth 3\nmap\n...\n", "height 2 but 1 rows"),
            ("type octile\nheight 2\nwidth 3\nmap\n...\n....\n", "line 6: width 3 but 4 cells"),
            ("type octile\nheight 2\nwidth 3\nmap\n...\n.x.\n", "column 2: unknown cell 'x'"),
        ],
    )
    def test_malformed_maps_name_the_problem(self, tmp_path, text, named):
        path = tmp_path / "bad.map"
        path.write_text(text)
        with pytest.raises(MapFormatError, match=named.replace("(", r"\(")):
            read_map(path)

    def test_a_map_without_a_free_cell_is_refused(self, tmp_path):
        path = tmp_path / "full.map"
        path.write_text("type octile\nheight 2\nwidth 2\nmap\n@@\nTO\n")
        with pytest.raises(ValueError, match="no free cell"):
            read_map(path)

    def test_a_missing_file_is_named(self, tmp_path):
        with pytest.raises(FileNotFoundError, match="nope.map"):
            read_map(tmp_path / "nope.map")

    def test_a_binary_file_is_named_as_not_a_text_map(self, tmp_path):
        path = tmp_path / "binary.map"
        path.write_bytes(b"type octile\nheight 1\nwidth 1\nmap\n" + bytes(range(128, 256)))
        with pytest.raises(MapFormatError, match=r"binary\.map: not a text map"):
            read_map(path)

    @pytest.mark.parametrize("line", ["type banana", "type", "type octile extra"])
    def test_a_type_other_than_octile_is_refused(self, tmp_path, line):
        path = tmp_path / "typed.map"
        path.write_text(f"{line}\nheight 1\nwidth 2\nmap\n..\n")
        with pytest.raises(MapFormatError, match=f"line 1: type must be 'octile', got {line!r}"):
            read_map(path)

    @pytest.mark.parametrize("cell_size", [0, -0.1, float("nan"), float("inf"), "0.1", True])
    def test_a_bad_cell_size_is_named(self, cell_size):
        with pytest.raises(ValueError, match=r"read_map cell_size=.*: expected a positive finite"):
            read_map(TINY, cell_size=cell_size)


def in_order(rects: torch.Tensor) -> torch.Tensor:
    """Rectangles sorted by their lower-left corner (y, then x), rounded to a micrometre."""
    rounded = (rects * 1e6).round() / 1e6
    return torch.tensor(sorted(rounded.tolist(), key=lambda r: (r[1], r[0])))


def _grid_of(path: Path) -> torch.Tensor:
    rows = path.read_text().splitlines()[4:]
    return torch.tensor([[cell in "@OTW" for cell in row] for row in rows])


class TestWarehouse:
    @pytest.mark.parametrize("name", sorted(LAYOUTS))
    def test_presets_keep_their_aisles_and_stations_free(self, name):
        lay = load_layout(name)
        x0, y0, x1, y1 = lay.bounds
        r = lay.rectangles
        assert bool((r[:, 0] >= x0).all() and (r[:, 2] <= x1).all())
        assert bool((r[:, 1] >= y0).all() and (r[:, 3] <= y1).all())
        # shelf blocks keep at least an aisle (0.5 m) between each other
        for i in range(len(r)):
            others = torch.cat((r[:i], r[i + 1 :]))
            assert float(rect_gap(_corners(r[i : i + 1]), others).min()) >= 0.5 - 1e-5
        # every station is clear of the shelves by half the corridor
        stations = torch.cat((lay.pick, lay.drop))
        assert len(lay.pick) == len(lay.drop) == LAYOUTS[name]["rows"] + 1
        assert bool((rect_gap(stations, r) >= 0.3 - 1e-5).all())

    @pytest.mark.parametrize(
        "kwargs, named",
        [
            ({"rows": 0}, "rows=0"),
            ({"cols": 1.5}, "cols=1.5"),
            ({"aisle_width": -0.1}, "aisle_width=-0.1"),
            ({"margin": float("nan")}, "margin=nan"),
        ],
    )
    def test_bad_generator_values_are_named(self, kwargs, named):
        with pytest.raises(ValueError, match=named):
            warehouse(**kwargs)


def _corners(rects: torch.Tensor) -> torch.Tensor:
    x0, y0, x1, y1 = rects.unbind(-1)
    return torch.stack(
        [torch.stack(p, -1) for p in ((x0, y0), (x0, y1), (x1, y0), (x1, y1))], 0
    ).reshape(-1, 2)


class TestLayout:
    @pytest.mark.parametrize(
        "kwargs, named",
        [
            ({"width": 0.0}, "width=0.0"),
            ({"rectangles": [[0, 0, 1]]}, r"rectangles: expected shape \[N, 4\]"),
            ({"rectangles": [[0.5, 0, 0.2, 1]]}, r"rectangles\[0\]"),
            ({"rectangles": [[0, 0, float("nan"), 1]]}, "must be finite"),
            ({"pick": [[5.0, 0.0]]}, r"pick\[0\]=\[5.0, 0.0\] lies outside the floor"),
        ],
    )
    def test_bad_values_are_named(self, kwargs, named):
        args = {"width": 2.0, "height": 2.0, **kwargs}
        with pytest.raises(ValueError, match=named):
            Layout(**args)

    def test_load_layout_takes_none_names_paths_and_layouts(self):
        assert load_layout(None) is None
        lay = warehouse()
        assert load_layout(lay) is lay
        from_path = load_layout(TINY, cell_size=0.5)
        assert len(from_path.pick) == len(from_path.drop) == 1
        assert bool((rect_gap(from_path.pick, from_path.rectangles) > 0).all())
        assert "warehouse_small_grid" in shipped_maps()
        shipped = load_layout("warehouse_small_grid")
        generated = load_layout("warehouse_small").rectangles
        assert torch.allclose(in_order(shipped.rectangles), in_order(generated), atol=1e-5)

    def test_unknown_names_list_what_is_allowed(self):
        with pytest.raises(ValueError, match="warehouse_small, warehouse_xl"):
            load_layout("warehouse_tiny")

    @pytest.mark.parametrize("spec", [5, 1.5, b"warehouse_small", ["warehouse_small"]])
    def test_a_value_of_another_type_is_named_with_what_is_allowed(self, spec):
        with pytest.raises(
            ValueError, match=r"layout=.* \((int|float|bytes|list)\): expected None"
        ):
            load_layout(spec)
        with pytest.raises(
            ValueError, match="a path to a .map file, a Layout, or one of warehouse"
        ):
            load_layout(spec)


class TestFreePoints:
    def test_points_never_fall_inside_a_shelf(self):
        lay = load_layout("warehouse_medium")
        g = torch.Generator().manual_seed(0)
        points = sample_free_points(lay, (256, 8), clearance=0.1, generator=g)
        assert points.shape == (256, 8, 2)
        assert bool((rect_gap(points, lay.rectangles) >= 0.1).all())
        x0, y0, x1, y1 = lay.bounds
        assert bool((points[..., 0] >= x0 + 0.1).all() and (points[..., 1] <= y1 - 0.1).all())

    def test_same_generator_same_points(self):
        lay = warehouse()
        a, b = (
            sample_free_points(
                lay, (16,), clearance=0.1, generator=torch.Generator().manual_seed(3)
            )
            for _ in range(2)
        )
        assert torch.equal(a, b)

    def test_no_free_room_is_an_error_that_says_so(self):
        walled = Layout(2.0, 2.0, rectangles=[[-1.0, -1.0, 1.0, 0.95]])
        with pytest.raises(ValueError, match="no point clear of the shelves"):
            sample_free_points(walled, (64,), clearance=0.1, generator=torch.Generator())
        with pytest.raises(ValueError, match="leaves no room"):
            sample_free_points(walled, (4,), clearance=1.5, generator=torch.Generator())

    def test_a_layout_replaced_keeps_its_checks(self):
        with pytest.raises(ValueError, match="outside the floor"):
            dataclasses.replace(warehouse(), drop=[[100.0, 0.0]])


def marched(origin, angle, *, rects, discs, radius, bounds, max_range, step=1e-3):
    """The first distance along the ray, in ``step`` increments, at which the point is blocked."""
    t = torch.arange(0, max_range + step, step)
    points = origin + t[:, None] * torch.tensor([math.cos(angle), math.sin(angle)])
    blocked = torch.zeros(len(t), dtype=torch.bool)
    if len(rects):
        blocked |= (rect_gap(points, rects) <= 0).any(-1)
    if len(discs):
        blocked |= (torch.cdist(points, discs) <= radius).any(-1)
    x0, y0, x1, y1 = bounds
    blocked |= (points[:, 0] < x0) | (points[:, 0] > x1) | (points[:, 1] < y0) | (points[:, 1] > y1)
    first = blocked.to(torch.int8).argmax()
    return float(t[first]) if bool(blocked.any()) else max_range


class TestRayCasting:
    def test_analytic_cases(self):
        box = torch.tensor([[1.0, -0.5, 2.0, 0.5]])
        angles = torch.tensor([0.0, math.pi, math.pi / 2, math.atan2(0.5, 1.0)])
        got = cast_rays(
            torch.zeros(2), angles, max_range=5.0, rectangles=box, bounds=(-3, -1, 3, 1)
        )
        # ahead: the box's face at x = 1; behind: the wall at x = -3; up: the wall at
        # y = 1; towards the box's corner (1, 0.5): sqrt(1.25)
        assert torch.allclose(got, torch.tensor([1.0, 3.0, 1.0, math.sqrt(1.25)]), atol=1e-5)
        disc = cast_rays(
            torch.zeros(2),
            torch.tensor([0.0, math.pi]),
            max_range=5.0,
            discs=torch.tensor([[2.0, 0.0]]),
            radius=0.5,
        )
        assert torch.allclose(disc, torch.tensor([1.5, 5.0]))

    def test_inside_reads_zero(self):
        box = torch.tensor([[-1.0, -1.0, 1.0, 1.0]])
        angles = torch.linspace(0, 2 * math.pi, 9)[:-1]
        assert cast_rays(torch.zeros(2), angles, max_range=3.0, rectangles=box).eq(0).all()
        inside_disc = cast_rays(
            torch.zeros(2), angles, max_range=3.0, discs=torch.zeros(1, 2), radius=0.2
        )
        assert inside_disc.eq(0).all()

    @given(
        ox=st.floats(-1.9, 1.9),
        oy=st.floats(-1.9, 1.9),
        angle=st.floats(-math.pi, math.pi),
        seed=st.integers(0, 2**16),
    )
    @settings(max_examples=60, deadline=None)
    def test_matches_ray_marching(self, ox, oy, angle, seed):
        g = torch.Generator().manual_seed(seed)
        corner = torch.rand(3, 2, generator=g) * 3 - 1.5
        rects = torch.cat((corner, corner + 0.1 + torch.rand(3, 2, generator=g) * 0.6), -1)
        discs = torch.rand(2, 2, generator=g) * 3 - 1.5
        bounds = (-2.0, -2.0, 2.0, 2.0)
        origin = torch.tensor([ox, oy])
        got = cast_rays(
            origin,
            torch.tensor([angle]),
            max_range=3.0,
            rectangles=rects,
            discs=discs,
            radius=0.15,
            bounds=bounds,
        )
        expected = marched(
            origin, angle, rects=rects, discs=discs, radius=0.15, bounds=bounds, max_range=3.0
        )
        assert float(got[0]) == pytest.approx(expected, abs=2e-3)

    def test_a_batch_reads_what_each_origin_reads_alone(self):
        """Per-origin boxes [..., R, 4], discs [..., M, 2] and radii [M] broadcast origin by origin."""
        g = torch.Generator().manual_seed(3)
        origins = torch.rand(4, 3, 2, generator=g) * 3 - 1.5
        angles = torch.rand(4, 3, 5, generator=g) * 2 * math.pi - math.pi
        corner = torch.rand(4, 3, 6, 2, generator=g) * 3 - 1.5
        rects = torch.cat((corner, corner + 0.1 + torch.rand(4, 3, 6, 2, generator=g)), -1)
        discs = torch.rand(4, 3, 2, 2, generator=g) * 3 - 1.5
        radius = torch.tensor([0.1, 0.3])
        bounds = (-2.0, -1.7, 2.2, 1.9)
        got = cast_rays(
            origins,
            angles,
            max_range=3.0,
            rectangles=rects,
            discs=discs,
            radius=radius,
            bounds=bounds,
        )
        for i, j in itertools.product(range(4), range(3)):
            alone = cast_rays(
                origins[i, j],
                angles[i, j],
                max_range=3.0,
                rectangles=rects[i, j],
                discs=discs[i, j],
                radius=radius,
                bounds=bounds,
            )
            assert torch.equal(got[i, j], alone)
        assert bool((got < 3.0).any()) and bool((got > 0).any())  # they meet things, not all

    def test_batched_shapes(self):
        lay = warehouse()
        g = torch.Generator().manual_seed(0)
        origins = sample_free_points(lay, (32, 8), clearance=0.1, generator=g)
        angles = torch.linspace(-math.pi, math.pi, 17)[:-1].expand(32, 8, 16)
        others = torch.stack([origins.roll(k, dims=1) for k in range(1, 8)], -2)  # [32, 8, 7, 2]
        got = cast_rays(
            origins,
            angles,
            max_range=2.0,
            rectangles=lay.rectangles,
            discs=others,
            radius=0.07,
            bounds=lay.bounds,
        )
        assert got.shape == (32, 8, 16)
        assert bool(((got >= 0) & (got <= 2.0)).all())
        # an AGV clear of the others (none starts inside a shelf) sees some free room
        clear = (others - origins.unsqueeze(-2)).norm(dim=-1).amin(-1) > 0.07
        assert bool((got > 0).any(-1)[clear].all())


def test_draw_layout_draws_the_floor_every_shelf_and_the_stations():
    import matplotlib

    matplotlib.use("Agg")
    from agv_torchrl.envs.layout import draw_layout

    lay = warehouse(rows=2, cols=3)
    ax = draw_layout(lay)
    assert len(ax.patches) == 1 + len(lay.rectangles)  # the floor's outline, then the shelves
    assert len(ax.collections) == 2  # pick and drop stations
    assert ax.get_title() == lay.name
