"""Tests of the rank-based prioritized sampler."""

from __future__ import annotations

import doctest
import io
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import (
    LazyTensorStorage,
    ListStorage,
    PrioritizedSampler,
    ReplayBuffer,
    TensorDictReplayBuffer,
)
from torchrl.data.replay_buffers.scheduler import LinearScheduler

from agv_torchrl.data import RankPrioritizedSampler, rank
from agv_torchrl.data.rank import HAVE_NUMBA
from agv_torchrl.data.rank._numba import NumbaRankLaw
from agv_torchrl.data.rank.inputs import priority_values
from agv_torchrl.data.rank.law import _RankLaw
from agv_torchrl.data.reductions import reduce_per_agent

DOCS = Path(__file__).resolve().parents[2] / "docs" / "replay.md"

NEEDS_NUMBA = pytest.mark.skipif(not HAVE_NUMBA, reason="numba is not installed")
BACKENDS = ["numpy", pytest.param("numba", marks=NEEDS_NUMBA)]
LAWS = [_RankLaw, pytest.param(NumbaRankLaw, marks=NEEDS_NUMBA)]


def expected_probabilities(priority: np.ndarray, alpha: float, offset: float) -> np.ndarray:
    """The issue's formula, computed independently of the sampler."""
    n = len(priority)
    # rank 1 = largest priority, ties broken by the smaller index
    order = np.lexsort((np.arange(n), -priority))
    rank = np.empty(n, dtype=np.int64)
    rank[order] = np.arange(1, n + 1)
    zipf = np.arange(1, n + 1, dtype=np.float64) ** -alpha
    return (1 - offset) * rank.astype(np.float64) ** -alpha / zipf.sum() + offset / n


def expected_weights(prob: np.ndarray, beta: float) -> np.ndarray:
    w = (len(prob) * prob) ** -beta
    return w / w.max()


def filled_storage(n: int) -> LazyTensorStorage:
    storage = LazyTensorStorage(n)
    storage.set(torch.arange(n), TensorDict({"obs": torch.arange(n, dtype=torch.float32)}, [n]))
    return storage


def chi_square(counts: np.ndarray, prob: np.ndarray) -> float:
    expected = counts.sum() * prob
    return float(((counts - expected) ** 2 / expected).sum())


def chi_square_bound(df: int) -> float:
    # mean df, standard deviation sqrt(2 df): 6 deviations, a 1e-6-ish false alarm rate
    return df + 6 * np.sqrt(2 * df)


def make_sampler(n: int, seed: int = 0, **kwargs) -> RankPrioritizedSampler:
    sampler = RankPrioritizedSampler(n, **kwargs)
    sampler._rng = torch.Generator().manual_seed(seed)
    return sampler


class TestRankLaw:
    @pytest.mark.parametrize("alpha", [0.0, 0.6, 1.0, 1.7])
    def test_cdf_matches_direct_sums_beyond_the_table(self, alpha):
        kmax = 200_000
        law = _RankLaw(alpha, kmax)
        direct = np.cumsum(np.arange(1, kmax + 1, dtype=np.float64) ** -alpha)
        k = np.array([1, 2, 1000, law.k0, law.k0 + 1, 123_457, kmax], dtype=np.int64)
        np.testing.assert_allclose(law.cdf(k), direct[k - 1], rtol=1e-12)
        assert law.cdf(np.array([0]))[0] == 0.0

    @pytest.mark.parametrize("cls", LAWS)
    @pytest.mark.parametrize("alpha", [0.0, 0.6, 1.0, 1.7])
    @pytest.mark.parametrize("n", [7, 65_536, 150_000])
    def test_draw_is_the_exact_inverse_cdf(self, cls, alpha, n):
        law = cls(alpha, 150_000)
        rng = np.random.default_rng(0)
        v = rng.random(4000)
        v[:3] = [0.0, 0.5, 1 - 1e-16]
        # targets on and next to C(k) and C(k - 1), where the checks decide the rank
        k = rng.integers(1, n + 1, 200)
        edges = np.concatenate((law.cdf(k), law.cdf(k - 1))) / law.total(n)
        v = np.concatenate((v, edges, np.nextafter(edges, 0.0), np.nextafter(edges, 1.0)))
        v = np.clip(v, 0.0, 1 - 1e-16)
        v.sort()
        # the rank component alone (offset 0): the draws through the batch path
        k, _ = law.sample_batch(np.ones_like(v), v, n, 0.0, 0.0)
        t = v * law.total(n)
        assert k.min() >= 1 and k.max() <= n
        assert (law.cdf(k) >= t).all()
        # C(k-1) < t, except for t = 0 exactly, which belongs to rank 1
        assert ((law.cdf(k - 1) < t) | ((k == 1) & (t == 0))).all()

    @NEEDS_NUMBA
    @pytest.mark.parametrize("alpha", [0.0, 0.6, 1.0, 1.7])
    def test_numba_cdf_is_the_numpy_cdf_to_the_last_bits(self, alpha):
        # the compiled C beyond the table uses the C library's log/expm1/pow, NumPy
        # its SIMD ones (they differ in the last bit on AVX-512 CPUs): a few ulps apart
        reference, compiled = _RankLaw(alpha, 1_000_000), NumbaRankLaw(alpha, 1_000_000)
        k = np.concatenate((np.arange(0, 70_000, 7), np.arange(70_000, 1_000_001, 997)))
        expect, got = reference.cdf(k), compiled.cdf(k)
        assert got.dtype == np.float64 and got.shape == k.shape
        np.testing.assert_array_equal(got[k <= reference.k0], expect[k <= reference.k0])
        np.testing.assert_allclose(got, expect, rtol=8 * np.finfo(np.float64).eps, atol=0)
        assert compiled.cdf(k[:10].reshape(5, 2)).shape == (5, 2)

    @NEEDS_NUMBA
    @pytest.mark.parametrize("alpha", [0.0, 0.6, 1.0, 1.7])
    @pytest.mark.parametrize("n", [7, 65_536, 1_000_000])
    @pytest.mark.parametrize("offset,beta", [(0.442, 0.4), (0.0, 0.0), (1.0, 1.0), (0.3, 0.5)])
    def test_numba_law_is_the_twin_of_the_numpy_law(self, alpha, n, offset, beta):
        # the compiled batch gives the very same ranks and weights
        reference, compiled = _RankLaw(alpha, 1_000_000), NumbaRankLaw(alpha, 1_000_000)
        rng = np.random.default_rng(n)
        for _ in range(3):
            u, v = rng.random(2048), rng.random(2048)
            ranks, weights = compiled.sample_batch(u, v, n, offset, beta)
            expect_ranks, expect_weights = reference.sample_batch(u, v, n, offset, beta)
            np.testing.assert_array_equal(ranks, expect_ranks)
            np.testing.assert_array_equal(weights, expect_weights)
            assert weights.dtype == np.float32 and (np.diff(ranks) >= 0).all()


class TestRankPrioritizedSampler:
    @pytest.fixture(autouse=True, params=BACKENDS)
    def backend(self, request, monkeypatch):
        """Runs every test with both backends (the module-level default)."""
        monkeypatch.setattr(rank, "DEFAULT_BACKEND", request.param)
        assert RankPrioritizedSampler(4).backend == request.param
        return request.param

    # ------------------------------------------------------------ distribution
    @pytest.mark.parametrize(
        "alpha,offset", [(0.6, 0.442), (1.0, 0.0), (0.0, 0.3), (2.0, 0.1), (0.6, 1.0), (0.3, 0.9)]
    )
    def test_empirical_distribution_matches_formula(self, alpha, offset):
        n, draws = 40, 200_000
        rng = np.random.default_rng(1)
        priority = rng.random(n)
        sampler = make_sampler(n, alpha=alpha, offset=offset)
        sampler.update_priority(torch.arange(n), torch.from_numpy(priority))
        index, _ = sampler.sample(filled_storage(n), draws)
        counts = np.bincount(index.numpy(), minlength=n)
        prob = expected_probabilities(priority.astype(np.float32) + 1e-8, alpha, offset)
        assert chi_square(counts, prob) < chi_square_bound(n - 1)
        assert 0.5 * np.abs(counts / draws - prob).sum() < 0.01

    def test_distribution_detects_a_wrong_formula(self):
        # guards the statistical test above: the rank formula is far from the
        # proportional one the same draws would follow under TorchRL's PER
        n, draws = 40, 200_000
        priority = np.random.default_rng(1).random(n)
        sampler = make_sampler(n)
        sampler.update_priority(torch.arange(n), torch.from_numpy(priority))
        counts = np.bincount(sampler.sample(filled_storage(n), draws)[0].numpy(), minlength=n)
        proportional = priority**0.6 / (priority**0.6).sum()
        assert chi_square(counts, proportional) > 10 * chi_square_bound(n - 1)

    @pytest.mark.parametrize("alpha,offset", [(0.6, 0.442), (1.5, 0.05)])
    def test_distribution_after_many_updates_and_folds(self, alpha, offset):
        n = 300
        rng = np.random.default_rng(2)
        sampler = make_sampler(n, alpha=alpha, offset=offset, fold_threshold=50)
        storage = filled_storage(n)
        sampler.update_priority(torch.arange(n), torch.from_numpy(rng.random(n)))
        for _ in range(40):
            index, _ = sampler.sample(storage, 64)
            sampler.update_priority(index, torch.from_numpy(rng.random(64)))
        priority = sampler.priorities().numpy().astype(np.float64)
        prob = expected_probabilities(priority, alpha, offset)
        np.testing.assert_allclose(sampler.probabilities().numpy(), prob, rtol=1e-9)
        draws = 300_000
        counts = np.bincount(sampler.sample(storage, draws)[0].numpy(), minlength=n)
        assert chi_square(counts, prob) < chi_square_bound(n - 1)

    @pytest.mark.parametrize("alpha,offset", [(0.0, 0.442), (0.6, 1.0)])
    def test_uniform_special_cases(self, alpha, offset):
        n = 25
        sampler = make_sampler(n, alpha=alpha, offset=offset)
        sampler.update_priority(torch.arange(n), torch.rand(n))
        np.testing.assert_allclose(sampler.probabilities().numpy(), 1 / n)
        _, info = sampler.sample(filled_storage(n), 100)
        torch.testing.assert_close(info["priority_weight"], torch.ones(100))

    @pytest.mark.parametrize("seed", range(4))
    def test_ranks_exact_after_every_update(self, seed):
        # the entry at every global rank equals a from-scratch sort, through
        # updates of sorted and recent entries, new entries, ties and folds
        rng = np.random.default_rng(seed)
        cap = int(rng.integers(50, 400))
        sampler = make_sampler(cap, seed=seed, fold_threshold=int(rng.integers(1, 60)))
        storage = filled_storage(cap)
        for step in range(60):
            k = int(rng.integers(1, 50))
            if step % 3 == 2 and sampler.size:
                index = sampler.sample(storage, k)[0] if sampler.size == cap else None
            else:
                index = None
            if index is None:
                index = torch.from_numpy(rng.integers(0, cap, k))
            values = rng.integers(0, 4, len(index)) if step % 4 == 0 else rng.random(len(index))
            sampler.update_priority(index, torch.from_numpy(values.astype(np.float64)))
            keys = sampler._slot[sampler._slot != -1] & (2**63 - 1)
            expect = np.sort(keys)
            got, _, _ = sampler._keys_at_ranks(np.arange(1, sampler.size + 1))
            np.testing.assert_array_equal(got, expect)

    def test_ranks_exact_with_a_large_sorted_array(self):
        # large enough for the fenced search of the sorted array, with ties
        rng = np.random.default_rng(7)
        cap = 3001
        sampler = make_sampler(cap, fold_threshold=400)
        storage = filled_storage(cap)
        sampler.update_priority(torch.arange(cap), torch.from_numpy(rng.integers(0, 5, cap) * 1.0))
        sampler._fold()
        keys = np.sort(rng.integers(-5, 2**63 - 5, 500))
        keys[:2] = [sampler._sorted[0], sampler._sorted[-1] + 1]
        np.testing.assert_array_equal(
            sampler._search_sorted_array(np.sort(keys)),
            np.searchsorted(sampler._sorted, np.sort(keys)),
        )
        for step in range(20):
            index = (
                sampler.sample(storage, 200)[0]
                if step % 2
                else torch.from_numpy(rng.integers(0, cap, 200))
            )
            sampler.update_priority(index, torch.from_numpy(rng.random(200)))
            expect = np.sort(sampler._slot[sampler._slot != -1] & (2**63 - 1))
            got, _, _ = sampler._keys_at_ranks(np.arange(1, cap + 1))
            np.testing.assert_array_equal(got, expect)

    def test_rank_one_follows_each_update(self):
        # alpha = 50, offset = 0: rank 1 gets all the mass (2**-50 for rank 2)
        n = 200
        rng = np.random.default_rng(3)
        sampler = make_sampler(n, alpha=50.0, offset=0.0, fold_threshold=16)
        storage = filled_storage(n)
        priority = rng.random(n)
        sampler.update_priority(torch.arange(n), torch.from_numpy(priority))
        for _ in range(30):
            index = torch.from_numpy(rng.choice(n, 10, replace=False))
            values = rng.random(10) * 1.2
            sampler.update_priority(index, torch.from_numpy(values))
            priority[index.numpy()] = values
            sampled, _ = sampler.sample(storage, 50)
            assert (sampled == int(np.argmax(priority))).all()

    def test_update_changes_order(self):
        n = 10
        sampler = make_sampler(n, alpha=0.6, offset=0.442)
        sampler.update_priority(torch.arange(n), torch.linspace(1.0, 0.1, n))
        before = sampler.probabilities()
        assert int(before.argmax()) == 0
        sampler.update_priority(torch.tensor([7]), torch.tensor([5.0]))
        after = sampler.probabilities()
        assert int(after.argmax()) == 7
        assert after[7] == pytest.approx(float(before[0]))
        # slot 0 is now second, the others below 7 move down one rank
        assert after[0] == pytest.approx(float(before[1]))
        assert after[6] == pytest.approx(float(before[7]))

    def test_ties_broken_by_smaller_index_and_last_duplicate_wins(self):
        n = 6
        sampler = make_sampler(n)
        sampler.update_priority(torch.tensor([4, 2, 5, 2]), torch.tensor([1.0, 1.0, 3.0, 0.5]))
        prob = sampler.probabilities().numpy()
        # 5 (3.0) > 4 (1.0) > 2 (0.5, its last value)
        assert prob[5] > prob[4] > prob[2] > 0
        assert prob[[0, 1, 3]].sum() == 0
        sampler.update_priority(torch.tensor([3, 1]), 1.0)
        prob = sampler.probabilities().numpy()
        assert prob[1] > prob[3] > prob[4] > prob[2]

    # ----------------------------------------------------------------- weights
    @pytest.mark.parametrize("beta", [0.0, 0.4, 1.0])
    def test_weights_follow_formula(self, beta):
        n = 30
        priority = np.random.default_rng(4).random(n)
        sampler = make_sampler(n, beta=beta)
        sampler.update_priority(torch.arange(n), torch.from_numpy(priority))
        index, info = sampler.sample(filled_storage(n), 500)
        prob = expected_probabilities(priority.astype(np.float32) + 1e-8, 0.6, 0.442)
        expect = expected_weights(prob, beta)[index.numpy()]
        np.testing.assert_allclose(info["priority_weight"].numpy(), expect, rtol=1e-5)
        assert info["priority_weight"].dtype == torch.float32
        assert float(info["priority_weight"].max()) <= 1.0

    def test_beta_annealing(self):
        n = 20
        sampler = make_sampler(n, beta=0.4)
        sampler.update_priority(torch.arange(n), torch.rand(n))
        storage = filled_storage(n)
        rb = ReplayBuffer(storage=storage, sampler=sampler)
        scheduler = LinearScheduler(rb, param_name="beta", final_value=1.0, num_steps=4)
        for _ in range(4):
            scheduler.step()
        assert sampler.beta == pytest.approx(1.0)
        sampler.beta = 0.0
        _, info = sampler.sample(storage, 50)
        torch.testing.assert_close(info["priority_weight"], torch.ones(50))

    # ----------------------------------------------------------- torchrl wiring
    def test_is_a_torchrl_prioritized_sampler(self):
        assert isinstance(RankPrioritizedSampler(4), PrioritizedSampler)

    def test_new_entries_get_max_priority_and_wrap_around(self):
        n = 8
        sampler = RankPrioritizedSampler(n)
        rb = TensorDictReplayBuffer(storage=LazyTensorStorage(n), sampler=sampler, batch_size=4)
        data = TensorDict({"obs": torch.zeros(n, 1), "td_error": torch.arange(1.0, 9.0)}, [n])
        rb.extend(data)
        np.testing.assert_allclose(sampler.priorities().numpy(), np.arange(1.0, 9.0), rtol=1e-6)
        assert sampler.default_priority == pytest.approx(8.0)
        # three more entries without priority: slots 0-2 are overwritten and
        # take the maximum priority seen so far (ties: smaller slot first)
        rb.extend(TensorDict({"obs": torch.ones(3, 1)}, [3]))
        prio = sampler.priorities().numpy()
        np.testing.assert_allclose(prio[:3], 8.0, rtol=1e-6)
        prob = sampler.probabilities().numpy()
        assert prob[0] > prob[1] > prob[2] > prob[7] > prob[6]
        # with a priority in the data, the overwritten slots take that one
        rb.extend(TensorDict({"obs": torch.ones(2, 1), "td_error": torch.tensor([0.5, 9.0])}, [2]))
        np.testing.assert_allclose(sampler.priorities().numpy()[3:5], [0.5, 9.0], rtol=1e-6)
        assert sampler.size == n

    def test_add_gives_the_current_maximum(self):
        sampler = RankPrioritizedSampler(5)
        rb = ReplayBuffer(storage=ListStorage(5), sampler=sampler)
        rb.add(torch.zeros(2))
        rb.update_priority(torch.tensor([0]), torch.tensor([3.0]))
        rb.add(torch.zeros(2))
        np.testing.assert_allclose(sampler.priorities().numpy()[:2], [3.0, 3.0], rtol=1e-6)
        assert rb.sample(4).shape == (4, 2)

    @pytest.mark.parametrize(
        "reduction,reduce",
        [
            ("max", lambda x: x.max(1).values),
            ("min", lambda x: x.min(1).values),
            ("mean", lambda x: x.mean(1)),
            ("median", lambda x: x.median(1).values),
        ],
    )
    def test_nested_per_agent_priority_through_update_tensordict_priority(self, reduction, reduce):
        n, batch, n_agents = 16, 6, 3
        sampler = RankPrioritizedSampler(n, reduction=reduction)
        rb = TensorDictReplayBuffer(
            storage=LazyTensorStorage(n),
            sampler=sampler,
            priority_key=("agents", "td_error"),
            batch_size=batch,
            generator=torch.Generator().manual_seed(0),
        )
        rb.extend(TensorDict({"obs": torch.zeros(n, 2)}, [n]))
        td = rb.sample()
        # away from 0, so that eps = 1e-8 stays within the relative tolerance below
        td_error = torch.rand(batch, n_agents, generator=torch.Generator().manual_seed(1)) + 0.1
        td["agents"] = TensorDict({"td_error": td_error}, [batch, n_agents])
        rb.update_tensordict_priority(td)
        index, expected = td["index"].numpy(), reduce(td_error).numpy()
        last = {int(i): float(v) for i, v in zip(index, expected, strict=True)}
        got = sampler.priorities().numpy()
        for i, v in last.items():
            assert got[i] == pytest.approx(v, rel=1e-6)
        # the other entries kept the initial (max) priority
        others = np.setdiff1d(np.arange(n), index)
        np.testing.assert_allclose(got[others], 1.0, rtol=1e-6)

    def test_agent0_reduction(self):
        n, n_agents = 10, 4
        sampler = RankPrioritizedSampler(n, reduction="agent0")
        rb = TensorDictReplayBuffer(
            storage=LazyTensorStorage(n),
            sampler=sampler,
            priority_key=("agents", "td_error"),
            batch_size=5,
        )
        td_error = torch.rand(n, n_agents) + 0.1  # away from 0: eps is within rtol
        data = TensorDict(
            {"obs": torch.zeros(n, 2), "agents": TensorDict({"td_error": td_error}, [n, n_agents])},
            [n],
        )
        rb.extend(data)  # the buffer hands the unreduced [n, n_agents] values over
        np.testing.assert_allclose(sampler.priorities().numpy(), td_error[:, 0].numpy(), rtol=1e-6)
        td = rb.sample()
        new = torch.rand(5, n_agents) + 2
        rb.update_priority(td["index"], new)
        last = dict(zip(td["index"].tolist(), new[:, 0].tolist(), strict=True))
        for i, v in last.items():
            assert float(sampler.priorities()[i]) == pytest.approx(v, rel=1e-6)
        # TorchRL's own reduction does not know agent0 (make_replay_buffer's buffer does)
        td["agents", "td_error"] = new
        with pytest.raises(NotImplementedError, match="agent0"):
            rb.update_tensordict_priority(td)
        assert sampler.reduction == "agent0"

    def test_priority_weight_reaches_the_sample(self):
        n = 12
        sampler = RankPrioritizedSampler(n, beta=1.0)
        rb = TensorDictReplayBuffer(
            storage=LazyTensorStorage(n),
            sampler=sampler,
            batch_size=64,
            generator=torch.Generator().manual_seed(0),
        )
        rb.extend(TensorDict({"obs": torch.zeros(n, 1), "td_error": torch.rand(n)}, [n]))
        td = rb.sample()
        prob = sampler.probabilities().numpy()
        expect = expected_weights(prob, 1.0)[td["index"].numpy()]
        np.testing.assert_allclose(td["priority_weight"].numpy(), expect, rtol=1e-5)

    def test_prefilled_storage_gets_default_priorities(self):
        storage = filled_storage(7)
        sampler = RankPrioritizedSampler(7)
        TensorDictReplayBuffer(storage=storage, sampler=sampler)
        assert sampler.size == 7
        np.testing.assert_allclose(sampler.probabilities().sum(), 1.0)

    def test_multidimensional_storage(self):
        sampler = RankPrioritizedSampler(12)
        rb = TensorDictReplayBuffer(
            storage=LazyTensorStorage(12, ndim=2), sampler=sampler, batch_size=32
        )
        rb.extend(TensorDict({"obs": torch.randn(3, 4)}, [3, 4]))
        td = rb.sample()
        assert td["index"].shape == (32, 2)
        td["td_error"] = torch.rand(32)
        rb.update_tensordict_priority(td)
        assert sampler.size == 12

    # -------------------------------------------------------------- randomness
    def test_uses_the_buffer_generator_not_the_global_rng(self):
        def run(seed):
            sampler = RankPrioritizedSampler(50)
            rb = TensorDictReplayBuffer(
                storage=LazyTensorStorage(50),
                sampler=sampler,
                batch_size=20,
                generator=torch.Generator().manual_seed(seed),
            )
            rb.extend(TensorDict({"obs": torch.zeros(50, 1), "td_error": torch.rand(50)}, [50]))
            torch.manual_seed(123)
            state = torch.random.get_rng_state()
            idx = rb.sample()["index"]
            assert torch.equal(torch.random.get_rng_state(), state)
            return idx

        torch.manual_seed(0)
        first = run(5)
        torch.manual_seed(0)
        assert torch.equal(first, run(5))
        torch.manual_seed(0)
        assert not torch.equal(first, run(6))

    # ------------------------------------------------------------------ state
    def _trained(self, n: int = 64) -> tuple[RankPrioritizedSampler, LazyTensorStorage]:
        sampler = make_sampler(n, fold_threshold=20, alpha=0.7, offset=0.3, beta=0.5)
        storage = filled_storage(n)
        sampler.update_priority(torch.arange(n), torch.rand(n))
        for _ in range(10):
            index, _ = sampler.sample(storage, 16)
            sampler.update_priority(index, torch.rand(16))
        sampler._fold()
        sampler.update_priority(torch.tensor([3, 5, 60]), torch.rand(3))
        assert len(sampler._recent) == 3  # the round trip must cover an unfolded state
        return sampler, storage

    @staticmethod
    def _same_distribution(a: RankPrioritizedSampler, b: RankPrioritizedSampler, storage) -> None:
        torch.testing.assert_close(a.probabilities(), b.probabilities())
        torch.testing.assert_close(a.priorities(), b.priorities(), equal_nan=True)
        assert (a.alpha, a.offset, a.beta, a.default_priority) == (
            b.alpha,
            b.offset,
            b.beta,
            b.default_priority,
        )
        a._rng = torch.Generator().manual_seed(9)
        b._rng = torch.Generator().manual_seed(9)
        ia, wa = a.sample(storage, 200)
        ib, wb = b.sample(storage, 200)
        assert torch.equal(ia, ib)
        torch.testing.assert_close(wa["priority_weight"], wb["priority_weight"])

    def test_state_dict_round_trip(self):
        sampler, storage = self._trained()
        buffer = io.BytesIO()
        torch.save(sampler.state_dict(), buffer)  # as in a checkpoint
        buffer.seek(0)
        restored = RankPrioritizedSampler(64)
        restored.load_state_dict(torch.load(buffer))
        self._same_distribution(sampler, restored, storage)

    def test_dumps_loads_round_trip(self, tmp_path):
        sampler, storage = self._trained()
        sampler.dumps(tmp_path / "sampler")
        restored = RankPrioritizedSampler(64)
        restored.loads(tmp_path / "sampler")
        self._same_distribution(sampler, restored, storage)

    def test_buffer_checkpoint_round_trip(self, tmp_path):
        def buffer():
            return TensorDictReplayBuffer(
                storage=LazyTensorStorage(32),
                sampler=RankPrioritizedSampler(32, reduction="mean"),
                batch_size=8,
            )

        rb = buffer()
        rb.extend(TensorDict({"obs": torch.randn(32, 2), "td_error": torch.rand(32)}, [32]))
        rb.dumps(tmp_path / "rb")
        rb_loaded = buffer()
        rb_loaded.loads(tmp_path / "rb")
        torch.testing.assert_close(rb.sampler.probabilities(), rb_loaded.sampler.probabilities())
        rb_state = buffer()
        rb_state.load_state_dict(rb.state_dict())
        torch.testing.assert_close(rb.sampler.probabilities(), rb_state.sampler.probabilities())

    def test_load_into_other_capacity_fails(self):
        sampler, _ = self._trained()
        with pytest.raises(RuntimeError, match="max_capacity"):
            RankPrioritizedSampler(65).load_state_dict(sampler.state_dict())

    def test_empty_resets(self):
        sampler, storage = self._trained()
        sampler._empty()
        assert sampler.size == 0
        with pytest.raises(RuntimeError, match="empty buffer"):
            sampler.sample(LazyTensorStorage(64), 4)

    # ----------------------------------------------------- layout independence
    def test_same_samples_whatever_the_layout(self, tmp_path, backend):
        # the same stored priorities and RNG state give the same indices and
        # weights, before and after a fold, after a state round trip, a pickle
        # and with the other backend; with the buffer's generator and with
        # torch's global RNG
        n = 500
        rng = np.random.default_rng(11)
        live = make_sampler(n, fold_threshold=300, alpha=0.7, offset=0.2, beta=0.6)
        storage = filled_storage(n)
        live.update_priority(torch.arange(n), torch.from_numpy(rng.integers(0, 50, n) * 0.1))
        for _ in range(6):
            index, _ = live.sample(storage, 64)
            live.update_priority(index, torch.from_numpy(rng.integers(0, 50, 64) * 0.1))
        assert len(live._recent) and len(live._stale)  # an unfolded layout
        other = "numba" if backend == "numpy" else "numpy"
        layouts = {"live": live}
        loaded = RankPrioritizedSampler(n)
        loaded.load_state_dict(live.state_dict())
        layouts["state_dict"] = loaded
        live.dumps(tmp_path / "s")
        loads = RankPrioritizedSampler(n)
        loads.loads(tmp_path / "s")
        layouts["dumps"] = loads
        layouts["pickle"] = pickle.loads(pickle.dumps(live))
        if HAVE_NUMBA:
            crossed = RankPrioritizedSampler(n, backend=other)
            crossed.load_state_dict(live.state_dict())
            layouts[other] = crossed
        folded = pickle.loads(pickle.dumps(live))
        folded._fold()
        assert not len(folded._recent) and not len(folded._stale)
        layouts["folded"] = folded

        def draw(sampler, generator):
            sampler._rng = generator
            if generator is None:
                torch.manual_seed(5)
            index, info = sampler.sample(storage, 2000)
            return index, info["priority_weight"]

        for generator in (lambda: torch.Generator().manual_seed(3), lambda: None):
            ref_index, ref_weight = draw(live, generator())
            assert len(np.unique(ref_index.numpy())) > 200
            for name, sampler in layouts.items():
                index, weight = draw(sampler, generator())
                assert torch.equal(index, ref_index), name
                assert torch.equal(weight, ref_weight), name

    def test_a_held_update_samples_as_if_applied_at_once(self, tmp_path):
        # update_priority is held back and applied with the writer's next
        # update; every sample, priority read, state and pickle sees it as if
        # it had been applied at once (an eager twin flushes after every call)
        n = 400
        rng = np.random.default_rng(14)
        held, eager = (make_sampler(n, fold_threshold=120) for _ in range(2))
        storage = filled_storage(n)
        for s in (held, eager):
            s.update_priority(torch.arange(n), torch.full((n,), 0.5))
            s._flush()
        cursor = 0
        for step in range(25):
            index = [s.sample(storage, 64)[0] for s in (held, eager)]
            assert torch.equal(index[0], index[1]), step
            values = torch.from_numpy(rng.random(64) * 3)
            for s in (held, eager):
                s.update_priority(index[0], values)
                eager._flush()
            if step % 5 == 4:
                # a read between the update and the write
                torch.testing.assert_close(held.priorities(), eager.priorities(), rtol=0, atol=0)
            # the writer overwrites the next slots (some of them just sampled)
            written = torch.arange(cursor, cursor + 48) % n
            cursor = (cursor + 48) % n
            for s in (held, eager):
                s.mark_update(written, storage=storage)
                s.extend(written)
                eager._flush()
            # held back: the writer's update after a read, else nothing (applied with the update)
            assert (held._pending is None) == (step % 5 != 4)
            assert held.size == eager.size
        held.update_priority(torch.arange(10), torch.full((10,), 9.0))
        assert held._pending is not None
        state = held.state_dict()  # reading the priorities applies it
        assert held._pending is None and float(state["priority"][:10].min()) >= 9.0
        held.update_priority(torch.arange(10, 20), torch.full((10,), 8.0))
        twin = pickle.loads(pickle.dumps(held))
        assert twin._pending is None
        assert torch.equal(twin.probabilities(), held.probabilities())
        # a bad update after a held one leaves the held one (and the state) intact
        held.update_priority(torch.arange(3), torch.full((3,), 7.0))
        with pytest.raises(ValueError, match="NaN"):
            held.update_priority(torch.arange(2), torch.tensor([1.0, float("nan")]))
        assert float(held.priorities()[:3].min()) >= 7.0

    @NEEDS_NUMBA
    def test_backends_build_the_same_structure(self):
        # the same calls leave the numba and numpy samplers with identical arrays
        n = 700
        rng = np.random.default_rng(12)
        pair = [make_sampler(n, fold_threshold=150, backend=b) for b in ("numpy", "numba")]
        storage = filled_storage(n)
        for step in range(40):
            if step % 2 and pair[0].size == n:
                index = [s.sample(storage, 100)[0] for s in pair]
                torch.testing.assert_close(index[0], index[1])
                index = index[0]
            else:
                index = torch.from_numpy(rng.integers(0, n, int(rng.integers(1, 200))))
            values = torch.from_numpy(rng.integers(0, 8, len(index)) * 0.5)
            for s in pair:
                s.update_priority(index, values)
            for name in ("_slot", "_sorted", "_stale", "_recent", "_above", "_last_pos"):
                np.testing.assert_array_equal(getattr(pair[0], name), getattr(pair[1], name))
            assert pair[0].size == pair[1].size

    def test_backend_argument(self, monkeypatch):
        with pytest.raises(ValueError, match="backend"):
            RankPrioritizedSampler(10, backend="cuda")
        assert RankPrioritizedSampler(10, backend="numpy").backend == "numpy"
        sampler = RankPrioritizedSampler(10, backend="numba" if HAVE_NUMBA else "numpy")
        sampler.update_priority(torch.arange(10), torch.rand(10))
        blob = pickle.dumps(sampler)
        assert pickle.loads(blob).backend == sampler.backend
        # without numba: an explicit request fails, a pickled numba sampler falls back
        monkeypatch.setattr(rank, "HAVE_NUMBA", False)
        with pytest.raises(ImportError, match="numba"):
            RankPrioritizedSampler(10, backend="numba")
        monkeypatch.setattr(rank, "DEFAULT_BACKEND", None)
        assert RankPrioritizedSampler(10).backend == "numpy"
        restored = pickle.loads(blob)
        assert restored.backend == "numpy"
        torch.testing.assert_close(restored.probabilities(), sampler.probabilities())

    # -------------------------------------------------------------- bad input
    @pytest.mark.parametrize(
        "kwargs,match",
        [
            ({"alpha": -0.1}, r"alpha.*>= 0.*-0\.1"),
            ({"offset": -0.01}, r"offset.*\[0, 1\].*-0\.01"),
            ({"offset": 1.5}, r"offset.*\[0, 1\].*1\.5"),
            ({"beta": -1.0}, r"beta.*>= 0.*-1\.0"),
            ({"eps": -1e-3}, r"eps.*>= 0"),
            ({"reduction": "sum"}, r"reduction.*'sum'"),
            ({"fold_threshold": 0}, r"fold_threshold"),
        ],
    )
    def test_bad_arguments(self, kwargs, match):
        with pytest.raises(ValueError, match=match):
            RankPrioritizedSampler(10, **kwargs)

    @pytest.mark.parametrize("attr,value", [("alpha", -1.0), ("offset", 2.0), ("beta", -0.5)])
    def test_bad_setters(self, attr, value):
        sampler = RankPrioritizedSampler(10)
        with pytest.raises(ValueError, match=attr):
            setattr(sampler, attr, value)

    @pytest.mark.parametrize(
        "value,match",
        [(float("nan"), "1 NaN"), (float("inf"), "1 infinite"), (-0.5, "1 negative")],
    )
    def test_bad_priorities_leave_the_state_unchanged(self, value, match):
        sampler = make_sampler(5)
        sampler.update_priority(torch.arange(5), torch.tensor([0.1, 0.2, 0.3, 0.4, 0.5]))
        before = sampler.probabilities()
        with pytest.raises(ValueError, match=match):
            sampler.update_priority(torch.tensor([1, 3]), torch.tensor([0.7, value]))
        torch.testing.assert_close(sampler.probabilities(), before)
        assert sampler.default_priority == pytest.approx(0.5)

    @pytest.mark.filterwarnings("ignore:overflow encountered in cast:RuntimeWarning")
    def test_float32_overflow_is_rejected(self):
        sampler = make_sampler(5)
        sampler.update_priority(torch.arange(5), torch.rand(5))
        before = sampler.probabilities()
        default = sampler.default_priority
        with pytest.raises(ValueError, match="overflow float32"):
            sampler.update_priority(
                torch.tensor([1, 2]), torch.tensor([1.0, 3.5e38], dtype=torch.float64)
            )
        torch.testing.assert_close(sampler.probabilities(), before)
        assert sampler.default_priority == default  # not raised to the refused value

    @pytest.mark.filterwarnings("ignore:overflow encountered in cast:RuntimeWarning")
    def test_the_fast_paths_of_the_priority_values_are_the_general_one(self):
        # a float32 [n] host tensor and an in-range float skip the general
        # conversion: the same float64 values, and beyond float32 still inf
        values = torch.tensor([0.0, -0.0, 1e-30, 0.3, 3.4e38, float("nan")])
        reduce = lambda p: reduce_per_agent(p, "max")  # noqa: E731 (not called for [n])
        fast = priority_values(values, 6, reduce)
        general = priority_values(values.clone().requires_grad_(), 6, reduce)
        np.testing.assert_array_equal(fast, general)
        assert fast.dtype == np.float64 and np.signbit(fast[1])
        for number in (0.7, 3.4e38, 3.5e38, -1e39, float("nan")):
            got = priority_values(number, 3, reduce)
            np.testing.assert_array_equal(got, np.float64(np.float32(number)).repeat(3))

    def test_bad_index_and_shapes(self):
        sampler = RankPrioritizedSampler(5)
        with pytest.raises(IndexError, match="out of range"):
            sampler.update_priority(torch.tensor([5]), torch.tensor([1.0]))
        with pytest.raises(ValueError, match="shape"):
            sampler.update_priority(torch.tensor([0, 1, 2]), torch.rand(2))
        sampler.update_priority(torch.tensor([-1, 2]), torch.tensor([4.0, 1.0]))  # -1: skipped
        assert sampler.size == 1
        with pytest.raises(
            IndexError, match="index -2 is out of range"
        ):  # not Python's "from the end"
            sampler.update_priority(torch.tensor([-2]), torch.tensor([1.0]))
        assert sampler.size == 1

    def test_an_update_past_the_filled_part_of_the_storage_is_refused(self):
        # before: accepted (the sampler then held 11 priorities for 10 entries) and the
        # next sample failed with "was the storage filled or emptied without its buffer?"
        sampler = RankPrioritizedSampler(100)
        rb = TensorDictReplayBuffer(storage=LazyTensorStorage(100), sampler=sampler, batch_size=8)
        rb.extend(TensorDict({"obs": torch.zeros(10, 1)}, [10]))
        before = sampler.probabilities()
        with pytest.raises(IndexError, match=r"index 57 .*the storage holds 10 entries"):
            rb.update_priority(torch.tensor([3, 57]), torch.tensor([1.0, 2.0]))
        with pytest.raises(IndexError, match=r"index 10 "):
            sampler.update_priority(10, 1.0, storage=rb.storage)
        torch.testing.assert_close(sampler.probabilities(), before)  # nothing changed
        assert sampler.size == 10 and rb.sample().shape == (8,)
        rb.update_priority(torch.tensor([9]), torch.tensor([5.0]))  # the last filled slot
        assert int(sampler.probabilities().argmax()) == 9

    def test_the_per_agent_buffer_refuses_an_index_past_the_filled_part(self):
        from agv_torchrl.data import make_replay_buffer

        rb = make_replay_buffer("rank", capacity=50, batch_size=4)
        rb.extend(TensorDict({"obs": torch.zeros(6, 1)}, [6]))
        batch = TensorDict({"index": torch.tensor([0, 20])}, [2])
        batch["agents"] = TensorDict({"td_error": torch.rand(2, 2)}, [2, 2])
        with pytest.raises(IndexError, match=r"index 20 .*6 entries"):
            rb.update_tensordict_priority(batch)
        assert rb.sampler.size == 6

    def test_sampling_an_empty_buffer(self):
        sampler = RankPrioritizedSampler(5)
        with pytest.raises(RuntimeError, match="empty buffer"):
            sampler.sample(LazyTensorStorage(5), 3)
        rb = TensorDictReplayBuffer(storage=LazyTensorStorage(5), sampler=sampler)
        with pytest.raises(RuntimeError):
            rb.sample(2)

    # ------------------------------------------------------------------- docs
    def test_docs_example_runs(self):
        failures, tried = doctest.testfile(str(DOCS), module_relative=False, verbose=False)
        assert tried > 0
        assert failures == 0
