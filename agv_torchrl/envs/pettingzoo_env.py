"""A PettingZoo ``ParallelEnv`` face of :class:`~agv_torchrl.envs.AGVEnv`: one AGV per agent.

Made as PettingZoo's own environments are: :func:`parallel_env` builds the
parallel env, :func:`env` its AEC version (``parallel_to_aec`` with PettingZoo's
order-enforcing wrapper), :func:`raw_env` the unwrapped AEC one. It drives one
world of the same simulation code, so there is no second copy of the physics.

This module needs the ``pettingzoo`` extra (``pip install -e '.[pettingzoo]'`` in the checkout);
it imports without it, and building an env then raises an ``ImportError`` that
says so.
"""

from __future__ import annotations

import functools
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDictBase

from agv_torchrl.envs.agv_env import AGVEnv
from agv_torchrl.envs.info import info_to_numpy

try:
    from pettingzoo import ParallelEnv
except ModuleNotFoundError:  # the face needs the extra; the module stays importable
    ParallelEnv = object  # type: ignore[assignment,misc]
    _PETTINGZOO = False
else:
    _PETTINGZOO = True

INSTALL_HINT = "pip install -e '.[pettingzoo]' in the agv_torchrl checkout"
_FIXED = ("num_envs", "continuous_actions", "categorical_actions")


def _require_pettingzoo() -> None:
    if not _PETTINGZOO:
        raise ImportError(f"the PettingZoo face of the AGV world needs PettingZoo: {INSTALL_HINT}")


class AGVParallelEnv(ParallelEnv):  # type: ignore[misc]
    """``n_agents`` AGVs of one world as PettingZoo agents ``"agv_0"``, ``"agv_1"``, ...

    Each agent acts with ``Discrete(10)`` (the rows of Table 1) and observes its
    ``Box(-inf, inf, (obs_dim,), float32)`` observation, laid out as
    ``AGVEnv.observation_layout()`` says. Its reward is its own (Eq. 7-12), its
    info the ground truth of its AGV (:data:`~agv_torchrl.envs.INFO_KEYS`, flags
    as ``bool``, counts as ``int64``). ``state()`` is every agent's observation,
    concatenated in agent order.

    **Episode end** is the world's, as in ``AGVEnv``: every agent is
    ``terminated`` once all AGVs are parked on their targets, every agent
    ``truncated`` after ``max_steps``; then ``agents`` is empty until ``reset``.
    An AGV parked before the others stays among the ``agents``: its actions are
    ignored and its reward is 0. With ``collision_response="terminate"`` an AGV's
    own episode ends at its collision: that agent alone is ``terminated`` and
    leaves ``agents`` (its halted AGV stays in the world).

    Args:
        render_mode: ``None`` or ``"rgb_array"`` (``render()`` returns a frame of
            the world, :meth:`AGVEnv.render <agv_torchrl.envs.vmas_compat.VmasCompatMixin.render>`).
        **kwargs: :class:`~agv_torchrl.envs.AGVEnv` keyword arguments
            (``n_agents``, ``seed``, ...), except ``num_envs``,
            ``continuous_actions`` and ``categorical_actions``, which this face fixes.
    """

    metadata = {
        "name": "agv_v0",
        "render_modes": ["rgb_array"],
        "render_fps": 10,
        "is_parallelizable": True,
    }

    def __init__(self, render_mode: str | None = None, **kwargs: Any) -> None:
        _require_pettingzoo()
        clash = sorted(set(_FIXED) & set(kwargs))
        if clash:
            raise ValueError(
                f"{clash}: fixed by the PettingZoo face (num_envs=1, categorical_actions=True, "
                "continuous_actions=False); use agv_torchrl.envs.AGVEnv for other values"
            )
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode={render_mode!r}: expected None or 'rgb_array'")
        self.render_mode = render_mode
        self.core = AGVEnv(num_envs=1, categorical_actions=True, **kwargs)
        n = self.core.n_agents
        self.possible_agents = [f"agv_{i}" for i in range(n)]
        self.agents: list[str] = []
        box = functools.partial(gym.spaces.Box, -np.inf, np.inf, dtype=np.float32)
        n_actions = self.core.action_table.shape[0]
        self.observation_spaces = {a: box(shape=(self.core.obs_dim,)) for a in self.possible_agents}
        self.action_spaces = {a: gym.spaces.Discrete(n_actions) for a in self.possible_agents}
        self.state_space = box(shape=(n * self.core.obs_dim,))
        self._td: TensorDictBase | None = None

    def observation_space(self, agent: str) -> gym.spaces.Box:
        """The observation space of ``agent`` (the same object at every call)."""
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> gym.spaces.Discrete:
        """The action space of ``agent`` (the same object at every call)."""
        return self.action_spaces[agent]

    def reset(
        self, seed: int | None = None, options: dict | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Starts an episode (new starts, targets and obstacles); ``seed`` reseeds the world.

        Returns ``(observations, infos)``, each keyed by agent.
        """
        if seed is not None:
            self.core.set_seed(seed)
        self._td = self.core.reset()
        self.agents = self.possible_agents[:]
        return self._observations(self._td), self._infos(self._td)

    def step(self, actions: dict[str, int]):
        """Applies row ``actions[agent]`` of the action table to each agent's AGV for one ``dt``.

        Every live agent must have an action. Returns ``(observations, rewards,
        terminations, truncations, infos)``, each keyed by agent.
        """
        if self._td is None:
            raise RuntimeError("step() called before reset()")
        if not self.agents:
            raise RuntimeError("step() called after the episode ended: call reset()")
        if set(actions) != set(self.agents):
            raise ValueError(
                f"actions for {sorted(actions)}: expected one for each live agent "
                f"{sorted(self.agents)}"
            )
        rows = []
        for agent in self.possible_agents:
            if agent not in actions:  # an agent whose episode ended: its AGV is halted
                rows.append(0)
                continue
            action = actions[agent]
            if not self.action_spaces[agent].contains(action):
                raise ValueError(
                    f"actions[{agent!r}]={action!r}: expected an integer in "
                    f"[0, {self.action_spaces[agent].n - 1}]"
                )
            rows.append(int(action))
        self._td.set(("agents", "action"), torch.tensor([rows], device=self.core.device))
        nxt = self.core.step(self._td)["next"]
        self._td = nxt.exclude(("agents", "reward"))
        reward = nxt["agents", "reward"][0, :, 0].tolist()
        terminated, truncated = bool(nxt["terminated"]), bool(nxt["truncated"])
        ended = [False] * len(self.possible_agents)
        if self.core.collision_response == "terminate":
            ended = nxt["agents", "info", "stopped"][0].bool().tolist()
        index = {agent: i for i, agent in enumerate(self.possible_agents)}
        agents = self.agents
        terminations = {a: terminated or ended[index[a]] for a in agents}
        self.agents = [] if terminated or truncated else [a for a in agents if not terminations[a]]
        observations, infos = self._observations(nxt), self._infos(nxt)
        return (
            {a: observations[a] for a in agents},
            {a: reward[index[a]] for a in agents},
            terminations,
            dict.fromkeys(agents, truncated),
            {a: infos[a] for a in agents},
        )

    def render(self) -> np.ndarray | None:
        """An RGB frame of the world (``render_mode="rgb_array"``), else None with a warning."""
        if self.render_mode is None:
            gym.logger.warn(
                'render() called without a render mode: make the env with render_mode="rgb_array"'
            )
            return None
        if self._td is None:
            return None
        return self.core.render(mode="rgb_array")

    def state(self) -> np.ndarray:
        """Every agent's observation, concatenated in agent order, ``[n_agents * obs_dim]``."""
        if self._td is None:
            raise RuntimeError("state() called before reset()")
        return self._td["agents", "observation"][0].reshape(-1).cpu().numpy().astype(np.float32)

    def close(self) -> None:
        """Nothing to release (frames are drawn off screen)."""

    def _observations(self, td: TensorDictBase) -> dict[str, np.ndarray]:
        obs = td["agents", "observation"][0].cpu().numpy().astype(np.float32)
        return {agent: obs[i] for i, agent in enumerate(self.possible_agents)}

    def _infos(self, td: TensorDictBase) -> dict[str, dict[str, Any]]:
        info = info_to_numpy(td["agents", "info"][0])
        return {a: {k: v[i] for k, v in info.items()} for i, a in enumerate(self.possible_agents)}


def parallel_env(render_mode: str | None = None, **kwargs: Any) -> AGVParallelEnv:
    """The AGV world as a PettingZoo ``ParallelEnv`` (:class:`AGVParallelEnv`).

    Examples:
        >>> from agv_torchrl.envs import parallel_env
        >>> env = parallel_env(n_agents=2, seed=0)
        >>> observations, infos = env.reset(seed=0)
        >>> env.agents, env.action_space("agv_0")
        (['agv_0', 'agv_1'], Discrete(10))
        >>> observations["agv_1"].shape, bool(infos["agv_1"]["reached"])
        ((21,), False)
        >>> actions = {agent: 4 for agent in env.agents}  # straight ahead
        >>> observations, rewards, terminations, truncations, infos = env.step(actions)
        >>> sorted(rewards), terminations["agv_0"], int(infos["agv_0"]["episode_steps"])
        (['agv_0', 'agv_1'], False, 1)
    """
    return AGVParallelEnv(render_mode=render_mode, **kwargs)


def raw_env(render_mode: str | None = None, **kwargs: Any):
    """The AEC version of :func:`parallel_env`, unwrapped (PettingZoo's ``raw_env``)."""
    _require_pettingzoo()
    from pettingzoo.utils import parallel_to_aec

    return parallel_to_aec(parallel_env(render_mode=render_mode, **kwargs))


def env(render_mode: str | None = None, **kwargs: Any):
    """The AEC version of :func:`parallel_env`, with PettingZoo's order-enforcing wrapper."""
    _require_pettingzoo()
    from pettingzoo.utils import wrappers

    return wrappers.OrderEnforcingWrapper(raw_env(render_mode=render_mode, **kwargs))
