"""Replay buffer factory: uniform, rank-based (the paper's) or proportional prioritized replay."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import (
    LazyTensorStorage,
    PrioritizedSampler,
    RandomSampler,
    TensorDictReplayBuffer,
)

from agv_torchrl.data.rank import RankPrioritizedSampler
from agv_torchrl.data.rank.inputs import (
    check_filled,
    check_range,
    check_values,
    flat_index,
    priority_values,
)
from agv_torchrl.data.rank.sampler import _checked
from agv_torchrl.data.reductions import (
    REDUCTIONS,
    TORCHRL_REDUCTIONS,
    check_reduction,
    reduce_per_agent,
)

__all__ = [
    "REDUCTIONS",
    "SAMPLERS",
    "GatherTensorStorage",
    "PerAgentReplayBuffer",
    "make_replay_buffer",
]

SAMPLERS = ("uniform", "rank", "proportional")


class GatherTensorStorage(LazyTensorStorage):
    """A ``LazyTensorStorage`` that reads a batch of rows with ``index_select``.

    A sample reads each stored entry at 1024 random rows. TorchRL's storage
    indexes its tensordict with the index tensor (advanced indexing, element
    by element); for a flat ``int64`` index this storage gathers every leaf's
    rows with ``Tensor.index_select(0, index)`` instead (row copies): the same
    values, about 5 times faster for ``[N, 2, 34]`` observations on the CPU
    (``benchmarks/RESULTS.md``). Negative indices count from the end of the
    filled part, as in indexing. Other indices (ints, slices, tuples, multi-
    dimensional storages) and storages holding non-tensor entries go through
    ``LazyTensorStorage.get``. It takes ``LazyTensorStorage``'s arguments
    (``max_size``, ``device``...) and writes the same files.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> storage = GatherTensorStorage(8)
        >>> storage.set(torch.arange(5), TensorDict({"obs": torch.arange(10.0).view(5, 2)}, [5]))
        >>> storage.get(torch.tensor([4, 0, -1]))["obs"].tolist()
        [[8.0, 9.0], [0.0, 1.0], [8.0, 9.0]]
    """

    # (the stored tensordict last checked, whether its leaves are all plain tensors)
    _checked: tuple[Any, bool] = (None, False)

    def get(self, index: Any) -> Any:
        if not (
            type(index) is torch.Tensor
            and index.ndim == 1
            and index.dtype == torch.int64
            and self.initialized
            and self.ndim == 1
            and self._gatherable()
        ):
            return super().get(index)
        storage = self._storage
        filled = self._len_along_dim0
        if not self._is_full:
            storage = storage[:filled]
        index = index.to(storage.device)
        return _rows(storage, torch.where(index < 0, index + filled, index))

    def _gatherable(self) -> bool:
        storage = self._storage
        if self._checked[0] is not storage:
            # plain tensors in plain tensordicts (no non-tensor entries, no dimension names)
            plain = (
                type(storage) is TensorDict
                and not any(storage.names)
                and all(
                    type(value) in (torch.Tensor, TensorDict)
                    for value in storage.values(include_nested=True, leaves_only=False)
                )
            )
            self._checked = (storage, plain)
        return self._checked[1]


def _rows(data: TensorDict, index: torch.Tensor) -> TensorDict:
    """``data[index]`` for a flat index of valid rows, every tensor read with ``index_select``.

    Nested tensordicts keep their own trailing batch dimensions (e.g. ``[B, n_agents]``).
    """
    out = {
        key: value.index_select(0, index) if type(value) is torch.Tensor else _rows(value, index)
        for key, value in data.items()
    }
    return TensorDict(out, batch_size=(index.shape[0], *data.batch_size[1:]), device=data.device)


class PerAgentReplayBuffer(TensorDictReplayBuffer):
    """A ``TensorDictReplayBuffer`` that reduces per-AGV priorities itself.

    Wherever TorchRL's buffer reduces the priorities it reads under
    ``priority_key`` (``update_tensordict_priority``, and ``add`` for a single
    transition) with its sampler's ``reduction``, this one applies its own
    :attr:`reduction` with :func:`~agv_torchrl.data.reductions.reduce_per_agent`,
    which also knows ``"agent0"``, and hands one priority per transition to the
    sampler. So ``rb.update_tensordict_priority(batch)``, with ``batch["index"]``
    of shape ``[B]`` and per-AGV TD errors ``[B, n_agents]``, serves every
    sampler: a no-op for a uniform one, the reduced ``[B]`` priorities for a
    prioritized one.

    :meth:`update_priority` (which ``update_tensordict_priority`` and
    ``extend`` call) gives TorchRL's ``PrioritizedSampler`` what
    :class:`~agv_torchrl.data.RankPrioritizedSampler` checks itself: it reduces
    a ``[n, ...]`` priority with :attr:`reduction` (so ``extend`` with per-AGV
    TD errors works for both) and refuses, with the rank sampler's messages,
    NaN, infinite and negative priorities, shapes other than a number, ``[n]``
    or ``[n, ...]``, and indices outside the filled part of the storage, before
    any priority changes.

    Args:
        reduction: one of :data:`~agv_torchrl.data.reductions.REDUCTIONS`.
        **kwargs: the arguments of ``TensorDictReplayBuffer`` (``storage``,
            ``sampler``, ``priority_key``, ``batch_size``, ``generator``...).

    Raises:
        ValueError: for an unknown ``reduction``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage
        >>> from agv_torchrl.data import RankPrioritizedSampler
        >>> rb = PerAgentReplayBuffer(
        ...     reduction="agent0",
        ...     storage=LazyTensorStorage(4),
        ...     sampler=RankPrioritizedSampler(4),
        ...     priority_key=("agents", "td_error"),
        ... )
        >>> _ = rb.extend(TensorDict({"obs": torch.zeros(4, 1)}, [4]))
        >>> batch = TensorDict({"index": torch.arange(4)}, [4])
        >>> batch["agents"] = TensorDict(
        ...     {"td_error": torch.tensor([[1.0, 0.0], [0.0, 9.0], [2.0, 0.0], [0.5, 0.0]])}, [4, 2]
        ... )
        >>> rb.update_tensordict_priority(batch)
        >>> rb.sampler.probabilities().argsort(descending=True).tolist()  # ranked by AGV 0
        [2, 0, 3, 1]
    """

    def __init__(self, *, reduction: str = "max", **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.reduction = check_reduction(reduction)

    def update_priority(
        self,
        index: int | torch.Tensor | tuple[torch.Tensor, ...],
        priority: float | torch.Tensor,
    ) -> None:
        """Sets the priorities of the stored entries at ``index``.

        Args:
            index: storage indices (``-1``: "no write", skipped); for a
                multi-dimensional storage, ``[n, storage.ndim]`` or a tuple.
            priority: a number, a ``[n]`` tensor or a ``[n, ...]`` tensor
                (reduced over its trailing dimensions with :attr:`reduction`).

        Raises:
            ValueError: for NaN, infinite or negative priorities or a priority
                of another shape (for TorchRL's ``PrioritizedSampler``; the
                rank sampler checks the same itself).
            IndexError: for an index outside ``[0, capacity)`` or past the
                filled part of the storage (idem).
        """
        sampler = self._sampler
        if isinstance(sampler, PrioritizedSampler) and not isinstance(
            sampler, RankPrioritizedSampler
        ):
            checked = self._checked_update(index, priority)
            if checked is None:  # only "no write" indices
                return
            index, priority = checked
        super().update_priority(index, priority)

    def _checked_update(
        self, index: Any, priority: Any
    ) -> tuple[torch.Tensor, torch.Tensor] | None:
        """A valid update for TorchRL's ``PrioritizedSampler``: flat ``[n]`` indices and priorities.

        The values it hands over keep the priority's dtype (float32 for numbers,
        as ``torch.as_tensor`` reads them), so the sampler's trees get what
        TorchRL's own path gives them, bit for bit.
        """
        storage = self._storage
        if (
            type(index) is torch.Tensor
            and type(priority) is torch.Tensor
            and index.dtype == torch.int64
            and priority.dtype == torch.float32
            and index.ndim == 1
            and priority.shape == index.shape
            and index.device.type == priority.device.type == "cpu"
            and not priority.requires_grad
            and index.shape[0] > 0
        ):
            # what a loss hands over: one pass over each, the general path names a fault
            i, v = index.numpy(), priority.numpy()
            if i.min() >= 0 and i.max() < len(storage) and v.min() >= 0 and v.max() < np.inf:
                return index, priority
        if not isinstance(priority, torch.Tensor):
            priority = torch.as_tensor(priority)
        if self.dim_extend > 0 and priority.ndim > 1:  # as TorchRL's update_priority does
            priority = self._transpose(priority).flatten()
        idx = flat_index(index, storage)
        value = priority_values(priority, idx.shape[0], self._reduce)
        keep = check_range(idx, self._sampler.max_size)
        if keep is not None:
            idx, value = idx[keep], value[keep]
        if idx.shape[0] == 0:
            return None
        check_filled(idx, None, len(storage))
        check_values(value, idx)
        dtype = priority.dtype if priority.is_floating_point() else torch.get_default_dtype()
        if keep is None and priority.shape == idx.shape:  # a [n] priority: handed over as it is
            reduced = priority
        else:
            reduced = torch.from_numpy(value).to(dtype)
        return torch.from_numpy(idx), reduced

    def _reduce(self, priority: torch.Tensor) -> torch.Tensor:
        return reduce_per_agent(priority, self.reduction)

    def _get_priority_vector(self, tensordict: TensorDictBase) -> torch.Tensor:
        priority = tensordict.get(self.priority_key, None)
        if priority is None:  # the sampler's default priority
            return super()._get_priority_vector(tensordict)
        ndim = self._storage.ndim
        if ndim > 1 and priority.ndim >= ndim:
            # one priority per storage element, not per batch row
            reduced = reduce_per_agent(priority.flatten(0, ndim - 1), self.reduction)
            return reduced.unflatten(0, tensordict.shape[:ndim])
        return reduce_per_agent(priority, self.reduction)

    def _get_priority_item(self, tensordict: TensorDictBase) -> float:
        priority = tensordict.get(self.priority_key, None)
        if priority is None or self._storage.ndim > 1:
            return super()._get_priority_item(tensordict)
        return reduce_per_agent(priority.reshape(1, -1), self.reduction).item()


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
) -> PerAgentReplayBuffer:
    """A :class:`PerAgentReplayBuffer` over a :class:`GatherTensorStorage` with the chosen sampler.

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
            alone: the paper's DDPG-per; rank sampler only). The buffer applies
            it in ``update_tensordict_priority``, whatever the sampler.
        priority_key: where the loss writes the priorities.
        device: storage device.
        generator: the sampler's random generator (``None``: the global ones,
            torch's for the uniform and rank samplers, numpy's for TorchRL's
            ``PrioritizedSampler``; pass one to make sampling reproducible and
            checkpointable).

    Raises:
        ValueError: for an unknown ``sampler`` or ``reduction``, a ``capacity``
            or ``batch_size`` below 1, an ``alpha``, ``beta`` or ``eps`` that is
            not a finite number ``>= 0``, or an ``offset`` outside ``[0, 1]``
            (checked whatever the sampler).

    Examples:
        >>> rb = make_replay_buffer("rank", capacity=100, batch_size=8)
        >>> type(rb.sampler).__name__
        'RankPrioritizedSampler'
    """
    if sampler not in SAMPLERS:
        raise ValueError(f"sampler={sampler!r}: expected one of {SAMPLERS}")
    check_reduction(reduction)
    if capacity < 1 or batch_size < 1:
        raise ValueError(
            f"capacity={capacity!r}, batch_size={batch_size!r}: expected positive integers"
        )
    # the rank sampler's checks (and messages), for every sampler: TorchRL's
    # PrioritizedSampler takes a NaN alpha, beta or eps and fails at a later sample
    alpha, beta, eps = _checked("alpha", alpha), _checked("beta", beta), _checked("eps", eps)
    offset = _checked("offset", offset, at_most_one=True)
    if sampler == "uniform":
        chosen = RandomSampler()
    elif sampler == "rank":
        chosen = RankPrioritizedSampler(
            capacity, alpha=alpha, offset=offset, beta=beta, eps=eps, reduction=reduction
        )
    else:
        if reduction not in TORCHRL_REDUCTIONS:
            raise ValueError(
                f"reduction={reduction!r} is only supported by the rank sampler; TorchRL's "
                f"PrioritizedSampler takes one of {TORCHRL_REDUCTIONS}"
            )
        chosen = PrioritizedSampler(capacity, alpha=alpha, beta=beta, eps=eps, reduction=reduction)
    return PerAgentReplayBuffer(
        reduction=reduction,
        storage=GatherTensorStorage(capacity, device=device),
        sampler=chosen,
        batch_size=batch_size,
        priority_key=priority_key,
        generator=generator,
    )
