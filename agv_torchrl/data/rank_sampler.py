"""Rank-based prioritized replay for TorchRL replay buffers.

The sampler keeps an exact ranking of all stored priorities (rank 1 = largest)
and samples entry ``i`` with probability

.. math::

    P(i) = (1 - \\text{offset}) \\frac{\\text{rank}_i^{-\\alpha}}{\\sum_{k=1}^{N} k^{-\\alpha}}
           + \\frac{\\text{offset}}{N}.

See ``docs/replay.md`` for the derivation and for the data structure that keeps
the ranks exact at a cost comparable to TorchRL's C++ sum tree.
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

__all__ = ["RankPrioritizedSampler"]

logger = logging.getLogger(__name__)

#: Reductions accepted by ``RankPrioritizedSampler(reduction=...)``.
REDUCTIONS = ("max", "min", "mean", "median", "agent0")

# An ordering key packs (priority descending, slot ascending) into one int64:
# the high 32 bits hold ``_TOP - float32_bits(priority)`` (the bit pattern of
# a non-negative float32 is monotone in its value), the low 32 bits the slot.
# Sorting keys ascending therefore sorts by priority descending, ties broken
# by the smaller slot index, and every key is unique.
_SLOT_BITS = 32
_SLOT_MASK = (1 << _SLOT_BITS) - 1
_TOP = 0x7FFFFFFF

# the per-slot table holds -1 for an empty slot, else the entry's key, with
# the sign bit set while the entry sits in the recent set (a key never has
# all of its 63 low bits set, so a flagged key is never -1)
_RECENT_FLAG = np.int64(-(2**63))
_KEY_MASK = np.int64(2**63 - 1)
# positions and counts (capacity < 2**31)
_POS = np.int32
# block size of the fence over the sorted array (a power of two)
_FENCE = 16
_STATE_VERSION = 1
_METADATA_FILE = "rank_sampler_metadata.json"
_PRIORITY_FILE = "rank_sampler_priority.npy"


class _Agent0Reduction(str):
    """The ``"agent0"`` reduction name.

    It compares, hashes and serialises as the plain string ``"agent0"``. Only
    its formatting differs, so that the ``NotImplementedError`` TorchRL raises
    when its own buffers try to apply it (TorchRL only knows max, min, mean,
    median and sum) tells the user what to do instead.
    """

    def __format__(self, format_spec: str) -> str:
        return (
            "agent0 (a RankPrioritizedSampler-only reduction that TorchRL's "
            "TensorDictReplayBuffer.update_tensordict_priority/add cannot apply: "
            "pass the unreduced per-agent priorities to "
            "rb.update_priority(td['index'], td[priority_key]) instead, "
            "the sampler reduces them itself)"
        )


def _as_reduction(reduction: str) -> str:
    if reduction not in REDUCTIONS:
        raise ValueError(f"reduction must be one of {REDUCTIONS}, got reduction={reduction!r}")
    if reduction == "agent0":
        return _Agent0Reduction("agent0")
    return str(reduction)


def _check_alpha(alpha: float) -> float:
    alpha = float(alpha)
    if not (alpha >= 0 and math.isfinite(alpha)):
        raise ValueError(f"alpha must be a finite number >= 0, got alpha={alpha}")
    return alpha


def _check_offset(offset: float) -> float:
    offset = float(offset)
    if not 0.0 <= offset <= 1.0:
        raise ValueError(f"offset must lie in [0, 1], got offset={offset}")
    return offset


def _check_beta(beta: float) -> float:
    beta = float(beta)
    if not (beta >= 0 and math.isfinite(beta)):
        raise ValueError(f"beta must be a finite number >= 0, got beta={beta}")
    return beta


def _check_eps(eps: float) -> float:
    eps = float(eps)
    if not (eps >= 0 and math.isfinite(eps)):
        raise ValueError(f"eps must be a finite number >= 0, got eps={eps}")
    return eps


def _count_below(a: np.ndarray, v: np.ndarray, side: str = "left") -> np.ndarray:
    """``np.searchsorted`` returning the positions' dtype (int32 arrays stay int32)."""
    return np.searchsorted(a, v, side=side).astype(_POS, copy=False)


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


# --------------------------------------------------------------- numba kernels
# The compiled backend (``backend="numba"``): the hot loops of the numpy
# reference path, as a few plain loops over the same arrays. Compiled on first
# use and cached on disk (``cache=True``), so that only the first process on a
# machine pays the compile time. numba is optional: without it (or if it fails
# to import) the sampler uses the numpy path.
try:
    import numba as _numba
except Exception:  # ImportError, or a numba built for another numpy
    _numba = None

#: Backends accepted by ``RankPrioritizedSampler(backend=...)``.
BACKENDS = ("numba", "numpy")
#: Whether the compiled backend is available.
HAVE_NUMBA = _numba is not None
#: The backend of samplers built with ``backend=None``: ``None`` picks
#: ``"numba"`` when it is available, else ``"numpy"``; set it to force one.
DEFAULT_BACKEND: str | None = None

if _numba is not None:

    def _njit(fn):
        try:
            return _numba.njit(cache=True, nogil=True)(fn)
        except RuntimeError:  # no writable cache location: compile in every process
            return _numba.njit(nogil=True)(fn)

    # the kernels hard-code the fence's block size of 16
    assert _FENCE == 16
    _NB_FLAG = np.int64(-(2**63))
    _NB_KEY_MASK = np.int64(2**63 - 1)
    _NB_SLOT_MASK = np.int64(_SLOT_MASK)
    _NB_TOP = np.int64(_TOP)

    @_njit
    def _nb_search(sorted_, fence, keys, out):  # pragma: no cover - compiled
        """``out = searchsorted(sorted_, keys)`` through the fence ``fence[b] = sorted_[16 b + 15]``.

        Branch-free binary searches run one level at a time over all the keys,
        so that their cache misses overlap (one search alone is a chain of
        dependent loads): first in the fence, then inside the 16-entry blocks.
        """
        n, nf, k = len(sorted_), len(fence), len(keys)
        for i in range(k):
            out[i] = 0
        if n == 0:
            return
        if nf:
            length = nf
            while length > 1:
                half = length >> 1
                for i in range(k):
                    b = out[i]
                    out[i] = b + half if fence[b + half] < keys[i] else b
                length -= half
            for i in range(k):
                b = out[i]
                out[i] = 16 * (b + 1) if fence[b] < keys[i] else 16 * b
        # the answer lies in [out, out + 16] (clipped to n)
        half = 8
        while half:
            for i in range(k):
                lo = out[i]
                probe = min(lo + half - 1, n - 1)
                out[i] = lo + half if sorted_[probe] < keys[i] else lo
            half >>= 1
        for i in range(k):
            lo = out[i]
            if sorted_[min(lo, n - 1)] < keys[i]:
                lo += 1
            out[i] = min(lo, n)

    @_njit
    def _nb_gallop(a, lo, hi, x):  # pragma: no cover - compiled
        """First position in ``[lo, hi)`` of sorted ``a`` with ``a[pos] >= x`` (else ``hi``).

        Galloping from ``lo``: cheap when the answer is near ``lo``, as for
        sorted queries stepping through a sorted array.
        """
        step = 1
        top = lo
        while top < hi and a[top] < x:
            lo = top + 1
            top = lo + step
            step *= 2
        if top > hi:
            top = hi
        while lo < top:
            mid = (lo + top) >> 1
            if a[mid] < x:
                lo = mid + 1
            else:
                top = mid
        return lo

    @_njit
    def _nb_locate(
        ranks, recent, above, stale, sorted_, keys, pos, from_sorted
    ):  # pragma: no cover - compiled
        """Keys (and positions) of the entries at the sorted global ``ranks``.

        Recent entry ``j`` has rank ``j + 1 + above[j]``; the ``q``-th (0-based)
        valid entry of the sorted array sits at ``q + #{d : stale[d] - d <= q}``.
        Both increase, so each rank gallops on from the previous one; a second
        pass gathers the sorted-array keys (independent loads, which overlap).
        """
        m, nd = len(recent), len(stale)
        t, d = 0, 0
        for i in range(len(ranks)):
            r = ranks[i]
            # t = #{j : j + 1 + above[j] < r}
            if t < m and t + 1 + above[t] < r:
                lo, step = t + 1, 1
                top = lo
                while top < m and top + 1 + above[top] < r:
                    lo = top + 1
                    top = lo + step
                    step *= 2
                top = min(top, m)
                while lo < top:
                    mid = (lo + top) >> 1
                    if mid + 1 + above[mid] < r:
                        lo = mid + 1
                    else:
                        top = mid
                t = lo
            if t < m and t + 1 + above[t] == r:
                keys[i] = recent[t]
                pos[i] = t
                from_sorted[i] = False
                continue
            q = r - 1 - t
            # d = #{j : stale[j] - j <= q}
            if d < nd and stale[d] - d <= q:
                lo, step = d + 1, 1
                top = lo
                while top < nd and stale[top] - top <= q:
                    lo = top + 1
                    top = lo + step
                    step *= 2
                top = min(top, nd)
                while lo < top:
                    mid = (lo + top) >> 1
                    if stale[mid] - mid <= q:
                        lo = mid + 1
                    else:
                        top = mid
                d = lo
            pos[i] = q + d
            from_sorted[i] = True
        for i in range(len(ranks)):
            if from_sorted[i]:
                keys[i] = sorted_[pos[i]]

    @_njit
    def _nb_update(
        slot, idx, keys, cur, new_keys, sorted_, fence, stale, recent, above, last_keys, last_pos
    ):  # pragma: no cover - compiled
        """``_set_keys`` of the numpy path.

        ``cur`` is ``np.sort(slot[idx])``: the flagged (recent) keys in key
        order, then the empty slots (-1), then the sorted-array keys in key
        order; ``new_keys`` is ``np.sort(keys)``. Updates ``slot`` in place and
        returns the new stale positions, recent keys and above counts and the
        number of slots that were empty. The merges gallop over the long
        arrays and copy the runs between the (few) changes.
        """
        k, m, nd = len(idx), len(recent), len(stale)
        n_recent = 0
        while n_recent < k and cur[n_recent] < -1:
            n_recent += 1
        e = n_recent
        while e < k and cur[e] == -1:
            e += 1
        added = e - n_recent
        n_sorted = k - e
        for i in range(k):
            slot[idx[i]] = keys[i] | _NB_FLAG
        # positions of the entries turning stale: from the last sample, else searched
        pos = np.empty(n_sorted, np.int64)
        nl, j, n_miss = len(last_keys), 0, 0
        for i in range(n_sorted):
            x = cur[e + i]
            j = _nb_gallop(last_keys, j, nl, x)
            if j < nl and last_keys[j] == x:
                pos[i] = last_pos[j]
            else:
                pos[i] = -1
                n_miss += 1
        if n_miss:
            miss = np.empty(n_miss, np.int64)
            at = 0
            for i in range(n_sorted):
                if pos[i] < 0:
                    miss[at] = cur[e + i]
                    at += 1
            found = np.empty(n_miss, np.int64)
            _nb_search(sorted_, fence, miss, found)
            at = 0
            for i in range(n_sorted):
                if pos[i] < 0:
                    pos[i] = found[at]
                    at += 1
        # merge the new stale positions in; valid_above[b]: valid entries above
        # the b-th new stale entry (before it turns stale)
        new_stale = np.empty(nd + n_sorted, np.int32)
        valid_above = np.empty(n_sorted, np.int64)
        a, o = 0, 0
        for b in range(n_sorted):
            p = pos[b]
            end = _nb_gallop(stale, a, nd, p)
            for q in range(a, end):
                new_stale[o + q - a] = stale[q]
            o += end - a
            a = end
            valid_above[b] = p - a
            new_stale[o] = p
            o += 1
        for q in range(a, nd):
            new_stale[o + q - a] = stale[q]
        nd += n_sorted
        # the new keys: insertion points in the sorted array, minus the stale ones above
        ins = np.empty(k, np.int64)
        _nb_search(sorted_, fence, new_keys, ins)
        new_above = np.empty(k, np.int32)
        d = 0
        for i in range(k):
            d = _nb_gallop(new_stale, d, nd, ins[i])
            new_above[i] = ins[i] - d
        # recent set: drop the updated recent keys (cur[:n_recent], flag cleared,
        # in key order), merge the new ones in; an old recent entry loses one
        # "above" per new stale entry ranked above it (valid_above < above)
        out_m = m - n_recent + k
        out_recent = np.empty(out_m, np.int64)
        out_above = np.empty(out_m, np.int32)
        a, b, r, o, c = 0, 0, 0, 0, 0
        while True:
            xn = new_keys[b] if b < k else _NB_KEY_MASK
            xd = (cur[r] & _NB_KEY_MASK) if r < n_recent else _NB_KEY_MASK
            x = min(xn, xd)
            end = _nb_gallop(recent, a, m, x)
            for q in range(a, end):
                av = above[q]
                while c < n_sorted and valid_above[c] < av:
                    c += 1
                out_recent[o] = recent[q]
                out_above[o] = av - c
                o += 1
            a = end
            if x == _NB_KEY_MASK:
                break
            if xd < xn:
                a += 1  # recent[a] == xd: dropped
                r += 1
            else:
                out_recent[o] = xn
                out_above[o] = new_above[b]
                o += 1
                b += 1
        return new_stale, out_recent, out_above, added

    @_njit
    def _nb_keys(comp, value, eps):  # pragma: no cover - compiled
        """The update's unique slots and their keys, from ``comp = sort(index * n + position)``.

        The last position of each slot wins (as in the numpy path). Returns
        the slots (sorted), their keys, the largest kept value and whether
        every ``value + eps`` fits in float32.
        """
        n = len(comp)
        slots = np.empty(n, np.int64)
        stored = np.empty(n, np.float32)
        vmax = -np.inf
        u = 0
        for i in range(n):
            slot = comp[i] // n
            if i + 1 < n and comp[i + 1] // n == slot:
                continue
            v = value[comp[i] % n]
            vmax = max(vmax, v)
            slots[u] = slot
            stored[u] = np.float32(v + eps) + np.float32(0.0)  # -0.0 becomes +0.0
            u += 1
        bits = stored.view(np.int32)
        keys = np.empty(u, np.int64)
        finite = True
        for i in range(u):
            finite &= np.isfinite(stored[i])
            keys[i] = ((_NB_TOP - np.int64(bits[i])) << _SLOT_BITS) | slots[i]
        return slots[:u], keys, vmax, finite

    @_njit
    def _nb_fold(sorted_, stale, recent, above, out, slot):  # pragma: no cover - compiled
        """Writes the valid sorted-array entries merged with the recent ones into ``out``.

        Recent entry ``j`` goes to ``out[j + above[j]]``, the runs of valid
        entries between them are copied (the loops stay short and branch-free,
        which matters at ~30 entries per run), and the new fence
        (``out[16 b + 15]``) is read off the copied runs while they are in cache.
        """
        ns, nd, m, n_out = len(sorted_), len(stale), len(recent), len(out)
        fence = np.empty(n_out // 16, np.int64)
        s, d, o = 0, 0, 0
        nxt = stale[0] if nd else ns  # the next stale position
        for j in range(m + 1):
            target = j + above[j] if j < m else n_out
            while o < target:
                while s == nxt:
                    s += 1
                    d += 1
                    nxt = stale[d] if d < nd else ns
                cnt = min(nxt - s, target - o)
                src = sorted_[s : s + cnt]
                dst = out[o : o + cnt]
                for q in range(cnt):
                    dst[q] = src[q]
                f = o >> 4
                while 16 * f + 15 < o + cnt:
                    fence[f] = src[16 * f + 15 - o]
                    f += 1
                o += cnt
                s += cnt
            if j < m:
                out[o] = recent[j]
                slot[recent[j] & _NB_SLOT_MASK] = recent[j]
                if o & 15 == 15:
                    fence[o >> 4] = recent[j]
                o += 1
        return fence


def _as_backend(backend: str | None) -> str:
    if backend is None:
        backend = DEFAULT_BACKEND
    if backend is None:
        return "numba" if HAVE_NUMBA else "numpy"
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS} or None, got backend={backend!r}")
    if backend == "numba" and not HAVE_NUMBA:
        raise ImportError(
            "backend='numba' needs numba (pip install numba); backend='numpy' works without it"
        )
    return backend


class _RankLaw:
    """The rank weights ``k ** -alpha`` and their cumulative sums ``C(k)``.

    ``C(k) = sum_{j<=k} j ** -alpha`` is tabulated exactly (float64 cumulative
    sum) up to ``k0 = 65536`` and continued beyond by its Euler-Maclaurin
    expansion anchored at ``k0``, whose truncation error there is far below
    float64 rounding. This keeps the table small (cache-resident) whatever the
    capacity.
    """

    K0 = 1 << 16

    def __init__(self, alpha: float, kmax: int) -> None:
        self.alpha = alpha
        self.b = 1.0 - alpha
        self.k0 = min(int(kmax), self.K0)
        ranks = np.arange(1, self.k0 + 1, dtype=np.float64)
        self.table = np.cumsum(ranks**-alpha)
        self.const = float(self.table[-1]) - float(self._expansion(np.float64(self.k0)))
        self._total_n, self._total = -1, 0.0

    def _primitive(self, x: np.ndarray) -> np.ndarray:
        """``(x ** (1 - alpha) - 1) / (1 - alpha)`` (``log x`` at ``alpha = 1``), stable near 1."""
        if self.b == 0.0:
            return np.log(x)
        return np.expm1(self.b * np.log(x)) / self.b

    def _inverse_primitive(self, y: np.ndarray) -> np.ndarray:
        if self.b == 0.0:
            return np.exp(y)
        return np.exp(np.log1p(np.maximum(self.b * y, -1.0 + 1e-16)) / self.b)

    def _expansion(self, x: np.ndarray) -> np.ndarray:
        a = self.alpha
        f = x**-a
        return (
            self._primitive(x)
            + 0.5 * f
            - a * f / (12.0 * x)
            + a * (a + 1) * (a + 2) * f / (720.0 * x**3)
        )

    def cdf(self, k: np.ndarray) -> np.ndarray:
        """``C(k)`` for an int64 array ``k >= 0`` (``C(0) = 0``)."""
        small = k <= self.k0
        if small.all():
            return np.where(k > 0, self.table[np.maximum(k - 1, 0)], 0.0)
        out = np.empty(k.shape, dtype=np.float64)
        ks = k[small]
        out[small] = np.where(ks > 0, self.table[np.maximum(ks - 1, 0)], 0.0)
        out[~small] = self.const + self._expansion(k[~small].astype(np.float64))
        return out

    def total(self, n: int) -> float:
        """``C(n) = H_n``, the normaliser of the rank weights."""
        if n != self._total_n:
            self._total = float(self.cdf(np.array([n], dtype=np.int64))[0])
            self._total_n = n
        return self._total

    def draw(self, v: np.ndarray, n: int) -> np.ndarray:
        """Inverse CDF: the ranks ``k`` with ``C(k-1) < v * C(n) <= C(k)`` for sorted uniforms ``v``.

        Sorted ``v`` give sorted ranks (and cache-friendly searches).
        """
        t = v * self.total(n)
        if n <= self.k0:
            return np.searchsorted(self.table[:n], t, side="left").astype(np.int64) + 1
        # t sorted: the first ``split`` ranks are in the table, found exactly by a search
        split = int(np.searchsorted(t, self.table[-1], side="right"))
        k = np.empty(len(t), dtype=np.int64)
        k[:split] = np.searchsorted(self.table, t[:split], side="left") + 1
        if split < len(t):
            # beyond the table, C(k) ~ const + F(k + 1/2): invert, then check each guess
            tl = t[split:]
            guess = self._inverse_primitive(tl - self.const) - 0.5
            kl = np.clip(np.ceil(guess), self.k0 + 1, n).astype(np.int64)
            both = self.cdf(np.concatenate((kl, kl - 1)))
            bad = (both[: len(kl)] < tl) | (both[len(kl) :] >= tl)
            if bad.any():
                kl[bad] = self._bisect(tl[bad], n)
            k[split:] = kl
        return k

    def _bisect(self, t: np.ndarray, n: int) -> np.ndarray:
        """Smallest ``k`` in ``[1, n]`` with ``C(k) >= t`` (exact, slow path)."""
        lo = np.ones(t.shape, dtype=np.int64)
        hi = np.full(t.shape, n, dtype=np.int64)
        while (lo < hi).any():
            mid = (lo + hi) // 2
            right = self.cdf(mid) >= t
            hi = np.where(right, mid, hi)
            lo = np.where(right, lo, mid + 1)
        return lo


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
    exact after every ``update_priority`` (see ``docs/replay.md``).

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
            them here.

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
            be imported, else ``"numpy"`` (or to the module-level
            ``agv_torchrl.data.rank_sampler.DEFAULT_BACKEND`` when set). Both keep the same structure and
            return the same samples for the same random state; it is a speed
            knob, not saved in the state dict, and a pickled sampler whose
            backend is missing on load falls back to ``"numpy"``.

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
        self._alpha = _check_alpha(alpha)
        self._offset = _check_offset(offset)
        self._beta = _check_beta(beta)
        self._eps = _check_eps(eps)
        self.reduction = _as_reduction(reduction)
        self.dtype = torch.float32
        self._max_priority_within_buffer = False
        self._device = torch.device(device) if device is not None else None
        if fold_threshold is None:
            fold_threshold = max(1024, int(16 * math.sqrt(max_capacity)))
        fold_threshold = int(fold_threshold)
        if fold_threshold < 1:
            raise ValueError(f"fold_threshold must be >= 1, got fold_threshold={fold_threshold}")
        self._fold_threshold = fold_threshold
        self._backend = _as_backend(backend)
        self._build_rank_table()
        self._init()

    # ------------------------------------------------------------------ setup
    def _init(self) -> None:
        """Resets all priorities (the buffer calls it through ``_empty``)."""
        # per slot: -1 if empty, else the ordering key of its entry, with the
        # sign bit set while the entry is in the recent set (one int64 lookup)
        self._slot = np.full(self._max_capacity, -1, dtype=np.int64)
        self._n = 0
        self._max_raw: float | None = None
        # sorted array of keys (as of the last fold) and the sorted positions
        # of its stale entries
        self._sorted = np.empty(0, dtype=np.int64)
        self._fence: np.ndarray | None = None  # every _FENCE-th key, built on demand
        self._buffers: tuple[np.ndarray, ...] | None = None  # allocated by the first fold
        self._stale = np.empty(0, dtype=_POS)
        # recent entries: sorted keys, and for each the number of valid
        # entries of the sorted array that rank above it
        self._recent = np.empty(0, dtype=np.int64)
        self._above = np.empty(0, dtype=_POS)
        self._cache: tuple[np.ndarray, np.ndarray] | None = None
        # sorted-array keys and positions returned by the last sample: the
        # following update_priority finds the entries to mark stale there
        self._last_keys = np.empty(0, dtype=np.int64)
        self._last_pos = np.empty(0, dtype=_POS)
        self._marked: Any = None

    def _empty(self) -> None:
        self._init()

    def _build_rank_table(self) -> None:
        self._law = _RankLaw(self._alpha, self._max_capacity)

    # ------------------------------------------------------------- properties
    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(max_capacity={self._max_capacity}, alpha={self._alpha}, "
            f"offset={self._offset}, beta={self._beta}, eps={self._eps}, "
            f"reduction={str.__str__(self.reduction)!r}, size={self._n})"
        )

    @property
    def size(self) -> int:
        """Number of entries that hold a priority (``N`` in the formula)."""
        return self._n

    @property
    def backend(self) -> str:
        """``"numba"`` or ``"numpy"``: the implementation of the hot loops (see the class docs)."""
        return self._backend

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
        value = _check_alpha(value)
        if value != self._alpha:
            self._alpha = value
            self._build_rank_table()

    @property
    def offset(self) -> float:
        """Weight of the uniform component of the mixture, in ``[0, 1]``."""
        return self._offset

    @offset.setter
    def offset(self, value: float) -> None:
        self._offset = _check_offset(value)

    @property
    def beta(self) -> float:
        """Importance-sampling exponent; anneal it by setting it (or with a ``ParameterScheduler``)."""
        return self._beta

    @beta.setter
    def beta(self, value: float) -> None:
        self._beta = _check_beta(value)

    @property
    def default_priority(self) -> float:
        """Priority given to new entries: the largest priority seen so far (1.0 at first)."""
        return 1.0 if self._max_raw is None else self._max_raw

    def __getstate__(self) -> dict[str, Any]:
        state = super().__getstate__()
        # the fold buffers and the fence are rebuilt on demand
        state["_buffers"] = None
        state["_fence"] = None
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        backend = state.get("_backend", "numba")
        if backend == "numba" and not HAVE_NUMBA:
            backend = "numpy"
        state["_backend"] = backend
        self.__dict__.update(state)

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
        self.update_priority(index, self.default_priority, storage=storage)
        # the buffer calls ``extend``/``add`` with this same object right after
        self._marked = index

    def _new_entries(self, index: Any) -> None:
        marked, self._marked = self._marked, None
        if index is marked:
            return
        self.update_priority(index, self.default_priority)

    def reduce(self, priority: torch.Tensor) -> torch.Tensor:
        """Reduces a ``[batch, ...]`` priority to ``[batch]`` with :attr:`reduction`.

        Args:
            priority: per-entry priorities with at least one dimension; all the
                dimensions after the first one are reduced.

        Returns:
            A one-dimensional tensor of length ``priority.shape[0]``.
        """
        priority = torch.as_tensor(priority)
        if priority.ndim == 0:
            return priority.reshape(1)
        flat = priority.reshape(priority.shape[0], -1)
        if flat.shape[1] == 1:
            return flat[:, 0]
        if self.reduction == "max":
            return flat.max(dim=1).values
        if self.reduction == "min":
            return flat.min(dim=1).values
        if self.reduction == "mean":
            return flat.float().mean(dim=1) if not flat.is_floating_point() else flat.mean(dim=1)
        if self.reduction == "median":
            return flat.median(dim=1).values
        return flat[:, 0]  # agent0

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
            storage: the storage, needed only for multi-dimensional indices.

        Raises:
            ValueError: if a priority is NaN, infinite or negative, or the
                shapes of ``index`` and ``priority`` do not match.
            IndexError: if an index is outside ``[0, max_capacity)`` (other
                than ``-1``).
        """
        idx = self._flat_index(index, storage)
        n = idx.shape[0]
        value = self._priority_values(priority, n)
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
            n = idx.shape[0]
        if n == 0:
            return
        if int(idx.max()) >= self._max_capacity:
            bad = idx[idx >= self._max_capacity]
            raise IndexError(
                f"index {int(bad[0])} is out of range for a sampler of max_capacity="
                f"{self._max_capacity} ({len(bad)} such indices)"
            )
        self._check_values(value, idx)
        if self._backend == "numba":
            comp = idx * n + np.arange(n, dtype=np.int64)
            comp.sort()
            idx, keys, vmax, finite = _nb_keys(comp, np.ascontiguousarray(value), self._eps)
            if self._max_raw is None or vmax > self._max_raw:
                self._max_raw = vmax
            if not finite:
                raise ValueError(f"priorities overflow float32 once eps is added: got {vmax}")
            self._set_keys(idx, keys)
            return
        if n > 1:
            # sort by (index, position): sorted indices make the table lookups
            # cache-friendly, and the last position of each index wins
            comp = idx * n + np.arange(n, dtype=np.int64)
            comp.sort()
            pick = comp % n
            idx = comp // n
            last = np.empty(n, dtype=bool)
            last[-1] = True
            np.not_equal(idx[1:], idx[:-1], out=last[:-1])
            if not last.all():
                idx, pick = idx[last], pick[last]
            value = value[pick]
        vmax = float(value.max())
        if self._max_raw is None or vmax > self._max_raw:
            self._max_raw = vmax
        stored = (value + self._eps).astype(np.float32)
        if not np.isfinite(stored).all():
            raise ValueError(
                f"priorities overflow float32 once eps is added: got {float(value.max())}"
            )
        stored += np.float32(0.0)  # turns -0.0 into +0.0
        bits = stored.view(np.int32).astype(np.int64)
        keys = ((_TOP - bits) << _SLOT_BITS) | idx
        self._set_keys(idx, keys)

    def _flat_index(self, index: Any, storage: Storage | None) -> np.ndarray:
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

    def _priority_values(self, priority: Any, n: int) -> np.ndarray:
        p = torch.as_tensor(priority).detach()
        if p.is_complex() or p.dtype == torch.bool:
            raise TypeError(f"priority must be real, got dtype {p.dtype}")
        if p.numel() == 1 and (n != 1 or p.ndim <= 1):
            return np.full(n, float(p.reshape(())), dtype=np.float64)
        if p.ndim >= 1 and p.shape[0] == n:
            if p.ndim > 1:
                p = self.reduce(p)
        elif p.numel() == n:
            p = p.reshape(n)
        else:
            raise ValueError(
                f"priority should be a number, a [n] or a [n, ...] tensor for n={n} "
                f"indices, got a tensor of shape {tuple(p.shape)}"
            )
        return p.to("cpu", torch.float64).numpy()

    @staticmethod
    def _check_values(value: np.ndarray, idx: np.ndarray) -> None:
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

    def _search_sorted_array(self, keys: np.ndarray) -> np.ndarray:
        """Insertion points (``searchsorted``, side left) of ``keys`` in the big sorted array.

        A fence of every ``_FENCE``-th key (small enough to stay in cache)
        gives the block, then a binary search inside the blocks runs level by
        level over all the keys at once, so that their memory accesses overlap
        (a plain ``searchsorted`` waits for each key's ~20 dependent loads).
        """
        sorted_ = self._sorted
        n = len(sorted_)
        if self._backend == "numba":
            keys = np.ascontiguousarray(keys, dtype=np.int64)
            out = np.empty(len(keys), dtype=np.int64)
            _nb_search(sorted_, self._fence_array(), keys, out)
            return out.astype(_POS)
        if n < 4 * _FENCE * _FENCE:
            return _count_below(sorted_, keys)
        if self._fence is None:
            self._fence = sorted_[_FENCE - 1 :: _FENCE].copy()
        lo = np.searchsorted(self._fence, keys) * _FENCE  # answer in [lo, lo + _FENCE]
        half = _FENCE // 2
        while half:
            probe = np.minimum(lo + (half - 1), n - 1)
            lo += np.where(sorted_[probe] < keys, half, 0)
            half //= 2
        lo += sorted_[np.minimum(lo, n - 1)] < keys
        return np.minimum(lo, n).astype(_POS)

    def _fence_array(self) -> np.ndarray:
        if self._fence is None:
            self._fence = self._sorted[_FENCE - 1 :: _FENCE].copy()
        return self._fence

    def _set_keys(self, idx: np.ndarray, keys: np.ndarray) -> None:
        """Moves the (unique, sorted) slots ``idx`` to their new ``keys``."""
        if self._backend == "numba":
            idx = np.ascontiguousarray(idx, dtype=np.int64)
            keys = np.ascontiguousarray(keys, dtype=np.int64)
            # numpy's (vectorised) sorts beat numba's quicksort on these small arrays
            self._stale, self._recent, self._above, added = _nb_update(
                self._slot,
                idx,
                keys,
                np.sort(self._slot[idx]),
                np.sort(keys),
                self._sorted,
                self._fence_array(),
                self._stale,
                self._recent,
                self._above,
                self._last_keys,
                self._last_pos,
            )
            self._n += added
            self._cache = None
            if len(self._recent) > self._fold_threshold:
                self._fold()
            return
        cur = self._slot[idx]
        in_sorted = cur >= 0
        in_recent = cur < -1
        self._n += int((cur == -1).sum())
        if in_sorted.any():
            self._mark_stale(cur[in_sorted])
        drop = None
        if in_recent.any():
            drop = np.sort(np.searchsorted(self._recent, cur[in_recent] & _KEY_MASK))
        new_keys = np.sort(keys)
        ins = self._search_sorted_array(new_keys)
        above = ins - _count_below(self._stale, ins) if len(self._stale) else ins
        # ``above`` is non-decreasing in the key, so sorting both arrays keeps them aligned
        self._recent = _splice(self._recent, drop, new_keys)
        self._above = _splice(self._above, drop, above)
        self._slot[idx] = keys | _RECENT_FLAG
        self._cache = None
        if len(self._recent) > self._fold_threshold:
            self._fold()

    def _mark_stale(self, keys: np.ndarray) -> None:
        """Marks the sorted-array entries holding ``keys`` stale."""
        # sorted keys give sorted positions (and faster searches)
        keys = np.sort(keys)
        pos = np.empty(len(keys), dtype=_POS)
        found = np.zeros(len(keys), dtype=bool)
        if len(self._last_keys):
            # positions of the entries returned by the last sample are known
            j = np.minimum(np.searchsorted(self._last_keys, keys), len(self._last_keys) - 1)
            found = self._last_keys[j] == keys
            pos[found] = self._last_pos[j[found]]
        if not found.all():
            miss = ~found
            pos[miss] = self._search_sorted_array(keys[miss])
        if len(self._recent):
            # valid entries above each new stale one, before it turns stale
            valid_above = pos - _count_below(self._stale, pos) if len(self._stale) else pos
            # a recent entry loses one "above" per new stale entry ranked above it:
            # entries first[i - 1] <= j < first[i] lose i (a step function)
            first = np.searchsorted(self._above, valid_above, side="right")
            steps = np.diff(first, prepend=0, append=len(self._recent))
            self._above -= np.repeat(np.arange(len(first) + 1, dtype=_POS), steps)
        self._stale = _splice(self._stale, None, pos)

    def _fold(self) -> None:
        """Merges the recent set into the sorted array and drops its stale entries (O(N)).

        The output goes to preallocated buffers (two of them, used in turn):
        writing 8 MB into fresh memory would cost as much again in page faults.
        """
        cap = self._max_capacity
        if self._buffers is None:
            self._buffers = (
                np.empty(cap, dtype=np.int64),
                np.empty(cap, dtype=np.int64),
                np.empty(cap, dtype=bool),
            )
        first, second, mask = self._buffers
        nsorted, m = len(self._sorted), len(self._recent)
        if self._backend == "numba":
            n_out = nsorted - len(self._stale) + m
            out = (second if np.may_share_memory(self._sorted, first) else first)[:n_out]
            fence = _nb_fold(self._sorted, self._stale, self._recent, self._above, out, self._slot)
            self._reset_after_fold(out, fence)
            return
        if len(self._stale):
            valid = mask[:nsorted]
            valid[:] = True
            valid[self._stale] = False
            kept = self._sorted[valid]
        else:
            kept = self._sorted
        n_out = len(kept) + m
        out = (second if np.may_share_memory(self._sorted, first) else first)[:n_out]
        at = np.arange(m, dtype=_POS) + self._above
        rest = mask[:n_out]
        rest[:] = True
        rest[at] = False
        out[at] = self._recent
        out[rest] = kept
        self._slot[self._recent & _SLOT_MASK] = self._recent
        self._reset_after_fold(out, None)

    def _reset_after_fold(self, out: np.ndarray, fence: np.ndarray | None) -> None:
        self._sorted = out
        self._fence = fence
        self._stale = np.empty(0, dtype=_POS)
        self._recent = np.empty(0, dtype=np.int64)
        self._above = np.empty(0, dtype=_POS)
        self._last_keys = np.empty(0, dtype=np.int64)
        self._last_pos = np.empty(0, dtype=_POS)
        self._cache = None

    # ------------------------------------------------------------- read side
    def _rank_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """Global ranks of the recent entries and ``stale[j] - j`` (valid entries before each stale one)."""
        if self._cache is None:
            ranks = np.arange(1, len(self._recent) + 1, dtype=_POS) + self._above
            gaps = self._stale - np.arange(len(self._stale), dtype=_POS)
            self._cache = (ranks, gaps)
        return self._cache

    def _keys_at_ranks(self, ranks: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Keys of the entries at global ``ranks`` (1-based), their sorted-array positions and origin.

        The numba backend needs ``ranks`` sorted (as :meth:`sample` passes them).
        """
        if self._backend == "numba":
            # one forward pass over the sorted ranks
            ranks = np.ascontiguousarray(ranks, dtype=np.int64)
            keys = np.empty(len(ranks), dtype=np.int64)
            pos = np.empty(len(ranks), dtype=_POS)
            from_sorted = np.empty(len(ranks), dtype=bool)
            _nb_locate(
                ranks, self._recent, self._above, self._stale, self._sorted, keys, pos, from_sorted
            )
            return keys, pos, from_sorted
        recent_ranks, gaps = self._rank_arrays()
        ranks = ranks.astype(_POS)
        m = len(self._recent)
        if m:
            before = _count_below(recent_ranks, ranks)  # recent entries ranked above
            at = np.minimum(before, m - 1)
            is_recent = recent_ranks[at] == ranks
        else:
            before = np.zeros_like(ranks)
            at = before
            is_recent = np.zeros(ranks.shape, dtype=bool)
        if not len(self._sorted):
            return self._recent[at], at, np.zeros(ranks.shape, dtype=bool)
        # 0-based rank among the valid sorted-array entries, then skip the stale ones
        k = ranks - 1 - before
        pos = k + _count_below(gaps, k, side="right") if len(gaps) else k
        pos = np.clip(pos, 0, len(self._sorted) - 1)
        keys = np.where(is_recent, self._recent[at] if m else 0, self._sorted[pos])
        return keys, pos, ~is_recent

    def _uniform(self, n: int) -> np.ndarray:
        gen = self._rng
        if gen is None:
            u = torch.rand(n, dtype=torch.float64)
        else:
            u = torch.rand(n, dtype=torch.float64, generator=gen, device=gen.device)
        return u.cpu().numpy()

    def _permutation(self, n: int) -> np.ndarray:
        gen = self._rng
        if gen is None:
            return torch.randperm(n).numpy()
        return torch.randperm(n, generator=gen, device=gen.device).cpu().numpy()

    def _draw_ranks(self, u: np.ndarray, v: np.ndarray, n: int) -> np.ndarray:
        """Sorted ranks of ``len(u)`` draws from the mixture.

        Draw ``i`` comes from the uniform component when ``u[i] < offset``
        (rank ``floor(v[i] * n) + 1``), else from the rank weights ``k**-alpha``
        (inverse CDF at ``v[i]``). Sorting ``v`` first makes both components
        come out sorted; the caller shuffles the batch afterwards.
        """
        v = np.sort(v)
        uniform = u < self._offset
        k = self._law.draw(v[~uniform], n)
        if uniform.any():
            flat = np.minimum((v[uniform] * n).astype(np.int64) + 1, n)
            k = np.sort(np.concatenate((flat, k)), kind="stable")
        return k

    def _weights(self, ranks: np.ndarray, n: int) -> np.ndarray:
        if self._beta == 0:
            return np.ones(ranks.shape, dtype=np.float32)
        prob = self._rank_probability(ranks, n)
        # the largest weight belongs to the last rank
        pmin = self._rank_probability(np.array([n], dtype=np.int64), n)
        return ((prob / pmin) ** -self._beta).astype(np.float32)

    def _rank_probability(self, ranks: np.ndarray, n: int) -> np.ndarray:
        """``P`` of the entries at ``ranks`` among ``n``: the formula of the class docstring."""
        rank_w = ranks.astype(np.float64) ** -self._alpha
        return (1.0 - self._offset) * rank_w / self._law.total(n) + self._offset / n

    def _sync_with_storage(self, size: int) -> int:
        if size > self._n and size <= self._max_capacity:
            # entries written without going through the sampler: default priority
            missing = np.flatnonzero(self._slot[:size] == -1)
            if len(missing) == size - self._n:
                logger.debug("registering %d entries with the default priority", len(missing))
                self.update_priority(torch.from_numpy(missing), self.default_priority)
                return size
        raise RuntimeError(
            f"RankPrioritizedSampler holds {self._n} priorities but the storage holds "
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
        size = len(storage)
        if size == 0 or self._n == 0:
            raise RuntimeError(
                "Cannot sample from an empty buffer: RankPrioritizedSampler holds no "
                "priority yet (extend the buffer first)."
            )
        n = self._n if size == self._n else self._sync_with_storage(size)
        batch_size = int(batch_size)
        u = self._uniform(2 * batch_size)
        # the ranks are drawn and resolved in increasing order (cache-friendly
        # searches), then the batch is put in a uniformly random order
        ranks = self._draw_ranks(u[:batch_size], u[batch_size:], n)
        keys, pos, from_sorted = self._keys_at_ranks(ranks)
        # ranks ascending: the sorted-array keys and positions come out sorted
        self._last_keys = keys[from_sorted]
        self._last_pos = pos[from_sorted]
        shuffle = self._permutation(batch_size)
        index = torch.from_numpy((keys & _SLOT_MASK)[shuffle])
        weight = torch.from_numpy(self._weights(ranks, n)[shuffle])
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
    def _current_order(self) -> np.ndarray:
        """Slots of all entries in rank order, recomputed from scratch (O(N log N))."""
        keys = self._slot[self._slot != -1] & _KEY_MASK
        keys.sort()
        return keys & _SLOT_MASK

    def priorities(self) -> torch.Tensor:
        """Stored priorities (``value + eps`` in float32) per slot, NaN for empty slots."""
        out = np.full(self._max_capacity, np.nan, dtype=np.float32)
        filled = self._slot != -1
        bits = (_TOP - ((self._slot[filled] & _KEY_MASK) >> _SLOT_BITS)).astype(np.int32)
        out[filled] = bits.view(np.float32)
        return torch.from_numpy(out)

    def probabilities(self) -> torch.Tensor:
        """Exact sampling probability of every slot (0 for empty slots), float64.

        Computed from scratch by sorting the priorities, independently of the
        incremental structure used by :meth:`sample`.
        """
        out = np.zeros(self._max_capacity, dtype=np.float64)
        order = self._current_order()
        n = len(order)
        if n:
            out[order] = self._rank_probability(np.arange(1, n + 1), n)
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
        self._offset = _check_offset(metadata["offset"])
        self._beta = _check_beta(metadata["beta"])
        self._eps = _check_eps(metadata["eps"])
        self.reduction = _as_reduction(metadata["reduction"])
        self.alpha = metadata["alpha"]
        self._init()
        self._max_raw = (
            None if metadata["max_priority"] is None else float(metadata["max_priority"])
        )
        slots = np.flatnonzero(~np.isnan(priority))
        if len(slots):
            bits = priority[slots].view(np.int32).astype(np.int64)
            keys = ((_TOP - bits) << _SLOT_BITS) | slots
            self._sorted = np.sort(keys)
            self._slot[slots] = keys
            self._n = len(slots)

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
