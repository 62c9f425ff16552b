"""How per-AGV priorities ``[batch, n_agents]`` become one priority per transition.

The one definition of the reductions, shared by
:class:`~agv_torchrl.data.RankPrioritizedSampler` (``reduction=``), the buffer
:class:`~agv_torchrl.data.buffers.PerAgentReplayBuffer` and the configuration
(``buffer.reduction``).
"""

from __future__ import annotations

from collections.abc import Callable

import torch

__all__ = ["REDUCTIONS", "TORCHRL_REDUCTIONS", "check_reduction", "reduce_per_agent"]

#: Reductions that TorchRL's own buffers and ``PrioritizedSampler`` apply.
TORCHRL_REDUCTIONS = ("max", "min", "mean", "median")
#: All reductions: TorchRL's and ``"agent0"`` (AGV 0's value alone, the paper's DDPG-per).
REDUCTIONS = (*TORCHRL_REDUCTIONS, "agent0")

# each takes the priorities as a [batch, k] tensor with k >= 2
_REDUCERS: dict[str, Callable[[torch.Tensor], torch.Tensor]] = {
    "max": lambda flat: flat.max(dim=1).values,
    "min": lambda flat: flat.min(dim=1).values,
    "mean": lambda flat: (flat if flat.is_floating_point() else flat.float()).mean(dim=1),
    "median": lambda flat: flat.median(dim=1).values,
    "agent0": lambda flat: flat[:, 0],
}
assert tuple(_REDUCERS) == REDUCTIONS


def check_reduction(reduction: str) -> str:
    """Returns ``reduction`` if it is one of :data:`REDUCTIONS`.

    Raises:
        ValueError: for any other value.

    Examples:
        >>> check_reduction("agent0")
        'agent0'
    """
    if reduction not in REDUCTIONS:
        raise ValueError(f"reduction={reduction!r}: expected one of {REDUCTIONS}")
    return reduction


def reduce_per_agent(priority: torch.Tensor, reduction: str) -> torch.Tensor:
    """Reduces a ``[batch, ...]`` priority to ``[batch]``: all dimensions after the first.

    Args:
        priority: per-transition priorities, for instance per-AGV TD errors of
            shape ``[batch, n_agents]``; a number is returned as a ``[1]`` tensor
            and a ``[batch]`` (or ``[batch, 1]``) tensor as it is.
        reduction: one of :data:`REDUCTIONS`: ``"max"``, ``"min"``, ``"mean"``
            (of the values as floats), ``"median"`` (the lower of the two middle
            values, as ``torch.median``) or ``"agent0"`` (the first value,
            ``priority[:, 0]``).

    Returns:
        A one-dimensional tensor of length ``priority.shape[0]``.

    Raises:
        ValueError: for an unknown ``reduction``.

    Examples:
        >>> td_error = torch.tensor([[0.5, 2.0, 1.0], [3.0, 0.0, 0.0]])
        >>> reduce_per_agent(td_error, "max").tolist()
        [2.0, 3.0]
        >>> reduce_per_agent(td_error, "agent0").tolist()
        [0.5, 3.0]
    """
    reducer = _REDUCERS.get(reduction)
    if reducer is None:
        check_reduction(reduction)
    priority = torch.as_tensor(priority)
    if priority.ndim == 0:
        return priority.reshape(1)
    flat = priority.reshape(priority.shape[0], -1)
    if flat.shape[1] == 1:
        return flat[:, 0]
    return reducer(flat)
