"""From a :class:`~agv_torchrl.config.Config` to components: the env, the learner, the buffer.

Each builder forwards config values to a component, which checks them itself;
a ``ValueError`` it raises gets the config section as a prefix (``env.``), so
the message names the key a user typed.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from torchrl.data import TensorDictReplayBuffer

from agv_torchrl.baselines import make_teacher
from agv_torchrl.config import Config, in_section
from agv_torchrl.data import make_replay_buffer
from agv_torchrl.envs import AGVEnv
from agv_torchrl.modules import make_actor, make_critic
from agv_torchrl.modules.critics import check_critic_world
from agv_torchrl.objectives import MADDPGLoss


@contextmanager
def config_section(name: str) -> Iterator[None]:
    """Prefixes a component's ``ValueError`` with the config section it was built from.

    Only a message that starts with one of the component's arguments
    (``key=value: ...``) is prefixed; ``device`` and ``seed`` are the config's
    own top-level keys, and any other message is passed on as it is.

    Examples:
        >>> with config_section("env"):
        ...     AGVEnv(n_agents=0)
        Traceback (most recent call last):
        ...
        ValueError: env.n_agents=0: expected an integer >= 1
        >>> with config_section("env"):
        ...     AGVEnv(seed=-1)
        Traceback (most recent call last):
        ...
        ValueError: seed=-1: expected an integer >= 0
    """
    try:
        yield
    except ValueError as err:
        message = in_section(name, str(err))
        if message == str(err):
            raise
        raise ValueError(message) from None


def make_env(cfg: Config, *, num_envs: int, seed: int, **overrides) -> AGVEnv:
    """The :class:`AGVEnv` a config describes (``overrides`` replace ``env.*`` fields).

    Examples:
        >>> env = make_env(Config(), num_envs=3, seed=0, n_obstacles=1)
        >>> env.batch_size, env.n_agents, env.n_obstacles
        (torch.Size([3]), 2, 1)
    """
    kwargs = asdict(cfg.env) | overrides
    with config_section("env"):
        return AGVEnv(num_envs=num_envs, seed=seed, device=cfg.device, **kwargs)


@dataclass
class Learner:
    """The networks and the loss of one algorithm on one env.

    Attributes:
        actor: the policy (writes ``("agents", "action")``; deterministic in
            ``ExplorationType.DETERMINISTIC``).
        explore: the exploration policy the collector runs.
        critic: the Q network(s) (writes ``("agents", "state_action_value")``).
        loss: the :class:`~agv_torchrl.objectives.MADDPGLoss` holding the
            trained parameters and their targets.
        teacher: the scripted controller whose choices the actor imitates
            (``algo.teacher``; see :mod:`agv_torchrl.baselines.teacher`), or ``None``.
    """

    actor: TensorDictModule
    explore: TensorDictModule
    critic: TensorDictModule
    loss: MADDPGLoss
    teacher: TensorDictModuleBase | None = None


def make_learner(cfg: Config, env: AGVEnv) -> Learner:
    """Actor, exploration policy, critic and loss for ``cfg.algo`` on ``env``.

    Examples:
        >>> cfg = Config()
        >>> learner = make_learner(cfg, make_env(cfg, num_envs=2, seed=0))
        >>> type(learner.loss).__name__, learner.loss.actor_update
        ('MADDPGLoss', 'per_agent')
    """
    algo = cfg.algo
    action_dim = env.full_action_spec["agents", "action"].shape[-1]
    with config_section("algo"):
        actor, explore = make_actor(
            env.full_action_spec,
            n_agents=env.n_agents,
            observation_dim=env.obs_dim,
            continuous=env.continuous_actions,
            share_params=algo.share_params,
            num_cells=algo.num_cells,
            depth=algo.depth,
            temperature=algo.temperature,
            gradient=algo.gradient,
            noise_sigma=algo.noise_sigma,
            mask_key=("agents", "action_mask") if env.action_mask else None,
            device=cfg.device,
        )
        check_critic_world(algo.critic, layout=env.floor is not None)
        critic = make_critic(
            n_agents=env.n_agents,
            observation_dim=env.obs_dim,
            action_dim=action_dim,
            centralised=algo.centralised,
            share_params=algo.share_params,
            num_cells=algo.num_cells,
            depth=algo.depth,
            critic=algo.critic,
            neighbours=env.observation_layout().get("neighbours"),
            device=cfg.device,
        )
        loss = MADDPGLoss(
            actor,
            critic,
            n_agents=env.n_agents,
            gamma=algo.gamma,
            actor_update=algo.actor_update,
            centralised=algo.centralised,
            logit_penalty=0.0 if env.continuous_actions else algo.logit_penalty,
            imitation_weight=algo.imitation,
        )
        teacher = make_teacher(algo.teacher, env)
    return Learner(actor=actor, explore=explore, critic=critic, loss=loss, teacher=teacher)


def make_optimizers(cfg: Config, loss: MADDPGLoss) -> tuple[torch.optim.Adam, torch.optim.Adam]:
    """Adam over the actor's and over the critic's parameters (``algo.lr_actor``, ``lr_critic``).

    Examples:
        >>> cfg = Config()
        >>> loss = make_learner(cfg, make_env(cfg, num_envs=1, seed=0)).loss
        >>> [o.param_groups[0]["lr"] for o in make_optimizers(cfg, loss)]
        [0.01, 0.01]
    """
    actor = torch.optim.Adam(
        list(loss.actor_network_params.values(True, True)), lr=cfg.algo.lr_actor
    )
    critic = torch.optim.Adam(
        list(loss.value_network_params.values(True, True)), lr=cfg.algo.lr_critic
    )
    return actor, critic


def compile_loss(loss: MADDPGLoss, mode: str | None = None) -> Callable[..., TensorDictBase]:
    """``loss`` under ``torch.compile`` (inductor), drawing its random numbers as eager does.

    Inductor's own random kernels would draw other numbers than eager's
    (exploration noise, Gumbel samples); with ``fallback_random`` the compiled
    update consumes torch's generators exactly as the eager one does, so a
    compiled run differs from an eager one by float rounding only, and resumes
    exactly. The returned callable shares ``loss``'s modules and parameters:
    state dicts, checkpoints and optimisers stay those of ``loss``. ``mode`` is
    torch.compile's (``train.compile_mode``; ``None``: its default).

    Examples:
        >>> cfg = Config()
        >>> loss = make_learner(cfg, make_env(cfg, num_envs=1, seed=0)).loss
        >>> compiled = compile_loss(loss)  # compiles at its first call
        >>> compiled._orig_mod is loss
        True
    """
    import torch._inductor

    options = {**torch._inductor.list_mode_options(mode or "default"), "fallback_random": True}
    return torch.compile(loss, options=options)


def make_buffer(cfg: Config, generator: torch.Generator | None = None) -> TensorDictReplayBuffer:
    """The replay buffer ``cfg.buffer`` describes, sampling ``train.batch_size`` transitions.

    Examples:
        >>> type(make_buffer(Config()).sampler).__name__
        'RankPrioritizedSampler'
    """
    b = cfg.buffer
    with config_section("buffer"):
        return make_replay_buffer(
            b.sampler,
            capacity=b.capacity,
            batch_size=cfg.train.batch_size,
            alpha=b.alpha,
            beta=b.beta,
            offset=b.offset,
            eps=b.eps,
            reduction=b.reduction,
            device=cfg.device,
            generator=generator,
        )
