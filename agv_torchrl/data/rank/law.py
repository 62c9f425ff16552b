"""The rank law: the Zipf weights ``k ** -alpha``, their normaliser and the mixture draws.

Entry ``i`` of ``N`` is drawn with probability

.. math::

    P(i) = (1 - \\text{offset}) \\frac{\\text{rank}_i^{-\\alpha}}{\\sum_{k=1}^{N} k^{-\\alpha}}
           + \\frac{\\text{offset}}{N},

a mixture of the rank (Zipf-like) distribution with the uniform one.
:class:`_RankLaw` tabulates the normaliser ``C(N) = sum_{k<=N} k ** -alpha``,
inverts ``C`` to draw ranks and evaluates ``P`` and the importance-sampling
weights ``(N P(i)) ** -beta`` (divided by their maximum).
"""

from __future__ import annotations

import numpy as np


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

    # ------------------------------------------------------- the mixture of P
    def probability(self, ranks: np.ndarray, n: int, offset: float) -> np.ndarray:
        """``P`` of the entries at ``ranks`` among ``n`` (the formula of the module docstring)."""
        rank_w = ranks.astype(np.float64) ** -self.alpha
        return (1.0 - offset) * rank_w / self.total(n) + offset / n

    def weights(self, ranks: np.ndarray, n: int, offset: float, beta: float) -> np.ndarray:
        """``(n P(i)) ** -beta`` divided by its maximum over the ``n`` entries, in float32."""
        if beta == 0:
            return np.ones(ranks.shape, dtype=np.float32)
        prob = self.probability(ranks, n, offset)
        # the largest weight belongs to the last rank
        pmin = self.probability(np.array([n], dtype=np.int64), n, offset)
        return ((prob / pmin) ** -beta).astype(np.float32)

    def mixture_ranks(self, u: np.ndarray, v: np.ndarray, n: int, offset: float) -> np.ndarray:
        """Sorted ranks of ``len(u)`` draws from the mixture.

        Draw ``i`` comes from the uniform component when ``u[i] < offset``
        (rank ``floor(v[i] * n) + 1``), else from the rank weights ``k**-alpha``
        (inverse CDF at ``v[i]``). Sorting ``v`` first makes both components
        come out sorted; the caller shuffles the batch afterwards.
        """
        v = np.sort(v)
        uniform = u < offset
        k = self.draw(v[~uniform], n)
        if uniform.any():
            flat = np.minimum((v[uniform] * n).astype(np.int64) + 1, n)
            k = np.sort(np.concatenate((flat, k)), kind="stable")
        return k

    def sample_batch(
        self, u: np.ndarray, v: np.ndarray, n: int, offset: float, beta: float
    ) -> tuple[np.ndarray, np.ndarray]:
        """Sorted ranks of ``len(u)`` mixture draws (:meth:`mixture_ranks`) and their :meth:`weights`."""
        ranks = self.mixture_ranks(u, v, n, offset)
        return ranks, self.weights(ranks, n, offset, beta)
