"""Learning with a teacher: the labels, the imitation term of the loss, the config, training."""

import pytest
import torch

from agv_torchrl.baselines import (
    TEACHER_ACTION_KEY,
    PlannerPolicy,
    PotentialFieldPolicy,
    TeacherMix,
    label_teacher_actions,
    make_teacher,
)
from agv_torchrl.config import AlgoConfig
from agv_torchrl.envs import AGVEnv
from agv_torchrl.modules import make_actor, make_critic
from agv_torchrl.objectives import MADDPGLoss, add_agent_done
from agv_torchrl.training import Trainer

WAREHOUSE = dict(n_obstacles=0, n_moving_obstacles=0, layout="warehouse_small", tasks="lifelong")


class TestLabels:
    @pytest.mark.parametrize("categorical", [False, True])
    def test_labels_are_the_potential_fields_choices(self, categorical):
        env = AGVEnv(num_envs=6, n_agents=3, seed=0, categorical_actions=categorical)
        td = env.rollout(5, break_when_any_done=False)  # [6, 5]: labels for any batch shape
        label_teacher_actions(td, make_teacher("potential_field", env))
        label = td[TEACHER_ACTION_KEY]
        assert label.shape == (6, 5, 3) and label.dtype == torch.int64
        action = PotentialFieldPolicy(env)(td.clone())["agents", "action"]
        assert torch.equal(label, action if categorical else action.argmax(-1))

    def test_the_planner_labels_a_warehouse(self):
        env = AGVEnv(num_envs=3, n_agents=8, seed=0, **WAREHOUSE)
        td = env.reset()
        label_teacher_actions(td, make_teacher("planner", env))
        expected = PlannerPolicy(env)(td.clone())["agents", "action"].argmax(-1)
        assert torch.equal(td[TEACHER_ACTION_KEY], expected)

    def test_teachers_the_env_cannot_have_are_refused(self):
        arena = AGVEnv(num_envs=1, seed=0)
        with pytest.raises(ValueError, match="teacher='astar': expected one of"):
            make_teacher("astar", arena)
        with pytest.raises(ValueError, match="teacher='planner' plans on a layout"):
            make_teacher("planner", arena)
        with pytest.raises(ValueError, match="needs discrete actions"):
            make_teacher("potential_field", AGVEnv(num_envs=1, seed=0, continuous_actions=True))
        assert make_teacher("none", arena) is None


class TestTeacherMix:
    def explore_and_teacher(self, num_envs=256):
        env = AGVEnv(num_envs=num_envs, n_agents=2, seed=0)
        torch.manual_seed(0)
        _, explore = make_actor(
            env.full_action_spec, n_agents=2, observation_dim=env.obs_dim, continuous=False
        )
        return env, explore, make_teacher("potential_field", env)

    @pytest.mark.parametrize("share", [0.0, 0.3, 1.0])
    def test_the_teacher_drives_its_share_and_labels_every_step(self, share):
        env, explore, teacher = self.explore_and_teacher()
        td = env.reset()
        torch.manual_seed(1)
        own = explore(td.clone())["agents", "action"].argmax(-1)
        torch.manual_seed(1)  # the same Gumbel draws
        out = TeacherMix(explore, teacher, share=share)(td.clone())
        label = out[TEACHER_ACTION_KEY]
        assert torch.equal(
            label, PotentialFieldPolicy(env)(td.clone())["agents", "action"].argmax(-1)
        )
        chosen = out["agents", "action"].argmax(-1)
        assert ((chosen == own) | (chosen == label)).all()
        differ = own != label  # where the two disagree the choice tells who drove
        driven = (chosen[differ] == label[differ]).float().mean().item()
        assert abs(driven - share) < 0.08

    def test_bad_shares_and_teachers_are_refused(self):
        env, explore, teacher = self.explore_and_teacher(num_envs=1)
        with pytest.raises(ValueError, match="share=1.5: expected a probability"):
            TeacherMix(explore, teacher, share=1.5)
        with pytest.raises(ValueError, match="build it with make_teacher"):
            TeacherMix(explore, PotentialFieldPolicy(env))


def loss_and_batch(imitation_weight, seed=0):
    env = AGVEnv(num_envs=8, n_agents=2, seed=seed)
    torch.manual_seed(seed)
    actor, _ = make_actor(
        env.full_action_spec, n_agents=2, observation_dim=env.obs_dim, continuous=False
    )
    critic = make_critic(n_agents=2, observation_dim=env.obs_dim, action_dim=10, centralised=True)
    loss = MADDPGLoss(actor, critic, n_agents=2, gamma=0.95, imitation_weight=imitation_weight)
    td = add_agent_done(env.rollout(4, actor, break_when_any_done=False).reshape(-1))
    return loss, label_teacher_actions(td, make_teacher("potential_field", env))


class TestImitationTerm:
    def test_the_term_is_the_weighted_cross_entropy_to_the_teacher(self):
        plain, td = loss_and_batch(0.0)
        taught, _ = loss_and_batch(2.5)
        torch.manual_seed(1)
        base = plain(td.clone())
        torch.manual_seed(1)  # the same Gumbel draws
        out = taught(td.clone())
        with plain.actor_network_params.to_module(plain.actor_network):
            logits = plain.actor_network(td.clone())["agents", "logits"]
        ce = torch.nn.functional.cross_entropy(
            logits.flatten(0, 1), td[TEACHER_ACTION_KEY].flatten()
        )
        torch.testing.assert_close(out["imitation"], ce.detach())
        torch.testing.assert_close(out["loss_actor"], base["loss_actor"] + 2.5 * ce)
        agree = (logits.argmax(-1) == td[TEACHER_ACTION_KEY]).float().mean()
        torch.testing.assert_close(out["teacher_agreement"], agree)
        assert "imitation" not in base

    def test_gradient_steps_on_the_term_raise_the_agreement(self):
        loss, td = loss_and_batch(1.0)
        loss.imitation_weight = 1e3  # the imitation term dominates -Q
        params = list(loss.actor_network_params.values(True, True))
        optim = torch.optim.Adam(params, lr=1e-2)
        first = loss(td.clone())["teacher_agreement"]
        for _ in range(60):
            optim.zero_grad()
            loss(td.clone())["loss_actor"].backward()
            optim.step()
        last = loss(td.clone())["teacher_agreement"]
        assert last > max(first, 0.9)

    def test_a_batch_without_labels_is_refused(self):
        loss, td = loss_and_batch(1.0)
        with pytest.raises(KeyError, match="label_teacher_actions"):
            loss(td.exclude(TEACHER_ACTION_KEY))

    def test_a_negative_weight_is_refused(self):
        with pytest.raises(ValueError, match="imitation_weight=-1.0"):
            loss_and_batch(-1.0)


class TestConfig:
    @pytest.mark.parametrize(
        "kwargs, match",
        [
            ({"teacher": "potential_field"}, "needs an imitation weight"),
            ({"imitation": 1.0}, "algo.teacher='none' with algo.imitation=1.0"),
            ({"teacher": "oracle", "imitation": 1.0}, "algo.teacher='oracle': expected one of"),
            ({"teacher": "planner", "imitation": float("nan")}, "algo.imitation=nan"),
            ({"teacher_share": 0.5}, "algo.teacher_share=0.5 with algo.teacher='none'"),
            (
                {"teacher": "planner", "imitation": 1.0, "teacher_share": -0.1},
                "algo.teacher_share=-0.1: expected a probability",
            ),
        ],
    )
    def test_bad_pairs_name_the_keys(self, kwargs, match):
        with pytest.raises(ValueError, match=match):
            AlgoConfig(**kwargs)

    def test_the_planner_on_the_open_arena_names_the_fix(self, tiny_config, tmp_path):
        cfg = tiny_config(algo={"teacher": "planner", "imitation": 1.0})
        with pytest.raises(ValueError, match="algo.teacher='planner' plans on a layout"):
            Trainer(cfg, tmp_path)


class TestTraining:
    def test_collected_steps_are_labelled_and_resume_is_bit_exact(self, tiny_config, tmp_path):
        algo = {"teacher": "potential_field", "imitation": 1.0, "teacher_share": 0.5}
        full = Trainer(tiny_config(train={"episodes": 16}, algo=algo), tmp_path / "full")
        full.train()
        half = Trainer(tiny_config(train={"episodes": 8}, algo=algo), tmp_path / "half")
        half.train()
        stored = half.buffer[:]
        assert stored[TEACHER_ACTION_KEY].shape == (len(stored), 2)
        cfg = tiny_config(train={"episodes": 16}, algo=algo)
        cfg.resume = str(tmp_path / "half" / "checkpoints" / "last.pt")
        resumed = Trainer(cfg, tmp_path / "half")
        resumed.train()
        a, b = full.loss.state_dict(), resumed.loss.state_dict()
        for key in a:
            assert torch.equal(a[key], b[key]), key

    def test_a_warehouse_trains_with_the_planner(self, tiny_config, tmp_path):
        cfg = tiny_config(
            env={**WAREHOUSE, "n_agents": 4, "max_steps": 10},
            algo={"teacher": "planner", "imitation": 1.0, "share_params": True},
        )
        trainer = Trainer(cfg, tmp_path)
        trainer.train()
        assert trainer.counters.updates > 0
        assert (trainer.buffer[:][TEACHER_ACTION_KEY] < 10).all()
