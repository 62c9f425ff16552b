"""Behaviour of :class:`agv_torchrl.envs.AGVEnv`: specs, seeding, resets, physics, rewards."""

from __future__ import annotations

import functools
import math
import re

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from tensordict import TensorDict
from torchrl.envs import (
    Compose,
    EnvBase,
    ParallelEnv,
    RewardSum,
    SerialEnv,
    StepCounter,
    TransformedEnv,
)
from torchrl.envs.utils import check_env_specs, step_mdp

from agv_torchrl.envs import INFO_KEYS, AGVEnv
from agv_torchrl.envs.dynamics import paper_action_table, to_ego_frame
from agv_torchrl.envs.metrics import episode_metrics
from agv_torchrl.envs.scenario import _inside_first, _pairwise_min_distance

A = 10  # rows of the paper's action table
STRAIGHT, SPIN_RIGHT, SPIN_LEFT = 4, 2, 9  # (0.5, 0), (0, -1), (0, 1)


# ----------------------------------------------------------------- helpers
def place(env: AGVEnv, *, pos=None, heading=None, target=None, obstacles=None) -> None:
    """Scripts the state of every world (test-only: binds new tensors in ``env._world``)."""
    w, B, n = env._world, env.num_envs, env.n_agents

    def full(value, shape):
        return torch.as_tensor(value, dtype=torch.float32).expand(shape).clone()

    if pos is not None:
        w.pos = full(pos, (B, n, 2))
    if heading is not None:
        w.heading = full(heading, (B, n))
    if target is not None:
        w.target = full(target, (B, n, 2))
    if obstacles is not None:
        w.obstacles = full(obstacles, w.obstacles.shape)
        w.obstacle_vel = torch.zeros_like(w.obstacles)
    w.distance = (w.target - w.pos).norm(dim=-1)


def action(env: AGVEnv, rows) -> torch.Tensor:
    """The one-hot (or index) action of table rows ``rows`` (an int or one per AGV)."""
    index = torch.as_tensor(rows).expand(env.num_envs, env.n_agents)
    if env.categorical_actions:
        return index.clone()
    return torch.nn.functional.one_hot(index, env.action_table.shape[0]).float()


def step(env: AGVEnv, rows) -> TensorDict:
    """One step with table rows ``rows`` (or an action tensor); returns ``"next"``."""
    a = rows if isinstance(rows, torch.Tensor) and rows.ndim >= 2 else action(env, rows)
    td = TensorDict(
        {"agents": TensorDict({"action": a}, [env.num_envs])}, batch_size=[env.num_envs]
    )
    return env.step(td)["next"]


def random_actions(env: AGVEnv, steps: int, seed: int) -> list[torch.Tensor]:
    """A reproducible sequence of random actions, drawn from a generator of its own."""
    g = torch.Generator().manual_seed(seed)
    B, n = env.num_envs, env.n_agents
    out = []
    for _ in range(steps):
        if env.continuous_actions:
            u = torch.rand(B, n, 2, generator=g)
            out.append(torch.stack((0.5 * u[..., 0], 2 * u[..., 1] - 1), -1))
        else:
            out.append(action(env, torch.randint(0, A, (B, n), generator=g)))
    return out


def drive(env: AGVEnv, actions: list[torch.Tensor]) -> TensorDict:
    """Steps through ``actions`` with auto-reset; returns the stacked ``[B, T]`` transitions."""
    td = env.reset()
    frames = []
    for a in actions:
        td.set(("agents", "action"), a)
        out, td = env.step_and_maybe_reset(td)
        frames.append(out.clone())
    return torch.stack(frames, dim=1)


# -------------------------------------------------------------------- specs
class TestSpecs:
    @pytest.mark.parametrize("num_envs", [1, 64])
    @pytest.mark.parametrize("n_agents", [1, 2, 4])
    def test_check_env_specs(self, num_envs, n_agents):
        env = AGVEnv(num_envs=num_envs, n_agents=n_agents, seed=0)
        check_env_specs(env, seed=0)

    @pytest.mark.parametrize("n_agents", [1, 2, 4])
    @pytest.mark.parametrize(
        "variant",
        [
            {"categorical_actions": True},
            {"continuous_actions": True},
            {"kinematics": "bicycle"},
            {"kinematics": "bicycle", "continuous_actions": True},
            {"n_observed_obstacles": 1},
            {"n_obstacles": 0, "n_moving_obstacles": 0},
        ],
        ids=lambda v: "-".join(f"{k}={x}" for k, x in v.items()),
    )
    def test_check_env_specs_variants(self, n_agents, variant):
        env = AGVEnv(num_envs=8, n_agents=n_agents, seed=0, **variant)
        check_env_specs(env, seed=0)

    @pytest.mark.parametrize("n_agents", [1, 3])
    @pytest.mark.parametrize("kinematics", ["unicycle", "bicycle"])
    def test_observation_layout_covers_observation(self, n_agents, kinematics):
        env = AGVEnv(num_envs=4, n_agents=n_agents, kinematics=kinematics, seed=0)
        layout = env.observation_layout()
        assert list(layout) == ["own", "target", "obstacles", "agents", "parked"]
        stops = [s.stop for s in layout.values()]
        starts = [s.start for s in layout.values()]
        assert starts == [0, *stops[:-1]]  # contiguous, in order
        obs = env.reset()["agents", "observation"]
        assert obs.shape == (4, n_agents, env.obs_dim) == (4, n_agents, stops[-1])
        assert layout["obstacles"].stop - layout["obstacles"].start == 3 * 3
        assert layout["agents"].stop - layout["agents"].start == 3 * (n_agents - 1)

    @pytest.mark.parametrize(("n_agents", "n_observed"), [(1, None), (3, None), (3, 2), (2, 0)])
    def test_observation_is_eq_2_to_6_of_the_ground_truth(self, n_agents, n_observed):
        env = AGVEnv(num_envs=16, n_agents=n_agents, n_observed_obstacles=n_observed, seed=1)
        env.reset()
        rows = torch.randint(0, A, (16, n_agents), generator=torch.Generator().manual_seed(0))
        td = step(env, action(env, rows))
        info, obstacles = td["agents", "info"], td["obstacles", "position"]
        pos, heading = info["position"], info["heading"]
        c, s = heading.cos(), heading.sin()

        def bodies(points):  # world-frame points [B, n, K, 2] -> (ego x, ego y, distance)
            rel = points - pos.unsqueeze(2)
            return torch.cat((to_ego_frame(rel, c, s), rel.norm(dim=-1, keepdim=True)), -1)

        seen = bodies(obstacles.unsqueeze(1).expand(16, n_agents, -1, 2))
        order = seen[..., 2].argsort(-1)[..., : env.n_observed_obstacles]  # nearest first
        seen = seen.gather(2, order.unsqueeze(-1).expand(-1, -1, -1, 3))
        # AGV i sees the others in turn after itself: i + 1, i + 2, ... (mod n)
        others = torch.tensor(
            [[(i + k) % n_agents for k in range(1, n_agents)] for i in range(n_agents)],
            dtype=torch.long,
        )
        parts = [
            pos,
            torch.stack((c, s, info["speed"]), -1),
            bodies(info["target"].unsqueeze(2)).flatten(2),
            seen.flatten(2),
            bodies(pos[:, others].reshape(16, n_agents, n_agents - 1, 2)).flatten(2),
            info["reached"].unsqueeze(-1).float(),
        ]
        expected = torch.cat(parts, -1)
        torch.testing.assert_close(td["agents", "observation"], expected, atol=1e-5, rtol=1e-5)
        torch.testing.assert_close(
            info["distance_to_target"], (info["target"] - pos).norm(dim=-1), atol=1e-6, rtol=0
        )

    def test_info_keys(self):
        env = AGVEnv(num_envs=2, n_agents=2, seed=0)
        td = env.rollout(3, break_when_any_done=False)
        assert set(td["next", "agents", "info"].keys()) == set(INFO_KEYS)
        assert td["next", "obstacles", "position"].shape == (2, 3, 3, 2)


# ------------------------------------------------------------------ seeding
class TestSeeding:
    @pytest.mark.parametrize("n_agents", [1, 2])
    @pytest.mark.parametrize(
        "variant", [{}, {"continuous_actions": True}, {"kinematics": "bicycle"}]
    )
    def test_same_seed_same_actions_same_rollout(self, n_agents, variant):
        envs = [AGVEnv(num_envs=8, n_agents=n_agents, seed=3, **variant) for _ in range(2)]
        actions = random_actions(envs[0], 60, seed=0)  # 60 steps: resets happen
        first, second = (drive(env, actions) for env in envs)
        assert (first == second).all()

    def test_different_seeds_differ(self):
        a, b = AGVEnv(num_envs=8, seed=0), AGVEnv(num_envs=8, seed=1)
        ta, tb = a.reset()["agents", "info"], b.reset()["agents", "info"]
        assert not torch.equal(ta["target"], tb["target"])
        assert not torch.equal(ta["position"], tb["position"])

    def test_set_seed_restarts_the_stream(self):
        env = AGVEnv(num_envs=8, n_agents=2, seed=5)
        actions = random_actions(env, 30, seed=1)
        env.set_seed(11)
        first = drive(env, actions)
        env.set_seed(11)
        assert (drive(env, actions) == first).all()

    def test_env_does_not_touch_torch_global_rng(self):
        torch.manual_seed(0)
        expected = torch.rand(3)
        torch.manual_seed(0)
        env = AGVEnv(num_envs=4, seed=0)
        env.reset()
        step(env, STRAIGHT)
        assert torch.equal(torch.rand(3), expected)


# ------------------------------------------------------------ partial reset
class TestPartialReset:
    @pytest.mark.parametrize("n_agents", [1, 2])
    def test_reset_mask_leaves_other_worlds_untouched(self, n_agents):
        # twin envs: the same seed and actions, only one of them is partially reset
        twin, env = (AGVEnv(num_envs=4, n_agents=n_agents, seed=2) for _ in range(2))
        actions = random_actions(env, 8, seed=0)
        for e in (twin, env):
            td = e.reset()
            for a in actions[:5]:
                td = step_mdp(e.step(td.set(("agents", "action"), a)))
        mask = torch.tensor([True, False, True, False])
        out = env.reset(td.clone().set("_reset", mask.unsqueeze(-1)))
        info = out["agents", "info"]
        assert info["episode_steps"][mask].eq(0).all()
        assert info["episode_steps"][~mask].eq(5).all()
        assert bool((info["target"][mask] != td["agents", "info", "target"][mask]).all())
        assert (out[~mask] == td[~mask]).all()
        # the untouched worlds go on exactly as in the twin that was never reset
        for a in actions[5:]:
            out_env, out_twin = (step(e, a)["agents"] for e in (env, twin))
            assert (out_env[~mask] == out_twin[~mask]).all()
            assert not (out_env[mask] == out_twin[mask]).all()

    def test_no_world_reset_changes_nothing(self):
        env = AGVEnv(num_envs=3, n_agents=2, seed=0)
        td = step_mdp(env.step(env.reset().set(("agents", "action"), action(env, STRAIGHT))))
        pos = env._world.pos
        out = env.reset(td.clone().set("_reset", torch.zeros(3, 1, dtype=torch.bool)))
        assert torch.equal(env._world.pos, pos)
        assert (out == td).all()
        assert out["agents", "info", "episode_steps"].eq(1).all()

    def test_auto_reset_keeps_the_final_state_in_next(self):
        # the env hands out its state tensors: a reset must not overwrite earlier outputs
        env = AGVEnv(num_envs=4, n_agents=2, seed=0)
        actions = [action(env, SPIN_LEFT)] * 30  # nobody moves: episodes end by truncation
        td = drive(env, actions)
        steps = td["next", "agents", "info", "episode_steps"][..., 0]
        assert steps[:, 24].eq(25).all() and steps[:, 25].eq(1).all()
        assert td["next", "truncated"][:, 24].all()
        final = td["next", "agents", "info", "target"][:, 24]
        torch.testing.assert_close(final, td["agents", "info", "target"][:, 24])
        assert not torch.equal(final, td["agents", "info", "target"][:, 25])
        assert td["agents", "info", "episode_steps"][:, 25].eq(0).all()

    @pytest.mark.parametrize(
        "variant",
        [
            {},
            {"collision_response": "stop", "action_mask": True},
            {"n_agents": 4, "kinematics": "bicycle", "collision_response": "terminate"},
            {  # a layout: rays, neighbours and their indices; an obstacle; single tasks
                "layout": "warehouse_small",
                "n_obstacles": 1,
                "n_moving_obstacles": 0,
                "tasks": "single",
                "collision_response": "terminate",
            },
        ],
    )
    def test_maybe_reset_is_torchrls_merge_entry_for_entry(self, variant):
        # AGVEnv.maybe_reset skips TorchRL's generic merge; the result must not change
        own, generic = (AGVEnv(num_envs=32, seed=3, **variant) for _ in range(2))
        td_own, td_generic = own.reset(), generic.reset()
        resets = partial = 0
        for a in random_actions(own, 60, seed=1):
            td_own = own._step_mdp(own.step(td_own.set(("agents", "action"), a)))
            td_generic = generic._step_mdp(generic.step(td_generic.set(("agents", "action"), a)))
            done = td_own["done"]
            resets += int(done.sum())
            partial += bool(done.any() and not done.all())
            td_own = own.maybe_reset(td_own)
            td_generic = EnvBase.maybe_reset(generic, td_generic)
            assert set(td_own.keys(True, True)) == set(td_generic.keys(True, True))
            for key in td_generic.keys(True, True):
                assert torch.equal(td_own[key], td_generic[key]), key
        assert partial >= 5 and resets > 32  # the partial path was taken, several times

    def test_a_partial_reset_without_the_observation_in_its_input_observes_every_world(self):
        # the first observations drawn ahead need the step's observation to merge into;
        # without it (a tensordict a user pruned) the env observes every world instead
        env = AGVEnv(num_envs=32, seed=3)
        td = env.reset()
        for a in random_actions(env, 60, seed=1):
            td = env._step_mdp(env.step(td.set(("agents", "action"), a)))
            if td["done"].any() and not td["done"].all():
                break
        else:
            pytest.fail("no partial reset in 60 steps")
        ended = td["done"].squeeze(-1)
        out = env.maybe_reset(td.exclude(("agents", "observation")))
        fresh = env._observe_now()
        assert torch.equal(out["agents", "observation"], fresh["agents", "observation"])
        assert torch.equal(out["agents", "info", "target"], env._world.target)
        assert out["agents", "action"][ended].eq(0).all()
        assert not out["done"].any()

    def test_step_and_maybe_reset_redraws_only_the_worlds_that_ended(self):
        env = AGVEnv(num_envs=64, n_agents=2, seed=5)
        td = env.reset()
        for a in random_actions(env, 40, seed=2):
            before = env._world.target
            stepped, td = env.step_and_maybe_reset(td.set(("agents", "action"), a))
            ended = stepped["next", "done"].squeeze(-1)
            after = td["agents", "info"]
            assert torch.equal(after["target"][~ended], before[~ended])
            assert torch.equal(
                after["position"][~ended], stepped["next", "agents", "info", "position"][~ended]
            )
            assert after["episode_steps"][ended].eq(0).all()
            assert (after["target"][ended] != before[ended]).any(-1).all()
            assert not td["done"].any()

    def test_auto_reset_rollouts_reproduce_with_the_seed(self):
        def rollout(seed):
            env = AGVEnv(num_envs=16, n_agents=2, seed=seed)
            torch.manual_seed(0)  # the random actions
            return env.rollout(60, break_when_any_done=False)

        first, again, other = rollout(4), rollout(4), rollout(5)
        assert int(first["next", "done"].sum()) > 16  # worlds ended and were re-drawn
        assert (first == again).all()
        assert not torch.equal(first["agents", "info", "target"], other["agents", "info", "target"])


# ----------------------------------------------------------------- dynamics
class TestDynamics:
    @pytest.mark.parametrize("kinematics", ["unicycle", "bicycle"])
    @pytest.mark.parametrize("row", [SPIN_RIGHT, SPIN_LEFT])
    def test_zero_speed_rows_stay_in_place(self, kinematics, row):
        env = AGVEnv(num_envs=8, n_agents=2, kinematics=kinematics, seed=0)
        start = env.reset()["agents", "info"]
        out = step(env, row)["agents", "info"]
        assert paper_action_table()[row, 0] == 0.0
        assert torch.equal(out["position"], start["position"])
        assert out["speed"].eq(0).all()
        if kinematics == "unicycle":  # turns on the spot by omega dt
            turn = torch.atan2(
                (out["heading"] - start["heading"]).sin(), (out["heading"] - start["heading"]).cos()
            )
            expected = paper_action_table()[row, 1] * env.dt
            torch.testing.assert_close(turn, torch.full_like(turn, float(expected)))

    @pytest.mark.parametrize("kinematics", ["unicycle", "bicycle"])
    @pytest.mark.parametrize("n_agents", [1, 4])
    def test_straight_row_moves_half_a_metre_per_second(self, kinematics, n_agents):
        env = AGVEnv(num_envs=16, n_agents=n_agents, kinematics=kinematics, seed=0)
        start = env.reset()["agents", "info"]
        out = step(env, STRAIGHT)["agents", "info"]
        moved = out["position"] - start["position"]
        torch.testing.assert_close(moved.norm(dim=-1), torch.full((16, n_agents), 0.5 * env.dt))
        direction = torch.stack((start["heading"].cos(), start["heading"].sin()), -1)
        torch.testing.assert_close(moved, 0.5 * env.dt * direction)
        torch.testing.assert_close(out["heading"], start["heading"])

    def test_moving_obstacles_move_at_their_speed(self):
        env = AGVEnv(num_envs=64, n_obstacles=1, n_moving_obstacles=2, seed=0, obstacle_speed=0.5)
        first = env.reset()["obstacles", "position"]
        out = step(env, SPIN_LEFT)["obstacles", "position"]
        assert torch.equal(out[:, 0], first[:, 0])  # static
        moved = (out[:, 1:] - first[:, 1:]).norm(dim=-1)
        assert bool((moved <= 0.5 * env.dt + 1e-6).all())  # less when bouncing off a wall
        assert (moved > 0.5 * env.dt - 1e-6).float().mean() > 0.9
        for _ in range(60):
            out = step(env, SPIN_LEFT)["obstacles", "position"]
            assert bool((out.abs() <= env.arena_size + 1e-6).all())

    def test_moving_obstacle_bounces_off_the_wall(self):
        env = AGVEnv(num_envs=2, n_obstacles=0, n_moving_obstacles=1, seed=0, obstacle_speed=0.5)
        env.reset()
        place(env, obstacles=[[0.98, -0.5]])
        env._world.obstacle_vel = torch.tensor([0.5, 0.0]).expand(2, 1, 2).clone()
        first = step(env, SPIN_LEFT)["obstacles", "position"]  # 1.03 is mirrored to 0.97
        torch.testing.assert_close(first, torch.tensor([0.97, -0.5]).expand(2, 1, 2))
        second = step(env, SPIN_LEFT)["obstacles", "position"]  # and it flies back
        torch.testing.assert_close(second, torch.tensor([0.92, -0.5]).expand(2, 1, 2))


# --------------------------------------------------------------- collisions
class TestCollisions:
    @staticmethod
    def _approach(lateral: float, num_envs: int):
        """Two AGVs drive straight at each other (``lateral=0``) or past each other."""
        env = AGVEnv(num_envs=num_envs, n_agents=2, n_obstacles=0, n_moving_obstacles=0, seed=0)
        env.reset()
        place(
            env,
            pos=[[-0.16, 0.0], [0.16, lateral]],
            heading=[0.0, math.pi],
            target=[[0.9, 0.0], [-0.9, lateral]],
        )
        return env, [step(env, STRAIGHT) for _ in range(3)]

    @pytest.mark.parametrize("num_envs", [1, 32])
    def test_head_on_approach_collides_and_is_penalised(self, num_envs):
        env, head_on = self._approach(0.0, num_envs)
        _, apart = self._approach(0.5, num_envs)
        collided = [td["agents", "info", "collided"] for td in head_on]
        assert not collided[0].any() and not collided[1].any()  # gap 0.22, then 0.12
        assert collided[2].all()  # gap 0.02 <= 0.07
        assert not any(td["agents", "info", "collided"].any() for td in apart)
        r_head_on, r_apart = head_on[2]["agents", "reward"], apart[2]["agents", "reward"]
        assert bool((r_head_on < r_apart).all())
        # the same progress and distance terms: the difference is the collision
        # penalty plus the full proximity penalty
        w = env.reward_weights
        torch.testing.assert_close(
            r_apart - r_head_on, torch.full_like(r_apart, w.collision_penalty + w.proximity_weight)
        )
        # counted once per AGV: between distinct bodies only
        assert head_on[2]["agents", "info", "episode_collisions"].eq(1).all()

    @pytest.mark.parametrize("n_agents", [1, 2])
    def test_agv_driving_into_an_obstacle_collides(self, n_agents):
        env = AGVEnv(num_envs=4, n_agents=n_agents, n_obstacles=1, n_moving_obstacles=0, seed=0)
        env.reset()
        lanes = [[0.0, 0.6 * i] for i in range(n_agents)]
        place(
            env,
            pos=lanes,
            heading=0.0,
            target=[[0.9, y] for _, y in lanes],
            obstacles=[[0.15, 0.0]],
        )
        first, second = step(env, STRAIGHT), step(env, STRAIGHT)  # gap 0.10, then 0.05
        assert not first["agents", "info", "collided"].any()
        hit = second["agents", "info", "collided"]
        assert hit[:, 0].all()
        assert not hit[:, 1:].any()  # the other lanes are clear

    @pytest.mark.parametrize("kinematics", ["unicycle", "bicycle"])
    def test_single_agv_without_obstacles_never_collides(self, kinematics):
        env = AGVEnv(
            num_envs=64,
            n_agents=1,
            n_obstacles=0,
            n_moving_obstacles=0,
            kinematics=kinematics,
            seed=0,
        )
        td = drive(env, random_actions(env, 60, seed=0))
        assert not td["next", "agents", "info", "collided"].any()
        assert td["next", "agents", "info", "episode_collisions"].eq(0).all()

    def test_agv_never_collides_with_itself(self):
        # two AGVs far apart, no obstacles: no collision whatever the AGVs' own size
        env = AGVEnv(
            num_envs=4,
            n_agents=2,
            n_obstacles=0,
            n_moving_obstacles=0,
            seed=0,
            agent_collision_distance=0.3,
            pre_collision_radius=0.35,
        )
        env.reset()
        place(env, pos=[[-0.8, -0.8], [0.8, 0.8]], heading=0.0, target=[[-0.8, 0.0], [0.8, 0.0]])
        assert not step(env, SPIN_LEFT)["agents", "info", "collided"].any()


# ------------------------------------------------------------- episode end
class TestEpisodeEnd:
    @pytest.mark.parametrize("num_envs", [1, 16])
    def test_truncation_at_max_steps(self, num_envs):
        env = AGVEnv(num_envs=num_envs, n_agents=2, seed=0)
        env.reset()
        for t in range(1, env.max_steps + 1):
            td = step(env, SPIN_LEFT)  # nobody moves, nobody arrives
            assert td["truncated"].all() == (t == env.max_steps)
            assert td["done"].all() == (t == env.max_steps)
            assert not td["terminated"].any()

    @pytest.mark.parametrize("n_agents", [1, 2, 4])
    def test_termination_when_every_agv_reached_its_target(self, n_agents):
        env = AGVEnv(num_envs=4, n_agents=n_agents, n_obstacles=0, n_moving_obstacles=0, seed=0)
        env.reset()
        lanes = [[0.0, 0.5 * i - 0.75] for i in range(n_agents)]
        place(env, pos=lanes, heading=0.0, target=[[0.12, y] for _, y in lanes])
        first = step(env, STRAIGHT)  # 0.07 from target: within the goal radius 0.1
        assert first["agents", "info", "reached"].all()
        assert first["terminated"].all() and first["done"].all()
        assert not first["truncated"].any()

    def test_without_terminate_on_completion_episodes_run_to_max_steps(self):
        env = AGVEnv(
            num_envs=4,
            n_agents=1,
            n_obstacles=0,
            n_moving_obstacles=0,
            seed=0,
            terminate_on_completion=False,
        )
        env.reset()
        place(env, pos=[[0.0, 0.0]], heading=0.0, target=[[0.12, 0.0]])
        for t in range(1, env.max_steps + 1):
            td = step(env, STRAIGHT)
            assert td["agents", "info", "reached"].all()  # parked from the first step
            assert not td["terminated"].any()
            assert td["done"].all() == td["truncated"].all() == (t == env.max_steps)

    def test_no_termination_while_one_agv_is_on_its_way(self):
        env = AGVEnv(num_envs=4, n_agents=2, n_obstacles=0, n_moving_obstacles=0, seed=0)
        env.reset()
        place(env, pos=[[0.0, -0.5], [0.0, 0.5]], heading=0.0, target=[[0.12, -0.5], [0.8, 0.5]])
        td = step(env, STRAIGHT)
        assert td["agents", "info", "reached"].tolist() == [[True, False]] * 4
        assert not td["terminated"].any()

    def test_parked_agv_stays_and_gets_zero_reward(self):
        env = AGVEnv(num_envs=4, n_agents=2, n_obstacles=0, n_moving_obstacles=0, seed=0)
        env.reset()
        place(env, pos=[[0.0, -0.5], [0.0, 0.5]], heading=0.0, target=[[0.12, -0.5], [0.8, 0.5]])
        arrival = step(env, STRAIGHT)
        reward = arrival["agents", "reward"][..., 0]
        assert bool((reward[:, 0] > 90).all())  # the arrival bonus, once
        parked_at = arrival["agents", "info", "position"][:, 0]
        for _ in range(3):
            td = step(env, STRAIGHT)
            assert td["agents", "reward"][:, 0].eq(0).all()
            assert td["agents", "reward"][:, 1].ne(0).all()
            assert torch.equal(td["agents", "info", "position"][:, 0], parked_at)
            assert td["agents", "info", "reached"][:, 0].all()
            assert td["agents", "observation"][:, 0, -1].eq(1).all()  # the parked flag


# ----------------------------------------------------------------- scenario
class TestScenario:
    @pytest.mark.parametrize("n_agents", [1, 2, 4])
    def test_targets_and_obstacles_are_redrawn_each_reset(self, n_agents):
        env = AGVEnv(num_envs=16, n_agents=n_agents, seed=0)
        first, second = env.reset(), env.reset()
        for key in (
            ("agents", "info", "target"),
            ("agents", "info", "position"),
            ("obstacles", "position"),
        ):
            assert bool((first[key] != second[key]).any(-1).all()), key

    @pytest.mark.parametrize("n_agents", [1, 2, 4])
    def test_spawn_rules(self, n_agents):
        env = AGVEnv(num_envs=512, n_agents=n_agents, seed=0)
        td = env.reset()
        info, obstacles = td["agents", "info"], td["obstacles", "position"]
        d = info["distance_to_target"]
        assert bool(((d >= 0.3 - 1e-5) & (d <= 0.8 + 1e-5)).all())
        assert bool((info["target"].abs() <= env.arena_size).all())
        # reachable by turning on the spot, then driving straight at top speed
        target = td["agents", "observation"][..., env.observation_layout()["target"]]
        bearing = torch.atan2(target[..., 1], target[..., 0]).abs()
        budget = 0.7 * env.max_steps * env.dt
        assert bool((bearing / 1.0 + d / 0.5 <= budget + 1e-4).all())
        anchors = torch.cat((info["position"], info["target"]), dim=1)
        gap = torch.cdist(obstacles, anchors).amin(-1)
        assert (gap >= 0.3 - 1e-5).float().mean() >= (1.0 if n_agents < 4 else 0.99)
        if n_agents > 1:
            start_gap = torch.cdist(info["position"], info["position"])
            start_gap = start_gap + torch.eye(n_agents) * 10
            assert bool((start_gap.amin((-1, -2)) >= 0.2 - 1e-5).all())

    def test_the_fast_spawn_helpers_give_the_bits_of_the_sort_and_of_cdist(self):
        # the spawn's stable partition and its one-pair distance replace a sort and
        # cdist; the worlds a seed draws depend on both, bit for bit
        gen = torch.Generator().manual_seed(0)
        for shape in ((64, 32, 2), (5, 7, 3), (3, 1, 4), (2, 9, 1)):
            inside = torch.rand(shape, generator=gen) < 0.6
            expected = (~inside).to(torch.int8).argsort(dim=1, stable=True)
            assert torch.equal(_inside_first(inside), expected)
        for scale in (0.1, 1.0, 7.0):
            pairs = (torch.rand(4096, 8, 2, 2, generator=gen) * 2 - 1) * scale
            eye = torch.eye(2, dtype=torch.bool)
            cdist = torch.cdist(pairs, pairs).masked_fill(eye, math.inf).amin(dim=(-1, -2))
            assert torch.equal(_pairwise_min_distance(pairs), cdist)


# --------------------------------------------------------------- validation
class TestValidation:
    @pytest.mark.parametrize(
        ("kwargs", "named"),
        [
            ({"n_agents": 0}, "n_agents=0"),
            ({"n_agents": 1.5}, "n_agents=1.5"),
            ({"num_envs": 0}, "num_envs=0"),
            ({"max_steps": 0}, "max_steps=0"),
            ({"n_obstacles": -1}, "n_obstacles=-1"),
            ({"kinematics": "tank"}, "kinematics='tank'"),
            ({"dt": -0.1}, "dt=-0.1"),
            ({"arena_size": math.nan}, "arena_size=nan"),
            ({"continuous_actions": True, "categorical_actions": True}, "choose at most one"),
            ({"n_observed_obstacles": 4}, "n_observed_obstacles=4"),
            ({"max_target_distance": 0.2}, "max_target_distance=0.2"),
            ({"pre_collision_radius": 0.05}, "pre_collision_radius=0.05"),
            ({"action_table": [[0.5, 0.0, 1.0]]}, "action_table of shape (1, 3)"),
            ({"action_table": [[0.5, 0.0], [-0.1, 1.0]]}, "action_table row 1 = [-0.1"),
            ({"min_target_distance": 5.0}, "min_target_distance=5.0"),
            ({"arrival_reward": -1.0}, "arrival_reward=-1.0"),
            # before: NaN targets from the first step on, then a misleading action error
            ({"max_target_distance": math.nan}, "max_target_distance=nan"),
            ({"max_target_distance": math.inf}, "max_target_distance=inf"),
            # before: torch's "expected non-negative integer" / numpy's SeedSequence error
            ({"seed": -1}, "seed=-1: expected an integer >= 0"),
            ({"seed": 1.5}, "seed=1.5"),
            ({"n_observed_obstacles": 1.5}, "n_observed_obstacles=1.5"),  # before: TypeError
            # before: any non-empty string counted as True
            ({"path_hint": "no"}, "path_hint='no': expected True or False"),
            ({"continuous_actions": "yes"}, "continuous_actions='yes'"),
            ({"obstacles_on_path": 0}, "obstacles_on_path=0"),
            # before: accepted, a bearing limit beyond pi acting as pi
            ({"max_target_bearing": 100.0}, "max_target_bearing=100.0: expected at most pi"),
            # before: accepted, every AGV "arriving" at its first step
            ({"goal_radius": 0.5}, "goal_radius=0.5: expected < min_target_distance"),
            # before: torch's RuntimeError at the first tensor
            ({"device": "cudaa"}, "device='cudaa': not a device torch knows"),
        ],
    )
    def test_bad_constructor_values(self, kwargs, named):
        with pytest.raises(ValueError, match=re.escape(named)):
            AGVEnv(**kwargs)

    @pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a CUDA device")
    def test_a_cuda_device_torch_does_not_see_is_refused(self):
        with pytest.raises(ValueError, match=re.escape("device='cuda': torch sees no CUDA")):
            AGVEnv(device="cuda")

    def test_numpy_integers_and_booleans_and_pi_to_four_digits_are_accepted(self):
        import numpy as np

        env = AGVEnv(
            num_envs=np.int64(2), seed=np.int64(0), path_hint=np.False_, max_target_bearing=3.1416
        )
        assert env.num_envs == 2 and env.path_hint is False

    def test_a_step_without_an_action_names_the_entry_and_its_shape(self):
        env = AGVEnv(num_envs=3, n_agents=2)
        # before: AttributeError: 'NoneType' object has no attribute 'shape'
        with pytest.raises(KeyError, match=re.escape("no ('agents', 'action') entry")) as err:
            env.step(env.reset())
        assert "(3, 2, 10)" in str(err.value)

    @pytest.mark.parametrize(
        ("kwargs", "named"),
        [
            # starts and targets are drawn in [-h, h]^2, h = L - s/2: 0.1 - 0.1 = 0 here
            ({"arena_size": 0.1}, "arena_size=0.1: expected"),
            ({"arena_size": 0.2}, "arena_size=0.2: expected"),
            ({"arena_size": 0.3, "min_separation": 0.5}, "min_separation=0.5"),
            ({"min_target_distance": 0.7, "arena_size": 0.4}, "min_target_distance=0.7"),
        ],
    )
    def test_an_arena_too_small_for_the_spawn_rules_is_refused(self, kwargs, named):
        # before: accepted, with every AGV spawned on the same point and targets outside
        with pytest.raises(ValueError, match=re.escape(named)) as err:
            AGVEnv(**kwargs)
        assert "spawn square" in str(err.value)

    def test_the_smallest_arena_that_fits_spawns_inside(self):
        # h = 0.4 - 0.2 / 2 = 0.3 = min_target_distance: the limit is accepted
        env = AGVEnv(num_envs=256, arena_size=0.4, seed=0)
        target = env.reset()["agents", "info", "target"]
        assert (target.abs() <= env.arena_size).all(-1).float().mean() > 0.9

    @pytest.mark.parametrize(
        ("bad", "named"),
        [
            (torch.zeros(4, 2, 11), "shape (4, 2, 11)"),
            (torch.zeros(4, 2, 10), "not one-hot"),
            (torch.full((4, 2, 10), 0.1), "not one-hot"),
            (torch.tensor([0.5, 0.5] + [0.0] * 8).expand(4, 2, 10), "not one-hot"),
            (torch.tensor([2.0, -1.0] + [0.0] * 8).expand(4, 2, 10), "not one-hot"),
            (
                torch.nn.functional.one_hot(torch.zeros(4, 2, dtype=torch.long), 10) * 2.0,
                "not one-hot",
            ),
            (
                torch.nn.functional.one_hot(torch.zeros(4, 2, dtype=torch.long), 10)
                .float()
                .index_fill(-1, torch.tensor([3]), float("nan")),
                "not one-hot",
            ),
            (torch.zeros(4, 2, 10, dtype=torch.complex64), "shape (4, 2, 10)"),
        ],
        ids=["shape", "zeros", "soft", "halves", "negative", "two", "nan", "complex"],
    )
    def test_bad_one_hot_actions(self, bad, named):
        env = AGVEnv(num_envs=4, n_agents=2, seed=0)
        td = env.reset()
        with pytest.raises(ValueError, match=re.escape(named)):
            env.step(td.set(("agents", "action"), bad))

    @pytest.mark.parametrize(
        ("bad", "named"),
        [
            (torch.full((4, 2), 10), "[10, 10]"),
            (torch.full((4, 2), -1), "[-1, -1]"),
            (torch.zeros(4, 2), "dtype torch.float32"),
            (torch.zeros(4, 2, dtype=torch.bool), "dtype torch.bool"),
            (torch.zeros(4, 2, 1, dtype=torch.long), "shape (4, 2, 1)"),
        ],
        ids=["high", "negative", "float", "bool", "shape"],
    )
    def test_bad_categorical_actions(self, bad, named):
        env = AGVEnv(num_envs=4, n_agents=2, categorical_actions=True, seed=0)
        td = env.reset()
        with pytest.raises(ValueError, match=re.escape(named)):
            env.step(td.set(("agents", "action"), bad))

    @pytest.mark.parametrize(
        ("bad", "named"),
        [
            (torch.tensor([math.nan, 0.0]).expand(4, 2, 2), "NaN"),
            (torch.tensor([math.inf, 0.0]).expand(4, 2, 2), "NaN or infinite"),
            (torch.tensor([0.6, 0.0]).expand(4, 2, 2), "speed in [0.6, 0.6]"),
            (torch.tensor([-0.1, 0.0]).expand(4, 2, 2), "speed in [-0.1, -0.1]"),
            (torch.tensor([0.2, -1.5]).expand(4, 2, 2), "angular velocity in [-1.5, -1.5]"),
            (torch.zeros(4, 2, 2, dtype=torch.long), "dtype torch.int64"),
            (torch.zeros(4, 2, 3), "shape (4, 2, 3)"),
        ],
        ids=["nan", "inf", "fast", "backwards", "spin", "int", "shape"],
    )
    def test_bad_continuous_actions(self, bad, named):
        env = AGVEnv(num_envs=4, n_agents=2, continuous_actions=True, seed=0)
        td = env.reset()
        with pytest.raises(ValueError, match=re.escape(named)):
            env.step(td.set(("agents", "action"), bad))

    def test_valid_actions_of_other_dtypes(self):
        env = AGVEnv(num_envs=4, n_agents=2, seed=0)
        for dtype in (torch.bool, torch.int64, torch.float64):
            td = env.reset().set(("agents", "action"), action(env, STRAIGHT).to(dtype))
            assert env.step(td)["next", "agents", "observation"].dtype == torch.float32
        env = AGVEnv(num_envs=4, n_agents=2, continuous_actions=True, seed=0)
        td = env.reset().set(
            ("agents", "action"), torch.tensor([0.5, 1.0], dtype=torch.float64).expand(4, 2, 2)
        )
        assert env.step(td)["next", "agents", "info", "position"].dtype == torch.float32

    def test_validation_can_be_switched_off(self):
        env = AGVEnv(num_envs=4, n_agents=1, seed=0, validate_actions=False)
        td = env.reset().set(("agents", "action"), torch.full((4, 1, 10), 0.1))
        env.step(td)  # a soft action blends the table's rows without a check


# ----------------------------------------------------------- batched envs
def _make_env(num_envs: int = 3, n_agents: int = 2) -> AGVEnv:
    return AGVEnv(num_envs=num_envs, n_agents=n_agents, seed=0)


class TestTorchRLIntegration:
    @pytest.mark.parametrize("n_agents", [1, 2])
    def test_serial_env(self, n_agents):
        env = SerialEnv(2, functools.partial(_make_env, 3, n_agents))
        env.set_seed(0)
        check_env_specs(env)
        td = env.rollout(10, break_when_any_done=False)
        assert td["next", "agents", "reward"].shape == (2, 3, 10, n_agents, 1)
        targets = td["agents", "info", "target"][:, :, 0]
        assert not torch.equal(targets[0], targets[1])  # the workers are seeded apart
        env.close()

    def test_parallel_env(self):
        env = ParallelEnv(2, functools.partial(_make_env, 3, 2), mp_start_method="fork")
        try:
            env.set_seed(0)
            spin = torch.nn.functional.one_hot(torch.full((2, 3, 2), SPIN_LEFT), A).float()
            td = env.rollout(  # nobody moves: every episode ends by truncation at step 25
                30, lambda td: td.set(("agents", "action"), spin), break_when_any_done=False
            )
            assert td["next", "agents", "observation"].shape == (2, 3, 30, 2, _make_env().obs_dim)
            assert td["next", "truncated"][:, :, 24].all()
            assert td["agents", "info", "episode_steps"][:, :, 25].eq(0).all()
        finally:
            env.close()

    @pytest.mark.parametrize("num_envs", [1, 8])
    def test_transformed_env_reward_sum_and_step_counter(self, num_envs):
        env = TransformedEnv(
            _make_env(num_envs, 2),
            Compose(
                StepCounter(),
                RewardSum(
                    in_keys=[("agents", "reward")], out_keys=[("agents", "episode_reward_sum")]
                ),
            ),
        )
        check_env_specs(env)
        td = env.rollout(30, break_when_any_done=False)
        nxt = td["next"]
        torch.testing.assert_close(
            nxt["step_count"].squeeze(-1), nxt["agents", "info", "episode_steps"][..., 0].long()
        )
        torch.testing.assert_close(
            nxt["agents", "episode_reward_sum"].squeeze(-1), nxt["agents", "info", "episode_reward"]
        )

    def test_collector_with_random_policy(self):
        from torchrl.collectors import Collector

        env = _make_env(4, 2)
        collector = Collector(env, None, frames_per_batch=4 * 30, total_frames=4 * 60)
        batches = list(collector)
        collector.shutdown()
        assert len(batches) == 2
        assert batches[0]["next", "agents", "reward"].shape == (4, 30, 2, 1)
        metrics = episode_metrics(torch.cat(batches, dim=1))
        assert metrics["coverage"].numel() >= 4  # every world ended an episode
        assert bool(((metrics["length"] >= 1) & (metrics["length"] <= 25)).all())


# --------------------------------------------------------------- invariants
@st.composite
def _scenarios(draw):
    return {
        "n_agents": draw(st.integers(1, 4)),
        "kinematics": draw(st.sampled_from(["unicycle", "bicycle"])),
        "continuous_actions": draw(st.booleans()),
        "n_moving_obstacles": draw(st.integers(0, 2)),
        "seed": draw(st.integers(0, 2**31 - 1)),
    }


class TestInvariants:
    @settings(max_examples=20, deadline=None)
    @given(scenario=_scenarios(), action_seed=st.integers(0, 2**31 - 1), steps=st.integers(1, 40))
    def test_step_invariants(self, scenario, action_seed, steps):
        env = AGVEnv(num_envs=4, **scenario)
        td = drive(env, random_actions(env, steps, seed=action_seed))
        nxt = td["next"]
        assert bool(torch.isfinite(nxt["agents", "observation"]).all())
        assert bool(torch.isfinite(nxt["agents", "reward"]).all())
        # no AGV moves more than v_max dt in one step (resets excluded)
        moved = (nxt["agents", "info", "position"] - td["agents", "info", "position"]).norm(dim=-1)
        assert bool((moved <= 0.5 * env.dt + 1e-6).all())
        metrics = episode_metrics(td)
        assert bool(((metrics["coverage"] >= 0) & (metrics["coverage"] <= 1)).all())
        assert bool(((metrics["collision_rate"] >= 0) & (metrics["collision_rate"] <= 1)).all())


class TestThePapersWorldStaysAsItWas:
    @staticmethod
    def rollout(**kwargs) -> TensorDict:
        gen = torch.Generator().manual_seed(7)

        def policy(td):
            idx = torch.randint(0, 10, (16, 2), generator=gen)
            td.set(("agents", "action"), torch.nn.functional.one_hot(idx, 10).float())
            return td

        env = AGVEnv(num_envs=16, n_agents=2, seed=123, **kwargs)  # the paper's world
        return env.rollout(60, policy, break_when_any_done=False)

    def test_a_seeded_rollout_matches_the_one_recorded_before_the_collision_responses(self):
        """Values recorded with commit c1fc408 (before ``collision_response``), same script.

        Partial resets drawing their worlds when they happen, as they did then.
        """
        nxt = self.rollout(draw_ahead=False)["next"]
        assert nxt["agents", "observation"].double().sum().item() == pytest.approx(
            8513.823999994038, rel=1e-6
        )
        assert nxt["agents", "reward"].double().sum().item() == pytest.approx(
            1113.2410198152065, rel=1e-6
        )
        assert nxt["agents", "info", "episode_collisions"].sum().item() == 705.0
        assert int(nxt["done"].sum()) == 32

    def test_drawing_ahead_changes_only_the_worlds_of_partial_resets(self):
        # the first episode of every world, and lockstep episodes, are drawn as before
        ahead, before = self.rollout(), self.rollout(draw_ahead=False)
        first_end = int(before["next", "done"].squeeze(-1).float().argmax(-1).min())
        assert first_end > 0  # every world ends within 60 steps, none at the first
        assert (ahead[:, : first_end + 1] == before[:, : first_end + 1]).all()
        assert not torch.equal(
            ahead["agents", "info", "target"], before["agents", "info", "target"]
        )
        lockstep = {"terminate_on_completion": False}
        assert (self.rollout(**lockstep) == self.rollout(draw_ahead=False, **lockstep)).all()
