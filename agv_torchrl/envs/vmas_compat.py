"""What TorchRL's multi-agent examples expect of an env beyond ``EnvBase``.

TorchRL's ``sota-implementations/multiagent`` scripts are written for
``VmasEnv``. Besides the keys and specs (``("agents", ...)``, ``env.n_agents``,
``env.reward_key``), which :class:`~agv_torchrl.envs.AGVEnv` shares, they call

* ``env.render(mode="rgb_array", agent_index_focus=None)`` in their evaluation
  rollouts, a frame of one world (VMAS's ``Environment.render``);
* ``env.world.dt`` for the frame rate of the evaluation video;
* ``value.mean()`` on every entry of ``("agents", "info")``, which holds because
  the env's infos are floating point (:mod:`agv_torchrl.envs.info`).

:class:`VmasCompatMixin` gives :class:`~agv_torchrl.envs.AGVEnv` the first two,
with VMAS's names and argument order.
"""

from __future__ import annotations

import numpy as np
from tensordict import TensorDict

from agv_torchrl.envs.rendering import render_state
from agv_torchrl.envs.world import World

RENDER_MODES = ("rgb_array",)


class VmasCompatMixin:
    """``render`` and ``world`` with VMAS's names and signatures (mixed into ``AGVEnv``)."""

    _world: World
    num_envs: int
    n_agents: int
    render_options: dict

    @property
    def world(self) -> World:
        """The simulation state of every world (read it, do not write it).

        VMAS's name: TorchRL's examples read ``env.world.dt``, the integration
        step in seconds. Its tensors are batch-first, ``[num_envs, n_agents, ...]``.

        Examples:
            >>> from agv_torchrl.envs import AGVEnv
            >>> AGVEnv(num_envs=2).world.dt
            0.1
        """
        return self._world

    def render(
        self,
        mode: str = "rgb_array",
        env_index: int = 0,
        agent_index_focus: int | None = None,
        *,
        size: int = 256,
    ) -> np.ndarray:
        """An RGB frame of the current state of world ``env_index``, like ``VmasEnv.render``.

        The AGVs (green once parked) with their headings, their targets (circles
        of ``goal_radius``) and the obstacles (moving ones hollow), drawn by
        :func:`~agv_torchrl.envs.rendering.render_state`. Frames are drawn off
        screen only: ``"rgb_array"`` is the one mode.

        Args:
            mode: ``"rgb_array"`` (VMAS's ``"human"`` window is not offered).
            env_index: which world to draw, ``0 <= env_index < num_envs``.
            agent_index_focus: accepted for VMAS's signature and checked
                (``None`` or an AGV index); the view is always the whole arena.
            size: frame width and height in pixels.

        Returns:
            ``uint8 [size, size, 3]``.

        Raises:
            ValueError: an unknown ``mode``, or an index out of range.

        Examples:
            >>> from agv_torchrl.envs import AGVEnv
            >>> env = AGVEnv(num_envs=4, n_agents=2, seed=0)
            >>> _ = env.reset()
            >>> frame = env.render(mode="rgb_array", env_index=3, agent_index_focus=None)
            >>> frame.shape, frame.dtype
            ((256, 256, 3), dtype('uint8'))
        """
        if mode not in RENDER_MODES:
            raise ValueError(
                f"mode={mode!r}: expected 'rgb_array' (AGVEnv draws frames off screen; "
                "it has no 'human' window)"
            )
        if isinstance(env_index, bool) or not isinstance(env_index, (int, np.integer)):
            raise ValueError(f"env_index={env_index!r}: expected an integer")
        if not 0 <= env_index < self.num_envs:
            raise ValueError(f"env_index={env_index!r}: expected 0 <= env_index < {self.num_envs}")
        if agent_index_focus is not None and not 0 <= agent_index_focus < self.n_agents:
            raise ValueError(
                f"agent_index_focus={agent_index_focus!r}: expected None or 0 <= index < "
                f"{self.n_agents}"
            )
        w, i = self._world, int(env_index)
        state = TensorDict(
            {
                "agents": {
                    "info": {
                        "position": w.pos[i],
                        "heading": w.heading[i],
                        "target": w.target[i],
                        "reached": w.reached[i],
                    }
                },
                "obstacles": {"position": w.obstacles[i]},
            }
        )
        return render_state(state, size=size, **self.render_options)
