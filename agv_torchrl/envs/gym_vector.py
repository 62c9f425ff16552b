"""Gymnasium's vector API served by the batched world: ``AGVGymEnv`` times ``num_envs``.

``gymnasium.make_vec("agv_torchrl/AGV-v0", num_envs=N)`` builds an
:class:`AGVVectorEnv` (the registration's ``vector_entry_point``): one
:class:`~agv_torchrl.envs.AGVEnv` with ``N`` worlds of one AGV, stepped as one
batch, instead of ``N`` Python copies of
:class:`~agv_torchrl.envs.gym_env.AGVGymEnv` in a ``SyncVectorEnv``
(``vectorization_mode="sync"`` still gives those).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space
from tensordict import TensorDictBase

from agv_torchrl.envs.agv_env import AGVEnv
from agv_torchrl.envs.info import info_to_numpy

_FIXED = ("n_agents", "continuous_actions", "categorical_actions")


class AGVVectorEnv(gym.vector.VectorEnv):
    """``num_envs`` single-AGV worlds as one Gymnasium ``VectorEnv``, on one batched ``AGVEnv``.

    Each sub-environment is what :class:`~agv_torchrl.envs.gym_env.AGVGymEnv` is:
    ``Discrete(10)`` actions (the rows of Table 1), the ``Box(-inf, inf,
    (obs_dim,), float32)`` observation, the AGV's reward, ``terminated`` once it
    parks on its target, ``truncated`` after ``max_steps``, and the ground truth
    as infos. Batched as Gymnasium batches them: ``action_space`` is
    ``MultiDiscrete([10] * num_envs)``, observations ``[num_envs, obs_dim]``
    float32, rewards float64, terminations and truncations bool, all
    ``[num_envs]``; ``infos[key]`` holds every world's value (``[num_envs, ...]``)
    and ``infos["_" + key]`` is the mask of worlds that have it (all of them).

    **Autoreset** is Gymnasium's default, next-step
    (``metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP``): a world whose
    episode ended at a step is re-drawn at the next ``step`` call, whose action
    for it is ignored; that call returns its first observation and infos, reward
    0, ``terminated`` and ``truncated`` False. ``reset(options={"reset_mask":
    mask})`` re-draws the masked worlds only.

    **Seeding.** The worlds share the env's one generator (they are drawn in one
    batch): ``reset(seed=s)`` makes the run reproducible, but its worlds are not
    those of a ``SyncVectorEnv`` of ``AGVGymEnv`` copies seeded ``s, s + 1, ...``
    (each with its own generator). Given the same states and actions the two
    follow the same trajectories.

    Args:
        num_envs: the number of worlds.
        render_mode: ``None`` or ``"rgb_array"`` (``render()`` returns one frame
            per world).
        **kwargs: :class:`~agv_torchrl.envs.AGVEnv` keyword arguments, except
            ``n_agents``, ``continuous_actions`` and ``categorical_actions``, which
            this face fixes.

    Examples:
        >>> import gymnasium as gym
        >>> import agv_torchrl  # registers the env and its vector entry point
        >>> envs = gym.make_vec("agv_torchrl/AGV-v0", num_envs=16)
        >>> type(envs).__name__, envs.action_space
        ('AGVVectorEnv', MultiDiscrete([10 10 10 10 10 10 10 10 10 10 10 10 10 10 10 10]))
        >>> obs, infos = envs.reset(seed=0)
        >>> obs.shape, infos["position"].shape, infos["_position"].all()
        ((16, 18), (16, 2), np.True_)
        >>> obs, rewards, terminations, truncations, infos = envs.step(envs.action_space.sample())
        >>> rewards.dtype, terminations.shape
        (dtype('float64'), (16,))
    """

    metadata = {
        "render_modes": ["rgb_array"],
        "render_fps": 10,
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }

    def __init__(self, num_envs: int = 1, render_mode: str | None = None, **kwargs: Any) -> None:
        clash = sorted(set(_FIXED) & set(kwargs))
        if clash:
            raise ValueError(
                f"{clash}: fixed by the single-AGV Gymnasium vector face (n_agents=1, "
                "categorical_actions=True, continuous_actions=False); use "
                "agv_torchrl.envs.AGVEnv for other values"
            )
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode={render_mode!r}: expected None or 'rgb_array'")
        self.core = AGVEnv(num_envs=num_envs, n_agents=1, categorical_actions=True, **kwargs)
        self.num_envs = num_envs
        self.render_mode = render_mode
        self.single_action_space = gym.spaces.Discrete(self.core.action_table.shape[0])
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.single_observation_space = gym.spaces.Box(
            -np.inf, np.inf, shape=(self.core.obs_dim,), dtype=np.float32
        )
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self._td: TensorDictBase | None = None
        self._autoreset = np.zeros(num_envs, dtype=np.bool_)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Re-draws every world (or those of ``options["reset_mask"]``); ``seed`` reseeds.

        Returns ``(observations, infos)``: ``[num_envs, obs_dim]`` and the ground
        truth of every world.
        """
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer))):
            raise ValueError(
                f"seed={seed!r}: expected an int or None (the worlds share one generator, "
                "so there is one seed for all of them)"
            )
        super().reset(seed=seed)
        if seed is not None:
            self.core.set_seed(int(seed))
        mask = None if options is None else options.get("reset_mask")
        if mask is None:
            self._td = self.core.reset()
            self._autoreset[:] = False
        else:
            self._check_reset_mask(mask)
            if self._td is None:
                raise RuntimeError("reset(options={'reset_mask': ...}) called before reset()")
            self._td = self._reset_worlds(self._td, mask)
            self._autoreset[mask] = False
        return self._observations(self._td), self._infos(self._td)

    def step(
        self, actions
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Applies row ``actions[i]`` of the action table in world ``i`` for one ``dt``.

        Worlds whose episode ended at the previous call are re-drawn instead
        (next-step autoreset). Returns ``(observations, rewards, terminations,
        truncations, infos)``.
        """
        if self._td is None:
            raise RuntimeError("step() called before reset()")
        actions = self._check_actions(actions)
        self._td.set(("agents", "action"), actions)
        nxt = self.core.step(self._td)["next"]
        rewards = nxt["agents", "reward"][:, 0, 0].cpu().numpy().astype(np.float64)
        terminations = nxt["terminated"][:, 0].cpu().numpy().copy()
        truncations = nxt["truncated"][:, 0].cpu().numpy().copy()
        if self._autoreset.any():
            restart = self._autoreset.copy()
            nxt = self._reset_worlds(nxt, restart)
            rewards[restart] = 0.0
            terminations[restart] = False
            truncations[restart] = False
        self._td = nxt.exclude(("agents", "reward"))
        self._autoreset = terminations | truncations
        return (
            self._observations(nxt),
            rewards,
            terminations,
            truncations,
            self._infos(nxt),
        )

    def render(self) -> tuple[np.ndarray, ...] | None:
        """One RGB frame per world (``render_mode="rgb_array"``), else None with a warning."""
        if self.render_mode is None:
            gym.logger.warn(
                'render() called without a render mode: make the env with render_mode="rgb_array"'
            )
            return None
        if self._td is None:
            return None  # gymnasium's convention when no frame can be drawn
        return tuple(self.core.render(env_index=i) for i in range(self.num_envs))

    # ---------------------------------------------------------------- helpers
    def _reset_worlds(self, td: TensorDictBase, mask: np.ndarray) -> TensorDictBase:
        """Re-draws the worlds of ``mask``; the others keep their state and ``td``'s entries."""
        flags = torch.as_tensor(mask, device=self.core.device).reshape(self.num_envs, 1)
        return self.core.reset(td.clone(recurse=False).set("_reset", flags))

    def _check_actions(self, actions) -> torch.Tensor:
        array = np.asarray(actions)
        n = self.single_action_space.n
        if (
            array.shape != (self.num_envs,)
            or array.dtype.kind not in "iu"
            or (array.size and (array.min() < 0 or array.max() >= n))
        ):
            raise ValueError(
                f"actions of shape {array.shape} and dtype {array.dtype}: expected "
                f"{self.num_envs} integers in [0, {n - 1}] (action_space {self.action_space})"
            )
        return torch.as_tensor(array, dtype=torch.int64, device=self.core.device).reshape(-1, 1)

    def _check_reset_mask(self, mask) -> None:
        if not (
            isinstance(mask, np.ndarray)
            and mask.dtype == np.bool_
            and mask.shape == (self.num_envs,)
            and mask.any()
        ):
            raise ValueError(
                f"options['reset_mask']={mask!r}: expected a bool numpy array of shape "
                f"({self.num_envs},) with at least one True"
            )

    @staticmethod
    def _observations(td: TensorDictBase) -> np.ndarray:
        return td["agents", "observation"][:, 0].cpu().numpy().astype(np.float32)

    def _infos(self, td: TensorDictBase) -> dict[str, np.ndarray]:
        infos: dict[str, np.ndarray] = {}
        for key, value in info_to_numpy(td["agents", "info"][:, 0]).items():
            infos[key] = value
            infos[f"_{key}"] = np.ones(self.num_envs, dtype=np.bool_)
        return infos
