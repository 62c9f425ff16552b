"""Routes on a warehouse floor, and ``AGVEnv(path_hint=True)``: the next waypoint in the observation."""

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from agv_torchrl.envs import AGVEnv
from agv_torchrl.envs.routes import Routes

WAREHOUSE = dict(n_obstacles=0, n_moving_obstacles=0, tasks="lifelong")


def warehouse(layout="warehouse_small", n_agents=8, num_envs=16, **kwargs):
    return AGVEnv(
        num_envs=num_envs, n_agents=n_agents, seed=0, layout=layout, **WAREHOUSE, **kwargs
    )


class TestRoutes:
    @pytest.mark.parametrize("layout", ["warehouse_small", "warehouse_medium"])
    def test_hopping_from_waypoint_to_waypoint_reaches_every_goal(self, layout):
        env = warehouse(layout)
        routes = Routes(env.floor, inflation=2 * env.collision_distance)
        start = env._world.pos  # [B, n, 2] free start slots
        goal = torch.randint(0, len(env.floor.goal_slots), start.shape[:-1])
        point = start
        for _ in range(200):
            point = routes.waypoints(point, goal)
        arrived = (point - env.floor.goal_slots[goal]).norm(dim=-1)
        assert arrived.max() < 1e-5
        # every waypoint lies clear of the shelves and walls
        assert (env.floor.static_gap(routes.waypoints(start, goal)) > env.collision_distance).all()

    def test_a_waypoint_is_never_farther_along_than_the_horizon(self):
        env = warehouse()
        routes = Routes(env.floor, inflation=0.14, horizon=3)
        w = env._world
        step = (routes.waypoints(w.pos, routes.goal_of(w.target)) - w.pos).norm(dim=-1)
        # three cells of 0.1 m, diagonally at most, plus the start's offset in its cell
        assert step.max() <= 3 * 0.1 * 2**0.5 + 0.1 * 2**0.5 / 2 + 1e-6

    @pytest.mark.parametrize("layout", ["warehouse_small", "warehouse_large"])
    def test_the_path_table_is_the_descent_one_cell_at_a_time(self, layout):
        # Routes.paths is worked out once; each row must be the walk down the field
        routes = Routes(warehouse(layout, num_envs=1).floor, inflation=0.14, horizon=5)
        rows, cols = routes.rows, routes.cols
        field = routes.fields.view(len(routes.fields), -1)
        gen = torch.Generator().manual_seed(0)
        for _ in range(300):
            goal = int(torch.randint(0, len(field), (), generator=gen))
            cell = int(torch.randint(0, rows * cols, (), generator=gen))
            walk, here = [], cell
            for _ in range(routes.horizon):
                r, c = divmod(here, cols)
                best = None
                for dr, dc in zip(routes._dr.tolist(), routes._dc.tolist(), strict=True):
                    nxt = min(max(r + dr, 0), rows - 1) * cols + min(max(c + dc, 0), cols - 1)
                    if routes.blocked[nxt] and not routes.blocked[here]:
                        continue  # from a free cell only free cells
                    if best is None or field[goal, nxt] < field[goal, best]:
                        best = nxt  # the first of the smallest
                walk.append(here := best)
            assert routes.paths[goal * rows * cols + cell].tolist() == walk

    @pytest.mark.parametrize(
        "kwargs, match",
        [
            (dict(inflation=0.0), "inflation=0.0"),
            (dict(inflation=0.14, horizon=0), "horizon=0"),
            (dict(inflation=0.14, lane_penalty=-1.0), "lane_penalty=-1.0"),
        ],
    )
    def test_bad_arguments_are_refused(self, kwargs, match):
        with pytest.raises(ValueError, match=match):
            Routes(warehouse(num_envs=1).floor, **kwargs)


def _write_map(path, rows):
    path.write_text(
        f"type octile\nheight {len(rows)}\nwidth {len(rows[0])}\nmap\n" + "\n".join(rows)
    )
    return path


class TestWaypointsOfAState:
    """``Routes.waypoints_to``: the waypoints of a state worked out once for the env and the planner."""

    def test_the_same_tensors_give_the_kept_result_and_changes_give_a_new_one(self):
        env = warehouse()
        routes = Routes(env.floor, inflation=2 * env.collision_distance)
        w = env._world
        pos, target = w.pos.clone(), w.target.clone()
        first = routes.waypoints_to(pos, target)
        assert torch.equal(first, routes.waypoints(pos, routes.goal_of(target)))
        assert routes.waypoints_to(pos, target) is first  # the kept result
        # equal values in another tensor: worked out anew (kept by identity only)
        again = routes.waypoints_to(pos.clone(), target)
        assert again is not first and torch.equal(again, first)
        # a tensor changed in place since: worked out anew, for its new values
        routes.waypoints_to(pos, target)
        pos[:, 0] = env.floor.goal_slots[0]
        moved = routes.waypoints_to(pos, target)
        assert torch.equal(moved, routes.waypoints(pos, routes.goal_of(target)))
        assert not torch.equal(moved, first)
        target[:, 1] = env.floor.goal_slots[-1]
        retargeted = routes.waypoints_to(pos, target)
        assert torch.equal(retargeted, routes.waypoints(pos, routes.goal_of(target)))
        # the result changed in place by a caller is not handed out again
        retargeted.zero_()
        assert torch.equal(
            routes.waypoints_to(pos, target), routes.waypoints(pos, routes.goal_of(target))
        )

    def test_inference_tensors_are_worked_out_every_time(self):
        env = warehouse()
        routes = Routes(env.floor, inflation=2 * env.collision_distance)
        with torch.inference_mode():
            pos, target = env._world.pos.clone(), env._world.target.clone()
            first = routes.waypoints_to(pos, target)
            second = routes.waypoints_to(pos, target)
        assert second is not first and torch.equal(first, second)

    def test_the_planner_follows_the_env_s_routes_when_they_are_its_own(self):
        from agv_torchrl.baselines import PlannerPolicy

        env = warehouse(path_hint=True)
        planner = PlannerPolicy(env)
        assert planner.routes is env.routes
        # other routes than the hint's, or no hint: the planner builds its own
        assert PlannerPolicy(env, horizon=5).routes is not env.routes
        assert PlannerPolicy(env, lane_penalty=0.0).routes is not env.routes
        assert warehouse().routes is None and PlannerPolicy(warehouse()).routes is not None

    def test_a_planner_on_shared_routes_acts_as_one_on_its_own(self, monkeypatch):
        from agv_torchrl.baselines import PlannerPolicy

        env = warehouse(path_hint=True)
        shared, own = PlannerPolicy(env), PlannerPolicy(env)
        own.routes = Routes(env.floor, inflation=2 * env.collision_distance)
        worked_out = []
        waypoints = env.routes.waypoints
        monkeypatch.setattr(
            env.routes, "waypoints", lambda *a: worked_out.append(1) or waypoints(*a)
        )
        td = env.reset()
        for _ in range(40):
            expected = own(td.clone())["agents", "action"]
            before = len(worked_out)
            # the state the step handed out, whose waypoints the step worked out already
            action = shared(td)["agents", "action"]
            assert len(worked_out) == before
            assert torch.equal(action, expected)
            td = env.step_and_maybe_reset(td)[1]
        assert len(worked_out) >= 40  # the env's own, once per step


class TestReachability:
    def test_a_map_s_stations_go_in_its_largest_part(self, tmp_path, caplog):
        # a walled room at the middle of the left edge, where the pick station would go
        rows = ["." * 40] * 6 + ["@" * 6 + "." * 34]
        rows += ["." * 5 + "@" + "." * 34] * 6 + ["@" * 6 + "." * 34] + ["." * 40] * 6
        path = _write_map(tmp_path / "room.map", rows)
        with caplog.at_level("WARNING", logger="agv_torchrl.envs.floor"):
            env = warehouse(path, n_agents=2, num_envs=1, path_hint=True)  # before: refused

        def in_room(points):  # rows 6-13 and columns 0-5 of 0.1 m cells, walls included
            return (points[:, 0] < 5 * 0.1 - 2.0) & (points[:, 1].abs() < 0.4)

        assert not bool(in_room(env.floor.layout.pick).any())
        assert "spawn slots" in caplog.text  # the room's slots are left out of the starts
        assert bool(in_room(env.floor.slots).any())
        assert not bool(in_room(env.floor.start_slots).any())
        # a full-height wall: both stations in the same half (the first of two equal ones)
        split = _write_map(tmp_path / "split.map", ["." * 9 + "@@" + "." * 9] * 8)
        floor = warehouse(split, n_agents=2, num_envs=1).floor
        assert (floor.layout.pick[:, 0] < 0).all() and (floor.layout.drop[:, 0] < 0).all()

    def test_a_station_walled_in_is_refused_and_the_rest_is_not(self, tmp_path):
        from agv_torchrl.envs.layout import Layout

        walls = [
            [-0.6, -0.6, -0.5, 0.6],
            [0.5, -0.6, 0.6, 0.6],
            [-0.6, 0.5, 0.6, 0.6],
            [-0.6, -0.6, 0.6, -0.5],
        ]  # a closed box in the middle of the floor
        inside = Layout(
            4.0,
            3.0,
            rectangles=walls,
            pick=[[-1.5, 0.0], [0.0, 0.0]],
            drop=[[1.5, 0.0]],
            name="box",
        )
        with pytest.raises(ValueError, match=r"'box': pick station 1 at \(0\.0, 0\.0\)"):
            warehouse(inside, n_agents=2, num_envs=1)
        opened = Layout(
            4.0,
            3.0,
            rectangles=walls[:3],
            pick=[[-1.5, 0.0], [0.0, 0.0]],
            drop=[[1.5, 0.0]],
            name="open box",
        )
        assert warehouse(opened, n_agents=2, num_envs=1).floor.n_stations == 3

    def test_spawn_slots_in_a_pocket_without_a_station_are_left_out(self, tmp_path, caplog):
        from agv_torchrl.envs.layout import Layout

        walls = [
            [-0.6, -0.6, -0.5, 0.6],
            [0.5, -0.6, 0.6, 0.6],
            [-0.6, 0.5, 0.6, 0.6],
            [-0.6, -0.6, 0.6, -0.5],
        ]  # a closed box with no station in it: an AGV starting inside could reach nothing
        pocket = Layout(
            4.0, 3.0, rectangles=walls, pick=[[-1.5, 0.0]], drop=[[1.5, 0.0]], name="pocket"
        )
        with caplog.at_level("WARNING", logger="agv_torchrl.envs.floor"):
            floor = warehouse(pocket, n_agents=2, num_envs=1).floor
        inside = (floor.start_slots.abs() < 0.5).all(-1)
        assert len(floor.start_slots) > 0 and not bool(inside.any())
        assert bool((floor.slots.abs() < 0.5).all(-1).any())  # the box does hold free slots
        assert "layout 'pocket':" in caplog.text and "AGVs start only in the" in caplog.text

    @pytest.mark.parametrize(
        "layout",
        [
            "warehouse_small",
            "warehouse_medium",
            "warehouse_large",
            "warehouse_xl",
            "warehouse_small_grid",
        ],
    )
    def test_every_built_in_layout_still_builds(self, layout, caplog):
        with caplog.at_level("WARNING", logger="agv_torchrl.envs.floor"):
            floor = warehouse(layout, n_agents=2, num_envs=1).floor
        assert floor.n_stations >= 2
        assert "spawn slots" not in caplog.text  # no pocket: every spawn slot is kept


class TestPathHint:
    def test_the_hint_is_the_routes_waypoint_in_the_agvs_frame(self):
        env = warehouse(path_hint=True, collision_response="stop")
        check_env_specs(env)
        td = env.rollout(3, break_when_any_done=False)
        obs = td["next", "agents", "observation"][:, -1]
        hint = obs[..., env.observation_layout()["path"]]
        info = td["next", "agents", "info"][:, -1]
        routes = Routes(env.floor, inflation=2 * env.collision_distance)
        point = routes.waypoints(info["position"], routes.goal_of(info["target"]))
        offset = point - info["position"]
        heading = info["heading"]
        ego_x = heading.cos() * offset[..., 0] + heading.sin() * offset[..., 1]
        ego_y = -heading.sin() * offset[..., 0] + heading.cos() * offset[..., 1]
        torch.testing.assert_close(hint[..., 0], ego_x, atol=1e-5, rtol=0)
        torch.testing.assert_close(hint[..., 1], ego_y, atol=1e-5, rtol=0)
        torch.testing.assert_close(hint[..., 2], offset.norm(dim=-1), atol=1e-5, rtol=0)

    def test_the_observation_size_still_does_not_grow_with_the_fleet(self):
        small = warehouse(n_agents=8, num_envs=1, path_hint=True)
        large = warehouse("warehouse_xl", n_agents=64, num_envs=1, path_hint=True)
        assert small.obs_dim == large.obs_dim == warehouse(num_envs=1).obs_dim + 3

    def test_it_needs_a_layout(self):
        with pytest.raises(ValueError, match="path_hint=True follows routes on a layout"):
            AGVEnv(num_envs=1, path_hint=True)
