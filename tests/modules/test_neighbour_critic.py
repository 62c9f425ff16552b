"""The neighbour critic: equivariance, size independent of the fleet, actions it reads, the loss, resume."""

import pytest
import torch

from agv_torchrl.envs import AGVEnv
from agv_torchrl.modules import make_actor, make_critic
from agv_torchrl.modules.neighbour_critic import NeighbourCritic
from agv_torchrl.objectives import MADDPGLoss
from agv_torchrl.objectives.maddpg import add_agent_done
from agv_torchrl.training import Trainer

SMALL = dict(n_obstacles=0, n_moving_obstacles=0, layout="warehouse_small", tasks="lifelong")


def world(n_agents=8, num_envs=4, seed=0, **kwargs):
    env = AGVEnv(num_envs=num_envs, n_agents=n_agents, seed=seed, **{**SMALL, **kwargs})
    td = env.reset()
    torch.manual_seed(seed)
    td["agents", "action"] = torch.nn.functional.one_hot(
        torch.randint(0, 10, (num_envs, n_agents)), 10
    ).float()
    return env, td


def critic_of(env, centralised=True, seed=0):
    torch.manual_seed(seed)
    return make_critic(
        n_agents=env.n_agents,
        observation_dim=env.obs_dim,
        action_dim=10,
        centralised=centralised,
        critic="neighbours",
        neighbours=env.observation_layout()["neighbours"],
    )


class TestNeighbourCritic:
    def test_permuting_the_agvs_permutes_their_values(self):
        env, td = world(sensor_range=3.0)  # most neighbours in range
        critic = critic_of(env)
        values = critic(td.clone())["agents", "state_action_value"]
        perm = torch.randperm(env.n_agents, generator=torch.Generator().manual_seed(1))
        inverse = torch.empty_like(perm)
        inverse[perm] = torch.arange(env.n_agents)
        permuted = td.clone()
        for key in ("observation", "action", "neighbour_index"):
            permuted["agents", key] = td["agents", key][:, perm]
        # AGV p's neighbours are named by their new positions
        permuted["agents", "neighbour_index"] = inverse[permuted["agents", "neighbour_index"]]
        out = critic(permuted)["agents", "state_action_value"]
        torch.testing.assert_close(out, values[:, perm])
        assert not torch.allclose(values[:, 0], values[:, 1])  # the AGVs differ

    def test_the_same_parameters_serve_8_and_64_agvs(self):
        small, td_small = world(8, layout="warehouse_large")
        large, td_large = world(64, layout="warehouse_large")
        assert small.obs_dim == large.obs_dim
        critic = critic_of(small)
        other = critic_of(large)
        shapes = {k: v.shape for k, v in critic.state_dict().items()}
        assert shapes == {k: v.shape for k, v in other.state_dict().items()}
        assert critic(td_large)["agents", "state_action_value"].shape == (4, 64, 1)
        assert critic(td_small)["agents", "state_action_value"].shape == (4, 8, 1)

    @pytest.mark.parametrize("centralised", [True, False])
    def test_neighbours_actions_count_only_when_centralised(self, centralised):
        env, td = world(sensor_range=3.0)
        critic = critic_of(env, centralised=centralised)
        before = critic(td.clone())["agents", "state_action_value"]
        index = td["agents", "neighbour_index"][0, 0, 0]  # AGV 0's nearest neighbour
        changed = td.clone()
        action = changed["agents", "action"].clone()
        action[0, index] = action[0, index].roll(1, -1)
        changed["agents", "action"] = action
        after = critic(changed)["agents", "state_action_value"]
        assert torch.equal(before[0, 0], after[0, 0]) is not centralised
        assert not torch.equal(before[0, index], after[0, index])  # its own action counts

    def test_no_neighbour_in_range_gives_the_agv_alone(self):
        env, td = world(sensor_range=0.01)  # nobody within a centimetre
        critic = critic_of(env)
        blocks = td["agents", "observation"][..., env.observation_layout()["neighbours"]]
        assert (blocks == 0).all()
        values = critic(td.clone())["agents", "state_action_value"]
        scrambled = td.clone()
        scrambled["agents", "neighbour_index"] = torch.zeros_like(td["agents", "neighbour_index"])
        torch.testing.assert_close(critic(scrambled)["agents", "state_action_value"], values)

    @pytest.mark.parametrize("centralised", [True, False])
    @pytest.mark.parametrize("sensor_range", [0.6, 3.0])  # some neighbours out of range; all in
    def test_the_fast_values_are_the_formulas_term_by_term(self, centralised, sensor_range):
        # values() moves the linear maps off the n k messages; same function, same gradients
        env, td = world(16, num_envs=6, sensor_range=sensor_range, seed=3)
        critic = critic_of(env, centralised=centralised, seed=2)
        obs, action = td["agents", "observation"], td["agents", "action"]
        index = td["agents", "neighbour_index"]
        present = obs[..., env.observation_layout()["neighbours"]].unflatten(-1, (-1, 7))[..., -1]
        assert present.any() and (sensor_range > 1 or not present.all())
        theirs = torch.roll(action, 1, 1)
        # a [2, 3] batch of worlds too: the picked rows must follow every batch dimension
        cases = [(obs, action, index, None), (obs, action, index, theirs)]
        cases.append(tuple(x.unflatten(0, (2, 3)) for x in (obs, action, index)) + (None,))
        for inputs in cases:
            fast, direct = [], []
            for method, out in ((critic.values, fast), (critic.values_direct, direct)):
                critic.zero_grad()
                leaves = [x.clone().requires_grad_(x.is_floating_point()) for x in inputs[:2]]
                value = method(*leaves, *inputs[2:])
                (value * torch.linspace(-1, 1, value.numel()).view_as(value)).sum().backward()
                out += [value.detach(), leaves[0].grad]
                out += [
                    p.grad.clone() for name, p in critic.named_parameters() if name != "key.bias"
                ]
            for a, b in zip(fast, direct, strict=True):
                torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)

    def test_bad_blocks_are_refused(self):
        with pytest.raises(ValueError, match="whole blocks of 7 features"):
            NeighbourCritic(observation_dim=10, action_dim=10, neighbours=slice(0, 5), features=7)
        with pytest.raises(ValueError, match="critic='neighbours' needs"):
            make_critic(n_agents=2, observation_dim=5, action_dim=10, centralised=True,
                        critic="neighbours")  # fmt: skip
        with pytest.raises(ValueError, match="critic='attention': expected one of"):
            make_critic(n_agents=2, observation_dim=5, action_dim=10, centralised=True,
                        critic="attention")  # fmt: skip


class TestLoss:
    def test_the_per_agent_update_is_one_pass_that_trains_every_actor(self, monkeypatch):
        env, _ = world(6, num_envs=8)
        actor, _ = make_actor(
            env.full_action_spec, n_agents=6, observation_dim=env.obs_dim, continuous=False,
            share_params=True,
        )  # fmt: skip
        critic = critic_of(env)
        loss = MADDPGLoss(actor, critic, n_agents=6, gamma=0.95)

        def no_copies(*args):
            raise AssertionError("the neighbour critic needs no copy of the batch per AGV")

        monkeypatch.setattr(loss, "_per_agent_value", no_copies)
        data = add_agent_done(env.rollout(4, actor).reshape(-1))
        out = loss(data)
        assert torch.isfinite(out["loss_actor"]) and torch.isfinite(out["loss_value"])
        assert data["agents", "td_error"].shape == (32, 6)
        # the actor loss reaches every actor parameter (the neighbours' actions come from
        # the buffer, detached)
        out["loss_actor"].backward()
        grads = [p.grad for p in loss.actor_network_params.values(True, True)]
        assert all(g is not None and torch.isfinite(g).all() for g in grads)


class TestTraining:
    def test_resume_is_bit_exact(self, tiny_config, tmp_path):
        sections = dict(
            env={**SMALL, "n_agents": 4, "max_steps": 10},
            algo={"critic": "neighbours", "share_params": True},
        )
        full = Trainer(tiny_config(train={"episodes": 16}, **sections), tmp_path / "full")
        full.train()
        half = Trainer(tiny_config(train={"episodes": 8}, **sections), tmp_path / "half")
        half.train()
        cfg = tiny_config(train={"episodes": 16}, **sections)
        cfg.resume = str(tmp_path / "half" / "checkpoints" / "last.pt")
        resumed = Trainer(cfg, tmp_path / "half")
        resumed.train()
        a = {k: v for k, v in full.loss.state_dict().items()}
        b = {k: v for k, v in resumed.loss.state_dict().items()}
        assert a.keys() == b.keys() and any("phi" in k for k in a)
        for key in a:
            assert torch.equal(a[key], b[key]), key

    def test_neighbours_without_a_layout_name_the_fix(self, tiny_config, tmp_path):
        with pytest.raises(ValueError, match="algo.critic='neighbours'.*env=warehouse_N"):
            Trainer(tiny_config(algo={"critic": "neighbours"}), tmp_path)
