"""Tests of the rank order (one interface, a numpy and a numba implementation) and its keys."""

from __future__ import annotations

import pickle
import subprocess
import sys

import numpy as np
import pytest
import torch

from agv_torchrl.data import RankPrioritizedSampler, rank
from agv_torchrl.data.rank import HAVE_NUMBA, keys
from agv_torchrl.data.rank._numba import NumbaRankOrder
from agv_torchrl.data.rank.order import NumpyRankOrder, RankOrder

NEEDS_NUMBA = pytest.mark.skipif(not HAVE_NUMBA, reason="numba is not installed")
ORDERS = [NumpyRankOrder, pytest.param(NumbaRankOrder, marks=NEEDS_NUMBA)]


def random_updates(order: RankOrder, rng: np.random.Generator, steps: int) -> None:
    """Updates of random slots (ties included), with samples in between, checked at every step."""
    cap = order.capacity
    for step in range(steps):
        if step % 3 == 2 and order.n == cap:
            idx = order.slots_at_ranks(np.sort(rng.integers(1, cap + 1, 50)))
        else:
            idx = rng.integers(0, cap, int(rng.integers(1, 80)))
        value = rng.integers(0, 5, len(idx)) * 0.25 if step % 2 else rng.random(len(idx))
        slots, new_keys, vmax, finite = order.keys_of(idx.astype(np.int64), value, 1e-8)
        last = dict(zip(idx.tolist(), value.tolist(), strict=True))  # the last value wins
        assert finite and slots.tolist() == sorted(last) and vmax == max(last.values())
        order.set_keys(slots, new_keys)
        # from scratch: the keys of all entries, sorted
        expect = np.sort(order.slot[order.slot != -1] & keys.KEY_MASK)
        got, _, _ = order.keys_at_ranks(np.arange(1, order.n + 1))
        np.testing.assert_array_equal(got, expect)


class TestKeys:
    def test_order_is_priority_descending_then_slot(self):
        priority = np.float32([0.0, 2.5, 1.0, 2.5, 1e30, 1e-40])
        slots = np.arange(len(priority))
        order = np.argsort(keys.pack(priority, slots))
        assert order.tolist() == [4, 1, 3, 2, 5, 0]
        np.testing.assert_array_equal(keys.priorities_of(keys.pack(priority, slots)), priority)
        flagged = keys.pack(priority, slots) | keys.RECENT_FLAG
        np.testing.assert_array_equal(keys.priorities_of(flagged), priority)
        np.testing.assert_array_equal(keys.slots_of(flagged), slots)

    @pytest.mark.filterwarnings("ignore:overflow encountered in cast:RuntimeWarning")
    def test_unique_keys_last_value_wins(self):
        idx = np.array([4, 2, 4, 0])
        slots, packed, vmax, finite = keys.unique_keys(idx, np.array([1.0, -0.0, 3.0, 2.0]), 0.0)
        assert slots.tolist() == [0, 2, 4] and vmax == 3.0 and finite
        assert keys.priorities_of(packed).tolist() == [2.0, 0.0, 3.0]
        assert not np.signbit(keys.priorities_of(packed)).any()  # -0.0 stored as +0.0
        _, _, _, finite = keys.unique_keys(np.array([1]), np.array([3.5e38]), 1e38)
        assert not finite


class TestRankOrder:
    @pytest.mark.parametrize("cls", ORDERS)
    @pytest.mark.parametrize("cap,threshold", [(60, 7), (1500, 200)])
    def test_keys_at_ranks_exact_after_every_update(self, cls, cap, threshold):
        random_updates(cls(cap, threshold), np.random.default_rng(cap), 40)

    @NEEDS_NUMBA
    def test_implementations_are_twins(self):
        # the same calls give identical arrays, and either one can take over the other's state
        pair = [NumpyRankOrder(900, 100), NumbaRankOrder(900, 100)]
        for cls, order in zip((NumpyRankOrder, NumbaRankOrder), pair, strict=True):
            random_updates(order, np.random.default_rng(5), 30)
            assert order.backend == cls.backend
        for name in ("slot", "sorted", "stale", "recent", "above", "last_keys", "last_pos", "n"):
            np.testing.assert_array_equal(getattr(pair[0], name), getattr(pair[1], name))
        swapped = pair[0].converted(NumbaRankOrder)
        assert isinstance(swapped, NumbaRankOrder) and swapped.slot is pair[0].slot
        ranks = np.arange(1, pair[0].n + 1)
        got, expect = swapped.keys_at_ranks(ranks), pair[0].keys_at_ranks(ranks)
        np.testing.assert_array_equal(got[0], expect[0])  # keys
        np.testing.assert_array_equal(got[2], expect[2])  # from the sorted array
        np.testing.assert_array_equal(got[1][got[2]], expect[1][expect[2]])  # their positions
        probe = np.sort(np.random.default_rng(6).integers(0, 2**62, 300))
        np.testing.assert_array_equal(pair[1].search(probe), pair[0].search(probe))

    @NEEDS_NUMBA
    def test_prepare_is_the_checks_and_keys_of_in_one_pass(self):
        # valid updates: the reference's slots and keys, the largest value, finiteness;
        # a faulty one (which the sampler's checks then name): None; no state changes
        order = NumbaRankOrder(50, 10)
        random_updates(order, np.random.default_rng(9), 6)
        filled = int(np.flatnonzero(order.slot != -1).max()) + 1
        rng = np.random.default_rng(10)
        for _ in range(20):
            idx = rng.integers(-1, 50, int(rng.integers(1, 40)))
            value = rng.integers(0, 4, len(idx)) * 0.5
            before = order.slot.copy()
            got = order.prepare(idx, value, 1e-8, -1)
            assert np.array_equal(order.slot, before)
            keep = idx >= 0
            if not keep.any():
                assert len(got[0]) == 0
                continue
            slots, new_keys, vmax, finite = order.keys_of(idx[keep], value[keep], 1e-8)
            np.testing.assert_array_equal(got[0], slots)
            np.testing.assert_array_equal(got[1], new_keys)
            assert (got[2], got[3]) == (vmax, finite)
        good = np.array([0, 3]), np.array([0.5, 1.0])
        assert order.prepare(*good, 1e-8, filled) is not None
        faults = [
            (np.array([0, -2]), good[1], -1),  # below -1
            (np.array([0, 50]), good[1], -1),  # past the capacity
            (np.array([0, 3]), np.array([0.5, np.nan]), -1),
            (np.array([0, 3]), np.array([0.5, -1.0]), -1),
            (np.array([0, 3]), np.array([np.inf, 1.0]), -1),
        ]
        for idx, value, fill in faults:
            assert order.prepare(idx, value, 1e-8, fill) is None, (idx, value, fill)
        # a storage of 10 entries: slot 20 holds none (without a storage, it may get one)
        partial = NumbaRankOrder(50, 10)
        first = np.arange(10)
        partial.set_keys(first, keys.pack(np.full(10, 0.5, np.float32), first))
        assert partial.prepare(np.array([0, 9]), good[1], 1e-8, 10) is not None
        assert partial.prepare(np.array([0, 20]), good[1], 1e-8, 10) is None
        assert partial.prepare(np.array([0, 20]), good[1], 1e-8, -1) is not None

    @pytest.mark.parametrize("cls", ORDERS)
    def test_combined_updates_leave_the_order_of_the_two_in_turn(self, cls):
        # set_keys(*combine(a, b)) == set_keys(a); set_keys(b): the same slot
        # table and ranks, overlapping slots taking b's key, folds included
        rng = np.random.default_rng(13)
        combined, in_turn = cls(300, 40), cls(300, 40)
        for step in range(30):
            batches = []
            for _ in range(2):
                idx = rng.integers(0, 300, int(rng.integers(1, 60)))
                if step % 3 == 0 and batches:  # the second batch overwrites some of the first
                    idx = np.concatenate((idx, batches[0][0][: len(batches[0][0]) // 2]))
                slots, new_keys, _, _ = combined.keys_of(idx, rng.random(len(idx)), 1e-8)
                batches.append((slots, new_keys))
            (a, ka), (b, kb) = batches
            assert len(np.intersect1d(a, b)) or step % 3
            slots, new_keys = combined.combine(a, ka, b, kb)
            assert (np.diff(slots) > 0).all()
            combined.set_keys(slots, new_keys)
            in_turn.set_keys(a, ka)
            in_turn.set_keys(b, kb)
            np.testing.assert_array_equal(
                combined.slot & keys.KEY_MASK, in_turn.slot & keys.KEY_MASK
            )
            assert combined.n == in_turn.n
            ranks = np.arange(1, combined.n + 1)
            np.testing.assert_array_equal(
                combined.keys_at_ranks(ranks)[0], in_turn.keys_at_ranks(ranks)[0]
            )

    @pytest.mark.parametrize("cls", ORDERS)
    def test_fold_and_pickle_keep_the_order(self, cls):
        order = cls(300, 10**6)  # no automatic fold
        random_updates(order, np.random.default_rng(8), 10)
        before = order.keys_in_order()
        assert len(order.recent)
        copy = pickle.loads(pickle.dumps(order))
        assert copy.fence is None and copy._buffers is None  # rebuilt on demand
        for o in (order, copy):
            o.fold()
            assert not len(o.recent) and not len(o.stale)
            np.testing.assert_array_equal(o.sorted, before)
            assert (o.slot[o.slot != -1] >= 0).all()  # no recent flag left

    @NEEDS_NUMBA
    @pytest.mark.parametrize("k", [1, 32, 33, 48, 49, 2000])
    def test_search_is_searchsorted_for_clustered_and_spread_keys(self, k):
        # keys placed in windows between every 16th key, or searched in full: searchsorted's answers
        rng = np.random.default_rng(k)
        order = NumbaRankOrder(5000, 10**6)
        slots = np.arange(5000)
        order.load(slots, keys.pack(rng.integers(0, 50, 5000).astype(np.float32), slots))
        a = order.sorted
        probes = [
            np.sort(rng.integers(a[0] - 10, a[-1] + 10, k)),  # spread, past both ends
            np.sort(a[rng.integers(0, 5000, k)]),  # existing keys, duplicates included
            a[100] + np.arange(k),  # clustered: one run of consecutive keys
            np.sort(np.concatenate((a[7:8].repeat(k // 2), a[4000] + np.arange(k - k // 2)))),
        ]
        for probe in probes:
            got = order.search(probe.astype(np.int64))
            np.testing.assert_array_equal(got, np.searchsorted(a, probe, side="left"))

    @NEEDS_NUMBA
    @pytest.mark.parametrize("changes", [1, 3, 17, 40, 400])
    def test_compiled_fold_is_the_reference_fold(self, changes):
        # the block copies overrun runs of every length (a run of 1, runs of
        # hundreds, one reaching the end of a full sorted array, recent entries
        # ranked first and last): the same arrays and fence as the numpy fold
        rng = np.random.default_rng(changes)
        cap = 1000
        slots = np.arange(cap)
        base = NumpyRankOrder(cap, 10**6)
        base.load(slots, keys.pack(rng.random(cap, dtype=np.float32), slots))
        top, bottom = base.sorted[[0, -1]] & keys.SLOT_MASK
        idx = np.unique(np.concatenate(([top, bottom], rng.integers(0, cap, changes))))
        value = rng.random(len(idx), dtype=np.float32)
        value[idx == top], value[idx == bottom] = 0.0, 2.0  # the first becomes last and back
        pair = [NumpyRankOrder(cap, 10**6), NumbaRankOrder(cap, 10**6)]
        for order in pair:
            order.load(slots, base.slot.copy())
            order.set_keys(idx, keys.pack(value, idx))
            assert len(order.recent) == len(order.stale) == len(idx)
            order.fold()
            assert len(order.sorted) == cap
            np.testing.assert_array_equal(order.sorted, order.keys_in_order())
            np.testing.assert_array_equal(order.fence_array(), order.sorted[15::16])
        for name in ("slot", "sorted", "fence"):
            np.testing.assert_array_equal(getattr(pair[0], name), getattr(pair[1], name))
        # a second fold reads the first one's buffer (spare entries and all)
        for order in pair:
            order.set_keys(idx[:1], keys.pack(np.float32([0.5]), idx[:1]))
            order.fold()
            np.testing.assert_array_equal(order.sorted, order.keys_in_order())
        np.testing.assert_array_equal(pair[0].sorted, pair[1].sorted)

    def test_load_resets_to_a_folded_order(self):
        order = NumpyRankOrder(8, 4)
        slots = np.array([1, 5, 6])
        packed = keys.pack(np.float32([1.0, 3.0, 2.0]), slots)
        order.load(slots, packed)
        assert order.n == 3 and keys.slots_of(order.sorted).tolist() == [5, 6, 1]
        assert keys.slots_of(order.keys_at_ranks(np.array([1, 2, 3]))[0]).tolist() == [5, 6, 1]


class TestBackendChoice:
    @pytest.mark.parametrize("backend", ["numpy", pytest.param("numba", marks=NEEDS_NUMBA)])
    def test_chosen_once_in_the_constructor(self, backend, monkeypatch):
        sampler = RankPrioritizedSampler(10, backend=backend)
        assert type(sampler._order).backend == backend == sampler.backend
        # the package default only applies to samplers built afterwards
        monkeypatch.setattr(rank, "DEFAULT_BACKEND", "numpy")
        sampler.update_priority(torch.arange(10), torch.rand(10))
        assert sampler.backend == backend
        assert RankPrioritizedSampler(10).backend == "numpy"

    def test_imports_and_runs_without_numba(self):
        code = (
            "import sys; sys.modules['numba'] = None\n"  # import numba now fails
            "import torch\n"
            "from agv_torchrl.data import make_replay_buffer\n"
            "from agv_torchrl.data.rank import HAVE_NUMBA, RankPrioritizedSampler\n"
            "assert not HAVE_NUMBA\n"
            "assert RankPrioritizedSampler(8).backend == 'numpy'\n"
            "try:\n"
            "    RankPrioritizedSampler(8, backend='numba')\n"
            "except ImportError:\n"
            "    pass\n"
            "else:\n"
            "    raise AssertionError('backend=numba without numba')\n"
            "rb = make_replay_buffer('rank', capacity=8, batch_size=4)\n"
            "rb.extend(__import__('tensordict').TensorDict({'x': torch.zeros(8)}, [8]))\n"
            "assert rb.sample()['index'].shape == (4,)\n"
        )
        out = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, timeout=300
        )
        assert out.returncode == 0, out.stderr[-3000:]
