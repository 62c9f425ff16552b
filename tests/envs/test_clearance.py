"""``AGVEnv(clearance_horizon=H)``: the clearance reading of each action row, as the docs say."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from agv_torchrl.envs import AGVEnv


def clearance(env: AGVEnv, td: TensorDict) -> torch.Tensor:
    return td["agents", "observation"][..., env.observation_layout()["clearance"]]


def hold(env: AGVEnv, row: int, steps: int) -> TensorDict:
    """Every AGV holds ``row`` for ``steps`` steps from the current state; ``"next"`` stacked."""
    action = torch.zeros(env.num_envs, env.n_agents, env.action_table.shape[0])
    action[..., row] = 1.0
    out = []
    for _ in range(steps):
        td = env.step(TensorDict({("agents", "action"): action}, batch_size=[env.num_envs]))
        out.append(td["next"].clone())
    return torch.stack(out, 1)


class TestClearance:
    def test_a_scripted_obstacle_ahead(self):
        env = AGVEnv(
            num_envs=1, n_agents=1, n_obstacles=1, n_moving_obstacles=0, seed=0, clearance_horizon=6
        )
        env.reset()
        w = env._world
        w.pos, w.heading = torch.zeros(1, 1, 2), torch.zeros(1, 1)
        w.obstacles, w.obstacle_vel = torch.tensor([[[0.3, 0.0]]]), torch.zeros(1, 1, 2)
        reading = clearance(env, env._observe_now())[0, 0]
        table = env.action_table
        straight = int(((table[:, 0] == 0.5) & (table[:, 1] == 0)).nonzero())
        spin = int(((table[:, 0] == 0) & (table[:, 1] == 1)).nonzero())
        # six steps of 0.05 m reach the obstacle; turning on the spot keeps 0.3 m
        assert reading[straight].item() == pytest.approx(-0.07, abs=1e-5)
        assert reading[spin].item() == pytest.approx(0.3 - 0.07, abs=1e-5)
        w.obstacles = torch.tensor([[[-1.0, -1.0]]])  # behind, beyond the sensor range of every arc
        far = clearance(env, env._observe_now())[0, 0]
        assert torch.equal(far, torch.full_like(far, env.sensor_range))

    @pytest.mark.parametrize("layout", [None, "warehouse_small"])
    def test_a_row_touches_within_the_horizon_exactly_when_its_reading_says_so(self, layout):
        """Property over random worlds: hold each row for H steps; a contact happens iff <= 0."""
        H = 4
        kwargs = dict(n_obstacles=3, n_moving_obstacles=0)
        if layout is not None:
            kwargs = dict(n_obstacles=0, n_moving_obstacles=0, layout=layout)
        env = AGVEnv(
            num_envs=256,
            n_agents=1,
            seed=3,
            clearance_horizon=H,
            terminate_on_completion=False,
            goal_radius=1e-3,
            **kwargs,
        )
        for row in range(env.action_table.shape[0]):
            reading = clearance(env, env.reset())[:, 0, row]  # [B]
            steps = hold(env, row, H)
            info = steps["agents", "info"]
            touched = (info["collided"][:, :, 0] > 0).any(1)
            arrived = (info["reached"][:, :, 0] > 0).any(1)  # a parked AGV stops: not compared
            keep = ~arrived
            assert keep.float().mean() > 0.9
            assert torch.equal(touched[keep], (reading <= 0)[keep]), row

    def test_specs_and_where_it_lies(self):
        env = AGVEnv(num_envs=4, n_agents=3, seed=0, clearance_horizon=5, collision_response="stop")
        check_env_specs(env)
        layout = env.observation_layout()
        assert layout["clearance"].stop - layout["clearance"].start == env.action_table.shape[0]
        assert layout["clearance"].stop == layout["parked"].start  # before the flags
        assert "clearance" not in AGVEnv(num_envs=1).observation_layout()

    @pytest.mark.parametrize("kwargs", [dict(continuous_actions=True), dict(kinematics="bicycle")])
    def test_it_needs_discrete_unicycle_actions(self, kwargs):
        with pytest.raises(ValueError, match="clearance_horizon=3 reads the arcs"):
            AGVEnv(num_envs=1, clearance_horizon=3, **kwargs)

    def test_a_negative_horizon_is_refused(self):
        with pytest.raises(ValueError, match="clearance_horizon=-1"):
            AGVEnv(num_envs=1, clearance_horizon=-1)
