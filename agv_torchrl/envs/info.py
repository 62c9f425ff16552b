"""The ground truth the env writes under ``("agents", "info")``: keys, specs and dtypes.

Every entry is floating point, as VMAS writes its infos (TorchRL's ``VmasEnv``
casts them to ``float32``), so that code written for VMAS, such as the logging of
TorchRL's multi-agent examples (``value.mean()`` over every info entry), runs
unchanged. The flags ``collided``, ``reached`` and ``stopped`` (halted by a
collision: ``AGVEnv(collision_response="stop" | "terminate")``) are ``1.0`` / ``0.0``; the
counters ``episode_collisions`` and ``episode_steps`` are whole numbers, exact in
``float32`` up to ``2**24``. The Gymnasium and PettingZoo faces hand the same
values out as NumPy arrays of their natural dtypes (:func:`info_to_numpy`).
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Composite, Unbounded

INFO_KEYS = (
    "position",
    "heading",
    "speed",
    "target",
    "distance_to_target",
    "collided",
    "reached",
    "stopped",
    "episode_collisions",
    "episode_reward",
    "episode_steps",
)

#: the entries a warehouse world (``AGVEnv(layout=...)``) adds: the tasks completed this
#: episode (a counter), whether the AGV carries a load to its drop station (lifelong
#: tasks: a flag), the index of its target's station (pick stations first), whether the
#: last step's collision was with a shelf, a wall or an obstacle (a flag; ``collided``
#: without it is a contact between AGVs), the episode's such collisions, and its stalls:
#: steps without forward motion while holding a task (counters)
TASK_INFO_KEYS = (
    "tasks_completed",
    "task_stage",
    "station",
    "collided_static",
    "episode_static_collisions",
    "episode_stalls",
)

#: flags: ``1.0`` (true) or ``0.0`` (false) in the env, ``bool`` in the NumPy faces
FLAG_KEYS = ("collided", "reached", "stopped", "task_stage", "collided_static")
#: counters: whole numbers in the env, ``int64`` in the NumPy faces
COUNT_KEYS = (
    "episode_collisions",
    "episode_steps",
    "tasks_completed",
    "station",
    "episode_static_collisions",
    "episode_stalls",
)

_NUMPY_DTYPES = {
    **dict.fromkeys(FLAG_KEYS, np.bool_),
    **dict.fromkeys(COUNT_KEYS, np.int64),
}


def info_spec(
    num_envs: int, n_agents: int, device: torch.device, *, tasks: bool = False
) -> Composite:
    """The spec of ``("agents", "info")``, ``[num_envs, n_agents]``, all ``float32``.

    ``tasks=True`` adds :data:`TASK_INFO_KEYS` (a world with a layout).

    Examples:
        >>> spec = info_spec(4, 2, torch.device("cpu"))
        >>> sorted(spec.keys()) == sorted(INFO_KEYS)
        True
        >>> {spec[key].dtype for key in INFO_KEYS}
        {torch.float32}
    """
    B, n, dev = num_envs, n_agents, device
    flag = Bounded(0.0, 1.0, shape=(B, n), device=dev)
    spec = Composite(
        position=Unbounded((B, n, 2), device=dev),
        heading=Unbounded((B, n), device=dev),
        speed=Unbounded((B, n), device=dev),
        target=Unbounded((B, n, 2), device=dev),
        distance_to_target=Unbounded((B, n), device=dev),
        collided=flag,
        reached=flag.clone(),
        stopped=flag.clone(),
        episode_collisions=Unbounded((B, n), device=dev),
        episode_reward=Unbounded((B, n), device=dev),
        episode_steps=Unbounded((B, n), device=dev),
        shape=(B, n),
    )
    if tasks:
        spec["tasks_completed"] = Unbounded((B, n), device=dev)
        spec["task_stage"] = flag.clone()
        spec["station"] = Unbounded((B, n), device=dev)
        spec["collided_static"] = flag.clone()
        spec["episode_static_collisions"] = Unbounded((B, n), device=dev)
        spec["episode_stalls"] = Unbounded((B, n), device=dev)
    return spec


def info_to_numpy(info: TensorDictBase) -> dict[str, np.ndarray]:
    """The entries of an info tensordict as NumPy arrays of their natural dtypes.

    Flags become ``bool``, counters ``int64``, the rest stays ``float32``. The
    arrays are copies (the env hands out its own state tensors).

    Examples:
        >>> from agv_torchrl.envs import AGVEnv
        >>> info = info_to_numpy(AGVEnv(seed=0).reset()["agents", "info"])
        >>> info["reached"].dtype, info["episode_steps"].dtype, info["position"].shape
        (dtype('bool'), dtype('int64'), (1, 1, 2))
    """
    out = {}
    for key, value in sorted(info.items()):
        array = value.detach().cpu().numpy()
        dtype = _NUMPY_DTYPES.get(key)
        out[key] = array.copy() if dtype is None else array.astype(dtype)
    return out
