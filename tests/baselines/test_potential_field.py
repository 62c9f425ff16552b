"""The scripted controller reaches its targets: the scenario is solvable."""

from __future__ import annotations

import math

import pytest
import torch

from agv_torchrl.baselines import PotentialFieldPolicy
from agv_torchrl.envs import AGVEnv
from agv_torchrl.envs.metrics import episode_metrics


def first_episodes(env: AGVEnv, policy) -> dict[str, torch.Tensor]:
    """Metrics of the first episode of every world (one ``max_steps`` rollout)."""
    with torch.no_grad():
        td = env.rollout(env.max_steps, policy, break_when_any_done=False)
    done = td["next", "done"].squeeze(-1)
    td["next", "first_done"] = (done & (done.cumsum(-1) == 1)).unsqueeze(-1)
    metrics = episode_metrics(td, done_key=("next", "first_done"))
    assert metrics["coverage"].numel() == env.num_envs
    return metrics


class TestPotentialFieldPolicy:
    @pytest.mark.parametrize(("n_agents", "num_envs"), [(1, 300), (2, 100), (4, 50)])
    def test_reaches_its_targets(self, n_agents, num_envs):
        env = AGVEnv(num_envs=num_envs, n_agents=n_agents, seed=0)
        metrics = first_episodes(env, PotentialFieldPolicy(env))
        assert metrics["coverage"].mean() >= 0.9
        assert metrics["collision_rate"].mean() <= 0.01

    @pytest.mark.parametrize("variant", [{"categorical_actions": True}, {"kinematics": "bicycle"}])
    def test_other_variants(self, variant):
        env = AGVEnv(num_envs=64, n_agents=1, seed=1, **variant)
        policy = PotentialFieldPolicy(env)
        td = policy(env.reset())
        a = td["agents", "action"]
        if env.categorical_actions:
            assert a.shape == (64, 1) and a.dtype == torch.int64
        else:
            assert a.shape == (64, 1, 10) and bool((a.sum(-1) == 1).all())
        if variant.get("categorical_actions"):  # same physics: the same success
            assert first_episodes(env, policy)["coverage"].mean() >= 0.9

    def test_heads_for_an_unobstructed_target(self):
        env = AGVEnv(num_envs=1, n_agents=1, n_obstacles=0, n_moving_obstacles=0, seed=0)
        policy = PotentialFieldPolicy(env)
        obs = torch.zeros(1, 1, env.obs_dim)
        obs[..., env.observation_layout()["target"]] = torch.tensor([0.6, 0.0, 0.6])
        td = policy(env.reset().set(("agents", "observation"), obs))
        assert td["agents", "action"].argmax(-1).item() == 4  # full speed ahead

    def test_detour_passes_a_blocking_body(self):
        env = AGVEnv(num_envs=1, n_agents=1, seed=0)
        policy = PotentialFieldPolicy(env)
        keep_out = policy.collision_distance + 2 * policy.safety_margin
        target = torch.tensor([[0.6, 0.0]])
        body = torch.tensor([[[0.3, 0.0], [-0.5, 0.5]]])  # one ahead, one behind
        goal = policy._detour(target, body)
        bearing = math.atan2(goal[0, 1], goal[0, 0])
        assert bearing == pytest.approx(math.asin(keep_out / 0.3), abs=1e-5)  # left on a tie
        assert goal.norm().item() == pytest.approx(math.sqrt(0.3**2 - keep_out**2), abs=1e-5)
        # nothing in the way: the target stays
        clear = policy._detour(target, torch.tensor([[[0.3, 0.5]]]))
        torch.testing.assert_close(clear, target)

    def test_detour_passes_a_cluster_as_a_whole(self):
        env = AGVEnv(num_envs=1, n_agents=1, seed=0)
        policy = PotentialFieldPolicy(env)
        keep_out = policy.collision_distance + 2 * policy.safety_margin
        target = torch.tensor([[0.8, 0.0]])
        # two overlapping bodies, the second one to the right: the way round is on the left
        bodies = torch.tensor([[[0.3, 0.02], [0.32, -0.06]]])
        goal = policy._detour(target, bodies)
        bearing = math.atan2(goal[0, 1], goal[0, 0])
        first = math.atan2(0.02, 0.3) + math.asin(keep_out / math.hypot(0.3, 0.02))
        assert bearing == pytest.approx(first, abs=1e-5)
        # that bearing clears both bodies
        direction = torch.tensor([math.cos(bearing), math.sin(bearing)])
        for b in bodies[0]:
            lateral = abs(float(b[0] * direction[1] - b[1] * direction[0]))
            assert lateral >= keep_out - 1e-5

    def test_bad_arguments(self):
        with pytest.raises(ValueError, match="continuous_actions=True"):
            PotentialFieldPolicy(AGVEnv(continuous_actions=True))
        env = AGVEnv()
        with pytest.raises(ValueError, match="influence_radius=0.05"):
            PotentialFieldPolicy(env, influence_radius=0.05)
        with pytest.raises(ValueError, match="horizon=0"):
            PotentialFieldPolicy(env, horizon=0)
