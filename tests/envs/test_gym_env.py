"""The single-AGV Gymnasium face."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import agv_torchrl  # noqa: F401  (registers the env)
from agv_torchrl.envs import INFO_KEYS
from agv_torchrl.envs.gym_env import AGVGymEnv


class TestAGVGymEnv:
    @pytest.mark.parametrize(
        "kwargs",
        [{}, {"render_mode": "rgb_array"}, {"kinematics": "bicycle"}, {"n_moving_obstacles": 0}],
        ids=["default", "rgb_array", "bicycle", "static"],
    )
    @pytest.mark.filterwarnings("ignore:.*Box observation space.*")
    def test_gymnasium_check_env(self, kwargs):
        check_env(gym.make("agv_torchrl/AGV-v0", **kwargs).unwrapped)

    def test_spaces_and_first_step(self):
        env = gym.make("agv_torchrl/AGV-v0")
        obs, info = env.reset(seed=0)
        assert env.action_space == gym.spaces.Discrete(10)
        assert obs.shape == env.observation_space.shape == (env.unwrapped.core.obs_dim,)
        assert obs.dtype == np.float32
        assert set(info) == set(INFO_KEYS)
        obs2, reward, terminated, truncated, info = env.step(4)
        assert isinstance(reward, float) and np.isfinite(reward)
        assert not terminated and not truncated
        # the straight row moved the AGV by 0.5 m/s * dt
        assert np.linalg.norm(info["position"] - obs[:2]) == pytest.approx(0.05, abs=1e-6)

    def test_reset_seed_is_reproducible(self):
        env = AGVGymEnv()
        a, _ = env.reset(seed=3)
        b, _ = env.reset(seed=3)
        c, _ = env.reset(seed=4)
        np.testing.assert_array_equal(a, b)
        assert not np.array_equal(a, c)

    def test_truncation_at_max_steps(self):
        env = AGVGymEnv()
        env.reset(seed=0)
        for t in range(1, 26):
            *_, terminated, truncated, info = env.step(9)  # turn on the spot
            assert truncated == (t == 25) and not terminated
        assert info["episode_steps"] == 25

    def test_render(self):
        env = AGVGymEnv(render_mode="rgb_array")
        env.reset(seed=0)
        env.step(4)
        frame = env.render()
        assert frame.shape == (256, 256, 3) and frame.dtype == np.uint8
        assert AGVGymEnv().render() is None

    def test_bad_arguments(self):
        with pytest.raises(ValueError, match="n_agents"):
            AGVGymEnv(n_agents=2)
        with pytest.raises(ValueError, match="render_mode='human'"):
            AGVGymEnv(render_mode="human")
        with pytest.raises(ValueError, match="kinematics='tank'"):
            AGVGymEnv(kinematics="tank")
        env = AGVGymEnv()
        with pytest.raises(RuntimeError, match="before reset"):
            env.step(0)
        env.reset(seed=0)
        for bad in (10, -1, 2.5):
            with pytest.raises(ValueError, match=f"action={bad!r}"):
                env.step(bad)
