"""Input checks of the AGV world: constructor arguments and actions.

Each raises a ``ValueError`` that names the value and what is allowed.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence

import numpy as np
import torch

from agv_torchrl.envs.dynamics import paper_action_table


def check_int(name: str, value, minimum: int) -> None:
    """``value`` must be an integer (Python's or numpy's, not a ``bool``) of at least ``minimum``.

    Examples:
        >>> check_int("n_agents", 0, 1)
        Traceback (most recent call last):
        ...
        ValueError: n_agents=0: expected an integer >= 1
    """
    if _is_bool(value) or not isinstance(value, numbers.Integral) or value < minimum:
        raise ValueError(f"{name}={value!r}: expected an integer >= {minimum}")


def check_bool(name: str, value) -> None:
    """``value`` must be a ``bool`` (a string such as ``"no"`` would count as true).

    Examples:
        >>> check_bool("path_hint", "no")
        Traceback (most recent call last):
        ...
        ValueError: path_hint='no': expected True or False
    """
    if not _is_bool(value):
        raise ValueError(f"{name}={value!r}: expected True or False")


def _is_bool(value) -> bool:
    """Python's and numpy's booleans (``np.True_`` is not a ``bool``).

    Examples:
        >>> import numpy as np
        >>> _is_bool(True), _is_bool(np.False_), _is_bool(1), _is_bool(np.int64(1))
        (True, True, False, False)
    """
    return isinstance(value, (bool, np.bool_))


def checked_device(device) -> torch.device:
    """``device`` as a ``torch.device`` (``None``: the CPU), refused if torch cannot use it.

    A string torch does not parse, and a CUDA device where torch sees none (or
    fewer than its index asks for), are refused here rather than at the first
    tensor.

    Examples:
        >>> checked_device(None), checked_device("cpu")
        (device(type='cpu'), device(type='cpu'))
        >>> checked_device("cudaa")
        Traceback (most recent call last):
        ...
        ValueError: device='cudaa': not a device torch knows; expected e.g. 'cpu', 'cuda' or 'cuda:0'
    """
    if device is None:
        return torch.device("cpu")
    try:
        parsed = torch.device(device)
    except (RuntimeError, TypeError):
        raise ValueError(
            f"device={device!r}: not a device torch knows; expected e.g. 'cpu', 'cuda' or 'cuda:0'"
        ) from None
    if parsed.type == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0:
            raise ValueError(
                f"device={device!r}: torch sees no CUDA device here "
                "(torch.cuda.is_available() is False); use device='cpu'"
            )
        if parsed.index is not None and parsed.index >= count:
            raise ValueError(
                f"device={device!r}: torch sees {count} CUDA device(s): expected an index "
                f"0..{count - 1}"
            )
    return parsed


def check_positive(name: str, value) -> None:
    """``value`` must be a finite number above 0.

    Examples:
        >>> check_positive("dt", float("nan"))
        Traceback (most recent call last):
        ...
        ValueError: dt=nan: expected a finite number > 0
    """
    if not (isinstance(value, (int, float)) and 0.0 < value < math.inf):
        raise ValueError(f"{name}={value!r}: expected a finite number > 0")


def check_spawn_room(arena_size: float, min_separation: float, min_target_distance: float) -> None:
    """The arena must hold a target at ``min_target_distance`` from a start.

    Starts and targets are drawn in ``[-h, h]^2`` with ``h = arena_size -
    min_separation / 2`` (:mod:`~agv_torchrl.envs.scenario`); a target at the
    least distance must fit in every direction from the centre of that square,
    ``h >= min_target_distance``. A smaller arena was accepted before, with every
    start on one point and the targets outside the arena.

    Examples:
        >>> check_spawn_room(1.0, 0.2, 0.3)
        >>> check_spawn_room(0.1, 0.2, 0.3)
        Traceback (most recent call last):
        ...
        ValueError: arena_size=0.1: expected arena_size - min_separation / 2 >= min_target_distance (starts and targets are drawn in the spawn square [-h, h]^2, h = arena_size - min_separation / 2), got h = 0 with min_separation=0.2 and min_target_distance=0.3: enlarge arena_size or lower min_separation or min_target_distance
    """
    half = arena_size - min_separation / 2
    if half >= min_target_distance:
        return
    raise ValueError(
        f"arena_size={arena_size!r}: expected arena_size - min_separation / 2 >= "
        "min_target_distance (starts and targets are drawn in the spawn square [-h, h]^2, "
        f"h = arena_size - min_separation / 2), got h = {half:.3g} with min_separation="
        f"{min_separation!r} and min_target_distance={min_target_distance!r}: enlarge "
        "arena_size or lower min_separation or min_target_distance"
    )


def available_memory(device: torch.device | str) -> int | None:
    """Bytes free for new tensors on ``device`` (``None`` where the system does not say).

    Examples:
        >>> free = available_memory("cpu")
        >>> free is None or free > 0
        True
    """
    device = torch.device(device)
    if device.type == "cuda":
        return int(torch.cuda.mem_get_info(device)[0])
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


def check_world_memory(
    num_envs: int, n_agents: int, obs_dim: int, n_bodies: int, device: torch.device | str
) -> None:
    """Refuses a batch of worlds whose tensors would not fit in memory, before allocating them.

    Per world, a step holds the observations ``[n_agents, obs_dim]`` a few times
    over (the state, the specs, the step's output and its ``"next"``), the
    pairwise AGV offsets ``[n_agents, n_agents]`` and the AGV-obstacle offsets;
    the estimate counts 4 bytes a value, 4 copies.

    Examples:
        >>> check_world_memory(1024, 2, 21, 3, "cpu")
        >>> check_world_memory(1, 1_000_000, 3_000_009, 3, "cpu")
        Traceback (most recent call last):
        ...
        ValueError: n_agents=1000000 AGVs in each of num_envs=1 worlds need about 80000 GB ...
    """
    values = num_envs * n_agents * (obs_dim + 2 * n_agents + 2 * n_bodies)
    need = 4 * 4 * values
    free = available_memory(device)
    if free is not None and need > free:
        raise ValueError(
            f"n_agents={n_agents} AGVs in each of num_envs={num_envs} worlds need about "
            f"{need / 1e9:.0f} GB on {device} ({obs_dim} observation values per AGV, "
            f"{n_agents} x {n_agents} AGV pairs per world), more than the "
            f"{free / 1e9:.1f} GB available: lower n_agents or num_envs"
        )


def checked_action_table(
    action_table: torch.Tensor | Sequence[Sequence[float]] | None,
) -> tuple[torch.Tensor, float, float]:
    """The ``[A, 2]`` float32 table (``None``: the paper's Table 1), its top speed and top
    absolute angular velocity; a malformed table names the problem.

    Examples:
        >>> table, v, w = checked_action_table([[0.5, 0.0], [0.0, 1.0]])
        >>> tuple(table.shape), v, w
        ((2, 2), 0.5, 1.0)
        >>> checked_action_table([[0.5, float("nan")]])
        Traceback (most recent call last):
        ...
        ValueError: action_table row 0 = [0.5, nan]: expected finite (speed >= 0, angular velocity) values
    """
    # checked on the host; the env moves the table to its device
    table = (
        paper_action_table(device="cpu")
        if action_table is None
        else torch.as_tensor(action_table, dtype=torch.float32, device="cpu")
    )
    if table.ndim != 2 or table.shape[-1] != 2 or table.shape[0] < 1:
        raise ValueError(
            f"action_table of shape {tuple(table.shape)}: expected [A, 2] rows of "
            "(speed, angular velocity)"
        )
    bad = ~torch.isfinite(table).all(-1) | (table[:, 0] < 0)
    if bad.any():
        row = int(bad.nonzero()[0])
        raise ValueError(
            f"action_table row {row} = {table[row].tolist()}: expected finite "
            "(speed >= 0, angular velocity) values"
        )
    max_speed = float(table[:, 0].max())
    max_angular_speed = float(table[:, 1].abs().max())
    if max_speed <= 0 or max_angular_speed <= 0:
        raise ValueError(
            f"action_table with top speed {max_speed!r} and top angular velocity "
            f"{max_angular_speed!r}: expected at least one row with speed > 0 and "
            "one with angular velocity != 0"
        )
    return table, max_speed, max_angular_speed


def check_continuous_action(
    action: torch.Tensor, shape: tuple[int, int], *, low: torch.Tensor, high: torch.Tensor
) -> None:
    """A ``[*shape, 2]`` float (speed, angular velocity) action within ``[low, high]``.

    Examples:
        >>> low, high = torch.tensor([0.0, -1.0]), torch.tensor([0.5, 1.0])
        >>> check_continuous_action(torch.zeros(3, 2, 2), (3, 2), low=low, high=high)
        >>> check_continuous_action(torch.ones(3, 2, 2), (3, 2), low=low, high=high)
        Traceback (most recent call last):
        ...
        ValueError: action out of range: expected speed in [0, 0.5] and angular velocity in [-1.0, 1.0], got speed in [1, 1] and angular velocity in [1, 1]
    """
    expected = (*shape, 2)
    if tuple(action.shape) != expected or not action.is_floating_point():
        raise ValueError(
            f"action of shape {tuple(action.shape)} and dtype {action.dtype}: expected "
            f"a float tensor of shape {expected} (speed, angular velocity)"
        )
    # one fused test; NaN fails every comparison
    if bool(((action >= low) & (action <= high)).all()):
        return
    finite = torch.isfinite(action)
    if not bool(finite.all()):
        raise ValueError(
            f"action contains NaN or infinite values ({action[~finite][:4].tolist()}): "
            "expected finite floats"
        )
    max_speed, max_angular = float(high[0]), float(high[1])
    raise ValueError(
        f"action out of range: expected speed in [0, {max_speed}] and angular "
        f"velocity in [-{max_angular}, {max_angular}], got "
        f"speed in [{action[..., 0].min():.3g}, {action[..., 0].max():.3g}] and "
        f"angular velocity in [{action[..., 1].min():.3g}, {action[..., 1].max():.3g}]"
    )


def check_categorical_action(action: torch.Tensor, shape: tuple[int, int], n_actions: int) -> None:
    """An integer ``[*shape]`` action with values in ``[0, n_actions)``.

    Examples:
        >>> check_categorical_action(torch.tensor([[0, 9]]), (1, 2), 10)
        >>> check_categorical_action(torch.tensor([[0, 10]]), (1, 2), 10)
        Traceback (most recent call last):
        ...
        ValueError: action index out of range (got values in [0, 10]): expected values in [0, 9]
    """
    if (
        tuple(action.shape) != tuple(shape)
        or action.is_floating_point()
        or action.is_complex()
        or action.dtype == torch.bool
    ):
        raise ValueError(
            f"action of shape {tuple(action.shape)} and dtype {action.dtype}: expected an "
            f"integer tensor of shape {tuple(shape)} with values in [0, {n_actions - 1}]"
        )
    low, high = (int(v) for v in torch.aminmax(action))
    if low < 0 or high >= n_actions:
        raise ValueError(
            f"action index out of range (got values in [{low}, {high}]): expected values "
            f"in [0, {n_actions - 1}]"
        )


def decode_checked_one_hot(
    action: torch.Tensor, shape: tuple[int, int], table_and_ones: torch.Tensor
) -> torch.Tensor:
    """The (speed, angular velocity) ``[*shape, 2]`` of a one-hot action, checked on the way.

    ``table_and_ones`` is the action table ``[A, 2]`` with a column of ones
    appended (``[A, 3]``): one matrix product decodes the action and sums its rows.

    Examples:
        >>> table = torch.tensor([[0.5, 0.0], [0.0, 1.0]])
        >>> both = torch.cat([table, torch.ones(2, 1)], dim=1)
        >>> decode_checked_one_hot(torch.tensor([[[0.0, 1.0]]]), (1, 1), both).tolist()
        [[[0.0, 1.0]]]
        >>> decode_checked_one_hot(torch.tensor([[[0.5, 0.5]]]), (1, 1), both)
        Traceback (most recent call last):
        ...
        ValueError: action is not one-hot: expected exactly one 1 and zeros elsewhere in the last dimension (size 2); NaN or soft probabilities are not accepted
    """
    n_actions = table_and_ones.shape[0]
    if tuple(action.shape) != (*shape, n_actions) or action.is_complex():
        raise ValueError(
            f"action of shape {tuple(action.shape)}: expected a one-hot tensor of shape "
            f"{(*shape, n_actions)}"
        )
    values = action.to(table_and_ones.dtype)
    decoded = values @ table_and_ones  # [B, n, 3]: speed, angular velocity, row sum
    # one-hot: every entry is 0 or 1 (x (x - 1) == 0; NaN fails) and every row sums to 1
    if bool((values * (values - 1)).any() | (decoded[..., 2] != 1).any()):
        raise ValueError(
            "action is not one-hot: expected exactly one 1 and zeros elsewhere in the "
            f"last dimension (size {n_actions}); NaN or soft probabilities are not accepted"
        )
    return decoded[..., :2]
