"""The AGV world: dynamics, scenario sampling, rewards, the TorchRL env and its other faces."""

from typing import Any

from agv_torchrl.envs.agv_env import COLLISION_RESPONSES, INFO_KEYS, AGVEnv
from agv_torchrl.envs.dynamics import PAPER_ACTION_TABLE, paper_action_table
from agv_torchrl.envs.rewards import RewardWeights


def parallel_env(render_mode: str | None = None, **kwargs: Any):
    """The AGV world as a PettingZoo ``ParallelEnv``, one agent per AGV.

    :func:`agv_torchrl.envs.pettingzoo_env.parallel_env`, imported when called
    (PettingZoo is the ``pettingzoo`` extra: without it this raises an
    ``ImportError`` naming ``pip install -e '.[pettingzoo]'`` in the checkout).
    """
    from agv_torchrl.envs import pettingzoo_env

    return pettingzoo_env.parallel_env(render_mode=render_mode, **kwargs)


__all__ = [
    "AGVEnv",
    "COLLISION_RESPONSES",
    "INFO_KEYS",
    "PAPER_ACTION_TABLE",
    "RewardWeights",
    "paper_action_table",
    "parallel_env",
]
