"""AGVEnv with a layout: collisions with shelves, spawn, rays, lifelong tasks, specs, bad input."""

import functools
import math

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from torchrl.collectors import Collector
from torchrl.envs import ParallelEnv
from torchrl.envs.utils import check_env_specs

from agv_torchrl.baselines.planner import PlannerPolicy
from agv_torchrl.envs import AGVEnv
from agv_torchrl.envs.agv_env import NEIGHBOUR_FEATURES
from agv_torchrl.envs.dynamics import unicycle_step
from agv_torchrl.envs.layout import Layout, load_layout, write_map
from agv_torchrl.envs.metrics import fleet_metrics
from agv_torchrl.envs.rendering import render_frames, render_state
from agv_torchrl.training.evaluation import evaluate_policy

SMALL = dict(n_obstacles=0, n_moving_obstacles=0, layout="warehouse_small")


def one_box_env(**kwargs):
    """A 2 x 2 floor with one 0.4 x 0.4 box in the middle."""
    box = Layout(
        2.0, 2.0, rectangles=[[-0.2, -0.2, 0.2, 0.2]], pick=[[-0.8, 0.0]], drop=[[0.8, 0.0]]
    )
    defaults = dict(num_envs=1, n_agents=1, n_obstacles=0, n_moving_obstacles=0, layout=box, seed=0)
    return AGVEnv(**{**defaults, **kwargs})


def place(env, pos, heading, target=None):
    """Sets the AGVs' poses (and targets) of every world, as a test fixture."""
    env.reset()
    w = env._world
    w.pos = torch.as_tensor(pos, dtype=torch.float32).expand_as(w.pos).clone()
    w.heading = torch.as_tensor(heading, dtype=torch.float32).expand_as(w.heading).clone()
    if target is not None:
        w.target = torch.as_tensor(target, dtype=torch.float32).expand_as(w.target).clone()


def action(env, index):
    td = env._observe_now()
    one_hot = torch.zeros(env.num_envs, env.n_agents, env.action_table.shape[0])
    one_hot[..., index] = 1.0
    td["agents", "action"] = one_hot
    return td


class TestCollisions:
    @settings(max_examples=60, deadline=None)
    @given(x=st.floats(-0.6, 0.6), y=st.floats(-0.6, 0.6), heading=st.floats(-math.pi, math.pi))
    def test_a_shelf_collision_matches_a_brute_force_oracle(self, x, y, heading):
        env = one_box_env(collision_response="none")
        place(env, [[[x, y]]], [[heading]], target=[[[0.9, 0.9]]])
        td = env.step(action(env, 4))  # straight ahead at 0.5 m/s
        pos = td["next", "agents", "info", "position"][0, 0]
        # the oracle: the nearest of many points on the box's boundary
        t = torch.linspace(-0.2, 0.2, 4001)
        edges = torch.cat(
            [torch.stack((t, torch.full_like(t, v)), -1) for v in (-0.2, 0.2)]
            + [torch.stack((torch.full_like(t, v), t), -1) for v in (-0.2, 0.2)]
        )
        inside = bool((pos.abs() <= 0.2).all())
        gap = 0.0 if inside else float((edges - pos).norm(dim=-1).min())
        if abs(gap - env.collision_distance) > 1e-3:  # away from the boundary of the test
            collided = bool(td["next", "agents", "info", "collided"][0, 0])
            assert collided == (gap <= env.collision_distance)

    def test_walls_are_obstacles(self):
        env = one_box_env(collision_response="stop")
        place(env, [[[0.95, 0.5]]], [[0.0]], target=[[[-0.9, -0.9]]])  # 0.05 from the right wall
        td = env.step(action(env, 4))
        assert td["next", "agents", "info", "collided"].item() == 1.0
        assert td["next", "agents", "info", "stopped"].item() == 1.0

    def test_the_shield_never_allows_a_move_into_a_shelf(self):
        env = AGVEnv(num_envs=64, n_agents=4, seed=1, action_mask=True, **SMALL)
        torch.manual_seed(0)
        td = env.reset()
        for _ in range(40):
            mask = td["agents", "action_mask"]
            assert mask.any(-1).all()
            w = env._world
            v, om = env.action_table[:, 0], env.action_table[:, 1]
            nxt, _ = unicycle_step(w.pos.unsqueeze(-2), w.heading.unsqueeze(-1), v, om, env.dt)
            into = env.floor.static_gap(nxt) <= env.collision_distance
            free = ~into.all(-1, keepdim=True)  # where a safe move exists, none into a shelf
            assert not (mask & into & free).any()
            choice = torch.distributions.Categorical(probs=mask.float()).sample()
            step = torch.nn.functional.one_hot(choice, env.action_table.shape[0]).float()
            td["agents", "action"] = step
            td = env.step_and_maybe_reset(td)[1]


class TestSpawn:
    def test_no_agv_starts_inside_a_shelf_or_on_another(self):
        env = AGVEnv(num_envs=256, n_agents=16, seed=0, **SMALL)
        for _ in range(3):
            env.reset()
            pos = env._world.pos
            assert (env.floor.static_gap(pos) >= 1.5 * env.collision_distance - 1e-5).all()
            gaps = torch.cdist(pos, pos) + torch.eye(16) * 10
            assert (gaps >= 0.2 - 1e-5).all()

    def test_single_targets_are_distinct_goal_slots_at_stations(self):
        env = AGVEnv(num_envs=64, n_agents=8, seed=0, **SMALL)
        env.reset()
        target = env._world.target
        near = torch.cdist(target, env.floor.stations).amin(-1)
        assert (near <= 0.35 + 0.2).all()  # a goal slot, or a station's nearest slot
        gaps = torch.cdist(target, target) + torch.eye(8) * 10
        assert (gaps > 0.1).all()

    def test_same_seed_same_worlds(self):
        rollouts = []
        for _ in range(2):
            env = AGVEnv(num_envs=8, n_agents=4, seed=3, tasks="lifelong", **SMALL)
            torch.manual_seed(0)  # the random actions
            rollouts.append(env.rollout(20)["next", "agents", "observation"])
        assert torch.equal(*rollouts)
        other = AGVEnv(num_envs=8, n_agents=4, seed=4, tasks="lifelong", **SMALL)
        torch.manual_seed(0)
        assert not torch.equal(other.rollout(20)["next", "agents", "observation"], rollouts[0])


class TestObservation:
    def test_size_does_not_grow_with_the_fleet(self):
        small = AGVEnv(num_envs=2, n_agents=8, **{**SMALL, "layout": "warehouse_large"})
        large = AGVEnv(num_envs=2, n_agents=64, **{**SMALL, "layout": "warehouse_large"})
        assert small.obs_dim == large.obs_dim
        assert small.observation_layout() == large.observation_layout()

    def test_a_ray_reads_the_distance_to_the_shelf_ahead(self):
        env = one_box_env(n_rays=4, sensor_range=1.5)
        place(env, [[[-0.7, 0.0]]], [[0.0]])
        obs = env._observe_now()["agents", "observation"][0, 0]
        rays = obs[env.observation_layout()["rays"]]
        # ahead: the box's face at x = -0.2; left and right: the walls at y = +-1; behind: x = -1
        torch.testing.assert_close(rays, torch.tensor([0.5, 1.0, 0.3, 1.0]))

    def test_neighbours_are_the_nearest_agvs_in_the_agvs_frame(self):
        env = one_box_env(n_agents=3, n_neighbours=2, sensor_range=0.5, min_separation=0.1)
        place(env, [[[-0.7, 0.5], [-0.7, 0.8], [0.7, -0.7]]], [[math.pi / 2, 0.0, 0.0]])
        obs = env._observe_now()["agents", "observation"][0, 0]
        feats = obs[env.observation_layout()["neighbours"]].view(2, NEIGHBOUR_FEATURES)
        # AGV 1 is 0.3 straight ahead of AGV 0 (ego x = 0.3), heading -90 degrees to it
        torch.testing.assert_close(
            feats[0], torch.tensor([0.3, 0.0, 0.3, 0.0, -1.0, 0.0, 1.0]), atol=1e-5, rtol=0
        )
        assert (feats[1] == 0).all()  # AGV 2 is out of the sensor's range: all zero


class TestLifelong:
    def test_an_arrival_hands_out_the_next_goal_and_counts_tasks(self):
        env = one_box_env(tasks="lifelong", max_steps=50)
        env.reset()
        w = env._world
        assert not w.stage.any() and (w.station < env.floor.n_pick).all()
        pick_goal = w.target.clone()
        # drive onto the pick goal: turning on the spot there counts as an arrival
        place(env, pick_goal, w.heading, target=pick_goal)
        td = env.step(action(env, 9))
        info = td["next", "agents", "info"]
        assert info["task_stage"].item() == 1.0 and info["tasks_completed"].item() == 0.0
        assert info["station"].item() >= env.floor.n_pick  # now a drop station
        drop_goal = env._world.target.clone()
        assert (drop_goal - pick_goal).norm() > 0.5
        w = env._world
        w.pos = drop_goal.clone()
        td = env.step(action(env, 9))
        info = td["next", "agents", "info"]
        assert info["tasks_completed"].item() == 1.0 and info["task_stage"].item() == 0.0
        assert info["station"].item() < env.floor.n_pick
        assert td["next", "agents", "reward"].item() > 50  # the arrival bonus
        assert info["reached"].item() == 0.0  # nothing parks in lifelong tasks

    def test_lifelong_episodes_end_by_truncation_only(self):
        env = AGVEnv(num_envs=4, n_agents=4, tasks="lifelong", max_steps=30, seed=0, **SMALL)
        td = env.rollout(30, PlannerPolicy(env), break_when_any_done=False)
        assert not td["next", "terminated"].any()
        assert td["next", "truncated"][:, -1].all()


class TestFleetMetrics:
    def test_they_add_up_from_the_per_step_flags(self):
        env = AGVEnv(num_envs=8, n_agents=6, tasks="lifelong", max_steps=60, seed=2, **SMALL)
        env.terminate_on_completion = False
        torch.manual_seed(0)
        rollout = env.rollout(60, break_when_any_done=False)  # random actions: they touch things
        m = fleet_metrics(rollout)
        info = rollout["next", "agents", "info"]
        steps = 60 * 6
        torch.testing.assert_close(m["collision_rate"], info["collided"].sum((1, 2)) / steps)
        torch.testing.assert_close(
            m["static_collision_rate"], info["collided_static"].sum((1, 2)) / steps
        )
        assert (m["static_collision_rate"] > 0).any()
        stalled = ((info["speed"] == 0) & (info["reached"] == 0)).float().sum((1, 2)) / steps
        torch.testing.assert_close(m["stall_rate"], stalled)
        torch.testing.assert_close(
            m["throughput"], 100 * info["tasks_completed"][:, -1].sum(-1) / steps
        )

    def test_the_open_arena_has_no_fleet_metrics(self):
        with pytest.raises(KeyError, match="a world with a layout"):
            fleet_metrics(AGVEnv(num_envs=2, seed=0).rollout(3))


class TestTorchRL:
    @pytest.mark.parametrize("tasks", ["single", "lifelong"])
    @pytest.mark.parametrize("response", ["none", "stop"])
    def test_check_env_specs(self, tasks, response):
        env = AGVEnv(
            num_envs=4,
            n_agents=5,
            n_obstacles=2,
            n_moving_obstacles=0,
            layout="warehouse_small",
            tasks=tasks,
            collision_response=response,
            action_mask=True,
            seed=0,
        )
        check_env_specs(env)

    def test_a_collector_runs_with_partial_resets(self):
        env = AGVEnv(num_envs=8, n_agents=4, max_steps=10, seed=0, **SMALL)
        collector = Collector(env, None, frames_per_batch=80, total_frames=160)
        batches = list(collector)
        collector.shutdown()
        assert len(batches) == 2 and batches[0]["next", "agents", "reward"].shape == (8, 10, 4, 1)

    def test_parallel_env(self):
        make = functools.partial(
            AGVEnv, num_envs=3, n_agents=4, tasks="lifelong", max_steps=20, **SMALL
        )
        env = ParallelEnv(2, make, mp_start_method="fork")
        try:
            env.set_seed(0)
            td = env.rollout(20, break_when_any_done=False)
            assert td["next", "agents", "info", "tasks_completed"].shape == (2, 3, 20, 4)
            assert td["next", "truncated"][:, :, -1].all()
        finally:
            env.close()

    def test_evaluation_reports_the_fleet_metrics(self):
        env = AGVEnv(num_envs=4, n_agents=4, tasks="lifelong", max_steps=40, seed=0, **SMALL)
        env.terminate_on_completion = False
        metrics = evaluate_policy(PlannerPolicy(env), env, episodes=8, seed=5)
        assert metrics["throughput"].shape == (8,) and "makespan" not in metrics
        assert (metrics["stall_rate"] >= 0).all() and (metrics["stall_rate"] <= 1).all()

    def test_a_map_file_is_a_layout(self, tmp_path):
        path = write_map(load_layout("warehouse_small"), tmp_path / "w.map")
        env = AGVEnv(num_envs=2, n_agents=2, n_obstacles=0, n_moving_obstacles=0, layout=str(path))
        assert env.layout.name == "w" and len(env.floor.stations) == 2
        check_env_specs(env)

    def test_frames_show_the_floor(self):
        env = AGVEnv(num_envs=1, n_agents=4, seed=0, **SMALL)
        frames = render_frames(env.rollout(3), size=200, **env.render_options)
        height = round(200 * env.layout.height / env.layout.width)
        assert frames[0].shape == (height, 200, 3)
        shelf = torch.tensor([140, 109, 70], dtype=torch.uint8).numpy()
        assert (frames[0] == shelf).all(-1).any()
        assert render_state(env.reset(), **env.render_options).shape == (
            round(256 * env.layout.height / env.layout.width),
            256,
            3,
        )


class TestPlanner:
    @pytest.mark.parametrize("n_agents, share", [(1, 1.0), (4, 0.8)])
    def test_reaches_its_targets_on_an_empty_floor(self, n_agents, share):
        # alone an AGV always arrives; four of them sharing three stations' goal slots
        # sometimes block each other there (a parked AGV stands in the way)
        empty = Layout(3.0, 3.0, pick=[[-1.2, 0.0]], drop=[[1.2, 0.0], [0.0, 1.2]])
        env = AGVEnv(
            num_envs=32, n_agents=n_agents, n_obstacles=0, n_moving_obstacles=0, layout=empty,
            max_steps=120, terminate_on_completion=False, seed=0,
        )  # fmt: skip
        td = env.rollout(120, PlannerPolicy(env), break_when_any_done=False)
        assert td["next", "agents", "info", "reached"][:, -1].mean() >= share

    def test_stays_out_of_the_shelves(self):
        env = AGVEnv(num_envs=16, n_agents=8, tasks="lifelong", max_steps=150, seed=0, **SMALL)
        td = env.rollout(150, PlannerPolicy(env), break_when_any_done=False)
        pos = td["next", "agents", "info", "position"]
        assert (env.floor.static_gap(pos) > env.collision_distance).all()
        assert td["next", "agents", "info", "tasks_completed"][:, -1].sum() > 0

    def test_needs_a_layout(self):
        with pytest.raises(ValueError, match="layout"):
            PlannerPolicy(AGVEnv(num_envs=1))


class TestBadInput:
    def test_lifelong_needs_a_layout(self):
        with pytest.raises(ValueError, match="tasks='lifelong' needs a layout"):
            AGVEnv(tasks="lifelong")

    def test_unknown_tasks_name_the_allowed(self):
        with pytest.raises(ValueError, match="tasks='forever'.*single.*lifelong"):
            AGVEnv(tasks="forever", layout="warehouse_small")

    def test_moving_obstacles_are_refused_with_a_layout(self):
        with pytest.raises(ValueError, match="n_moving_obstacles=1"):
            AGVEnv(layout="warehouse_small", n_moving_obstacles=1)

    def test_more_agvs_than_spawn_room(self):
        with pytest.raises(ValueError, match="spawn slots.*fewer than the 500 AGVs"):
            AGVEnv(n_agents=500, tasks="lifelong", **SMALL)

    def test_more_single_tasks_than_goal_slots(self):
        with pytest.raises(ValueError, match="goal slots.*fewer than the 100 AGVs"):
            AGVEnv(n_agents=100, **SMALL)

    def test_a_layout_with_no_free_cell(self):
        full = Layout(1.0, 1.0, rectangles=[[-0.5, -0.5, 0.5, 0.5]], pick=[[0, 0]], drop=[[0, 0]])
        with pytest.raises(ValueError, match="no free cell"):
            AGVEnv(layout=full, n_obstacles=0, n_moving_obstacles=0)

    def test_a_layout_without_stations(self):
        bare = Layout(2.0, 2.0)
        with pytest.raises(ValueError, match="0 pick and 0 drop stations"):
            AGVEnv(layout=bare, n_obstacles=0, n_moving_obstacles=0)


class TestFloorGeometry:
    @pytest.mark.parametrize("name", ["warehouse_small", "warehouse_xl"])
    def test_static_gap_is_rect_gap_to_the_near_rectangles_bit_for_bit(self, name):
        """x and y apart until the norm: the same bits as rect_gap on (x, y) pairs."""
        from agv_torchrl.envs.layout import rect_gap

        floor = AGVEnv(layout=name, n_moving_obstacles=0, num_envs=1, seed=0).floor
        g = torch.Generator().manual_seed(0)
        span = floor.hi - floor.lo
        # the floor and beyond its edges, and points on cell and shelf edges
        points = floor.lo + (torch.rand(4000, 2, generator=g) * 1.2 - 0.1) * span
        points = torch.cat((points, floor.layout.rectangles[:, :2], floor.layout.rectangles[:, 2:]))
        points = points.view(-1, 2, 2)  # any batch shape
        want = torch.minimum(
            rect_gap(points, floor._near_rectangles[floor._cell_index(points)]).amin(-1),
            floor.wall_gap(points),
        )
        got = floor.static_gap(points)
        assert torch.equal(got.view(torch.int32), want.view(torch.int32))
        assert bool((got == 0).any()) and bool((got > 0).any())
        # near_rectangles: each point's cell's rows, whatever the batch shape
        near = floor.near_rectangles(points)
        assert torch.equal(near, floor._near_rectangles[floor._cell_index(points)])
        assert torch.equal(floor.static_gap(points[0, 0]), got[0, 0])  # a single point
