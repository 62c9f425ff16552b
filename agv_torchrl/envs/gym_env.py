"""A single-AGV Gymnasium face of :class:`~agv_torchrl.envs.AGVEnv` (the paper used gym).

It drives the same simulation code (one world, one AGV, integer actions), so
there is no second copy of the physics.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict

from agv_torchrl.envs.agv_env import AGVEnv
from agv_torchrl.envs.info import info_to_numpy
from agv_torchrl.envs.rendering import render_frames

_RENDERED = (
    ("agents", "info"),
    ("obstacles", "position"),
    ("next", "agents", "info"),
    ("next", "obstacles", "position"),
    ("next", "done"),
)


class AGVGymEnv(gym.Env):
    """Single-AGV path planning with ``Discrete(10)`` actions (the paper's Table 1).

    Registered as ``"agv_torchrl/AGV-v0"`` when :mod:`agv_torchrl` is imported.
    Keyword arguments are passed to :class:`~agv_torchrl.envs.AGVEnv` (except
    ``num_envs``, ``n_agents``, ``continuous_actions`` and ``categorical_actions``,
    which this face fixes).

    Examples:
        >>> import gymnasium as gym
        >>> import agv_torchrl  # registers the env
        >>> env = gym.make("agv_torchrl/AGV-v0")
        >>> obs, info = env.reset(seed=0)
        >>> obs.shape == env.observation_space.shape
        True
        >>> obs, reward, terminated, truncated, info = env.step(4)
        >>> sorted(info)[:3]
        ['collided', 'distance_to_target', 'episode_collisions']
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, render_mode: str | None = None, **kwargs: Any) -> None:
        fixed = {"num_envs", "n_agents", "continuous_actions", "categorical_actions"}
        clash = fixed & set(kwargs)
        if clash:
            raise ValueError(
                f"{sorted(clash)}: fixed by the single-AGV Gymnasium face (num_envs=1, "
                "n_agents=1, categorical_actions=True, continuous_actions=False); use "
                "agv_torchrl.envs.AGVEnv for other values"
            )
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode={render_mode!r}: expected None or 'rgb_array'")
        self.render_mode = render_mode
        self.core = AGVEnv(num_envs=1, n_agents=1, categorical_actions=True, **kwargs)
        n_actions = self.core.action_table.shape[0]
        self.action_space = gym.spaces.Discrete(n_actions)
        self.observation_space = gym.spaces.Box(
            -np.inf, np.inf, shape=(self.core.obs_dim,), dtype=np.float32
        )
        self._history: list[TensorDict] = []
        self._td: TensorDict | None = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Starts an episode (new target and obstacles); ``seed`` reseeds the world.

        Returns ``(observation, info)``: the ego-frame observation ``[obs_dim]``
        and the ground truth (distance to target, collisions, ...).
        """
        super().reset(seed=seed)
        if seed is not None:
            self.core.set_seed(seed)
        self._td = self.core.reset()
        first = self._td.clone()
        first.set("next", self._td.clone())
        self._history = [first]
        return self._obs(self._td), self._info(self._td)

    def step(self, action):
        """Applies row ``action`` of the action table for one ``dt``.

        Returns ``(observation, reward, terminated, truncated, info)``: terminated
        when the AGV has parked on its target, truncated after ``max_steps``.
        """
        if self._td is None:
            raise RuntimeError("step() called before reset()")
        if not self.action_space.contains(action):
            raise ValueError(
                f"action={action!r}: expected an integer in [0, {self.action_space.n - 1}]"
            )
        self._td.set(("agents", "action"), torch.tensor([[int(action)]], device=self.core.device))
        stepped = self.core.step(self._td)
        self._history = [*self._history[-self.core.max_steps :], stepped]
        nxt = stepped["next"]
        self._td = nxt.exclude("agents").clone()
        self._td.set("agents", nxt["agents"].exclude("reward"))
        reward = float(nxt["agents", "reward"].sum())
        return (
            self._obs(nxt),
            reward,
            bool(nxt["terminated"].item()),
            bool(nxt["truncated"].item()),
            self._info(nxt),
        )

    def render(self):
        """The latest frame of the episode, an RGB array (``render_mode="rgb_array"``).

        Returns None in any other render mode, as Gymnasium expects.
        """
        if self.render_mode != "rgb_array" or not self._history:
            return None  # gymnasium's convention when no frame can be drawn
        # the reset entry and the steps differ in their other keys: keep what is drawn
        rollout = torch.stack([h.select(*_RENDERED) for h in self._history], dim=0)
        return render_frames(rollout, **self.core.render_options)[-1]

    @staticmethod
    def _obs(td) -> np.ndarray:
        return td["agents", "observation"][0, 0].cpu().numpy().astype(np.float32)

    @staticmethod
    def _info(td) -> dict[str, Any]:
        # copies (the env hands out its state tensors), flags as bool, counts as int64
        return info_to_numpy(td["agents", "info"][0, 0])
