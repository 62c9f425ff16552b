"""``AGVEnv(collision_response=...)``: what a collision does, as docs/envs/agv.md says."""

import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from agv_torchrl.envs import COLLISION_RESPONSES, AGVEnv
from agv_torchrl.objectives import add_agent_done


def straight_ahead(env: AGVEnv) -> torch.Tensor:
    """The one-hot action of the table's fastest straight row, for every AGV."""
    table = env.action_table
    row = int(torch.where(table[:, 1] == 0, table[:, 0], -math.inf).argmax())
    action = torch.zeros(env.num_envs, env.n_agents, table.shape[0])
    action[..., row] = 1.0
    return action


def scripted(env: AGVEnv, pos, heading, target, obstacles=None) -> None:
    """Puts world 0 in a given state (after a reset)."""
    env.reset()
    w = env._world
    w.pos = torch.tensor([pos], dtype=torch.float32)
    w.heading = torch.tensor([heading], dtype=torch.float32)
    w.target = torch.tensor([target], dtype=torch.float32)
    if obstacles is not None:
        w.obstacles = torch.tensor([obstacles], dtype=torch.float32)
        w.obstacle_vel = torch.zeros_like(w.obstacles)
    w.distance = (w.target - w.pos).norm(dim=-1)


def step(env: AGVEnv, action: torch.Tensor) -> TensorDict:
    """One public ``env.step`` from the env's current state; its ``"next"``."""
    td = TensorDict({("agents", "action"): action}, batch_size=[env.num_envs])
    return env.step(td)["next"].clone()


def drive(env: AGVEnv, steps: int) -> TensorDict:
    """Drives straight ahead for ``steps`` steps; the ``"next"`` entries stacked ``[T, B]``."""
    return torch.stack([step(env, straight_ahead(env)) for _ in range(steps)])


def one_world(response: str, *, n_agents: int, n_obstacles: int, **kwargs) -> AGVEnv:
    """One world with static obstacles only, to be put in a scripted state."""
    return AGVEnv(
        num_envs=1,
        n_agents=n_agents,
        n_obstacles=n_obstacles,
        n_moving_obstacles=0,
        collision_response=response,
        seed=0,
        **kwargs,
    )


def through_an_obstacle(response: str) -> tuple[AGVEnv, TensorDict]:
    """One AGV driving straight through a static obstacle 0.3 m ahead, 12 steps."""
    env = one_world(response, n_agents=1, n_obstacles=1)
    scripted(env, pos=[[-0.5, 0.0]], heading=[0.0], target=[[0.9, 0.9]], obstacles=[[-0.2, 0.0]])
    return env, drive(env, 12)


def collided(out):
    return out["agents", "info", "collided"][:, 0].bool()  # [T, n]


class TestCollisionResponses:
    def test_none_drives_on_through_the_obstacle(self):
        env, out = through_an_obstacle("none")
        hits = collided(out)[:, 0]
        assert int(hits.sum()) >= 2  # several steps inside the 0.07 m disc
        x = out["agents", "info", "position"][:, 0, 0, 0]
        assert x[-1] > 0.0  # it came out on the other side
        assert not out["agents", "info", "stopped"].any()

    def test_stop_halts_for_the_rest_of_the_episode_and_counts_once(self):
        env, out = through_an_obstacle("stop")
        hits = collided(out)[:, 0]
        assert int(hits.sum()) == 1
        first = int(hits.nonzero()[0])
        info = out["agents", "info"]
        pos = info["position"][:, 0, 0]
        assert torch.equal(pos[first:], pos[first].expand_as(pos[first:]))  # halted there
        assert info["stopped"][first:, 0, 0].eq(1).all()
        assert info["stopped"][:first, 0, 0].eq(0).all()
        assert float(info["episode_collisions"][-1, 0, 0]) == 1.0
        reward = out["agents", "reward"][:, 0, 0, 0]
        # the collision penalty once, then the distance penalty goes on
        assert reward[first] < -env.reward_weights.collision_penalty + 1e-6
        assert (reward[first + 1 :] < 0).all()
        assert (reward[first + 1 :] > -env.reward_weights.collision_penalty).all()
        assert not out["done"].any()  # the world's episode goes on
        obs = out["agents", "observation"][:, 0, 0]
        assert obs[first:, env.observation_layout()["stopped"]].eq(1).all()

    def test_terminate_ends_the_agvs_episode(self):
        env, out = through_an_obstacle("terminate")
        hits = collided(out)[:, 0]
        assert int(hits.sum()) == 1
        first = int(hits.nonzero()[0])
        reward = out["agents", "reward"][:, 0, 0, 0]
        assert reward[first] < -env.reward_weights.collision_penalty + 1e-6
        assert (reward[first + 1 :] == 0).all()  # no further reward
        # its only AGV ended: the world terminates at the collision
        assert out["terminated"][:, 0, 0].tolist() == [t >= first for t in range(12)]

    def test_terminate_marks_the_agent_done_for_the_value_target(self):
        env = one_world("terminate", n_agents=2, n_obstacles=1, terminate_on_completion=False)
        # AGV 0 drives into the obstacle; AGV 1 drives away from everything
        scripted(
            env,
            pos=[[-0.5, 0.0], [0.0, -0.6]],
            heading=[0.0, math.pi],
            target=[[0.9, 0.9], [0.9, 0.9]],
            obstacles=[[-0.2, 0.0]],
        )
        data = drive(env, 12)
        td = data.empty()
        td["next"] = data
        td = add_agent_done(td.reshape(-1), agent_ended_key=("agents", "info", "stopped"))
        agent_done = td["next", "agents", "terminated"][:, :, 0]  # [T, n]
        stopped = data["agents", "info", "stopped"][:, 0].bool()
        assert agent_done[:, 0].any() and torch.equal(agent_done, stopped)
        assert not agent_done[:, 1].any()  # the other AGV's episode goes on
        assert not data["terminated"].any()

    @pytest.mark.parametrize("response", ["stop", "terminate"])
    def test_a_head_on_course_between_agvs_stops_both_once(self, response):
        env = one_world(response, n_agents=2, n_obstacles=0, terminate_on_completion=False)
        scripted(
            env,
            pos=[[-0.3, 0.0], [0.3, 0.0]],
            heading=[0.0, math.pi],  # facing each other, closing at 0.1 m per step
            target=[[0.9, 0.9], [-0.9, -0.9]],
        )
        out = drive(env, 10)
        info = out["agents", "info"]
        assert info["episode_collisions"][-1, 0].tolist() == [1.0, 1.0]
        assert info["stopped"][-1, 0].tolist() == [1.0, 1.0]
        gap = (info["position"][:, 0, 0] - info["position"][:, 0, 1]).norm(dim=-1)
        assert gap[-1] <= env.agent_collision_distance  # halted where they met

    def test_the_default_keeps_the_papers_observation(self):
        assert "stopped" not in AGVEnv(n_agents=2).observation_layout()
        assert (
            AGVEnv(n_agents=2, collision_response="stop").obs_dim == AGVEnv(n_agents=2).obs_dim + 1
        )

    @pytest.mark.parametrize("response", COLLISION_RESPONSES)
    def test_specs(self, response):
        env = AGVEnv(num_envs=4, n_agents=2, collision_response=response, seed=0)
        check_env_specs(env)

    def test_an_unknown_response_names_the_allowed_values(self):
        with pytest.raises(
            ValueError, match=r"collision_response='halt'.*'none', 'stop', 'terminate'"
        ):
            AGVEnv(collision_response="halt")
