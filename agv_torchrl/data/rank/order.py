"""The rank order of a sampler's entries: exact ranks under updates, at sub-linear cost.

:class:`RankOrder` is the interface (and the state) shared by the two
implementations: :class:`NumpyRankOrder` here, the pure-numpy reference, and
its numba-compiled twin :class:`~agv_torchrl.data.rank._numba.NumbaRankOrder`,
which keeps the very same arrays and returns the very same results.

The entries, as ordering keys (:mod:`agv_torchrl.data.rank.keys`), live in

* ``sorted``: a large sorted array, as of the last :meth:`~RankOrder.fold`;
* ``stale``: the sorted positions of its entries updated since (no longer valid);
* ``recent``: the sorted keys written since the last fold, and ``above``: for
  each of them, the number of valid entries of ``sorted`` that rank above it;
* ``fence``: every 16th key of ``sorted`` (small enough to stay in cache), which
  speeds up the searches of ``sorted``;
* ``slot``: per slot, -1 if empty, else its key (flagged while it is recent).

Recent entry ``j`` then has the global rank ``j + 1 + above[j]`` and the
``q``-th (0-based) valid entry of ``sorted`` sits at
``q + #{d : stale[d] - d <= q}``, so the entry at any rank is found by binary
searches. Once the recent set grows past ``fold_threshold``, it is merged into
the sorted array and the stale entries are dropped (O(N)). See
``docs/replay.md`` for the costs.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from agv_torchrl.data.rank.keys import (
    FENCE,
    FOLD_BLOCK,
    KEY_MASK,
    POS,
    RECENT_FLAG,
    SLOT_MASK,
    unique_keys,
)

__all__ = ["NumpyRankOrder", "RankOrder"]


class RankOrder(ABC):
    """The rank order of up to ``capacity`` entries (one per slot); see the module docs.

    An implementation provides the hot loops: :meth:`keys_of`, :meth:`search`,
    :meth:`keys_at_ranks`, ``_move`` (the body of :meth:`set_keys`) and
    ``_merge`` (the body of :meth:`fold`); everything else is shared.
    Implementations keep identical arrays, so that one can take over the state
    of another (:meth:`converted`).

    Args:
        capacity: the number of slots.
        fold_threshold: the size of the recent set beyond which it is folded.
    """

    #: the name of the implementation (``RankPrioritizedSampler(backend=...)``)
    backend: str = ""

    def __init__(self, capacity: int, fold_threshold: int) -> None:
        self.capacity = capacity
        self.fold_threshold = fold_threshold
        self.reset()

    def reset(self) -> None:
        """Forgets every entry."""
        self.slot = np.full(self.capacity, -1, dtype=np.int64)
        self.n = 0
        self.sorted = np.empty(0, dtype=np.int64)
        self.fence: np.ndarray | None = None  # built on demand
        self._buffers: tuple[np.ndarray, ...] | None = None  # allocated by the first fold
        self.stale = np.empty(0, dtype=POS)
        self.recent = np.empty(0, dtype=np.int64)
        self.above = np.empty(0, dtype=POS)
        self._cache: tuple[np.ndarray, np.ndarray] | None = None
        # sorted-array keys and positions returned by the last sample: the
        # following update finds the entries to mark stale there
        self.last_keys = np.empty(0, dtype=np.int64)
        self.last_pos = np.empty(0, dtype=POS)

    def load(self, slots: np.ndarray, keys: np.ndarray) -> None:
        """Resets the order to the entries ``keys`` at the (unique) ``slots``, all folded."""
        self.reset()
        if len(slots):
            self.sorted = np.sort(keys)
            self.slot[slots] = keys
            self.n = len(slots)

    # ------------------------------------------------------------- pickling
    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        # the fold buffers and the fence are rebuilt on demand
        state["_buffers"] = None
        state["fence"] = None
        return state

    def converted(self, cls: type[RankOrder]) -> RankOrder:
        """The same order (the same arrays, not copied) run by the implementation ``cls``."""
        if type(self) is cls:
            return self
        other = cls.__new__(cls)
        other.__dict__.update(self.__dict__)
        return other

    # ------------------------------------------------------------ the order
    def fence_array(self) -> np.ndarray:
        """Every :data:`~agv_torchrl.data.rank.keys.FENCE`-th key of ``sorted``."""
        if self.fence is None:
            self.fence = self.sorted[FENCE - 1 :: FENCE].copy()
        return self.fence

    def prepare(
        self, idx: np.ndarray, value: np.ndarray, eps: float, filled: int
    ) -> tuple[np.ndarray, np.ndarray, float, bool] | None:
        """The checks and :meth:`keys_of` of an update in one pass, if the implementation has one.

        ``idx`` holds the raw int64 indices (-1: no write), ``value`` their
        priorities; with ``filled >= 0`` every index must hold an entry of a
        storage of ``filled``. Returns ``None`` when the implementation has no
        such pass or the update is not valid (the caller's checks then name the
        fault), else the unique slots, their keys, the largest value and
        whether every ``value + eps`` fits in float32. Changes no state.
        """
        return None

    def set_keys(self, idx: np.ndarray, keys: np.ndarray) -> None:
        """Moves the (unique, sorted) slots ``idx`` to their new ``keys``; folds when due."""
        self._move(idx, keys)
        self._cache = None
        if len(self.recent) > self.fold_threshold:
            self.fold()

    def combine(
        self, idx: np.ndarray, keys: np.ndarray, later_idx: np.ndarray, later_keys: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Two updates as one: the union of their (unique, sorted) slots, the later key winning.

        ``set_keys(*combine(a, ka, b, kb))`` leaves the same order as
        ``set_keys(a, ka)`` followed by ``set_keys(b, kb)``, in one pass over
        the recent set instead of two.
        """
        both = np.concatenate((idx, later_idx))
        both_keys = np.concatenate((keys, later_keys))
        # stable: of two equal slots, the later update's comes second and is kept
        order = np.argsort(both, kind="stable")
        both, both_keys = both[order], both_keys[order]
        last = np.ones(len(both), dtype=bool)
        np.not_equal(both[1:], both[:-1], out=last[:-1])
        return both[last], both_keys[last]

    def fold(self) -> None:
        """Merges the recent set into the sorted array and drops its stale entries (O(N)).

        The output goes to preallocated buffers (two of them, used in turn):
        writing 8 MB into fresh memory would cost as much again in page faults.
        Each holds :data:`~agv_torchrl.data.rank.keys.FOLD_BLOCK` spare entries
        past ``capacity`` for the block copies of the compiled fold.
        """
        if self._buffers is None:
            cap = self.capacity
            self._buffers = (
                np.empty(cap + FOLD_BLOCK, dtype=np.int64),
                np.empty(cap + FOLD_BLOCK, dtype=np.int64),
                np.empty(cap, dtype=bool),
            )
        first, second, mask = self._buffers
        n_out = len(self.sorted) - len(self.stale) + len(self.recent)
        buf = second if np.may_share_memory(self.sorted, first) else first
        fence = self._merge(buf, n_out, mask)
        self.sorted = buf[:n_out]
        self.fence = fence
        self.stale = np.empty(0, dtype=POS)
        self.recent = np.empty(0, dtype=np.int64)
        self.above = np.empty(0, dtype=POS)
        self.last_keys = np.empty(0, dtype=np.int64)
        self.last_pos = np.empty(0, dtype=POS)
        self._cache = None

    def slots_at_ranks(self, ranks: np.ndarray) -> np.ndarray:
        """The slots at the sorted global ``ranks``; remembered for the next :meth:`set_keys`."""
        keys, pos, from_sorted = self.keys_at_ranks(ranks)
        # ranks ascending: the sorted-array keys and positions come out sorted
        self.last_keys = keys[from_sorted]
        self.last_pos = pos[from_sorted]
        return keys & SLOT_MASK

    def keys_in_order(self) -> np.ndarray:
        """The keys of all entries in rank order, recomputed from scratch (O(N log N))."""
        keys = self.slot[self.slot != -1] & KEY_MASK
        keys.sort()
        return keys

    # ---------------------------------------------------- the implementation
    @abstractmethod
    def keys_of(
        self, idx: np.ndarray, value: np.ndarray, eps: float
    ) -> tuple[np.ndarray, np.ndarray, float, bool]:
        """:func:`~agv_torchrl.data.rank.keys.unique_keys`: the unique slots, their keys, ``max(value)``, finite."""

    @abstractmethod
    def search(self, keys: np.ndarray) -> np.ndarray:
        """Insertion points (``searchsorted``, side left) of sorted ``keys`` in ``sorted``."""

    @abstractmethod
    def keys_at_ranks(self, ranks: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Keys of the entries at the sorted global ``ranks`` (1-based), their positions, origin.

        Returns the keys, their positions in ``sorted`` (meaningful only for
        the entries that come from it) and whether each comes from ``sorted``.
        """

    @abstractmethod
    def _move(self, idx: np.ndarray, keys: np.ndarray) -> None:
        """Updates ``slot``, ``n``, ``stale``, ``recent`` and ``above`` for :meth:`set_keys`."""

    @abstractmethod
    def _merge(self, buf: np.ndarray, n_out: int, mask: np.ndarray) -> np.ndarray | None:
        """Writes the folded order into ``buf[:n_out]``; returns its fence (or ``None``: on demand).

        May write scratch values into the spare entries ``buf[n_out:]``. Also
        clears the recent flags of ``slot``; ``mask`` is a scratch array of
        ``capacity`` booleans.
        """


def _count_below(a: np.ndarray, v: np.ndarray, side: str = "left") -> np.ndarray:
    """``np.searchsorted`` returning the positions' dtype (int32 arrays stay int32)."""
    return np.searchsorted(a, v, side=side).astype(POS, copy=False)


def _splice(a: np.ndarray, drop: np.ndarray | None, b: np.ndarray) -> np.ndarray:
    """Sorted ``a`` without the sorted positions ``drop``, merged with sorted ``b``.

    Few positions are dropped per update, so the kept runs of ``a`` are sliced
    straight into the concatenation; numpy's timsort then merges the runs in
    linear time.
    """
    if drop is not None and len(drop):
        if len(drop) <= 64:
            pieces, start = [], 0
            for p in drop.tolist():
                pieces.append(a[start:p])
                start = p + 1
            pieces.append(a[start:])
        else:
            keep = np.ones(len(a), dtype=bool)
            keep[drop] = False
            pieces = [a[keep]]
        pieces.append(b)
        return np.sort(np.concatenate(pieces), kind="stable")
    if not len(a):
        return b
    if not len(b):
        return a
    return np.sort(np.concatenate((a, b)), kind="stable")


class NumpyRankOrder(RankOrder):
    """The reference implementation of :class:`RankOrder`, in vectorised numpy.

    Examples:
        >>> import numpy as np
        >>> from agv_torchrl.data.rank.keys import pack, slots_of
        >>> order = NumpyRankOrder(capacity=4, fold_threshold=2)
        >>> slots = np.array([0, 1, 2, 3])
        >>> order.set_keys(slots, pack(np.float32([0.5, 2.0, 1.0, 2.0]), slots))
        >>> slots_of(order.keys_in_order()).tolist()  # priority descending, ties: smaller slot
        [1, 3, 2, 0]
        >>> order.slots_at_ranks(np.array([1, 2, 4])).tolist()
        [1, 3, 0]
    """

    backend = "numpy"

    def keys_of(
        self, idx: np.ndarray, value: np.ndarray, eps: float
    ) -> tuple[np.ndarray, np.ndarray, float, bool]:
        return unique_keys(idx, value, eps)

    def search(self, keys: np.ndarray) -> np.ndarray:
        """Insertion points (``searchsorted``, side left) of ``keys`` in the big sorted array.

        A fence of every ``FENCE``-th key (small enough to stay in cache) gives
        the block, then a binary search inside the blocks runs level by level
        over all the keys at once, so that their memory accesses overlap (a
        plain ``searchsorted`` waits for each key's ~20 dependent loads).
        """
        sorted_ = self.sorted
        n = len(sorted_)
        if n < 4 * FENCE * FENCE:
            return _count_below(sorted_, keys)
        lo = np.searchsorted(self.fence_array(), keys) * FENCE  # answer in [lo, lo + FENCE]
        half = FENCE // 2
        while half:
            probe = np.minimum(lo + (half - 1), n - 1)
            lo += np.where(sorted_[probe] < keys, half, 0)
            half //= 2
        lo += sorted_[np.minimum(lo, n - 1)] < keys
        return np.minimum(lo, n).astype(POS)

    def _move(self, idx: np.ndarray, keys: np.ndarray) -> None:
        cur = self.slot[idx]
        in_sorted = cur >= 0
        in_recent = cur < -1
        self.n += int((cur == -1).sum())
        if in_sorted.any():
            self._mark_stale(cur[in_sorted])
        drop = None
        if in_recent.any():
            drop = np.sort(np.searchsorted(self.recent, cur[in_recent] & KEY_MASK))
        new_keys = np.sort(keys)
        ins = self.search(new_keys)
        above = ins - _count_below(self.stale, ins) if len(self.stale) else ins
        # ``above`` is non-decreasing in the key, so sorting both arrays keeps them aligned
        self.recent = _splice(self.recent, drop, new_keys)
        self.above = _splice(self.above, drop, above)
        self.slot[idx] = keys | RECENT_FLAG

    def _mark_stale(self, keys: np.ndarray) -> None:
        """Marks the sorted-array entries holding ``keys`` stale."""
        # sorted keys give sorted positions (and faster searches)
        keys = np.sort(keys)
        pos = np.empty(len(keys), dtype=POS)
        found = np.zeros(len(keys), dtype=bool)
        if len(self.last_keys):
            # positions of the entries returned by the last sample are known
            j = np.minimum(np.searchsorted(self.last_keys, keys), len(self.last_keys) - 1)
            found = self.last_keys[j] == keys
            pos[found] = self.last_pos[j[found]]
        if not found.all():
            miss = ~found
            pos[miss] = self.search(keys[miss])
        if len(self.recent):
            # valid entries above each new stale one, before it turns stale
            valid_above = pos - _count_below(self.stale, pos) if len(self.stale) else pos
            # a recent entry loses one "above" per new stale entry ranked above it:
            # entries first[i - 1] <= j < first[i] lose i (a step function)
            first = np.searchsorted(self.above, valid_above, side="right")
            steps = np.diff(first, prepend=0, append=len(self.recent))
            self.above -= np.repeat(np.arange(len(first) + 1, dtype=POS), steps)
        self.stale = _splice(self.stale, None, pos)

    def _merge(self, buf: np.ndarray, n_out: int, mask: np.ndarray) -> None:
        out = buf[:n_out]
        nsorted, m = len(self.sorted), len(self.recent)
        if len(self.stale):
            valid = mask[:nsorted]
            valid[:] = True
            valid[self.stale] = False
            kept = self.sorted[valid]
        else:
            kept = self.sorted
        at = np.arange(m, dtype=POS) + self.above
        rest = mask[: len(out)]
        rest[:] = True
        rest[at] = False
        out[at] = self.recent
        out[rest] = kept
        self.slot[self.recent & SLOT_MASK] = self.recent
        return None

    def _rank_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """Global ranks of the recent entries and ``stale[j] - j`` (valid entries before each stale one)."""
        if self._cache is None:
            ranks = np.arange(1, len(self.recent) + 1, dtype=POS) + self.above
            gaps = self.stale - np.arange(len(self.stale), dtype=POS)
            self._cache = (ranks, gaps)
        return self._cache

    def keys_at_ranks(self, ranks: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        recent_ranks, gaps = self._rank_arrays()
        ranks = ranks.astype(POS)
        m = len(self.recent)
        if m:
            before = _count_below(recent_ranks, ranks)  # recent entries ranked above
            at = np.minimum(before, m - 1)
            is_recent = recent_ranks[at] == ranks
        else:
            before = np.zeros_like(ranks)
            at = before
            is_recent = np.zeros(ranks.shape, dtype=bool)
        if not len(self.sorted):
            return self.recent[at], at, np.zeros(ranks.shape, dtype=bool)
        # 0-based rank among the valid sorted-array entries, then skip the stale ones
        k = ranks - 1 - before
        pos = k + _count_below(gaps, k, side="right") if len(gaps) else k
        pos = np.clip(pos, 0, len(self.sorted) - 1)
        keys = np.where(is_recent, self.recent[at] if m else 0, self.sorted[pos])
        return keys, pos, ~is_recent
