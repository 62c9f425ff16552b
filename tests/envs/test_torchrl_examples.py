"""TorchRL's multi-agent examples run on AGVEnv with only the env constructor changed.

TorchRL's ``sota-implementations/multiagent/maddpg_iddpg.py`` and ``iql.py`` are
written for ``VmasEnv``. This is a toy-sized replay of what they do with the env,
with ``VmasEnv(scenario=..., **scenario_kwargs)`` replaced by ``AGVEnv(...)``: the
env wrapped in ``RewardSum``, their networks and losses, one collector batch and
a few updates, then the calls of their ``utils/logging.py``:

* ``log_training`` takes ``value.mean().item()`` of every entry of
  ``("agents", "info")`` of the batch (so each must be floating point), and the
  min/mean/max of ``("next", "agents", "episode_reward")`` where ``("next",
  "done")``;
* the evaluation rollout calls ``env.render(mode="rgb_array",
  agent_index_focus=None)`` after every step, and ``log_evaluation`` cuts each
  rollout at its first done, stacks the frames into a ``[1, T, 3, H, W]`` uint8
  video (``env.world.dt`` gives its frame rate with W&B) and logs it.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.collectors import Collector
from torchrl.envs import RewardSum, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.modules import (
    AdditiveGaussianModule,
    EGreedyModule,
    ProbabilisticActor,
    QValueModule,
    SafeSequential,
    TanhDelta,
    ValueOperator,
)
from torchrl.modules.models.multiagent import MultiAgentMLP
from torchrl.objectives import DDPGLoss, DQNLoss, SoftUpdate, ValueEstimators
from torchrl.record.loggers import CSVLogger

from agv_torchrl.envs import INFO_KEYS, AGVEnv

MAX_STEPS = 25
FRAMES_PER_BATCH = 8 * MAX_STEPS  # the scripts: num_envs = frames_per_batch // max_steps
N_AGENTS = 3  # the scripts' default scenario kwargs: n_agents=3
EVAL_EPISODES = 2


def make_env(num_envs: int, continuous: bool) -> AGVEnv:
    # the one line the scripts change: VmasEnv(scenario=..., ...) -> AGVEnv(...)
    return AGVEnv(
        num_envs=num_envs,
        continuous_actions=continuous,
        max_steps=MAX_STEPS,
        device="cpu",
        seed=0,
        n_agents=N_AGENTS,
    )


def expand_done(td: TensorDictBase, env) -> TensorDictBase:
    """The scripts' ``DoneTransform``: done flags copied to the agents' reward shape."""
    shape = td.get(("next", env.reward_key)).shape
    for key in env.done_keys:
        td.set(("next", "agents", key), td.get(("next", key)).unsqueeze(-1).expand(shape))
    return td


def ddpg_learner(env):
    obs = env.observation_spec["agents", "observation"].shape[-1]
    act_spec = env.full_action_spec_unbatched
    act = act_spec[env.action_key].shape[-1]
    actor_net = MultiAgentMLP(
        n_agent_inputs=obs,
        n_agent_outputs=act,
        n_agents=env.n_agents,
        centralised=False,
        share_params=False,
        depth=2,
        num_cells=32,
        activation_class=nn.Tanh,
    )
    policy = ProbabilisticActor(
        module=TensorDictModule(
            actor_net, in_keys=[("agents", "observation")], out_keys=[("agents", "param")]
        ),
        spec=act_spec,
        in_keys=[("agents", "param")],
        out_keys=[env.action_key],
        distribution_class=TanhDelta,
        distribution_kwargs={
            "low": act_spec[("agents", "action")].space.low,
            "high": act_spec[("agents", "action")].space.high,
        },
        return_log_prob=False,
    )
    explore = TensorDictSequential(
        policy,
        AdditiveGaussianModule(
            spec=act_spec, annealing_num_steps=FRAMES_PER_BATCH, action_key=env.action_key
        ),
    )
    critic = ValueOperator(
        module=MultiAgentMLP(
            n_agent_inputs=obs + act,
            n_agent_outputs=1,
            n_agents=env.n_agents,
            centralised=True,
            share_params=False,
            depth=2,
            num_cells=32,
            activation_class=nn.Tanh,
        ),
        in_keys=[("agents", "observation"), env.action_key],
        out_keys=[("agents", "state_action_value")],
    )
    loss = DDPGLoss(actor_network=policy, value_network=critic, delay_value=True)
    loss.set_keys(
        state_action_value=("agents", "state_action_value"),
        reward=env.reward_key,
        done=("agents", "done"),
        terminated=("agents", "terminated"),
    )
    return policy, explore, loss, ("loss_actor", "loss_value")


def iql_learner(env):
    net = MultiAgentMLP(
        n_agent_inputs=env.observation_spec["agents", "observation"].shape[-1],
        n_agent_outputs=env.full_action_spec["agents", "action"].space.n,
        n_agents=env.n_agents,
        centralised=False,
        share_params=True,
        depth=2,
        num_cells=32,
        activation_class=nn.Tanh,
    )
    qnet = SafeSequential(
        TensorDictModule(
            net, in_keys=[("agents", "observation")], out_keys=[("agents", "action_value")]
        ),
        QValueModule(
            action_value_key=("agents", "action_value"),
            out_keys=[
                env.action_key,
                ("agents", "action_value"),
                ("agents", "chosen_action_value"),
            ],
            spec=env.full_action_spec_unbatched,
            action_space=None,
        ),
    )
    explore = TensorDictSequential(
        qnet,
        EGreedyModule(
            eps_init=0.3,
            eps_end=0,
            annealing_num_steps=FRAMES_PER_BATCH,
            action_key=env.action_key,
            spec=env.full_action_spec_unbatched,
        ),
    )
    loss = DQNLoss(qnet, delay_value=True)
    loss.set_keys(
        action_value=("agents", "action_value"),
        action=env.action_key,
        value=("agents", "chosen_action_value"),
        reward=env.reward_key,
        done=("agents", "done"),
        terminated=("agents", "terminated"),
    )
    return qnet, explore, loss, ("loss",)


def log_training(logger, training_td, sampling_td, step) -> dict[str, float]:
    """The calls of the scripts' ``log_training`` (non-W&B branch)."""
    metrics = {f"train/learner/{k}": v.mean().item() for k, v in training_td.items()}
    if "info" in sampling_td.get("agents").keys():  # noqa: SIM118 (a TensorDict has no `in`)
        metrics.update(
            {
                f"train/info/{k}": v.mean().item()
                for k, v in sampling_td.get(("agents", "info")).items()
            }
        )
    reward = sampling_td.get(("next", "agents", "reward")).mean(-2)
    done = sampling_td.get(("next", "done"))
    if done.ndim > reward.ndim:
        done = done[..., 0, :]
    episode_reward = sampling_td.get(("next", "agents", "episode_reward")).mean(-2)[done]
    metrics.update(
        {
            "train/reward/reward_mean": reward.mean().item(),
            "train/reward/episode_reward_min": episode_reward.min().item(),
            "train/reward/episode_reward_mean": episode_reward.mean().item(),
            "train/reward/episode_reward_max": episode_reward.max().item(),
        }
    )
    logger.log_metrics({k.replace("/", "_"): v for k, v in metrics.items()}, step=step)
    return metrics


def log_evaluation(logger, rollouts, env_test, step) -> torch.Tensor:
    """The calls of the scripts' ``log_evaluation`` (non-W&B branch); returns the video."""
    rollouts = list(rollouts.unbind(0))
    for k, r in enumerate(rollouts):
        next_done = r.get(("next", "done")).sum(
            tuple(range(r.batch_dims, r.get(("next", "done")).ndim)), dtype=torch.bool
        )
        first_done = next_done.nonzero(as_tuple=True)[0][0]
        rollouts[k] = r[: first_done + 1]
    rewards = [td.get(("next", "agents", "reward")).sum(0).mean() for td in rollouts]
    metrics = {
        "eval/episode_reward_mean": sum(rewards) / len(rollouts),
        "eval/episode_len_mean": sum(td.batch_size[0] for td in rollouts) / len(rollouts),
    }
    video = torch.tensor(
        np.transpose(env_test.frames[: rollouts[0].batch_size[0]], (0, 3, 1, 2)),
        dtype=torch.uint8,
    ).unsqueeze(0)
    logger.log_metrics({k.replace("/", "_"): v for k, v in metrics.items()}, step=step)
    logger.log_video("eval_video", video, step=step)
    return video


def rendering_callback(env, td):
    env.frames.append(env.render(mode="rgb_array", agent_index_focus=None))


@pytest.mark.filterwarnings("ignore:The env passed to Collector is missing transforms")
@pytest.mark.parametrize("script", ["maddpg_iddpg", "iql"])
def test_example_loop_trains_logs_and_renders(script, tmp_path):
    torch.manual_seed(0)
    continuous = script == "maddpg_iddpg"
    base = make_env(FRAMES_PER_BATCH // MAX_STEPS, continuous)
    env = TransformedEnv(
        base, RewardSum(in_keys=[base.reward_key], out_keys=[("agents", "episode_reward")])
    )
    env_test = make_env(EVAL_EPISODES, continuous)
    policy, explore, loss, loss_keys = (ddpg_learner if continuous else iql_learner)(env)
    loss.make_value_estimator(ValueEstimators.TD0, gamma=0.9)
    target_updater = SoftUpdate(loss, eps=0.995)
    optim = torch.optim.Adam(loss.parameters(), 5e-5)
    collector = Collector(
        env,
        explore,
        frames_per_batch=FRAMES_PER_BATCH,
        total_frames=FRAMES_PER_BATCH,
        postproc=lambda td: expand_done(td, env),
    )
    # the scripts' get_logger("csv") writes mp4 (torchcodec); the calls are the same in .pt
    logger = CSVLogger(exp_name=script, log_dir=str(tmp_path), video_format="pt")

    for i, batch in enumerate(collector):
        training_tds = []
        for _ in range(2):
            sub = batch.reshape(-1)[torch.randperm(FRAMES_PER_BATCH)[:64]]
            loss_vals = loss(sub)
            sum(loss_vals[k] for k in loss_keys).backward()
            optim.step()
            optim.zero_grad()
            target_updater.step()
            training_tds.append(loss_vals.detach())
        metrics = log_training(logger, torch.stack(training_tds), batch, step=i)

        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            env_test.frames = []
            rollouts = env_test.rollout(
                max_steps=MAX_STEPS,
                policy=policy,
                callback=rendering_callback,
                auto_cast_to_device=True,
                break_when_any_done=False,
            )
        video = log_evaluation(logger, rollouts, env_test, step=i)
    collector.shutdown()

    assert {f"train/info/{k}" for k in INFO_KEYS} <= set(metrics)
    assert all(np.isfinite(v) for v in metrics.values())
    assert 0.0 <= metrics["train/info/reached"] <= 1.0
    assert len(env_test.frames) >= MAX_STEPS - 1  # TorchRL calls back after each step but the last
    assert all(f.shape == (256, 256, 3) and f.dtype == np.uint8 for f in env_test.frames)
    assert video.shape[0] == 1 and video.shape[2:] == (3, 256, 256) and video.dtype == torch.uint8
    assert not all(np.array_equal(env_test.frames[0], f) for f in env_test.frames[1:])
    assert 1 / env_test.world.dt == pytest.approx(10.0)  # the W&B branch's frame rate
