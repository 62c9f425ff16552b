import math

import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from agv_torchrl.envs import AGVEnv
from agv_torchrl.envs.dynamics import unicycle_step
from agv_torchrl.envs.shield import safe_action_mask, safe_action_mask_of, safe_action_masks


class TestSafeActionMask:
    @settings(max_examples=25, deadline=None)
    @given(seed=st.integers(0, 2**31 - 1), n_obstacles=st.integers(1, 6), steps=st.integers(0, 8))
    def test_never_allows_a_move_into_a_static_obstacle(self, seed, n_obstacles, steps):
        env = AGVEnv(num_envs=16, n_agents=2, n_obstacles=n_obstacles, seed=seed)
        env.reset()
        for _ in range(steps):  # random worlds, mid-episode too
            env.step(env.rand_action())
        w = env._world
        mask = safe_action_mask_of(env)
        assert mask.any(-1).all()  # never every action forbidden
        table = env.action_table
        nxt, _ = unicycle_step(
            w.pos.unsqueeze(-2), w.heading.unsqueeze(-1), table[:, 0], table[:, 1], env.dt
        )
        static = w.obstacles[:, : env.n_obstacles]
        gap = (nxt.unsqueeze(-2) - static[:, None, None]).norm(dim=-1).amin(-1)  # [B, n, A]
        into_static = gap <= env.collision_distance
        some_clear = (~into_static).any(-1, keepdim=True)
        allowed_into = mask & into_static & some_clear & ~w.reached.unsqueeze(-1)
        assert not allowed_into.any()

    def test_a_head_on_course_is_masked(self):
        table = torch.tensor([[0.5, 0.0], [0.0, 1.0], [0.0, -1.0]])
        mask = safe_action_mask(
            position=torch.tensor([[[0.0, 0.0], [0.16, 0.0]]]),
            heading=torch.tensor([[0.0, math.pi]]),  # facing each other
            speed=torch.tensor([[0.5, 0.5]]),  # both driving: 0.16 - 2 x 0.05 < 0.07
            parked=torch.zeros(1, 2, dtype=torch.bool),
            obstacles=torch.zeros(1, 0, 2),
            obstacle_velocity=torch.zeros(1, 0, 2),
            n_static=0,
            action_table=table,
            dt=0.1,
            collision_distance=0.07,
            agent_collision_distance=0.07,
        )
        assert mask[0, :, 0].tolist() == [False, False]  # driving on is forbidden
        assert mask[0, :, 1:].all()  # turning on the spot keeps 0.11 m

    def test_a_moving_obstacle_is_met_where_it_will_be(self):
        table = torch.tensor([[0.5, 0.0], [0.0, 1.0]])
        common = dict(
            position=torch.zeros(1, 1, 2),
            heading=torch.zeros(1, 1),
            speed=torch.zeros(1, 1),
            parked=torch.zeros(1, 1, dtype=torch.bool),
            n_static=0,
            action_table=table,
            dt=0.1,
            collision_distance=0.07,
            agent_collision_distance=0.07,
        )
        obstacle = torch.tensor([[[0.2, 0.0]]])
        still = safe_action_mask(
            obstacles=obstacle, obstacle_velocity=torch.zeros(1, 1, 2), **common
        )
        coming = safe_action_mask(
            obstacles=obstacle, obstacle_velocity=torch.tensor([[[-1.0, 0.0]]]), **common
        )
        assert still[0, 0].tolist() == [True, True]
        assert coming[0, 0].tolist() == [False, True]  # it will be at 0.1, we at 0.05

    def test_parked_agvs_may_do_anything(self):
        env = AGVEnv(num_envs=4, n_agents=2, seed=0)
        env.reset()
        env._world.reached = torch.ones(4, 2, dtype=torch.bool)
        assert safe_action_mask_of(env).all()


class TestPublishedMask:
    def test_the_mask_spec_passes_check_env_specs(self):
        from torchrl.envs.utils import check_env_specs

        env = AGVEnv(num_envs=8, n_agents=3, seed=0, action_mask=True)
        check_env_specs(env)
        spec = env.observation_spec["agents", "action_mask"]
        assert spec.shape == (8, 3, 10) and spec.dtype == torch.bool
        assert "action_mask" not in AGVEnv(num_envs=2, n_agents=2).observation_spec["agents"]

    def test_torchrl_action_mask_transform_and_masked_random_actions(self):
        from torchrl.envs import ActionMask, TransformedEnv

        env = TransformedEnv(
            AGVEnv(num_envs=8, n_agents=2, seed=1, action_mask=True),
            ActionMask(action_key=("agents", "action"), mask_key=("agents", "action_mask")),
        )
        td = env.reset()
        for _ in range(10):
            td = env.rand_step(td)
            chosen = td["agents", "action"].bool()
            assert not (chosen & ~td["agents", "action_mask"]).any()
            td = td["next"]

    def test_the_package_actor_respects_the_mask_in_training_and_evaluation(
        self, tiny_config, tmp_path
    ):
        from agv_torchrl.training import Trainer

        cfg = tiny_config(env={"action_mask": True}, eval={"final_episodes": 8})
        trainer = Trainer(cfg, tmp_path)
        summary = trainer.train()
        assert summary["updates"] > 0
        rollout = trainer.eval_env.rollout(25, trainer.actor, break_when_any_done=False)
        chosen = rollout["agents", "action"].bool()
        assert not (chosen & ~rollout["agents", "action_mask"]).any()

    def test_continuous_actions_cannot_be_masked(self):
        import pytest

        with pytest.raises(ValueError, match="action_mask=True"):
            AGVEnv(num_envs=1, continuous_actions=True, action_mask=True)

    @settings(max_examples=15, deadline=None)
    @given(seed=st.integers(0, 2**31 - 1), steps=st.integers(0, 6))
    def test_several_distances_at_once_are_the_single_masks(self, seed, steps):
        """One mask per distance, each what safe_action_mask gives for it; on a floor too."""
        env = AGVEnv(
            num_envs=16, n_agents=8, layout="warehouse_small", n_moving_obstacles=0, seed=seed
        )
        env.reset()
        torch.manual_seed(seed)  # rand_action draws from torch's global generator
        for _ in range(steps):
            env.step(env.rand_action())
        w = env._world
        # crowded: every AGV pushed next to its neighbour, so that the masks differ
        # and some AGV needs the fallback
        position = w.pos.clone()
        position[:, 1::2] = position[:, ::2] + 0.1
        kwargs = dict(
            position=position,
            heading=w.heading,
            speed=torch.full_like(w.speed, 0.5),
            parked=w.reached,
            obstacles=w.obstacles,
            obstacle_velocity=w.obstacle_vel,
            n_static=env.n_obstacles,
            action_table=env.action_table,
            dt=env.dt,
            collision_distance=env.collision_distance,
            floor=env.floor,
        )
        distances = (0.07, 0.12, 0.3)
        masks = safe_action_masks(**kwargs, agent_collision_distances=distances)
        assert len(masks) == len(distances)
        for distance, mask in zip(distances, masks, strict=True):
            alone = safe_action_mask(**kwargs, agent_collision_distance=distance)
            assert torch.equal(mask, alone)
        # the distances matter. Two masks may coincide: at 0.3 no action is safe for a
        # pair 0.14 apart, and the fallback (clear of the shelves) can be what 0.07 allows
        # (in 15 of 600 random worlds); all three never did
        assert not (torch.equal(masks[0], masks[1]) and torch.equal(masks[0], masks[2]))
