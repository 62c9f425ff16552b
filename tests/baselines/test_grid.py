"""Shortest paths on occupancy grids: the distance field and its descent."""

from __future__ import annotations

import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from agv_torchrl.baselines.grid import MOVES, descend, distance_field, distance_fields
from agv_torchrl.envs.layout import load_layout


def octile(a, b) -> float:
    dr, dc = abs(a[0] - b[0]), abs(a[1] - b[1])
    return max(dr, dc) + (math.sqrt(2) - 1) * min(dr, dc)


class TestDistanceField:
    def test_an_empty_grid_gives_octile_distances(self):
        grid = torch.zeros(7, 9, dtype=torch.bool)
        field = distance_field(grid, [(3, 4)], cell_size=0.5)
        for r in range(7):
            for c in range(9):
                assert field[r, c].item() == pytest.approx(0.5 * octile((r, c), (3, 4)), rel=1e-6)

    def test_blocked_and_cut_off_cells_read_inf(self):
        grid = torch.zeros(5, 5, dtype=torch.bool)
        grid[:, 2] = True  # a full wall
        field = distance_field(grid, [(0, 0)])
        assert torch.isinf(field[:, 2:]).all() and torch.isfinite(field[:, :2]).all()

    @given(seed=st.integers(0, 2**16), density=st.floats(0, 0.4))
    @settings(max_examples=40, deadline=None)
    def test_descent_is_a_valid_shortest_path(self, seed, density):
        g = torch.Generator().manual_seed(seed)
        grid = torch.rand(8, 8, generator=g) < density
        grid[0, 0] = grid[7, 7] = False
        field = distance_field(grid, [(7, 7)])
        if not math.isfinite(field[0, 0]):
            with pytest.raises(ValueError, match="no goal can be reached"):
                descend(field, (0, 0))
            return
        path = descend(field, (0, 0))
        assert path[0] == (0, 0) and path[-1] == (7, 7)
        length = 0.0
        for (r, c), (rr, cc) in zip(path[:-1], path[1:], strict=True):
            assert not grid[rr, cc]  # never through a blocked cell
            assert max(abs(rr - r), abs(cc - c)) == 1
            if rr != r and cc != c:  # a diagonal step cuts no blocked corner
                assert not grid[rr, c] and not grid[r, cc]
            length += math.hypot(rr - r, cc - c)
        assert length == pytest.approx(field[0, 0].item(), rel=1e-5)

    def test_the_paths_of_a_warehouse_stay_in_its_aisles(self):
        lay = load_layout("warehouse_small")
        grid = lay.to_grid(0.1)
        rows, cols = grid.shape
        goal = (rows // 2, cols - 2)  # the right corridor
        field = distance_field(grid, [goal], cell_size=0.1)
        path = descend(field, (rows // 2, 1), cell_size=0.1)  # from the left corridor
        assert path[-1] == goal
        assert not any(grid[r, c] for r, c in path)
        assert field[rows // 2, 1].item() >= (cols - 3) * 0.1 - 1e-5

    @pytest.mark.parametrize(
        "goals, named",
        [([], "at least one"), ([(9, 0)], "outside the 3 x 3 grid"), ([(1, 1)], "blocked cell")],
    )
    def test_bad_goals_are_named(self, goals, named):
        grid = torch.zeros(3, 3, dtype=torch.bool)
        grid[1, 1] = True
        with pytest.raises(ValueError, match=named):
            distance_field(grid, goals)


class TestDistanceFields:
    def test_each_field_is_the_dijkstra_field_of_its_goal(self):
        grid = load_layout("warehouse_small").to_grid(0.2)
        free = (~grid).nonzero().tolist()
        goals = [free[0], free[len(free) // 2], free[-1]]
        fields = distance_fields(grid, goals, 0.2)
        for field, goal in zip(fields, goals, strict=True):
            torch.testing.assert_close(field, distance_field(grid, [goal], 0.2))

    def test_move_costs_make_moves_dearer_in_their_direction_only(self):
        grid = torch.zeros(1, 5, dtype=torch.bool)
        cost = torch.ones(len(MOVES), 1, 5)
        cost[MOVES.index((0, 1))] = 3.0  # moving right (east) costs three times as much
        field = distance_fields(grid, [(0, 4)], move_cost=cost)[0]  # goal on the right end
        assert field[0].tolist() == [12.0, 9.0, 6.0, 3.0, 0.0]
        back = distance_fields(grid, [(0, 0)], move_cost=cost)[0]  # moving left is as before
        assert back[0].tolist() == [0.0, 1.0, 2.0, 3.0, 4.0]

    def test_bad_move_costs_are_named(self):
        grid = torch.zeros(2, 2, dtype=torch.bool)
        with pytest.raises(ValueError, match=r"move_cost: expected a \[8, 2, 2\] tensor"):
            distance_fields(grid, [(0, 0)], move_cost=torch.ones(8, 3, 3))
        with pytest.raises(ValueError, match="values >= 1"):
            distance_fields(grid, [(0, 0)], move_cost=torch.full((8, 2, 2), 0.5))
