"""The PettingZoo face: PettingZoo's own API and seed tests, the ground truth in infos."""

from __future__ import annotations

import importlib.util
import re
import sys
import warnings

import numpy as np
import pytest
import torch

from agv_torchrl.envs import INFO_KEYS, AGVEnv, parallel_env
from agv_torchrl.envs import pettingzoo_env as face

pytest.importorskip("pettingzoo")
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test  # noqa: E402

STRAIGHT, SPIN_LEFT = 4, 9  # Table 1 rows: 0.5 m/s ahead; turn on the spot


def place_near_targets(env, parked: list[bool]) -> None:
    """Test-only: AGV ``i`` 0.07 short of its target (heading at it) where ``parked[i]``."""
    w = env.core._world
    n = len(parked)
    lanes = torch.tensor([[0.0, 0.5 * i - 0.5] for i in range(n)])
    w.pos = lanes.unsqueeze(0)
    w.heading = torch.zeros(1, n)
    gap = torch.tensor([[0.12 if p else 0.8, 0.0] for p in parked])
    w.target = (lanes + gap).unsqueeze(0)


class TestPettingZooAPI:
    @pytest.mark.parametrize("n_agents", [1, 2, 3])
    def test_parallel_api_test(self, n_agents):
        env = parallel_env(n_agents=n_agents, seed=0, render_mode="rgb_array")
        with warnings.catch_warnings():
            warnings.simplefilter("error", UserWarning)  # its warnings are failures here
            parallel_api_test(env, num_cycles=60)  # two episodes of at most 25 steps

    def test_parallel_api_test_with_agents_that_end_alone(self):
        env = parallel_env(n_agents=3, seed=0, collision_response="terminate")
        with warnings.catch_warnings():
            warnings.simplefilter("error", UserWarning)
            parallel_api_test(env, num_cycles=60)

    def test_parallel_seed_test(self):
        parallel_seed_test(lambda: parallel_env(n_agents=2), num_cycles=30)

    def test_aec_api_test(self):
        with warnings.catch_warnings():
            warnings.simplefilter("error", UserWarning)
            # the one remark: the observation Box is unbounded, as the Gymnasium face's is
            warnings.filterwarnings("ignore", "Agent's (minimum|maximum) observation space value")
            api_test(face.env(n_agents=2, seed=0), num_cycles=60)
        assert face.raw_env(n_agents=2).possible_agents == ["agv_0", "agv_1"]

    @pytest.mark.filterwarnings("ignore:PettingZoo in TorchRL is tested")
    def test_torchrl_pettingzoo_wrapper(self):
        from torchrl.envs import PettingZooWrapper
        from torchrl.envs.utils import check_env_specs

        env = PettingZooWrapper(parallel_env(n_agents=2, seed=0), use_mask=True)
        check_env_specs(env)
        assert env.rollout(5)["next", "agv", "observation"].shape == (5, 2, 21)


class TestParallelEnv:
    def test_spaces_and_agents(self):
        env = parallel_env(n_agents=3, seed=0, kinematics="bicycle")
        assert env.possible_agents == ["agv_0", "agv_1", "agv_2"] and env.agents == []
        obs, infos = env.reset()
        assert env.agents == env.possible_agents
        for agent in env.agents:
            assert env.action_space(agent).n == 10
            assert env.observation_space(agent).shape == (env.core.obs_dim,) == (25,)
            assert obs[agent] in env.observation_space(agent)
        assert env.state().shape == env.state_space.shape == (75,)
        np.testing.assert_array_equal(env.state(), np.concatenate([obs[a] for a in env.agents]))
        assert env.metadata["name"] == "agv_v0"

    def test_the_same_simulation_as_agvenv(self):
        env = parallel_env(n_agents=2, seed=5)
        core = AGVEnv(num_envs=1, n_agents=2, categorical_actions=True, seed=5)
        obs, _ = env.reset()
        td = core.reset()
        for t in range(5):
            actions = {"agv_0": t % 10, "agv_1": (3 * t) % 10}
            obs, rewards, *_ = env.step(actions)
            td.set(("agents", "action"), torch.tensor([[actions["agv_0"], actions["agv_1"]]]))
            td = core.step(td)["next"]
            for i, agent in enumerate(env.possible_agents):
                np.testing.assert_array_equal(obs[agent], td["agents", "observation"][0, i].numpy())
                assert rewards[agent] == td["agents", "reward"][0, i, 0].item()

    def test_ground_truth_in_infos(self):
        env = parallel_env(n_agents=2, seed=0)
        _, infos = env.reset(seed=1)
        *_, infos = env.step({"agv_0": STRAIGHT, "agv_1": SPIN_LEFT})
        w = env.core._world
        for i, agent in enumerate(env.possible_agents):
            info = infos[agent]
            assert set(info) == set(INFO_KEYS)
            assert info["reached"].dtype == info["collided"].dtype == np.bool_
            assert info["episode_steps"].dtype == info["episode_collisions"].dtype == np.int64
            assert info["episode_steps"] == 1
            np.testing.assert_array_equal(info["position"], w.pos[0, i].numpy())
            np.testing.assert_array_equal(info["target"], w.target[0, i].numpy())
        assert infos["agv_1"]["speed"] == 0.0 and infos["agv_0"]["speed"] == pytest.approx(0.5)

    def test_truncation_removes_every_agent(self):
        env = parallel_env(n_agents=2, seed=0)
        env.reset(seed=0)
        for t in range(1, 26):
            actions = {agent: SPIN_LEFT for agent in env.agents}
            _, rewards, terminations, truncations, _ = env.step(actions)
            assert set(truncations) == {"agv_0", "agv_1"}
            assert all(v == (t == 25) for v in truncations.values())
            assert not any(terminations.values())
        assert env.agents == []
        with pytest.raises(RuntimeError, match="after the episode ended"):
            env.step({})
        env.reset()
        assert env.agents == ["agv_0", "agv_1"]

    def test_termination_when_every_agv_is_parked(self):
        env = parallel_env(n_agents=2, seed=0, n_obstacles=0, n_moving_obstacles=0)
        env.reset(seed=0)
        place_near_targets(env, [True, False])
        _, rewards, terminations, _, infos = env.step({"agv_0": STRAIGHT, "agv_1": SPIN_LEFT})
        assert rewards["agv_0"] > 90 and bool(infos["agv_0"]["reached"])
        assert env.agents == ["agv_0", "agv_1"]  # parked, but still an agent
        assert not any(terminations.values())
        _, rewards, terminations, _, _ = env.step({"agv_0": SPIN_LEFT, "agv_1": SPIN_LEFT})
        assert rewards["agv_0"] == 0.0  # a parked AGV's action is ignored
        env.reset(seed=0)
        place_near_targets(env, [True, True])
        _, _, terminations, truncations, _ = env.step({"agv_0": STRAIGHT, "agv_1": STRAIGHT})
        assert terminations == {"agv_0": True, "agv_1": True}
        assert truncations == {"agv_0": False, "agv_1": False}
        assert env.agents == []

    def test_terminate_ends_one_agents_episode(self):
        env = parallel_env(
            n_agents=2, seed=0, n_obstacles=1, n_moving_obstacles=0, collision_response="terminate"
        )
        env.reset(seed=0)
        place_near_targets(env, [False, False])
        w = env.core._world
        w.obstacles = torch.tensor([[[0.1, -0.5]]])  # on agv_0's lane, 0.1 m ahead
        w.obstacle_vel = torch.zeros(1, 1, 2)
        ended_at = None
        for t in range(6):
            _, _, terminations, _, _ = env.step(dict.fromkeys(env.agents, STRAIGHT))
            if terminations.get("agv_0"):
                ended_at = t
                break
            assert not any(terminations.values())
        assert ended_at is not None and terminations == {"agv_0": True, "agv_1": False}
        assert env.agents == ["agv_1"]  # the other agent goes on alone
        observations, rewards, _, _, _ = env.step({"agv_1": SPIN_LEFT})
        assert set(observations) == set(rewards) == {"agv_1"}
        with pytest.raises(ValueError, match="each live agent"):
            env.step({"agv_0": STRAIGHT, "agv_1": STRAIGHT})

    def test_seeded_resets_are_reproducible(self):
        env = parallel_env(n_agents=2)
        a, _ = env.reset(seed=3)
        b, _ = env.reset(seed=3)
        c, _ = env.reset(seed=4)
        np.testing.assert_array_equal(a["agv_1"], b["agv_1"])
        assert not np.array_equal(a["agv_1"], c["agv_1"])
        first = parallel_env(n_agents=2, seed=7).reset()[0]
        again = parallel_env(n_agents=2, seed=7).reset()[0]
        np.testing.assert_array_equal(first["agv_0"], again["agv_0"])

    def test_render(self):
        env = parallel_env(n_agents=2, seed=0, render_mode="rgb_array")
        assert env.render() is None  # before reset
        env.reset()
        frame = env.render()
        assert frame.shape == (256, 256, 3) and frame.dtype == np.uint8
        env.step({"agv_0": STRAIGHT, "agv_1": STRAIGHT})
        assert not np.array_equal(frame, env.render())
        with pytest.warns(UserWarning, match="without a render mode"):
            assert parallel_env().render() is None

    def test_bad_arguments_and_actions(self):
        with pytest.raises(ValueError, match=r"\['num_envs'\]: fixed"):
            parallel_env(num_envs=4)
        with pytest.raises(ValueError, match="render_mode='human'"):
            parallel_env(render_mode="human")
        env = parallel_env(n_agents=2, seed=0)
        with pytest.raises(RuntimeError, match="before reset"):
            env.step({"agv_0": 0, "agv_1": 0})
        env.reset()
        with pytest.raises(ValueError, match="expected one for each live agent"):
            env.step({"agv_0": 0})
        with pytest.raises(ValueError, match="expected one for each live agent"):
            env.step({"agv_0": 0, "agv_1": 0, "agv_2": 0})
        with pytest.raises(ValueError, match=r"actions\['agv_1'\]=10"):
            env.step({"agv_0": 0, "agv_1": 10})


class TestWithoutPettingZoo:
    def test_module_imports_and_the_call_names_the_extra(self, monkeypatch):
        monkeypatch.setitem(sys.modules, "pettingzoo", None)  # as if not installed
        spec = importlib.util.spec_from_file_location("pz_face_copy", face.__file__)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        for make in (module.parallel_env, module.env, module.raw_env):
            with pytest.raises(ImportError, match=re.escape("pip install -e '.[pettingzoo]'")):
                make(n_agents=2)

    def test_the_envs_entry_point_too(self, monkeypatch):
        monkeypatch.setattr(face, "_PETTINGZOO", False)
        with pytest.raises(ImportError, match=re.escape("pip install -e '.[pettingzoo]'")):
            parallel_env(n_agents=2)
