import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from agv_torchrl.envs import AGVEnv
from agv_torchrl.modules import GumbelOneHotCategorical, make_actor, make_critic


class TestGumbelOneHotCategorical:
    @pytest.mark.parametrize("gradient", ["gumbel", "pass_through"])
    def test_rsample_is_hard_one_hot_with_gradient(self, gradient):
        logits = torch.randn(64, 10, requires_grad=True)
        sample = GumbelOneHotCategorical(logits=logits, gradient=gradient).rsample()
        assert ((sample == 0) | (sample == 1)).all()
        assert (sample.sum(-1) == 1).all()
        (sample * torch.arange(10.0)).sum().backward()
        assert logits.grad is not None and logits.grad.abs().sum() > 0

    def test_one_hots_are_torchs(self):
        logits = torch.randn(64, 3, 10, generator=torch.Generator().manual_seed(0))
        logits[0, 0] = 0.0  # ties: the first maximum, as argmax picks it
        want = torch.nn.functional.one_hot(logits.argmax(-1), 10).to(logits.dtype)
        d = GumbelOneHotCategorical(logits=logits)
        assert torch.equal(d.mode, want)
        torch.manual_seed(3)
        sample = d.rsample()
        torch.manual_seed(3)
        gumbel = -torch.empty_like(d.logits).exponential_().log()
        soft = torch.softmax(d.logits + gumbel, dim=-1)
        assert torch.equal(sample, torch.nn.functional.one_hot(soft.argmax(-1), 10).to(soft.dtype))

    def test_sampling_follows_the_softmax(self):
        torch.manual_seed(0)
        logits = torch.tensor([2.0, 0.0, -1.0])
        d = GumbelOneHotCategorical(logits=logits.expand(20000, 3), temperature=0.3)
        freq = d.rsample().mean(0)
        assert torch.allclose(freq, torch.softmax(logits, -1), atol=0.02)

    @pytest.mark.parametrize("kwargs", [{"temperature": 0.0}, {"gradient": "magic"}])
    def test_bad_arguments(self, kwargs):
        with pytest.raises(ValueError, match=next(iter(kwargs))):
            GumbelOneHotCategorical(logits=torch.zeros(3), **kwargs)


class TestActor:
    @pytest.mark.parametrize("n_agents", [1, 2])
    @pytest.mark.parametrize("share_params", [False, True])
    def test_discrete_actor_explores_and_is_deterministic_in_eval(self, n_agents, share_params):
        env = AGVEnv(num_envs=16, n_agents=n_agents, seed=0)
        actor, explore = make_actor(
            env.full_action_spec,
            n_agents=n_agents,
            observation_dim=env.obs_dim,
            continuous=False,
            share_params=share_params,
        )
        td = env.reset()
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            a1 = actor(td.clone())["agents", "action"]
            a2 = actor(td.clone())["agents", "action"]
        assert torch.equal(a1, a2)
        sampled = actor(td.clone())
        # RANDOM mode: a differentiable float one-hot (the actor loss needs its gradient)
        assert sampled["agents", "action"].dtype == torch.float32
        assert sampled["agents", "action"].requires_grad
        logits = sampled["agents", "logits"]
        assert torch.equal(a1.argmax(-1), logits.argmax(-1))
        env.rollout(3, explore)  # the env validates every action it gets

    def test_continuous_actor_respects_bounds(self):
        env = AGVEnv(num_envs=16, n_agents=2, continuous_actions=True, seed=0)
        actor, explore = make_actor(
            env.full_action_spec,
            n_agents=2,
            observation_dim=env.obs_dim,
            continuous=True,
            noise_sigma=0.5,
        )
        td = explore(env.reset())
        spec = env.full_action_spec["agents", "action"]
        assert spec.is_in(td["agents", "action"])
        env.rollout(5, explore)


class TestCritic:
    @pytest.mark.parametrize("centralised", [True, False])
    def test_centralised_critic_reads_other_agents(self, centralised):
        torch.manual_seed(0)
        critic = make_critic(n_agents=2, observation_dim=4, action_dim=3, centralised=centralised)
        obs = torch.randn(5, 2, 4)
        act = torch.zeros(5, 2, 3)
        td = TensorDict({("agents", "observation"): obs, ("agents", "action"): act}, [5])
        q1 = critic(td.clone())["agents", "state_action_value"][:, 0]
        obs2 = obs.clone()
        obs2[:, 1] += 1.0  # change only AGV 1's observation
        td2 = TensorDict({("agents", "observation"): obs2, ("agents", "action"): act}, [5])
        q2 = critic(td2)["agents", "state_action_value"][:, 0]
        # AGV 0's value moves iff its critic is centralised
        assert (not torch.allclose(q1, q2)) == centralised


class TestActionMask:
    def _actor_and_data(self, seed=0):
        torch.manual_seed(seed)
        env = AGVEnv(num_envs=64, n_agents=2, seed=seed)
        actor, explore = make_actor(
            env.full_action_spec,
            n_agents=2,
            observation_dim=env.obs_dim,
            continuous=False,
            mask_key=("agents", "action_mask"),
        )
        td = env.reset()
        mask = torch.rand(64, 2, 10) < 0.3
        mask[..., 7] = True  # at least one allowed action per AGV
        td["agents", "action_mask"] = mask
        return actor, explore, TensorDict(td), mask

    def test_masked_actions_are_never_chosen(self):
        actor, explore, td, mask = self._actor_and_data()
        for mode in (ExplorationType.RANDOM, ExplorationType.DETERMINISTIC):
            with set_exploration_type(mode):
                for _ in range(20):
                    action = explore(td.clone())["agents", "action"]
                    assert action.sum(-1).eq(1).all()
                    assert not (action.bool() & ~mask).any()

    def test_the_relaxed_sample_has_gradients_and_no_nan(self):
        actor, _, td, mask = self._actor_and_data(1)
        action = actor(td.clone())["agents", "action"]
        action.sum().backward()
        grads = [p.grad for p in actor.parameters() if p.grad is not None]
        assert grads and all(torch.isfinite(g).all() for g in grads)

    def test_a_mask_needs_discrete_actions(self):
        env = AGVEnv(num_envs=2, n_agents=2, continuous_actions=True)
        with pytest.raises(ValueError, match="discrete"):
            make_actor(
                env.full_action_spec,
                n_agents=2,
                observation_dim=env.obs_dim,
                continuous=True,
                mask_key=("agents", "action_mask"),
            )
