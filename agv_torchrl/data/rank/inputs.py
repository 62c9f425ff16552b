"""What ``RankPrioritizedSampler.update_priority`` accepts: indices and priorities, as numpy."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from torchrl.data.replay_buffers.storages import Storage

_FLOAT32_MAX = float(np.finfo(np.float32).max)


def flat_index(index: Any, storage: Storage | None) -> np.ndarray:
    """``index`` as a flat int64 numpy array of slots (-1: no write), see ``update_priority``."""
    if (
        type(index) is torch.Tensor
        and index.dtype == torch.int64
        and index.ndim == 1
        and index.device.type == "cpu"
        and not index.requires_grad
    ):
        return index.numpy()  # what buffers and samplers pass: no conversion
    if isinstance(index, tuple):
        index = torch.stack([torch.as_tensor(i) for i in index], -1)
    if isinstance(index, np.ndarray):
        index = torch.from_numpy(index)
    index = torch.as_tensor(index)
    if index.is_floating_point() or index.is_complex() or index.dtype == torch.bool:
        raise TypeError(f"index must hold integers, got dtype {index.dtype}")
    if index.ndim == 0:
        index = index.reshape(1)
    index = index.detach().to("cpu", torch.int64)
    if index.ndim > 1:
        if storage is None or getattr(storage, "ndim", 1) < 2:
            raise RuntimeError(
                "update_priority got a multi-dimensional index: pass the storage "
                "(storage=...) so that it can be flattened."
            )
        shape = tuple(storage.shape)
        rows = index.reshape(-1, index.shape[-1]).numpy()
        valid = (rows >= 0).all(-1)
        flat = np.full(rows.shape[0], -1, dtype=np.int64)
        if valid.any():
            flat[valid] = np.ravel_multi_index(tuple(rows[valid].T), shape)
        return flat
    return index.numpy()


def priority_values(
    priority: Any, n: int, reduce: Callable[[torch.Tensor], torch.Tensor]
) -> np.ndarray:
    """``priority`` as ``n`` float64 values: a number is repeated, ``[n, ...]`` is reduced.

    A number (or a one-element tensor) is repeated, a ``[n]`` tensor read as it
    is and a ``[n, ...]`` tensor reduced over its trailing dimensions with
    ``reduce``. Any other shape is refused, even one with ``n`` elements: a
    ``[2, 2]`` priority for 4 indices is not flattened (which would pair the
    values with the indices in an order nothing promises).

    Raises:
        TypeError: for complex or boolean priorities.
        ValueError: for any other shape.

    Examples:
        >>> reduce = lambda p: p.max(dim=1).values
        >>> priority_values(torch.tensor([[1.0, 3.0], [2.0, 0.0]]), 2, reduce).tolist()
        [3.0, 2.0]
        >>> priority_values(torch.ones(2, 2), 4, reduce)
        Traceback (most recent call last):
        ...
        ValueError: priority should be a number, a [n] or a [n, ...] tensor for n=4 indices, got a tensor of shape (2, 2)
    """
    if type(priority) is float:
        # the writer's default priority; as torch.as_tensor would read it (float32)
        if abs(priority) <= _FLOAT32_MAX:  # (the usual case: no overflow to silence)
            single = np.float32(priority)
        else:
            with np.errstate(over="ignore"):  # beyond float32: inf (NaN stays), refused later
                single = np.float32(priority)
        return np.full(n, single, dtype=np.float64)
    if (
        type(priority) is torch.Tensor
        and priority.dtype == torch.float32
        and priority.shape == (n,)
        and priority.device.type == "cpu"
        and not priority.requires_grad
    ):
        # what a loss hands over: float32 [n] on the host
        return priority.numpy().astype(np.float64)
    # numbers and arrays become host tensors (the values go to numpy); tensors stay put
    p = priority if isinstance(priority, torch.Tensor) else torch.as_tensor(priority, device="cpu")
    p = p.detach()
    if p.is_complex() or p.dtype == torch.bool:
        raise TypeError(f"priority must be real, got dtype {p.dtype}")
    if p.numel() == 1 and (n != 1 or p.ndim <= 1):
        return np.full(n, float(p.reshape(())), dtype=np.float64)
    if p.ndim >= 1 and p.shape[0] == n:
        if p.ndim > 1:
            p = reduce(p)
    else:
        raise ValueError(
            f"priority should be a number, a [n] or a [n, ...] tensor for n={n} "
            f"indices, got a tensor of shape {tuple(p.shape)}"
        )
    return p.to("cpu", torch.float64).numpy()


def check_values(value: np.ndarray, idx: np.ndarray) -> None:
    """Raises a ``ValueError`` unless every value is finite and non-negative."""
    if np.isfinite(value).all() and value.min() >= 0:
        return
    nan, inf = np.isnan(value), np.isinf(value)
    neg = value < 0
    bad = nan | inf | neg
    first = int(np.flatnonzero(bad)[0])
    raise ValueError(
        "priorities must be finite and non-negative (use |TD error|): got "
        f"{int(nan.sum())} NaN, {int(inf.sum())} infinite and {int(neg.sum())} negative "
        f"value(s), e.g. {value[first]} for index {int(idx[first])}; "
        "no priority was changed"
    )


def check_range(idx: np.ndarray, max_capacity: int) -> np.ndarray | None:
    """Raises an ``IndexError`` unless every index is ``-1`` or lies in ``[0, max_capacity)``.

    ``-1`` is TorchRL's "no write" index (``MaxValueWriter``): it is skipped.

    Returns:
        ``None`` when every index is kept, else the boolean mask of the kept
        (non ``-1``) indices.

    Examples:
        >>> check_range(np.array([0, 3]), 4) is None
        True
        >>> check_range(np.array([-1, 3]), 4).tolist()
        [False, True]
        >>> check_range(np.array([1, 4]), 4)
        Traceback (most recent call last):
        ...
        IndexError: index 4 is out of range for a sampler of max_capacity=4 (1 such indices)
    """
    if idx.shape[0] == 0:
        return None
    low, high = int(idx.min()), int(idx.max())
    if low < -1:
        raise IndexError(
            f"index {int(idx[idx < -1][0])} is out of range for a sampler of max_capacity="
            f"{max_capacity} (indices are 0..{max_capacity - 1}; -1 means "
            "'no write' and is skipped)"
        )
    if high >= max_capacity:
        bad = idx[idx >= max_capacity]
        raise IndexError(
            f"index {int(bad[0])} is out of range for a sampler of max_capacity="
            f"{max_capacity} ({len(bad)} such indices)"
        )
    return None if low >= 0 else idx >= 0


def check_filled(idx: np.ndarray, slot: np.ndarray | None, filled: int) -> None:
    """Raises an ``IndexError`` unless every index holds an entry of a storage of ``filled``.

    An index holds an entry when the sampler has registered it (``slot != -1``)
    or the storage has filled it (``idx < filled``: a storage filled without
    the sampler is synced at the next sample). With ``slot=None`` (a sampler
    that registers nothing, such as TorchRL's ``PrioritizedSampler``) only the
    storage counts.

    Examples:
        >>> slot = np.array([5, 7, -1, -1])
        >>> check_filled(np.array([0, 1]), slot, 2)
        >>> check_filled(np.array([1, 3]), slot, 2)
        Traceback (most recent call last):
        ...
        IndexError: index 3 holds no entry: the storage holds 2 entries (update_priority sets the priority of stored entries; entries are added by extending the buffer); no priority was changed
    """
    empty = idx >= filled
    if slot is not None:
        empty &= slot[idx] == -1
    if empty.any():
        raise IndexError(
            f"index {int(idx[np.flatnonzero(empty)[0]])} holds no entry: the storage holds "
            f"{filled} entries (update_priority sets the priority of stored entries; entries "
            "are added by extending the buffer); no priority was changed"
        )
