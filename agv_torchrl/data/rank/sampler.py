"""Rank-based prioritized replay for TorchRL replay buffers.

The sampler keeps an exact ranking of all stored priorities (rank 1 = largest)
and samples entry ``i`` with probability

.. math::

    P(i) = (1 - \\text{offset}) \\frac{\\text{rank}_i^{-\\alpha}}{\\sum_{k=1}^{N} k^{-\\alpha}}
           + \\frac{\\text{offset}}{N}.

See ``docs/replay.md`` for the derivation and for the data structure that keeps
the ranks exact at a cost comparable to TorchRL's C++ sum tree. The ranking
itself is a :class:`~agv_torchrl.data.rank.order.RankOrder` (numpy or numba),
the law ``P`` a :class:`~agv_torchrl.data.rank.law._RankLaw`.
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torchrl.data.replay_buffers.samplers import PrioritizedSampler
from torchrl.data.replay_buffers.storages import Storage

import agv_torchrl.data.rank as _package  # DEFAULT_BACKEND and HAVE_NUMBA, read at each use
from agv_torchrl.data.rank._numba import NumbaRankLaw, NumbaRankOrder
from agv_torchrl.data.rank.inputs import check_filled, check_values, flat_index, priority_values
from agv_torchrl.data.rank.keys import pack, priorities_of, slots_of
from agv_torchrl.data.rank.law import _RankLaw
from agv_torchrl.data.rank.order import NumpyRankOrder, RankOrder
from agv_torchrl.data.reductions import check_reduction, reduce_per_agent

__all__ = ["BACKENDS", "RankPrioritizedSampler"]

logger = logging.getLogger(__name__)

#: Backends accepted by ``RankPrioritizedSampler(backend=...)``.
BACKENDS = ("numba", "numpy")
_ORDERS: dict[str, type[RankOrder]] = {"numba": NumbaRankOrder, "numpy": NumpyRankOrder}
_LAWS: dict[str, type[_RankLaw]] = {"numba": NumbaRankLaw, "numpy": _RankLaw}

_STATE_VERSION = 1
_METADATA_FILE = "rank_sampler_metadata.json"
_PRIORITY_FILE = "rank_sampler_priority.npy"


def default_fold_threshold(max_capacity: int) -> int:
    """The ``fold_threshold`` a sampler of ``max_capacity`` gets by default.

    Examples:
        >>> default_fold_threshold(1_000_000)
        16000
        >>> default_fold_threshold(100)
        1024
    """
    return max(1024, int(16 * math.sqrt(max_capacity)))


def _checked(name: str, value: float, *, at_most_one: bool = False) -> float:
    """``float(value)`` if it is finite and ``>= 0`` (and ``<= 1`` with ``at_most_one``)."""
    value = float(value)
    if at_most_one:
        if not 0.0 <= value <= 1.0:
            raise ValueError(f"{name} must lie in [0, 1], got {name}={value}")
    elif not (value >= 0 and math.isfinite(value)):
        raise ValueError(f"{name} must be a finite number >= 0, got {name}={value}")
    return value


def _order_class(backend: str | None) -> type[RankOrder]:
    if backend is None:
        backend = _package.DEFAULT_BACKEND
    if backend is None:
        backend = "numba" if _package.HAVE_NUMBA else "numpy"
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS} or None, got backend={backend!r}")
    if backend == "numba" and not _package.HAVE_NUMBA:
        raise ImportError(
            "backend='numba' needs numba (pip install numba); backend='numpy' works without it"
        )
    return _ORDERS[backend]


def _order_view(name: str, doc: str) -> property:
    def view(self: RankPrioritizedSampler) -> Any:
        self._flush()
        return getattr(self._order, name)

    return property(view, doc=doc)


class RankPrioritizedSampler(PrioritizedSampler):
    r"""Rank-based prioritized sampler, exact at every sample, for any TorchRL buffer.

    Entries are ranked by priority (rank 1 = largest ``priority + eps``, ties
    broken by the smaller storage index) and entry ``i`` among the ``N`` stored
    ones is drawn with probability

    ``P(i) = (1 - offset) * rank_i ** -alpha / sum_{k=1..N} k ** -alpha + offset / N``,

    a mixture of the rank (Zipf-like) distribution with the uniform one, which
    keeps every probability above ``offset / N``. ``alpha = 0`` or
    ``offset = 1`` gives uniform sampling. The importance-sampling weights
    ``w_i = (N * P(i)) ** -beta`` are divided by their maximum over the buffer
    (reached by the lowest-ranked entry) and returned under
    ``"priority_weight"``, the key read by TorchRL's losses (``DDPGLoss``...).

    It subclasses :class:`~torchrl.data.PrioritizedSampler` so that TorchRL's
    buffers treat it as a prioritized sampler (``update_tensordict_priority``,
    priority initialisation of pre-filled storages, trainers' hooks), but it
    replaces everything that touches the sum tree: priorities live in a large
    array sorted by priority, a small sorted set of recently updated entries
    and the sorted positions of the large array's stale entries, so that the
    entry at any global rank is found by binary searches and the ranks are
    exact after every ``update_priority`` (see ``docs/replay.md``). An update
    is held back and applied together with the next one (a training step's
    priority update with the writer's ``mark_update``: one merge instead of
    two); every read applies it first, so no result depends on it.

    New entries (``extend``, ``add``, ``mark_update``) get the largest priority
    seen so far; a slot overwritten when the storage wraps around takes the new
    entry's priority. Priorities are stored in float32, on the CPU; sampled
    indices and weights are moved to the storage's device.

    Args:
        max_capacity: the storage capacity (number of slots).
        alpha: rank exponent, ``>= 0``. The paper (Table 2) uses 0.6.
        offset: weight of the uniform component, in ``[0, 1]``. The paper uses
            0.442.
        beta: importance-sampling exponent, ``>= 0``; anneal it with the
            :attr:`beta` setter or a TorchRL ``ParameterScheduler``.
        eps: added to every priority (``|TD error| + eps``) before ranking.
        reduction: how a per-entry priority with extra dimensions (for instance
            ``("agents", "td_error")`` of shape ``[batch, n_agents]``) is reduced
            to one number per entry: ``"max"``, ``"min"``, ``"mean"``,
            ``"median"`` or ``"agent0"`` (the value of agent 0, ``value[:, 0]``:
            reproduces the paper's DDPG-per, which ranked by one AGV's critic).
            TorchRL's ``TensorDictReplayBuffer.update_tensordict_priority``
            applies the reduction itself and only knows the first four; with
            ``"agent0"`` pass the unreduced priorities to
            ``rb.update_priority(td["index"], td[priority_key])``, which reduces
            them here, or use the buffer of
            :func:`~agv_torchrl.data.make_replay_buffer`
            (:class:`~agv_torchrl.data.buffers.PerAgentReplayBuffer`), which
            applies every reduction itself.

    Keyword Args:
        fold_threshold: the size of the recent set beyond which it is merged
            into the sorted array (O(N) work). Defaults to
            ``max(1024, 16 * sqrt(max_capacity))``, which balances the O(N)
            merge against the O(recent) work of each update.
        device: device of the returned indices and weights. Defaults to the
            storage's device.
        backend: ``"numba"`` (the hot loops compiled by numba, cached on disk
            after the first compilation) or ``"numpy"`` (the pure-numpy
            reference implementation). Defaults to ``"numba"`` when numba can
            be imported, else ``"numpy"`` (or to the package-level
            ``agv_torchrl.data.rank.DEFAULT_BACKEND`` when set). Both keep the
            same structure and return the same samples for the same random
            state; it is a speed knob, not saved in the state dict, and a
            pickled sampler whose backend is missing on load falls back to
            ``"numpy"``.

    Raises:
        ValueError: if ``alpha < 0``, ``offset`` is outside ``[0, 1]``,
            ``beta < 0``, ``eps < 0``, ``reduction`` or ``backend`` is unknown; in
            :meth:`update_priority`, for NaN, infinite or negative priorities.
        RuntimeError: when sampling an empty buffer.
        ImportError: for ``backend="numba"`` when numba cannot be imported.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
        >>> from agv_torchrl.data import RankPrioritizedSampler
        >>> sampler = RankPrioritizedSampler(100, alpha=0.6, offset=0.442, beta=0.4)
        >>> rb = TensorDictReplayBuffer(
        ...     storage=LazyTensorStorage(100),
        ...     sampler=sampler,
        ...     priority_key=("agents", "td_error"),
        ...     batch_size=8,
        ...     generator=torch.Generator().manual_seed(0),
        ... )
        >>> data = TensorDict({"obs": torch.arange(10.0).unsqueeze(-1)}, [10])
        >>> _ = rb.extend(data)
        >>> batch = rb.sample()
        >>> batch["priority_weight"].shape
        torch.Size([8])
        >>> # per-agent TD errors, reduced over the agents by "max"
        >>> batch["agents", "td_error"] = torch.rand(8, 3)
        >>> rb.update_tensordict_priority(batch)
        >>> probs = sampler.probabilities()[:10]
        >>> bool(torch.isclose(probs.sum(), torch.tensor(1.0, dtype=probs.dtype)))
        True
    """

    def __init__(
        self,
        max_capacity: int,
        alpha: float = 0.6,
        offset: float = 0.442,
        beta: float = 0.4,
        eps: float = 1e-8,
        reduction: str = "max",
        *,
        fold_threshold: int | None = None,
        device: torch.device | str | None = None,
        backend: str | None = None,
    ) -> None:
        # PrioritizedSampler.__init__ is deliberately not called: it allocates
        # the C++ sum and min trees, which this sampler does not use.
        max_capacity = int(max_capacity)
        if not 1 <= max_capacity < 2**31:
            raise ValueError(
                f"max_capacity must lie in [1, 2**31), got max_capacity={max_capacity}"
            )
        self._max_capacity = max_capacity
        self._alpha = _checked("alpha", alpha)
        self._offset = _checked("offset", offset, at_most_one=True)
        self._beta = _checked("beta", beta)
        self._eps = _checked("eps", eps)
        self.reduction = check_reduction(reduction)
        self.dtype = torch.float32
        self._max_priority_within_buffer = False
        self._device = torch.device(device) if device is not None else None
        if fold_threshold is None:
            fold_threshold = default_fold_threshold(max_capacity)
        fold_threshold = int(fold_threshold)
        if fold_threshold < 1:
            raise ValueError(f"fold_threshold must be >= 1, got fold_threshold={fold_threshold}")
        # the backend is chosen here, once: every later call goes through the order
        self._order: RankOrder = _order_class(backend)(max_capacity, fold_threshold)
        self._build_rank_table()
        self._init()

    # ------------------------------------------------------------------ setup
    def _init(self) -> None:
        """Resets all priorities (the buffer calls it through ``_empty``)."""
        self._order.reset()
        self._max_raw: float | None = None
        self._marked: Any = None
        # an update held back to be applied together with the next one (see _set_priority)
        self._pending: tuple[np.ndarray, np.ndarray] | None = None

    def _flush(self) -> None:
        """Applies the update held back by :meth:`_set_priority`, if any."""
        pending, self._pending = self._pending, None
        if pending is not None:
            self._order.set_keys(*pending)

    def _empty(self) -> None:
        self._init()

    def _build_rank_table(self) -> None:
        self._law = _LAWS[self._order.backend](self._alpha, self._max_capacity)

    # the order's state and steps, under the names the tests and debugging use
    _slot = _order_view("slot", "Per slot: -1 (empty), else the entry's key.")
    _sorted = _order_view("sorted", "The sorted array of keys, as of the last fold.")
    _stale = _order_view("stale", "Sorted positions of the stale entries of ``_sorted``.")
    _recent = _order_view("recent", "Sorted keys written since the last fold.")
    _above = _order_view("above", "Valid ``_sorted`` entries above each recent one.")
    _last_pos = _order_view("last_pos", "``_sorted`` positions of the last sample.")
    _fold = _order_view("fold", "Merges the recent set into the sorted array (O(N)).")
    _keys_at_ranks = _order_view("keys_at_ranks", "Keys, positions and origin at sorted ranks.")
    _search_sorted_array = _order_view("search", "Insertion points of sorted keys in ``_sorted``.")

    # ------------------------------------------------------------- properties
    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(max_capacity={self._max_capacity}, alpha={self._alpha}, "
            f"offset={self._offset}, beta={self._beta}, eps={self._eps}, "
            f"reduction={str.__str__(self.reduction)!r}, size={self.size})"
        )

    @property
    def size(self) -> int:
        """Number of entries that hold a priority (``N`` in the formula)."""
        self._flush()
        return self._order.n

    @property
    def backend(self) -> str:
        """``"numba"`` or ``"numpy"``: the implementation of the hot loops (see the class docs)."""
        return self._order.backend

    @property
    def max_size(self) -> int:
        return self._max_capacity

    @property
    def device(self) -> torch.device:
        """Device of the returned tensors when it is not taken from the storage."""
        return self._device if self._device is not None else torch.device("cpu")

    @property
    def alpha(self) -> float:
        """Rank exponent; setting it rebuilds the O(capacity) cumulative table."""
        return self._alpha

    @alpha.setter
    def alpha(self, value: float) -> None:
        value = _checked("alpha", value)
        if value != self._alpha:
            self._alpha = value
            self._build_rank_table()

    @property
    def offset(self) -> float:
        """Weight of the uniform component of the mixture, in ``[0, 1]``."""
        return self._offset

    @offset.setter
    def offset(self, value: float) -> None:
        self._offset = _checked("offset", value, at_most_one=True)

    @property
    def beta(self) -> float:
        """Importance-sampling exponent; anneal it by setting it (or with a ``ParameterScheduler``)."""
        return self._beta

    @beta.setter
    def beta(self, value: float) -> None:
        self._beta = _checked("beta", value)

    @property
    def default_priority(self) -> float:
        """Priority given to new entries: the largest priority seen so far (1.0 at first)."""
        return 1.0 if self._max_raw is None else self._max_raw

    def __getstate__(self) -> dict[str, Any]:
        self._flush()
        return self.__dict__.copy()

    def __setstate__(self, state: dict[str, Any]) -> None:
        state.setdefault("_pending", None)
        self.__dict__.update(state)
        if self._order.backend == "numba" and not _package.HAVE_NUMBA:
            self._order = self._order.converted(NumpyRankOrder)
            self._build_rank_table()

    def _maybe_init_from_storage(self, storage: Storage | None) -> None:
        # the parent rebuilds its trees here; priorities stay on the CPU
        return

    # ------------------------------------------------------------ write side
    def add(self, index: int | torch.Tensor) -> None:
        self._new_entries(index)

    def extend(self, index: torch.Tensor | tuple) -> None:
        self._new_entries(index)

    def mark_update(self, index: int | torch.Tensor, *, storage: Storage | None = None) -> None:
        """Gives the written slots the current maximum priority (called by the writer)."""
        self._set_priority(index, self.default_priority, storage=storage)
        # the buffer calls ``extend``/``add`` with this same object right after
        self._marked = index

    def _new_entries(self, index: Any) -> None:
        marked, self._marked = self._marked, None
        if index is marked:
            return
        self._set_priority(index, self.default_priority, storage=None)

    def reduce(self, priority: torch.Tensor) -> torch.Tensor:
        """Reduces a ``[batch, ...]`` priority to ``[batch]`` with :attr:`reduction`.

        Args:
            priority: per-entry priorities with at least one dimension; all the
                dimensions after the first one are reduced
                (:func:`~agv_torchrl.data.reductions.reduce_per_agent`).

        Returns:
            A one-dimensional tensor of length ``priority.shape[0]``.
        """
        return reduce_per_agent(priority, self.reduction)

    @torch.no_grad()
    def update_priority(
        self,
        index: int | torch.Tensor,
        priority: float | torch.Tensor,
        *,
        storage: Storage | None = None,
    ) -> None:
        """Sets the priority of the entries at ``index``; ranks are exact at the next sample.

        Args:
            index: storage indices (int, sequence or tensor; ``-1`` entries, used
                by TorchRL's ``MaxValueWriter`` for "no write", are skipped).
                For multi-dimensional storages, an ``[n, storage.ndim]`` tensor
                or a tuple of index tensors.
            priority: a number (applied to every index), a ``[n]`` tensor or a
                ``[n, ...]`` tensor reduced over its trailing dimensions with
                :attr:`reduction`. When an index appears several times, its
                last priority is kept.

        Keyword Args:
            storage: the storage (a buffer's ``update_priority`` passes its own);
                needed for multi-dimensional indices. With it, an index must
                hold an entry: an index past the filled part of the storage is
                refused (it would give an entry that does not exist a priority).
                Without it, any index within ``max_capacity`` is accepted and
                gets an entry (the sampler used on its own).

        Raises:
            ValueError: if a priority is NaN, infinite or negative, or the
                shapes of ``index`` and ``priority`` do not match.
            IndexError: if an index is outside ``[0, max_capacity)`` (other
                than ``-1``), or, with ``storage``, past its filled part.
        """
        self._set_priority(index, priority, storage=storage, filled_only=storage is not None)

    def _set_priority(
        self,
        index: int | torch.Tensor,
        priority: float | torch.Tensor,
        *,
        storage: Storage | None,
        filled_only: bool = False,
    ) -> None:
        """:meth:`update_priority`; ``filled_only=False`` also registers new entries.

        The writer's paths (``mark_update``, ``extend``, ``add``) and the sync
        with a storage filled without the sampler give new entries their
        priority through here; only :meth:`update_priority` with a storage
        checks that every index holds an entry.
        """
        idx = flat_index(index, storage)
        value = priority_values(priority, idx.shape[0], self.reduce)
        if idx.shape[0] == 0:
            return
        if filled_only:
            self._flush()  # the checks read which slots hold an entry
        # the backend's one-pass checks and keys; None: none, or a fault the checks name
        fast = self._order.prepare(idx, value, self._eps, len(storage) if filled_only else -1)
        if fast is None:
            idx, value = self._checked_update(idx, value, storage, filled_only)
            if idx.shape[0] == 0:  # only "no write" indices
                return
            idx, keys, vmax, finite = self._order.keys_of(idx, value, self._eps)
        else:
            idx, keys, vmax, finite = fast
        if idx.shape[0] == 0:  # only "no write" indices
            return
        if not finite:
            raise ValueError(
                f"priorities overflow float32 once eps is added: got {vmax}; no priority "
                "was changed"
            )
        if self._max_raw is None or vmax > self._max_raw:
            self._max_raw = vmax
        # A training step updates the sampled entries' priorities, then the
        # writer overwrites the oldest slots: the first update is held back and
        # applied with the second as one (RankOrder.combine), which walks the
        # recent set once instead of twice. Every read applies a held update
        # first, so the ranks are exact at every sample.
        if self._pending is None:
            self._pending = (idx, keys)
            return
        held, self._pending = self._pending, None
        self._order.set_keys(*self._order.combine(*held, idx, keys))

    def _checked_update(
        self, idx: np.ndarray, value: np.ndarray, storage: Storage | None, filled_only: bool
    ) -> tuple[np.ndarray, np.ndarray]:
        """The indices (without the -1 "no write" ones) and values of a valid update; raises otherwise."""
        if (idx < -1).any():
            bad = idx[idx < -1]
            raise IndexError(
                f"index {int(bad[0])} is out of range for a sampler of max_capacity="
                f"{self._max_capacity} (indices are 0..{self._max_capacity - 1}; -1 means "
                "'no write' and is skipped)"
            )
        keep = idx >= 0
        if not keep.all():
            idx, value = idx[keep], value[keep]
        if idx.shape[0] == 0:
            return idx, value
        if int(idx.max()) >= self._max_capacity:
            bad = idx[idx >= self._max_capacity]
            raise IndexError(
                f"index {int(bad[0])} is out of range for a sampler of max_capacity="
                f"{self._max_capacity} ({len(bad)} such indices)"
            )
        if filled_only:
            check_filled(idx, self._order.slot, len(storage))
        check_values(value, idx)
        return idx, value

    # ------------------------------------------------------------- read side
    def _uniform(self, n: int) -> np.ndarray:
        gen = self._rng
        if gen is None:
            u = torch.rand(n, dtype=torch.float64)
        else:
            u = torch.rand(n, dtype=torch.float64, generator=gen, device=gen.device)
        return (u if u.device.type == "cpu" else u.cpu()).numpy()

    def _permutation(self, n: int) -> np.ndarray:
        gen = self._rng
        if gen is None:
            return torch.randperm(n).numpy()
        return torch.randperm(n, generator=gen, device=gen.device).cpu().numpy()

    def _sync_with_storage(self, size: int) -> int:
        if size > self.size and size <= self._max_capacity:
            # entries written without going through the sampler: default priority
            missing = np.flatnonzero(self._order.slot[:size] == -1)
            if len(missing) == size - self.size:
                logger.debug("registering %d entries with the default priority", len(missing))
                self._set_priority(torch.from_numpy(missing), self.default_priority, storage=None)
                self._flush()
                return size
        beyond = np.flatnonzero(self._order.slot[size:] != -1)
        if size < self.size and len(beyond):
            raise RuntimeError(
                f"RankPrioritizedSampler holds priorities for slots the storage has not filled "
                f"(e.g. index {int(beyond[0]) + size}; the storage holds {size} entries): "
                "update_priority was called without storage= at an index that holds no entry"
            )
        raise RuntimeError(
            f"RankPrioritizedSampler holds {self.size} priorities but the storage holds "
            f"{size} entries; was the storage filled or emptied without its buffer?"
        )

    @torch.no_grad()
    def sample(self, storage: Storage, batch_size: int) -> tuple[torch.Tensor, dict]:
        """Draws ``batch_size`` storage indices (with replacement) and their weights.

        Returns:
            The indices and ``{"priority_weight": weights}`` (float32, max 1).

        Raises:
            RuntimeError: if the buffer is empty.
        """
        self._flush()
        size = len(storage)
        if size == 0 or self.size == 0:
            raise RuntimeError(
                "Cannot sample from an empty buffer: RankPrioritizedSampler holds no "
                "priority yet (extend the buffer first)."
            )
        n = self.size if size == self.size else self._sync_with_storage(size)
        batch_size = int(batch_size)
        u = self._uniform(2 * batch_size)
        # the ranks are drawn and resolved in increasing order (cache-friendly
        # searches), then the batch is put in a uniformly random order
        ranks, weight = self._law.sample_batch(
            u[:batch_size], u[batch_size:], n, self._offset, self._beta
        )
        slots = self._order.slots_at_ranks(ranks)
        shuffle = self._permutation(batch_size)
        index = torch.from_numpy(slots[shuffle])
        weight = torch.from_numpy(weight[shuffle])
        device = self._device
        if device is None:
            sdev = getattr(storage, "device", None)
            device = sdev if isinstance(sdev, torch.device) else None
        if device is not None and device.type != "cpu":
            index, weight = index.to(device), weight.to(device)
        if getattr(storage, "ndim", 1) > 1:
            index = torch.unravel_index(index, tuple(storage.shape))
        return index, {"priority_weight": weight}

    # ------------------------------------------------------------ inspection
    def priorities(self) -> torch.Tensor:
        """Stored priorities (``value + eps`` in float32) per slot, NaN for empty slots."""
        self._flush()
        out = np.full(self._max_capacity, np.nan, dtype=np.float32)
        slot = self._order.slot
        filled = slot != -1
        out[filled] = priorities_of(slot[filled])
        return torch.from_numpy(out)

    def probabilities(self) -> torch.Tensor:
        """Exact sampling probability of every slot (0 for empty slots), float64.

        Computed from scratch by sorting the priorities, independently of the
        incremental structure used by :meth:`sample`.
        """
        self._flush()
        out = np.zeros(self._max_capacity, dtype=np.float64)
        order = slots_of(self._order.keys_in_order())
        n = len(order)
        if n:
            out[order] = self._law.probability(np.arange(1, n + 1), n, self._offset)
        return torch.from_numpy(out)

    # ----------------------------------------------------------------- state
    def _metadata(self) -> dict[str, Any]:
        return {
            "_schema_version": _STATE_VERSION,
            "max_capacity": self._max_capacity,
            "alpha": self._alpha,
            "offset": self._offset,
            "beta": self._beta,
            "eps": self._eps,
            "reduction": str.__str__(self.reduction),
            "max_priority": self._max_raw,
        }

    def _load(self, metadata: dict[str, Any], priority: np.ndarray) -> None:
        cap = int(metadata["max_capacity"])
        if cap != self._max_capacity:
            raise RuntimeError(
                f"cannot load the state of a sampler of max_capacity={cap} into one of "
                f"max_capacity={self._max_capacity}"
            )
        priority = np.asarray(priority, dtype=np.float32).reshape(-1)
        if priority.shape[0] != cap:
            raise RuntimeError(f"expected {cap} priorities, got {priority.shape[0]}")
        self._offset = _checked("offset", metadata["offset"], at_most_one=True)
        self._beta = _checked("beta", metadata["beta"])
        self._eps = _checked("eps", metadata["eps"])
        self.reduction = check_reduction(metadata["reduction"])
        self.alpha = metadata["alpha"]
        self._init()
        self._max_raw = (
            None if metadata["max_priority"] is None else float(metadata["max_priority"])
        )
        slots = np.flatnonzero(~np.isnan(priority))
        self._order.load(slots, pack(priority[slots], slots))

    def state_dict(self) -> dict[str, Any]:
        """Configuration and per-slot priorities; the ranking is rebuilt on load."""
        state = self._metadata()
        state["priority"] = self.priorities()
        return state

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self._load(state_dict, torch.as_tensor(state_dict["priority"]).cpu().numpy())

    def dumps(self, path: str | Path) -> None:
        """Writes the sampler under the directory ``path`` (JSON metadata + a ``.npy`` file)."""
        path = Path(path).absolute()
        path.mkdir(parents=True, exist_ok=True)
        np.save(path / _PRIORITY_FILE, self.priorities().numpy())
        with open(path / _METADATA_FILE, "w") as file:
            json.dump(self._metadata(), file)

    def loads(self, path: str | Path) -> None:
        """Restores a sampler written by :meth:`dumps`."""
        path = Path(path).absolute()
        with open(path / _METADATA_FILE) as file:
            metadata = json.load(file)
        self._load(metadata, np.load(path / _PRIORITY_FILE))
