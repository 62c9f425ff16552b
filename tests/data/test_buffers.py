"""Tests of the buffer factory and of the per-AGV priority reduction done by the buffer."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import NonTensorStack, TensorDict
from torchrl.data import (
    LazyTensorStorage,
    PrioritizedSampler,
    RandomSampler,
    TensorDictReplayBuffer,
)

import agv_torchrl.data as data
from agv_torchrl import config
from agv_torchrl.data import (
    GatherTensorStorage,
    PerAgentReplayBuffer,
    RankPrioritizedSampler,
    buffers,
    make_replay_buffer,
    rank,
    reduce_per_agent,
    reductions,
)
from agv_torchrl.data.rank.inputs import priority_values

CAP, BATCH, EPS = 64, 16, 1e-6
SAMPLERS_AND_REDUCTIONS = (
    [("uniform", r) for r in reductions.REDUCTIONS]
    + [("rank", r) for r in reductions.REDUCTIONS]
    + [("proportional", r) for r in reductions.TORCHRL_REDUCTIONS]
)


def expected_reduction(td_error: np.ndarray, reduction: str) -> np.ndarray:
    """The reductions of ``[batch, n_agents]`` TD errors, computed row by row in numpy."""
    rows = [np.asarray(row, dtype=np.float64) for row in td_error]
    if reduction == "max":
        return np.array([row.max() for row in rows])
    if reduction == "min":
        return np.array([row.min() for row in rows])
    if reduction == "mean":
        return np.array([row.sum() / len(row) for row in rows])
    if reduction == "median":  # the lower middle value, as torch.median
        return np.array([np.sort(row)[(len(row) - 1) // 2] for row in rows])
    return np.array([row[0] for row in rows])  # agent0


def batch_of(index: torch.Tensor, td_error: torch.Tensor) -> TensorDict:
    batch = TensorDict({"index": index}, [len(index)])
    batch["agents"] = TensorDict({"td_error": td_error}, list(td_error.shape))
    return batch


def filled(sampler: str, reduction: str) -> PerAgentReplayBuffer:
    rb = make_replay_buffer(
        sampler,
        capacity=CAP,
        batch_size=BATCH,
        reduction=reduction,
        eps=EPS,
        generator=torch.Generator().manual_seed(0),
    )
    rb.extend(TensorDict({"obs": torch.arange(CAP, dtype=torch.float32)}, [CAP]))
    return rb


def sum_tree(sampler: PrioritizedSampler) -> np.ndarray:
    return np.array([sampler._sum_tree[i] for i in range(CAP)])


class TestReducePerAgent:
    @pytest.mark.parametrize("reduction", reductions.REDUCTIONS)
    @pytest.mark.parametrize("n_agents", [2, 3, 4])
    def test_matches_the_row_by_row_definition(self, reduction, n_agents):
        td_error = torch.rand(50, n_agents, generator=torch.Generator().manual_seed(n_agents))
        got = reduce_per_agent(td_error, reduction)
        assert got.shape == (50,) and got.dtype == torch.float32
        expect = expected_reduction(td_error.numpy(), reduction)
        if reduction == "mean":
            np.testing.assert_allclose(got.numpy(), expect, rtol=1e-6)
        else:  # a value of the row itself: exact
            np.testing.assert_array_equal(got.numpy(), expect.astype(np.float32))

    @pytest.mark.parametrize("reduction", reductions.REDUCTIONS)
    def test_shapes(self, reduction):
        torch.testing.assert_close(
            reduce_per_agent(torch.tensor(2.5), reduction), torch.tensor([2.5])
        )
        column = torch.tensor([[1.0], [3.0]])
        torch.testing.assert_close(reduce_per_agent(column, reduction), torch.tensor([1.0, 3.0]))
        vector = torch.tensor([1.0, 3.0])
        torch.testing.assert_close(reduce_per_agent(vector, reduction), vector)
        # trailing dimensions are flattened: [batch, n_agents, 1] is [batch, n_agents]
        td_error = torch.rand(5, 3, 1)
        torch.testing.assert_close(
            reduce_per_agent(td_error, reduction), reduce_per_agent(td_error[..., 0], reduction)
        )

    def test_integer_mean_and_unknown_reduction(self):
        assert reduce_per_agent(torch.tensor([[1, 2]]), "mean").tolist() == [1.5]
        with pytest.raises(ValueError, match=r"reduction='sum': expected one of"):
            reduce_per_agent(torch.rand(2, 2), "sum")

    def test_reductions_are_defined_once(self):
        assert reductions.REDUCTIONS == ("max", "min", "mean", "median", "agent0")
        for where in (data, buffers, rank, config):
            assert where.REDUCTIONS is reductions.REDUCTIONS
        assert buffers.SAMPLERS is config.SAMPLERS is data.SAMPLERS


class TestUpdateTensordictPriority:
    """``update_tensordict_priority(batch)`` serves every sampler of ``make_replay_buffer``."""

    @pytest.mark.parametrize("sampler,reduction", SAMPLERS_AND_REDUCTIONS)
    @pytest.mark.parametrize("n_agents", [1, 3])
    def test_same_as_the_trainers_former_branch(self, sampler, reduction, n_agents):
        # the trainer used to branch: rank -> rb.update_priority(index, per-agent values)
        # (the sampler reduced them), proportional -> TorchRL's update_tensordict_priority,
        # uniform -> nothing. Both buffers must hold the same priorities, bit for bit,
        # and draw the same samples afterwards.
        new = filled(sampler, reduction)
        twin = filled(sampler, reduction)
        former = TensorDictReplayBuffer(
            storage=twin.storage,
            sampler=twin.sampler,
            priority_key=("agents", "td_error"),
            batch_size=BATCH,
            generator=twin._rng,
        )
        gen = torch.Generator().manual_seed(1)
        for step in range(8):
            np.random.seed(step)  # TorchRL's PrioritizedSampler draws from numpy's global RNG
            batch_new = new.sample()
            np.random.seed(step)
            batch_old = former.sample()
            assert torch.equal(batch_new["index"], batch_old["index"])
            torch.testing.assert_close(
                batch_new.get("priority_weight", None), batch_old.get("priority_weight", None)
            )
            td_error = torch.rand(BATCH, n_agents, generator=gen) * (1 + step)
            batch_new = batch_of(batch_new["index"], td_error)
            batch_old = batch_of(batch_old["index"], td_error)
            new.update_tensordict_priority(batch_new)
            if sampler == "rank":
                former.update_priority(
                    batch_old.get("index"), batch_old.get(("agents", "td_error"))
                )
            elif sampler == "proportional":
                former.update_tensordict_priority(batch_old)
            if sampler == "rank":
                np.testing.assert_array_equal(new.sampler._slot, twin.sampler._slot)
                assert new.sampler.default_priority == twin.sampler.default_priority
            elif sampler == "proportional":
                np.testing.assert_array_equal(sum_tree(new.sampler), sum_tree(twin.sampler))
                assert new.sampler._max_priority[0] == twin.sampler._max_priority[0]

    @pytest.mark.parametrize("reduction", reductions.REDUCTIONS)
    def test_rank_priorities_from_scratch(self, reduction):
        rb = filled("rank", reduction)
        batch = rb.sample()
        td_error = torch.rand(BATCH, 4, generator=torch.Generator().manual_seed(2)) + 0.1
        rb.update_tensordict_priority(batch_of(batch["index"], td_error))
        expect = expected_reduction(td_error.numpy(), reduction)
        # an index sampled twice keeps its last value
        last = {int(i): v for i, v in zip(batch["index"], expect, strict=True)}
        got = rb.sampler.priorities().numpy()
        for i, v in last.items():
            if reduction == "mean":
                assert got[i] == pytest.approx(v + EPS, rel=1e-6)
            else:
                assert got[i] == np.float32(np.float32(v) + EPS)
        others = np.setdiff1d(np.arange(CAP), list(last))
        np.testing.assert_array_equal(got[others], np.float32(1.0 + EPS))

    @pytest.mark.parametrize("reduction", reductions.TORCHRL_REDUCTIONS)
    def test_proportional_priorities_from_scratch(self, reduction):
        rb = filled("proportional", reduction)
        index = torch.arange(BATCH)
        td_error = torch.rand(BATCH, 3, generator=torch.Generator().manual_seed(3)) + 0.1
        rb.update_tensordict_priority(batch_of(index, td_error))
        # TorchRL's sum tree holds (priority + eps) ** alpha
        expect = (expected_reduction(td_error.numpy(), reduction) + EPS) ** 0.6
        np.testing.assert_allclose(sum_tree(rb.sampler)[:BATCH], expect, rtol=1e-5)

    def test_uniform_is_a_no_op(self):
        rb, twin = filled("uniform", "max"), filled("uniform", "max")
        assert isinstance(rb.sampler, RandomSampler)
        batch = rb.sample()
        rb.update_tensordict_priority(batch_of(batch["index"], torch.rand(BATCH, 2)))
        twin.sample()
        assert torch.equal(rb.sample()["index"], twin.sample()["index"])

    def test_add_reduces_a_single_transitions_priority(self):
        rb = make_replay_buffer("rank", capacity=4, batch_size=2, reduction="agent0", eps=0.0)
        for value in ([3.0, 0.0], [1.0, 8.0]):
            transition = TensorDict({"obs": torch.zeros(1)}, [])
            transition["agents"] = TensorDict({"td_error": torch.tensor(value)}, [2])
            rb.add(transition)
        assert rb.sampler.priorities()[:2].tolist() == [3.0, 1.0]

    def test_plain_torchrl_buffer_does_not_know_agent0(self):
        # outside make_replay_buffer, TorchRL's own reduction meets "agent0" and refuses it
        rb = TensorDictReplayBuffer(
            storage=filled("rank", "agent0").storage,
            sampler=RankPrioritizedSampler(CAP, reduction="agent0"),
            priority_key=("agents", "td_error"),
        )
        with pytest.raises(NotImplementedError, match="agent0"):
            rb.update_tensordict_priority(batch_of(torch.arange(2), torch.rand(2, 2)))


class TestMakeReplayBuffer:
    @pytest.mark.parametrize("sampler", ["uniform", "rank", "proportional"])
    def test_a_per_agent_buffer_for_every_sampler(self, sampler):
        rb = make_replay_buffer(sampler, capacity=8, batch_size=4, reduction="median")
        assert isinstance(rb, PerAgentReplayBuffer) and isinstance(rb, TensorDictReplayBuffer)
        assert rb.reduction == "median"

    def test_bad_arguments(self):
        with pytest.raises(ValueError, match=r"sampler='fifo'"):
            make_replay_buffer("fifo")
        with pytest.raises(ValueError, match=r"reduction='sum': expected one of"):
            make_replay_buffer("rank", reduction="sum")
        with pytest.raises(ValueError, match=r"agent0.*only supported by the rank sampler"):
            make_replay_buffer("proportional", reduction="agent0")
        with pytest.raises(ValueError, match=r"reduction='sum'"):
            PerAgentReplayBuffer(reduction="sum")

    def test_beta_of_every_prioritized_sampler_is_settable(self):
        # what the trainer's beta annealing does
        for sampler in ("rank", "proportional"):
            rb = make_replay_buffer(sampler, capacity=8, batch_size=4)
            assert isinstance(rb.sampler, PrioritizedSampler)
            rb.sampler.beta = 0.7
            assert rb.sampler.beta == pytest.approx(0.7)


class TestGatherTensorStorage:
    """The storage's row gathers read what TorchRL's indexing reads."""

    @staticmethod
    def pair(filled: int, capacity: int = 64) -> tuple[LazyTensorStorage, GatherTensorStorage]:
        g = torch.Generator().manual_seed(filled)
        rows = TensorDict(
            {
                "agents": TensorDict(
                    {"observation": torch.randn(filled, 2, 5, generator=g)}, [filled, 2]
                ),
                "done": torch.rand(filled, 1, generator=g) < 0.5,
                ("next", "reward"): torch.randn(filled, 2, 1, generator=g),
                "step": torch.arange(filled),
            },
            [filled],
        )
        storages = LazyTensorStorage(capacity), GatherTensorStorage(capacity)
        for storage in storages:
            storage.set(torch.arange(filled), rows.clone())
        return storages

    @pytest.mark.parametrize("filled", [64, 40])  # full, and filled in part
    def test_reads_the_rows_indexing_reads(self, filled):
        reference, gather = self.pair(filled)
        index = torch.tensor([0, filled - 1, 3, 3, -1, -filled, 7])
        got, want = gather.get(index), reference.get(index)
        assert got.batch_size == want.batch_size == torch.Size([7])
        assert got["agents"].batch_size == want["agents"].batch_size == torch.Size([7, 2])
        assert set(got.keys(True, True)) == set(want.keys(True, True))
        for key in want.keys(True, True):
            assert got[key].dtype == want[key].dtype
            torch.testing.assert_close(got[key], want[key], rtol=0, atol=0)
        assert got["step"].tolist() == [0, filled - 1, 3, 3, filled - 1, 0, 7]
        # ints, slices and lists take TorchRL's path
        assert gather.get(5)["step"].item() == 5
        assert gather.get(slice(2, 4))["step"].tolist() == [2, 3]
        assert gather.get([1, 2])["step"].tolist() == [1, 2]

    def test_an_index_past_the_filled_part_is_an_error(self):
        _, gather = self.pair(40)
        with pytest.raises(IndexError):
            gather.get(torch.tensor([1, 40]))
        with pytest.raises(IndexError):
            gather.get(torch.tensor([-41]))

    def test_non_tensor_entries_take_torchrls_path(self):
        storage = GatherTensorStorage(4)
        rows = TensorDict({"obs": torch.arange(4.0)}, [4])
        rows["label"] = NonTensorStack(*"abcd")
        storage.set(torch.arange(4), rows)
        got = storage.get(torch.tensor([2, 0]))
        assert got["obs"].tolist() == [2.0, 0.0] and got["label"] == ["c", "a"]

    def test_is_the_buffers_storage_and_samples_as_before(self):
        gathering = make_replay_buffer(
            "rank", capacity=64, batch_size=16, generator=torch.Generator().manual_seed(0)
        )
        assert isinstance(gathering.storage, GatherTensorStorage)
        indexing = PerAgentReplayBuffer(
            storage=LazyTensorStorage(64),
            sampler=RankPrioritizedSampler(64),
            batch_size=16,
            priority_key=("agents", "td_error"),
            generator=torch.Generator().manual_seed(0),
        )
        rows = self.pair(64)[0].get(torch.arange(64))
        for rb in (gathering, indexing):
            rb.extend(rows.clone())
        for _ in range(3):
            got, want = gathering.sample(), indexing.sample()
            assert got["step"].tolist() == want["step"].tolist()
            assert (got["agents", "observation"] == want["agents", "observation"]).all()


class TestProportionalInputChecks:
    """TorchRL's ``PrioritizedSampler`` behind the buffer gets the rank sampler's checks."""

    @staticmethod
    def proportional(**kwargs) -> PerAgentReplayBuffer:
        rb = make_replay_buffer("proportional", capacity=16, batch_size=4, **kwargs)
        rb.extend(TensorDict({"obs": torch.zeros(8, 1)}, [8]))
        return rb

    @pytest.mark.parametrize(
        "index,priority,error,match",
        [
            # before: accepted, and the next sample failed with "OverflowError: Range
            # exceeds valid bounds" (NaN) or sampled from a broken sum tree
            (torch.arange(4), [1.0, float("nan"), 1.0, 1.0], ValueError, r"1 NaN.*for index 1"),
            (torch.arange(4), [1.0, 1.0, -2.0, 1.0], ValueError, r"1 negative.*-2\.0 for index 2"),
            (torch.arange(2), [1.0, float("inf")], ValueError, r"1 infinite"),
            (torch.tensor([3, 12]), [1.0, 1.0], IndexError, r"index 12 holds no entry.*8 entries"),
            (torch.tensor([99]), [1.0], IndexError, r"index 99 is out of range.*max_capacity=16"),
            (torch.tensor([-2]), [1.0], IndexError, r"index -2 is out of range"),
        ],
    )
    def test_bad_updates_are_refused_and_change_nothing(self, index, priority, error, match):
        rb = self.proportional()
        rb.update_priority(torch.arange(8), torch.arange(1.0, 9.0))
        tree, top = sum_tree(rb.sampler)[:8], rb.sampler._max_priority[0]
        with pytest.raises(error, match=match):
            rb.update_priority(index, torch.tensor(priority))
        np.testing.assert_array_equal(sum_tree(rb.sampler)[:8], tree)
        assert rb.sampler._max_priority[0] == top
        assert rb.sample().shape == (4,)
        # the same through update_tensordict_priority, with per-AGV values
        td_error = torch.tensor(priority).unsqueeze(-1).expand(-1, 2)
        with pytest.raises(error, match=match):
            rb.update_tensordict_priority(batch_of(index, td_error))
        np.testing.assert_array_equal(sum_tree(rb.sampler)[:8], tree)

    def test_valid_updates_still_pass(self):
        rb = self.proportional(eps=0.0, alpha=1.0)
        rb.update_priority(torch.tensor([-1, 7, 0]), torch.tensor([5.0, 3.0, 2.0]))  # -1: skipped
        rb.update_priority(torch.tensor(4), 6.0)
        np.testing.assert_allclose(sum_tree(rb.sampler)[[0, 4, 7]], [2.0, 6.0, 3.0])
        rb.update_priority(torch.tensor([-1]), torch.tensor([1.0]))  # only "no write"
        assert rb.sampler._max_priority[0] == 6.0

    @pytest.mark.parametrize(
        "name,value,match",
        [
            ("alpha", float("nan"), r"alpha must be a finite number >= 0, got alpha=nan"),
            ("alpha", -0.5, r"alpha must be a finite number >= 0, got alpha=-0.5"),
            ("beta", float("inf"), r"beta must be a finite number >= 0, got beta=inf"),
            ("eps", float("nan"), r"eps must be a finite number >= 0, got eps=nan"),
            ("offset", 1.5, r"offset must lie in \[0, 1\], got offset=1.5"),
        ],
    )
    @pytest.mark.parametrize("sampler", ["proportional", "rank", "uniform"])
    def test_bad_constructor_values_are_refused(self, sampler, name, value, match):
        # before: make_replay_buffer("proportional", alpha=nan) was accepted
        with pytest.raises(ValueError, match=match):
            make_replay_buffer(sampler, capacity=8, batch_size=4, **{name: value})

    @pytest.mark.parametrize("reduction", reductions.TORCHRL_REDUCTIONS)
    def test_extend_with_per_agent_priorities_reduces_like_the_rank_buffer(self, reduction):
        # before: "RuntimeError: Failed to update priority of extended data" (TorchRL
        # reshaped the [8, 2] priorities to the [8] index); the rank buffer reduced them
        td_error = torch.rand(8, 2, generator=torch.Generator().manual_seed(4)) + 0.1
        data = batch_of(torch.arange(8), td_error).exclude("index")
        data["obs"] = torch.zeros(8, 1)
        by_rank = make_replay_buffer("rank", capacity=16, batch_size=4, reduction=reduction, eps=0)
        by_rank.extend(data.clone())
        rb = make_replay_buffer(
            "proportional", capacity=16, batch_size=4, reduction=reduction, eps=0.0, alpha=1.0
        )
        rb.extend(data.clone())
        np.testing.assert_allclose(
            sum_tree(rb.sampler)[:8], by_rank.sampler.priorities()[:8].numpy(), rtol=1e-6
        )
        np.testing.assert_allclose(
            sum_tree(rb.sampler)[:8], expected_reduction(td_error.numpy(), reduction), rtol=1e-6
        )


class TestPriorityValuesShapes:
    def test_a_flattenable_but_wrong_shape_is_refused(self):
        # before: a [2, 2] priority for 4 indices was silently flattened to [4]
        reduce = lambda p: reduce_per_agent(p, "max")  # noqa: E731
        msg = r"a \[n\] or a \[n, \.\.\.\] tensor for n=4 indices, got a tensor of shape \(2, 2\)"
        with pytest.raises(ValueError, match=msg):
            priority_values(torch.ones(2, 2), 4, reduce)
        sampler = RankPrioritizedSampler(8)
        with pytest.raises(ValueError, match=msg):
            sampler.update_priority(torch.arange(4), torch.ones(2, 2))
        assert sampler.size == 0
        rb = TestProportionalInputChecks.proportional()
        with pytest.raises(ValueError, match=msg):
            rb.update_priority(torch.arange(4), torch.ones(2, 2))
        # the allowed shapes: a number, [n], [n, ...] (reduced), a one-element tensor
        for priority in (2.0, torch.ones(4), torch.ones(4, 3), torch.ones(4, 1, 2), torch.ones(1)):
            assert priority_values(priority, 4, reduce).shape == (4,)
