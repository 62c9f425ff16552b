"""Episode metrics on hand-built tensordicts with known answers."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from agv_torchrl.envs import AGVEnv
from agv_torchrl.envs.metrics import METRIC_NAMES, episode_metrics, summarize


def rollout(done, reached, collisions, steps, reward) -> TensorDict:
    """A ``[*B, T]`` rollout holding only what the metrics read."""
    done = torch.as_tensor(done, dtype=torch.bool)
    batch = done.shape
    info = TensorDict(
        {
            "reached": torch.as_tensor(reached, dtype=torch.bool),
            "episode_collisions": torch.as_tensor(collisions, dtype=torch.int64),
            "episode_steps": torch.as_tensor(steps, dtype=torch.int64),
            "episode_reward": torch.as_tensor(reward, dtype=torch.float32),
        },
        batch_size=(*batch, torch.as_tensor(reached).shape[-1]),
    )
    return TensorDict(
        {"next": {"done": done.unsqueeze(-1), "agents": {"info": info}}}, batch_size=batch
    )


class TestEpisodeMetrics:
    def test_one_world_two_episodes_one_unfinished(self):
        # T = 5 steps, n = 2 AGVs; episodes end at t = 1 (length 2) and t = 4 (length 3)
        data = rollout(
            done=[0, 1, 0, 0, 1],
            reached=[[0, 0], [1, 1], [0, 0], [1, 0], [1, 0]],
            collisions=[[0, 0], [1, 0], [0, 0], [0, 2], [0, 3]],
            steps=[[1, 1], [2, 2], [1, 1], [2, 2], [3, 3]],
            reward=[[1, 2], [3, 4], [0, 0], [5, -1], [6, -2]],
        )
        m = episode_metrics(data)
        assert set(m) == set(METRIC_NAMES)
        torch.testing.assert_close(m["coverage"], torch.tensor([1.0, 0.5]))
        torch.testing.assert_close(m["collision_rate"], torch.tensor([1 / 4, 3 / 6]))
        torch.testing.assert_close(m["reward"], torch.tensor([7.0, 4.0]))
        torch.testing.assert_close(m["length"], torch.tensor([2.0, 3.0]))

    def test_running_episodes_are_not_counted(self):
        data = rollout(
            done=[0, 0, 0],
            reached=[[1]] * 3,
            collisions=[[0]] * 3,
            steps=[[1], [2], [3]],
            reward=[[1.0]] * 3,
        )
        m = episode_metrics(data)
        assert all(v.numel() == 0 for v in m.values())
        assert summarize(m)["episodes"] == 0
        assert math.isnan(summarize(m)["coverage"])

    @pytest.mark.parametrize("num_worlds", [1, 3])
    def test_leading_batch_dimensions(self, num_worlds):
        # world w: one episode of length 2 ending at t = 1, coverage w / 2 (n = 2)
        done = [[0, 1, 0]] * num_worlds
        reached = [[[0, 0], [w >= 1, w >= 2], [0, 0]] for w in range(num_worlds)]
        zeros = [[[0, 0]] * 3] * num_worlds
        steps = [[[1, 1], [2, 2], [1, 1]]] * num_worlds
        m = episode_metrics(rollout(done, reached, zeros, steps, zeros))
        torch.testing.assert_close(m["coverage"], torch.arange(num_worlds) / 2.0)
        assert m["collision_rate"].eq(0).all()

    def test_custom_keys(self):
        data = rollout(done=[1], reached=[[1]], collisions=[[0]], steps=[[1]], reward=[[2.0]])
        data.rename_key_(("next", "done"), ("next", "first_done"))
        m = episode_metrics(data, done_key=("next", "first_done"))
        assert m["reward"].tolist() == [2.0]

    @pytest.mark.parametrize("n_agents", [1, 2])
    def test_on_an_env_rollout(self, n_agents):
        env = AGVEnv(num_envs=8, n_agents=n_agents, seed=0)
        td = env.rollout(25, break_when_any_done=False)
        m = episode_metrics(td)
        assert m["coverage"].numel() >= 8  # every world ends its first episode by step 25
        for name in ("coverage", "collision_rate"):
            assert bool(((m[name] >= 0) & (m[name] <= 1)).all())
        assert bool(((m["length"] >= 1) & (m["length"] <= 25)).all())


class TestSummarize:
    def test_known_mean_and_interval(self):
        s = summarize({"coverage": torch.tensor([1.0, 0.0, 1.0, 1.0])})
        assert s["coverage"] == 0.75 and s["episodes"] == 4
        # sample std of (1, 0, 1, 1) is 0.5: 1.96 * 0.5 / sqrt(4)
        assert s["coverage_ci95"] == pytest.approx(0.49)

    def test_single_episode_has_no_interval(self):
        s = summarize({"reward": torch.tensor([3.0])})
        assert s["reward"] == 3.0 and math.isnan(s["reward_ci95"])
