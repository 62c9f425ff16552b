import pytest
import torch

from agv_torchrl.envs import AGVEnv
from agv_torchrl.modules import make_actor, make_critic
from agv_torchrl.objectives import MADDPGLoss, add_agent_done


def _setup(n_agents=2, centralised=True, actor_update="per_agent", num_envs=8):
    torch.manual_seed(0)
    env = AGVEnv(num_envs=num_envs, n_agents=n_agents, seed=0)
    actor, _ = make_actor(
        env.full_action_spec, n_agents=n_agents, observation_dim=env.obs_dim, continuous=False
    )
    critic = make_critic(
        n_agents=n_agents, observation_dim=env.obs_dim, action_dim=10, centralised=centralised
    )
    loss = MADDPGLoss(
        actor,
        critic,
        n_agents=n_agents,
        gamma=0.95,
        actor_update=actor_update,
        centralised=centralised,
        logit_penalty=1e-3,
    )
    data = add_agent_done(env.rollout(4, actor).reshape(-1))
    return loss, data


class TestMADDPGLoss:
    @pytest.mark.parametrize("n_agents", [1, 2, 3])
    @pytest.mark.parametrize("centralised", [True, False])
    @pytest.mark.parametrize("actor_update", ["joint", "per_agent"])
    def test_losses_are_finite_and_priorities_per_agent(self, n_agents, centralised, actor_update):
        loss, data = _setup(n_agents, centralised, actor_update)
        out = loss(data)
        assert torch.isfinite(out["loss_actor"]) and torch.isfinite(out["loss_value"])
        td_error = data["agents", "td_error"]
        assert td_error.shape == (data.shape[0], n_agents)
        assert (td_error >= 0).all()

    def test_priority_is_absolute_td_error(self):
        loss, data = _setup()
        torch.manual_seed(5)  # the target actor samples its next action
        loss.loss_value(data)
        torch.manual_seed(5)
        with torch.no_grad(), loss.value_network_params.to_module(loss.value_network):
            target = loss.value_estimator.value_estimate(
                data.clone(), target_params=loss._cached_target_params
            ).squeeze(-1)
            pred = loss.value_network(data.clone())["agents", "state_action_value"].squeeze(-1)
        assert torch.allclose(data["agents", "td_error"], (pred - target).abs(), atol=1e-5)

    def test_importance_weights_weight_per_agent_losses(self):
        loss, data = _setup()
        n = data.shape[0]

        def value_loss(td):
            torch.manual_seed(3)  # the target actor samples its next action
            return loss.loss_value(td)[0]

        base = value_loss(data.clone())
        uniform = data.clone()
        uniform["priority_weight"] = torch.full((n,), 3.0)
        assert torch.allclose(value_loss(uniform), base, atol=1e-6)  # normalised weights
        skewed = data.clone()
        w = torch.zeros(n)
        w[0] = 1.0
        skewed["priority_weight"] = w
        written = data.clone()
        value_loss(written)
        per_sample = (written["agents", "td_error"][0] ** 2).mean()  # l2 of the first transition
        assert torch.allclose(value_loss(skewed), per_sample, atol=1e-5)

    @pytest.mark.parametrize("actor_update", ["joint", "per_agent"])
    def test_per_agent_update_takes_other_actions_from_the_buffer(self, actor_update):
        loss, data = _setup(n_agents=2, actor_update=actor_update)
        changed = data.clone()
        changed["agents", "action"][:, 1] = changed["agents", "action"][:, 1].roll(1, dims=-1)
        torch.manual_seed(1)
        original = loss.loss_actor(data.clone())[0]
        torch.manual_seed(1)
        other = loss.loss_actor(changed)[0]
        # per_agent: AGV 0's loss reads AGV 1's buffered action; joint: it never does
        assert (not torch.allclose(original, other)) == (actor_update == "per_agent")

    @pytest.mark.parametrize(
        "kwargs,match",
        [
            ({"actor_update": "both"}, "actor_update"),
            ({"gamma": 1.5}, "gamma"),
            ({"logit_penalty": -1.0}, "logit_penalty"),
        ],
    )
    def test_bad_arguments(self, kwargs, match):
        loss, _ = _setup()
        base = {"n_agents": 2, "gamma": 0.95, **kwargs}
        with pytest.raises(ValueError, match=match):
            MADDPGLoss(loss.actor_network, loss.value_network, **base)


class TestActorGradient:
    @pytest.mark.parametrize("centralised", [True, False])
    def test_actor_loss_differentiates_through_the_critic(self, centralised):
        # LossModule runs losses in DETERMINISTIC mode; a one-hot arg-max would carry no
        # gradient, so the loss must sample the relaxed action instead
        torch.manual_seed(0)
        env = AGVEnv(num_envs=8, n_agents=2, seed=0)
        actor, _ = make_actor(
            env.full_action_spec, n_agents=2, observation_dim=env.obs_dim, continuous=False
        )
        critic = make_critic(
            n_agents=2, observation_dim=env.obs_dim, action_dim=10, centralised=centralised
        )
        loss = MADDPGLoss(
            actor, critic, n_agents=2, gamma=0.95, logit_penalty=0.0, centralised=centralised
        )
        data = add_agent_done(env.rollout(4, actor).reshape(-1))
        value = loss.loss_actor(data)[0]
        assert value.requires_grad
        grads = torch.autograd.grad(value, list(loss.actor_network_params.values(True, True)))
        assert all(g.abs().sum() > 0 for g in grads)


class TestKeys:
    def test_action_and_logits_keys_follow_set_keys(self):
        loss, data = _setup()
        assert loss.tensor_keys.action == ("agents", "action")
        assert loss.tensor_keys.logits == ("agents", "logits")
        # the actor's action moved to another key: the loss reads it only once told
        data = data.rename_key_(("agents", "action"), ("agents", "move"))
        with pytest.raises(KeyError, match="action"):
            loss(data.clone())
        loss.set_keys(action=("agents", "move"))
        assert loss.tensor_keys.action == ("agents", "move")
        assert loss.tensor_keys.logits == ("agents", "logits")

    def test_logit_penalty_reads_the_logits_key(self):
        loss, data = _setup()
        assert "logit_penalty" in loss(data.clone())
        loss.set_keys(logits=("agents", "nowhere"))  # no such output: no penalty
        assert "logit_penalty" not in loss(data.clone())

    def test_unknown_key_names_the_accepted_ones(self):
        loss, _ = _setup()
        with pytest.raises(ValueError, match="logits"):
            loss.set_keys(logit=("agents", "x"))
