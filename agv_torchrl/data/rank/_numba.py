"""The numba backend: the hot loops of :class:`~agv_torchrl.data.rank.order.NumpyRankOrder`, compiled.

:class:`NumbaRankOrder` runs the same :class:`~agv_torchrl.data.rank.order.RankOrder`
(the same arrays, the same results) with a few plain loops over them, compiled
on first use and cached on disk (``cache=True``), so that only the first
process on a machine pays the compile time. numba is optional: without it (or
if it fails to import) this module still imports, :data:`HAVE_NUMBA` is
``False`` and the samplers use the numpy implementation.
"""

from __future__ import annotations

import math

import numpy as np

from agv_torchrl.data.rank.keys import FENCE, FOLD_BLOCK, POS, SLOT_BITS, SLOT_MASK, TOP
from agv_torchrl.data.rank.law import _RankLaw
from agv_torchrl.data.rank.order import RankOrder

try:
    import numba as _numba
except Exception:  # ImportError, or a numba built for another numpy
    _numba = None

__all__ = ["HAVE_NUMBA", "NumbaRankLaw", "NumbaRankOrder"]

#: Whether numba imports (the compiled backend is available).
HAVE_NUMBA = _numba is not None

if _numba is not None:

    def _njit(fn):
        try:
            return _numba.njit(cache=True, nogil=True)(fn)
        except RuntimeError:  # no writable cache location: compile in every process
            return _numba.njit(nogil=True)(fn)

    # the kernels hard-code the fence's block size and the fold's block of 16
    assert FENCE == 16 and FOLD_BLOCK == 16
    _NB_FLAG = np.int64(-(2**63))
    _NB_KEY_MASK = np.int64(2**63 - 1)
    _NB_SLOT_MASK = np.int64(SLOT_MASK)
    _NB_TOP = np.int64(TOP)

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
        """``NumpyRankOrder._move`` (the body of ``set_keys``), compiled.

        ``cur`` is ``np.sort(slot[idx])``: the flagged (recent) keys in key
        order, then the empty slots (-1), then the sorted-array keys in key
        order; ``new_keys`` is ``np.sort(keys)``. Updates ``slot`` in place and
        returns the new stale positions, recent keys and above counts and the
        number of slots that were empty. The merges scan the arrays linearly:
        with a training step's ~2000 changes in a recent set of up to
        ``fold_threshold`` entries, the runs between changes are a few entries
        long, too short for a gallop per run to pay.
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
            while j < nl and last_keys[j] < x:
                j += 1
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
            while a < nd and stale[a] < p:
                new_stale[o] = stale[a]
                o += 1
                a += 1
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
            while d < nd and new_stale[d] < ins[i]:
                d += 1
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
            while a < m and recent[a] < x:
                av = above[a]
                while c < n_sorted and valid_above[c] < av:
                    c += 1
                out_recent[o] = recent[a]
                out_above[o] = av - c
                o += 1
                a += 1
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
    def _nb_combine(idx, keys, later_idx, later_keys):  # pragma: no cover - compiled
        """``RankOrder.combine``: merges two sorted unique slot arrays, the later key winning."""
        na, nb = len(idx), len(later_idx)
        out_idx = np.empty(na + nb, np.int64)
        out_keys = np.empty(na + nb, np.int64)
        a, b, o = 0, 0, 0
        while a < na or b < nb:
            if b >= nb or (a < na and idx[a] < later_idx[b]):
                out_idx[o] = idx[a]
                out_keys[o] = keys[a]
                a += 1
            else:
                if a < na and idx[a] == later_idx[b]:
                    a += 1  # overwritten by the later update
                out_idx[o] = later_idx[b]
                out_keys[o] = later_keys[b]
                b += 1
            o += 1
        return out_idx[:o], out_keys[:o]

    @_njit
    def _nb_pack(stored, slots):  # pragma: no cover - compiled
        """:func:`~agv_torchrl.data.rank.keys.pack` of float32 ``stored``; and whether all are finite."""
        bits = stored.view(np.int32)
        keys = np.empty(len(stored), np.int64)
        finite = True
        for i in range(len(stored)):
            finite &= np.isfinite(stored[i])
            keys[i] = ((_NB_TOP - np.int64(bits[i])) << SLOT_BITS) | slots[i]
        return keys, finite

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
        keys, finite = _nb_pack(stored[:u], slots[:u])
        return slots[:u], keys, vmax, finite

    @_njit
    def _nb_order_key(idx, cap):  # pragma: no cover - compiled
        """``idx * n + position`` (``n = len(idx)``), whether every index lies in ``[-1, cap)``
        and whether the indices are already non-decreasing (then the result is sorted)."""
        n = len(idx)
        comp = np.empty(n, np.int64)
        ascending = True
        for i in range(n):
            s = idx[i]
            if s < -1 or s >= cap:
                return comp[:0], False, False
            comp[i] = s * n + i
            if i and s < idx[i - 1]:
                ascending = False
        return comp, True, ascending

    @_njit
    def _nb_prepare(comp, value, eps, slot, filled):  # pragma: no cover - compiled
        """Checks an update and builds its keys in one pass, without touching any state.

        ``comp = sort(index * n + position)`` over the update's ``n`` raw
        indices (-1: no write). Returns ``ok`` (every index in range and, with
        ``filled >= 0``, holding an entry of a storage of ``filled``; every
        value finite and non-negative), the unique slots (sorted; the last
        value of a slot wins), their keys, the largest kept value and whether
        every ``value + eps`` fits in float32.
        """
        n, cap = len(comp), len(slot)
        slots = np.empty(n, np.int64)
        stored = np.empty(n, np.float32)
        vmax = -np.inf
        ok = True
        u = 0
        for i in range(n):
            s = comp[i] // n
            if s == -1:
                continue
            v = value[comp[i] - s * n]
            if s < -1 or s >= cap or not (0.0 <= v < np.inf):
                ok = False
                break
            if i + 1 < n and comp[i + 1] // n == s:
                continue
            vmax = max(vmax, v)
            slots[u] = s
            stored[u] = np.float32(v + eps) + np.float32(0.0)  # -0.0 becomes +0.0
            u += 1
        if not ok:
            return ok, slots[:0], slots[:0], vmax, True
        if filled >= 0:
            # the gathers from the large per-slot table in a loop of their own
            # (their cache misses overlap)
            cur = np.empty(u, np.int64)
            for i in range(u):
                cur[i] = slot[slots[i]]
            for i in range(u):
                if cur[i] == -1 and slots[i] >= filled:
                    return False, slots[:0], slots[:0], vmax, True
        keys, finite = _nb_pack(stored[:u], slots[:u])
        return ok, slots[:u], keys, vmax, finite

    @_njit
    def _nb_fold(sorted_, stale, recent, above, buf, n_out, slot):  # pragma: no cover - compiled
        """Writes the valid sorted-array entries merged with the recent ones into ``buf[:n_out]``.

        Walks the breaks between runs in the order of the valid entries: valid
        entry ``q`` is ``sorted_[q + d]`` with ``d`` the stale entries skipped
        so far, and goes to ``buf[q + j]`` with ``j`` the recent entries
        written so far (recent entry ``j`` precedes valid entry ``above[j]``).
        At ~30 entries per run, what costs is the run's overhead, so the runs
        are copied in blocks of 16 that may overrun (into entries written
        later, or into the buffer's spare :data:`FOLD_BLOCK` entries), on
        unsigned indices (no negative-index checks: the copy loop vectorises);
        and a break writes ``recent[j]`` whatever its kind (a skipped stale
        entry's write is overwritten by what comes next). Returns the new fence
        ``buf[16 b + 15]``, picked up as the runs and recent entries are
        written (a strided pass over the output afterwards would read half of
        its cache lines again: ~0.2 ms of a ~1.4 ms fold at 1e6).
        """
        ns, nd, m = len(sorted_), len(stale), len(recent)
        n_valid = ns - nd
        block, ns_u = np.uint64(16), np.uint64(ns)  # unsigned against unsigned (not float)
        end = np.int64(1) << 62
        fill = recent[m - 1] if m else np.int64(0)
        nf = n_out // 16
        fence = np.empty(nf + 1, np.int64)  # + a spare entry for the breaks' writes
        q, d, j = 0, 0, 0
        while True:
            qs = np.int64(stale[d]) - d if d < nd else end
            qr = np.int64(above[j]) if j < m else end
            nxt = min(qs, qr, n_valid)
            src, dst, cnt = np.uint64(q + d), np.uint64(q + j), np.uint64(nxt - q)
            if src + cnt + block <= ns_u:
                c = np.uint64(0)
                while c < cnt:
                    for i in range(block):
                        buf[dst + c + i] = sorted_[src + c + i]
                    c += block
            else:  # a block could read past the sorted array
                for i in range(cnt):
                    buf[dst + i] = sorted_[src + i]
            # the run's fence entries (output positions 16 b + 15), final once copied
            f = dst | np.uint64(15)
            while f < dst + cnt:
                fence[f >> np.uint64(4)] = sorted_[src + f - dst]
                f += block
            q = nxt
            if qs == end and qr == end:
                break
            is_recent = qr <= qs
            p = q + j
            x = recent[j] if j < m else fill
            buf[p] = x
            # without a branch: the spare entry unless p is a fence position (a
            # stale break's entry is rewritten, fence included, by what comes next)
            fence[p >> 4 if p & 15 == 15 else nf] = x
            j += is_recent
            d += 1 - is_recent
        for i in range(m):
            slot[recent[i] & _NB_SLOT_MASK] = recent[i]
        return fence[:nf]

    @_njit
    def _nb_cdf(k, table, k0, const, alpha, b):  # pragma: no cover - compiled
        """``_RankLaw.cdf`` of one rank ``k >= 0`` (the same operations in the same order), and ``k ** -alpha``.

        The second value is NaN within the table, where it is not computed.
        """
        if k <= k0:
            return (table[k - 1] if k > 0 else 0.0), np.nan
        x = np.float64(k)
        f = x**-alpha
        prim = math.log(x) if b == 0.0 else math.expm1(b * math.log(x)) / b
        return const + (
            prim
            + 0.5 * f
            - alpha * f / (12.0 * x)
            + alpha * (alpha + 1) * (alpha + 2) * f / (720.0 * math.pow(x, 3.0))
        ), f

    @_njit
    def _nb_cdf_array(k, table, k0, const, alpha):  # pragma: no cover - compiled
        """:func:`_nb_cdf` of every rank of the int64 array ``k`` (``C(0) = 0``)."""
        b = 1.0 - alpha
        out = np.empty(len(k), np.float64)
        for i in range(len(k)):
            out[i] = _nb_cdf(k[i], table, k0, const, alpha, b)[0]
        return out

    @_njit
    def _nb_draw(t, table, k0, const, alpha, n, ranks, powers):  # pragma: no cover - compiled
        """``_RankLaw.draw`` for sorted targets ``t = v * C(n)``: ranks with ``C(k-1) < t <= C(k)``.

        Within the table, each target gallops on from the previous answer;
        beyond it, the Euler-Maclaurin inverse gives a guess ``k`` that is
        checked (and moved by one rank when rounding put it off) against ``C``.
        ``C(k-1) < t`` needs no evaluation of ``C(k-1)`` when ``t`` lies well
        above ``C(k) - k ** -alpha`` (the two evaluations differ from the exact
        sums by ~1e-16 of ``C``, the margin is 1e-9 of it) or when ``k`` was
        reached by stepping up from ``k - 1``, so the ranks are the ones the
        checks of both ``C(k)`` and ``C(k-1)`` give. ``powers[i]`` is
        ``ranks[i] ** -alpha`` where it was computed on the way, NaN elsewhere.
        """
        b = 1.0 - alpha
        top = min(n, k0)
        j = 0
        for i in range(len(t)):
            x = t[i]
            if n <= k0 or x <= table[k0 - 1]:
                j = _nb_gallop(table, j, top, x)
                ranks[i] = j + 1
                powers[i] = np.nan
                continue
            # the inverse of the primitive at t - C's constant (its exp(y) at alpha = 1)
            y = x - const
            inner = y if b == 0.0 else math.log1p(max(b * y, -1.0 + 1e-16)) / b
            guess = math.exp(inner)
            k = np.int64(math.ceil(guess - 0.5))
            k = min(max(k, k0 + 1), n)
            stepped_up = False
            c, f = np.nan, np.nan
            while k < n:
                c, f = _nb_cdf(k, table, k0, const, alpha, b)
                if c >= x:
                    break
                k += 1
                stepped_up = True
                c, f = np.nan, np.nan
            # C(k - 1) < x is known when k stepped up, or certain with the margin
            if not stepped_up and not (c == c and x - (c - f) > 1e-9 * c):
                while k > k0 + 1:
                    below, f_below = _nb_cdf(k - 1, table, k0, const, alpha, b)
                    if below < x:
                        break
                    k -= 1
                    f = f_below
            ranks[i] = k
            powers[i] = f

    @_njit
    def _nb_mixture(u, v, table, k0, const, total, alpha, n, offset, beta):  # pragma: no cover
        """``_RankLaw.mixture_ranks`` and ``weights`` in one pass: sorted ranks, their weights.

        ``v`` is sorted; draw ``i`` is uniform when ``u[i] < offset``. Both
        components come out sorted and are merged. A weight reuses the
        ``rank ** -alpha`` the draw computed, where it did (the same operation
        on the same numbers).
        """
        m = len(v)
        n_uniform = 0
        for i in range(m):
            if u[i] < offset:
                n_uniform += 1
        flat = np.empty(n_uniform, np.int64)
        t = np.empty(m - n_uniform, np.float64)
        a, c = 0, 0
        for i in range(m):
            if u[i] < offset:
                flat[a] = min(np.int64(v[i] * n) + 1, n)
                a += 1
            else:
                t[c] = v[i] * total
                c += 1
        drawn = np.empty(len(t), np.int64)
        drawn_powers = np.empty(len(t), np.float64)
        _nb_draw(t, table, k0, const, alpha, n, drawn, drawn_powers)
        ranks = np.empty(m, np.int64)
        powers = np.empty(m, np.float64)
        a, c = 0, 0
        for i in range(m):
            if c >= len(drawn) or (a < n_uniform and flat[a] <= drawn[c]):
                ranks[i] = flat[a]
                powers[i] = np.nan
                a += 1
            else:
                ranks[i] = drawn[c]
                powers[i] = drawn_powers[c]
                c += 1
        weights = np.empty(m, np.float32)
        if beta == 0:
            weights[:] = 1.0
            return ranks, weights
        pmin = (1.0 - offset) * np.float64(n) ** -alpha / total + offset / n
        for i in range(m):
            power = powers[i]
            if power != power:
                power = np.float64(ranks[i]) ** -alpha
            prob = (1.0 - offset) * power / total + offset / n
            weights[i] = (prob / pmin) ** -beta
        return ranks, weights


class NumbaRankOrder(RankOrder):
    """The numba-compiled twin of :class:`~agv_torchrl.data.rank.order.NumpyRankOrder`.

    Same state, same results (the kernels above); needs numba to run.
    """

    backend = "numba"

    def keys_of(
        self, idx: np.ndarray, value: np.ndarray, eps: float
    ) -> tuple[np.ndarray, np.ndarray, float, bool]:
        n = idx.shape[0]
        comp = idx * n + np.arange(n, dtype=np.int64)
        comp.sort()
        return _nb_keys(comp, np.ascontiguousarray(value), eps)

    def combine(
        self, idx: np.ndarray, keys: np.ndarray, later_idx: np.ndarray, later_keys: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        return _nb_combine(
            np.ascontiguousarray(idx, dtype=np.int64),
            np.ascontiguousarray(keys, dtype=np.int64),
            np.ascontiguousarray(later_idx, dtype=np.int64),
            np.ascontiguousarray(later_keys, dtype=np.int64),
        )

    def search(self, keys: np.ndarray) -> np.ndarray:
        keys = np.ascontiguousarray(keys, dtype=np.int64)
        out = np.empty(len(keys), dtype=np.int64)
        _nb_search(self.sorted, self.fence_array(), keys, out)
        return out.astype(POS)

    def prepare(
        self, idx: np.ndarray, value: np.ndarray, eps: float, filled: int
    ) -> tuple[np.ndarray, np.ndarray, float, bool] | None:
        # too many to pack as index * n + position, or out of range: the checks name it
        if idx.shape[0] >= 2**31:
            return None
        comp, in_range, ascending = _nb_order_key(np.ascontiguousarray(idx), len(self.slot))
        if not in_range:
            return None
        if not ascending:  # (the writer's slots usually are)
            comp.sort()  # numpy's (vectorised) sorts beat numba's quicksort on these small arrays
        ok, slots, keys, vmax, finite = _nb_prepare(
            comp, np.ascontiguousarray(value, dtype=np.float64), eps, self.slot, filled
        )
        if not ok:
            return None
        return slots, keys, vmax, finite

    def _move(self, idx: np.ndarray, keys: np.ndarray) -> None:
        idx = np.ascontiguousarray(idx, dtype=np.int64)
        keys = np.ascontiguousarray(keys, dtype=np.int64)
        self.stale, self.recent, self.above, added = _nb_update(
            self.slot,
            idx,
            keys,
            np.sort(self.slot[idx]),
            np.sort(keys),
            self.sorted,
            self.fence_array(),
            self.stale,
            self.recent,
            self.above,
            self.last_keys,
            self.last_pos,
        )
        self.n += added

    def _merge(self, buf: np.ndarray, n_out: int, mask: np.ndarray) -> np.ndarray:
        return _nb_fold(self.sorted, self.stale, self.recent, self.above, buf, n_out, self.slot)

    def keys_at_ranks(self, ranks: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        # one forward pass over the sorted ranks
        ranks = np.ascontiguousarray(ranks, dtype=np.int64)
        keys = np.empty(len(ranks), dtype=np.int64)
        pos = np.empty(len(ranks), dtype=POS)
        from_sorted = np.empty(len(ranks), dtype=bool)
        _nb_locate(ranks, self.recent, self.above, self.stale, self.sorted, keys, pos, from_sorted)
        return keys, pos, from_sorted


class NumbaRankLaw(_RankLaw):
    """:class:`~agv_torchrl.data.rank.law._RankLaw` whose batch of draws is one compiled pass.

    Same formulas, evaluated in the same order, as the numpy law's
    :meth:`~agv_torchrl.data.rank.law._RankLaw.sample_batch`. Beyond the table
    ``C`` is evaluated by the compiled :func:`_nb_cdf` here too (:meth:`cdf`,
    :meth:`~agv_torchrl.data.rank.law._RankLaw.total`): NumPy's SIMD ``log``,
    ``expm1`` and ``**`` may differ from the C library's in the last bit (they do
    on AVX-512 CPUs), and the draw must be the exact inverse of the law's own ``C``.
    """

    def cdf(self, k: np.ndarray) -> np.ndarray:
        """``C(k)`` for an int64 array ``k >= 0``, by the operations the compiled draw uses."""
        k = np.ascontiguousarray(k, dtype=np.int64)
        flat = _nb_cdf_array(k.ravel(), self.table, self.k0, self.const, self.alpha)
        return flat.reshape(k.shape)

    def sample_batch(
        self, u: np.ndarray, v: np.ndarray, n: int, offset: float, beta: float
    ) -> tuple[np.ndarray, np.ndarray]:
        return _nb_mixture(
            np.ascontiguousarray(u),
            np.sort(v),
            self.table,
            self.k0,
            self.const,
            self.total(n),
            self.alpha,
            n,
            float(offset),
            float(beta),
        )
