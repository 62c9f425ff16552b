"""Replay buffer factory: uniform, rank-based (the paper's) or proportional prioritized replay."""

from __future__ import annotations

import torch
from tensordict.utils import NestedKey
from torchrl.data import (
    LazyTensorStorage,
    PrioritizedSampler,
    RandomSampler,
    TensorDictReplayBuffer,
)

SAMPLERS = ("uniform", "rank", "proportional")
REDUCTIONS = ("max", "mean", "min", "median", "agent0")


def make_replay_buffer(
    sampler: str = "uniform",
    *,
    capacity: int = 1_000_000,
    batch_size: int = 1024,
    alpha: float = 0.6,
    beta: float = 0.4,
    offset: float = 0.442,
    eps: float = 1e-6,
    reduction: str = "max",
    priority_key: NestedKey = ("agents", "td_error"),
    device: torch.device | str = "cpu",
    generator: torch.Generator | None = None,
) -> TensorDictReplayBuffer:
    """A ``TensorDictReplayBuffer`` over a ``LazyTensorStorage`` with the chosen sampler.

    Args:
        sampler: ``"uniform"`` (``RandomSampler``), ``"rank"``
            (:class:`~agv_torchrl.data.RankPrioritizedSampler`, the paper's Eq. 17)
            or ``"proportional"`` (TorchRL's ``PrioritizedSampler``).
        capacity: storage size (the paper: 1e6).
        batch_size: sample size (the paper: 1024).
        alpha: prioritisation exponent.
        beta: importance-sampling exponent.
        offset: uniform share of the rank sampler (the paper's 0.442).
        eps: added to every priority.
        reduction: how per-AGV priorities ``[batch, n_agents]`` become one per
            transition: ``max``, ``mean``, ``min``, ``median`` or ``agent0`` (AGV 0's
            alone: the paper's DDPG-per; rank sampler only).
        priority_key: where the loss writes the priorities.
        device: storage device.
        generator: the sampler's random generator (``None``: the global ones,
            torch's for the uniform and rank samplers, numpy's for TorchRL's
            ``PrioritizedSampler``; pass one to make sampling reproducible and
            checkpointable).

    Examples:
        >>> rb = make_replay_buffer("rank", capacity=100, batch_size=8)
        >>> type(rb.sampler).__name__
        'RankPrioritizedSampler'
    """
    if sampler not in SAMPLERS:
        raise ValueError(f"sampler={sampler!r}: expected one of {SAMPLERS}")
    if reduction not in REDUCTIONS:
        raise ValueError(f"reduction={reduction!r}: expected one of {REDUCTIONS}")
    if capacity < 1 or batch_size < 1:
        raise ValueError(
            f"capacity={capacity!r}, batch_size={batch_size!r}: expected positive integers"
        )
    if sampler == "uniform":
        chosen = RandomSampler()
    elif sampler == "rank":
        from agv_torchrl.data.rank_sampler import RankPrioritizedSampler

        chosen = RankPrioritizedSampler(
            capacity, alpha=alpha, offset=offset, beta=beta, eps=eps, reduction=reduction
        )
    else:
        if reduction == "agent0":
            raise ValueError(
                "reduction='agent0' is only supported by the rank sampler; TorchRL's "
                f"PrioritizedSampler takes one of {REDUCTIONS[:-1]}"
            )
        chosen = PrioritizedSampler(capacity, alpha=alpha, beta=beta, eps=eps, reduction=reduction)
    return TensorDictReplayBuffer(
        storage=LazyTensorStorage(capacity, device=device),
        sampler=chosen,
        batch_size=batch_size,
        priority_key=priority_key,
        generator=generator,
    )
