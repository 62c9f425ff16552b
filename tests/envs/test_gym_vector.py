"""The Gymnasium vector face: ``make_vec`` on the batched world, checked as Gymnasium checks its own.

Gymnasium 1.4 ships no checker for vector envs; its own test suite
(``tests/vector``) checks a vector env against ``SyncVectorEnv``: equal spaces,
the batch shapes and dtypes of ``reset`` and ``step``, the infos' ``_key``
masks, next-step autoreset step by step, and seeding. These tests do the same.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import agv_torchrl  # noqa: F401  (registers the env and its vector entry point)
from agv_torchrl.envs import INFO_KEYS
from agv_torchrl.envs.gym_env import AGVGymEnv
from agv_torchrl.envs.gym_vector import AGVVectorEnv
from agv_torchrl.envs.world import World

ID = "agv_torchrl/AGV-v0"
STRAIGHT, SPIN_LEFT = 4, 9  # Table 1 rows: 0.5 m/s ahead; turn on the spot


def copy_worlds(vec: AGVVectorEnv, singles: list[AGVGymEnv]) -> None:
    """Test-only: gives world ``i`` of ``vec`` the state of ``singles[i]`` (new tensors)."""
    w = vec.core._world
    for name in (*World.CLEARED, "pos", "heading", "target", "obstacles", "obstacle_vel"):
        setattr(w, name, torch.cat([getattr(s.core._world, name) for s in singles]))
    # the observations of the copied state: a reset that re-draws no world
    nothing = torch.zeros(vec.num_envs, 1, dtype=torch.bool)
    vec._td = vec.core.reset(vec._td.clone(recurse=False).set("_reset", nothing))


class TestMakeVec:
    def test_vector_entry_point_is_the_default(self):
        for kwargs in ({}, {"vectorization_mode": "vector_entry_point"}):
            envs = gym.make_vec(ID, num_envs=8, **kwargs)
            assert type(envs) is AGVVectorEnv
            assert envs.num_envs == envs.core.num_envs == 8
            assert envs.spec.id == ID
            assert envs.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP

    def test_sync_mode_still_makes_python_copies(self):
        envs = gym.make_vec(ID, num_envs=2, vectorization_mode="sync")
        assert isinstance(envs, SyncVectorEnv)
        assert all(isinstance(e.unwrapped, AGVGymEnv) for e in envs.envs)

    def test_kwargs_reach_the_world(self):
        envs = gym.make_vec(ID, num_envs=3, kinematics="bicycle", max_steps=30)
        assert envs.core.kinematics == "bicycle" and envs.core.max_steps == 30
        assert envs.single_observation_space.shape == (19,)

    def test_spaces_match_sync_vector_env(self):
        native = gym.make_vec(ID, num_envs=5)
        sync = gym.make_vec(ID, num_envs=5, vectorization_mode="sync")
        assert native.single_action_space == sync.single_action_space == gym.spaces.Discrete(10)
        assert native.single_observation_space == sync.single_observation_space
        assert native.action_space == sync.action_space
        assert native.observation_space == sync.observation_space

    def test_bad_arguments(self):
        with pytest.raises(ValueError, match=r"\['n_agents'\]: fixed"):
            AGVVectorEnv(num_envs=2, n_agents=2)
        with pytest.raises(ValueError, match="render_mode='human'"):
            AGVVectorEnv(num_envs=2, render_mode="human")
        with pytest.raises(ValueError, match="num_envs=0"):
            AGVVectorEnv(num_envs=0)


class TestResetAndStep:
    def test_batch_shapes_dtypes_and_infos(self):
        native = AGVVectorEnv(num_envs=4)
        sync = gym.make_vec(ID, num_envs=4, vectorization_mode="sync")
        obs, infos = native.reset(seed=0)
        sync_obs, sync_infos = sync.reset(seed=0)
        assert obs.shape == (4, 18) and obs.dtype == np.float32
        assert obs in native.observation_space
        assert set(infos) == set(sync_infos) == set(INFO_KEYS) | {f"_{k}" for k in INFO_KEYS}
        for key, value in infos.items():
            assert (value.dtype, value.shape) == (sync_infos[key].dtype, sync_infos[key].shape)
        assert all(infos[f"_{k}"].all() for k in INFO_KEYS)
        actions = native.action_space.sample()
        obs, rewards, terminations, truncations, infos = native.step(actions)
        *_, sync_infos = sync.step(actions)
        assert obs.shape == (4, 18) and obs.dtype == np.float32
        assert rewards.shape == (4,) and rewards.dtype == np.float64
        assert terminations.dtype == truncations.dtype == np.bool_
        assert terminations.shape == truncations.shape == (4,)
        assert {k: (v.dtype, v.shape) for k, v in infos.items()} == {
            k: (v.dtype, v.shape) for k, v in sync_infos.items()
        }
        assert infos["episode_steps"].tolist() == [1, 1, 1, 1]

    def test_returned_arrays_are_copies(self):
        envs = AGVVectorEnv(num_envs=2)
        obs, infos = envs.reset(seed=0)
        obs[:] = 7.0
        infos["position"][:] = 7.0
        again, rewards, terminations, *_ = envs.step(np.array([SPIN_LEFT, SPIN_LEFT]))
        assert not (again == 7.0).any()
        assert not (envs.core._world.pos == 7.0).any()
        terminations[:] = True  # the env's own done flags are not these
        assert not envs.step(np.array([SPIN_LEFT, SPIN_LEFT]))[2].any()

    def test_same_trajectories_as_sync_vector_env_from_the_same_states(self):
        singles = [AGVGymEnv() for _ in range(3)]
        for i, s in enumerate(singles):
            s.reset(seed=10 + i)
        vec = AGVVectorEnv(num_envs=3)
        vec.reset(seed=0)
        copy_worlds(vec, singles)
        rng = np.random.default_rng(0)
        for _ in range(10):
            actions = rng.integers(0, 10, size=3)
            obs, rewards, terminations, truncations, infos = vec.step(actions)
            for i, s in enumerate(singles):
                o, r, te, tr, info = s.step(int(actions[i]))
                np.testing.assert_allclose(obs[i], o, rtol=0, atol=1e-6)
                assert rewards[i] == pytest.approx(r, abs=1e-5)
                assert (terminations[i], truncations[i]) == (te, tr)
                for key, value in info.items():
                    np.testing.assert_allclose(infos[key][i], value, rtol=0, atol=1e-6)

    def test_bad_actions(self):
        envs = AGVVectorEnv(num_envs=3)
        with pytest.raises(RuntimeError, match="before reset"):
            envs.step(np.zeros(3, dtype=int))
        envs.reset(seed=0)
        for bad in (np.zeros(2, dtype=int), np.full(3, 10), np.full(3, -1), np.zeros(3)):
            with pytest.raises(ValueError, match="expected 3 integers in \\[0, 9\\]"):
                envs.step(bad)
        envs.step([0, 1, 2])  # any integer sequence of the right length

    def test_render(self):
        envs = AGVVectorEnv(num_envs=3, render_mode="rgb_array")
        assert envs.render() is None  # before reset
        envs.reset(seed=0)
        frames = envs.render()
        assert len(frames) == 3
        assert all(f.shape == (256, 256, 3) and f.dtype == np.uint8 for f in frames)
        with pytest.warns(UserWarning, match="without a render mode"):
            assert AGVVectorEnv(num_envs=1).render() is None


class TestAutoreset:
    def test_next_step_after_truncation(self):
        envs = AGVVectorEnv(num_envs=2)
        first, _ = envs.reset(seed=0)
        for t in range(1, 26):
            obs, rewards, terminations, truncations, infos = envs.step([SPIN_LEFT] * 2)
            assert truncations.tolist() == [t == 25] * 2 and not terminations.any()
            assert infos["episode_steps"].tolist() == [t, t]
        # the next call re-draws both worlds: their first observation, reward 0, not done
        obs, rewards, terminations, truncations, infos = envs.step([SPIN_LEFT] * 2)
        assert rewards.tolist() == [0.0, 0.0]
        assert not terminations.any() and not truncations.any()
        assert infos["episode_steps"].tolist() == [0, 0]
        assert not np.allclose(obs, first)  # new worlds from the generator
        obs, rewards, *_, infos = envs.step([SPIN_LEFT] * 2)
        assert infos["episode_steps"].tolist() == [1, 1] and (rewards != 0).all()

    def test_next_step_after_termination_of_one_world(self):
        envs = AGVVectorEnv(num_envs=2, n_obstacles=0, n_moving_obstacles=0)
        envs.reset(seed=0)
        w = envs.core._world
        # test-only (new tensors): world 0's AGV 0.07 short of its target, straight ahead
        w.pos = torch.tensor([[[0.0, 0.0]], [[0.0, 0.5]]])
        w.heading = torch.zeros(2, 1)
        w.target = torch.tensor([[[0.12, 0.0]], [[0.8, 0.5]]])
        obs, rewards, terminations, truncations, infos = envs.step([STRAIGHT] * 2)
        assert terminations.tolist() == [True, False] and not truncations.any()
        assert rewards[0] > 90 and infos["reached"].tolist() == [True, False]
        obs, rewards, terminations, truncations, infos = envs.step([STRAIGHT] * 2)
        assert rewards[0] == 0.0 and rewards[1] != 0.0
        assert terminations.tolist() == [False, False]
        assert infos["episode_steps"].tolist() == [0, 2]
        assert infos["reached"].tolist() == [False, False]
        np.testing.assert_allclose(infos["position"][1], [0.1, 0.5], atol=1e-6)  # stepped on
        obs, rewards, terminations, truncations, infos = envs.step([STRAIGHT] * 2)
        assert infos["episode_steps"].tolist() == [1, 3]

    def test_reset_mask_redraws_only_the_masked_worlds(self):
        envs = AGVVectorEnv(num_envs=3)
        before, _ = envs.reset(seed=0)
        for _ in range(2):
            envs.step([SPIN_LEFT] * 3)
        stepped = envs.step([SPIN_LEFT] * 3)[0]
        obs, infos = envs.reset(options={"reset_mask": np.array([False, True, False])})
        assert infos["episode_steps"].tolist() == [3, 0, 3]
        np.testing.assert_array_equal(obs[[0, 2]], stepped[[0, 2]])
        assert not np.allclose(obs[1], stepped[1])
        for bad in (np.zeros(3, dtype=bool), np.ones(2, dtype=bool), [True, False, True]):
            with pytest.raises(ValueError, match="reset_mask"):
                envs.reset(options={"reset_mask": bad})

    def test_gymnasium_episode_statistics_wrapper(self):
        envs = gym.wrappers.vector.RecordEpisodeStatistics(AGVVectorEnv(num_envs=4))
        envs.reset(seed=0)
        finished = []
        for _ in range(52):  # two episodes of 25 steps each, and the autoreset steps
            *_, infos = envs.step([SPIN_LEFT] * 4)
            if "episode" in infos:
                finished.extend(infos["episode"]["l"][infos["_episode"]].tolist())
        assert finished == [25] * 8


class TestSeeding:
    def test_reset_seed_is_reproducible(self):
        a, b = AGVVectorEnv(num_envs=4), AGVVectorEnv(num_envs=4)
        oa, _ = a.reset(seed=3)
        ob, _ = b.reset(seed=3)
        np.testing.assert_array_equal(oa, ob)
        actions = np.random.default_rng(0).integers(0, 10, size=(40, 4))
        for act in actions:  # through autoresets: the worlds are re-drawn alike
            ra, rb = a.step(act), b.step(act)
            for x, y in zip(ra[:4], rb[:4], strict=True):
                np.testing.assert_array_equal(x, y)
        oc, _ = a.reset(seed=4)
        assert not np.array_equal(oa, oc)

    def test_one_seed_for_all_worlds(self):
        with pytest.raises(ValueError, match="one seed for all of them"):
            AGVVectorEnv(num_envs=2).reset(seed=[1, 2])
