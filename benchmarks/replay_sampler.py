"""Benchmark of the replay samplers at the paper's scale (capacity 1e6, batch 1024).

Measures, in one run and on one thread, the per-call cost of

* ``sample(1024)`` followed by ``update_priority`` of the 1024 sampled entries
  (one training update), and
* ``extend(1024)`` on a full buffer (the writer's ``mark_update`` plus the
  sampler's ``extend``: overwritten slots take the maximum priority),

for :class:`agv_torchrl.data.RankPrioritizedSampler` (its numba backend, the
default when numba is installed, and its numpy reference backend), TorchRL's
``PrioritizedSampler`` (C++ sum tree) and ``RandomSampler``, first at the
sampler level (the algorithm alone), then through a ``TensorDictReplayBuffer``
(``rb.sample()`` + ``rb.update_tensordict_priority`` and ``rb.extend``, what a
trainer sees). The samplers are measured in interleaved rounds so that load
from other processes affects them alike; medians and means are reported (the
mean includes the rank sampler's periodic O(N) fold).

Usage::

    python benchmarks/replay_sampler.py            # prints the markdown section
    python benchmarks/replay_sampler.py --write    # also writes benchmarks/RESULTS_replay.md
    # the whole cycle of the numba rank sampler at several fold thresholds (the size of
    # the recent set merged into the sorted array); --write keeps it as its own section
    python benchmarks/replay_sampler.py --fold-thresholds 8000 16000 32000 64000 --write
"""

from __future__ import annotations

import argparse
import logging
import os
import platform
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import torch
from tensordict import TensorDict
from torchrl.data import (
    LazyTensorStorage,
    PrioritizedSampler,
    RandomSampler,
    TensorDictReplayBuffer,
)

from agv_torchrl.data import RankPrioritizedSampler
from agv_torchrl.data.rank import HAVE_NUMBA
from agv_torchrl.data.rank.sampler import default_fold_threshold

logger = logging.getLogger("benchmarks.replay_sampler")

MACHINE = "2-core x86_64, torch 2.14.1, 1 thread"
RESULTS = Path(__file__).with_name("RESULTS_replay.md")


def _make_samplers(capacity: int) -> dict[str, Callable[[], object]]:
    """The samplers compared; the first one gets the verdict."""

    def rank(backend: str) -> Callable[[], object]:
        return lambda: RankPrioritizedSampler(
            capacity, alpha=0.6, offset=0.442, beta=0.4, backend=backend
        )

    samplers = {"RankPrioritizedSampler (numba)": rank("numba")} if HAVE_NUMBA else {}
    samplers.update(
        {
            "RankPrioritizedSampler (numpy)": rank("numpy"),
            "PrioritizedSampler (TorchRL)": lambda: PrioritizedSampler(
                capacity, alpha=0.6, beta=0.4
            ),
            "RandomSampler (TorchRL)": RandomSampler,
        }
    )
    return samplers


def _versions() -> str:
    if not HAVE_NUMBA:
        return "numba not installed"
    import numba
    import numpy

    return f"numba {numba.__version__}, numpy {numpy.__version__}"


def _filled_storage(capacity: int) -> LazyTensorStorage:
    storage = LazyTensorStorage(capacity)
    data = TensorDict({"obs": torch.zeros(capacity, 4)}, [capacity])
    storage.set(torch.arange(capacity), data)
    return storage


class _SamplerBench:
    """Sampler-level operations on a full storage."""

    def __init__(self, name: str, sampler, storage, capacity: int, batch: int, seed: int) -> None:
        self.name, self.sampler, self.storage = name, sampler, storage
        self.capacity, self.batch = capacity, batch
        self.prioritized = isinstance(sampler, PrioritizedSampler)
        self.gen = torch.Generator().manual_seed(seed)
        sampler._rng = torch.Generator().manual_seed(seed + 1)
        if self.prioritized:
            sampler.update_priority(
                torch.arange(capacity), torch.rand(capacity, generator=self.gen)
            )
        self.cursor = 0

    def sample_update(self) -> None:
        index, _ = self.sampler.sample(self.storage, self.batch)
        if self.prioritized:
            self.sampler.update_priority(index, torch.rand(self.batch, generator=self.gen))

    def extend(self) -> None:
        index = torch.arange(self.cursor, self.cursor + self.batch) % self.capacity
        self.cursor = (self.cursor + self.batch) % self.capacity
        self.sampler.mark_update(index, storage=self.storage)
        self.sampler.extend(index)

    def cycle(self) -> None:
        self.sample_update()
        self.extend()


class _BufferBench:
    """The same operations through a TensorDictReplayBuffer."""

    def __init__(self, name: str, sampler, capacity: int, batch: int, seed: int) -> None:
        self.name, self.batch = name, batch
        self.gen = torch.Generator().manual_seed(seed)
        self.rb = TensorDictReplayBuffer(
            storage=_filled_storage(capacity),
            sampler=sampler,
            priority_key="td_error",
            batch_size=batch,
            generator=torch.Generator().manual_seed(seed + 1),
        )
        self.prioritized = isinstance(sampler, PrioritizedSampler)
        if self.prioritized:
            sampler.update_priority(
                torch.arange(capacity), torch.rand(capacity, generator=self.gen)
            )
        self.chunk = TensorDict({"obs": torch.ones(batch, 4)}, [batch])

    def sample_update(self) -> None:
        td = self.rb.sample()
        if self.prioritized:
            td["td_error"] = torch.rand(self.batch, generator=self.gen)
            self.rb.update_tensordict_priority(td)

    def extend(self) -> None:
        self.rb.extend(self.chunk.clone())

    def cycle(self) -> None:
        self.sample_update()
        self.extend()


def _measure(benches: list, op: str, rounds: int, per_round: int, warmup: int) -> dict[str, list]:
    times: dict[str, list] = {b.name: [] for b in benches}
    for bench in benches:
        for _ in range(warmup):
            getattr(bench, op)()
    for _ in range(rounds):
        for bench in benches:
            fn = getattr(bench, op)
            for _ in range(per_round):
                start = time.perf_counter()
                fn()
                times[bench.name].append(time.perf_counter() - start)
    return times


def _rows(times: dict[str, list], ref: str) -> list[tuple[str, float, float, float, float]]:
    ref_med = statistics.median(times[ref])
    ref_mean = statistics.fmean(times[ref])
    rows = []
    for name, ts in times.items():
        med, mean = statistics.median(ts), statistics.fmean(ts)
        rows.append((name, med * 1e3, mean * 1e3, med / ref_med, mean / ref_mean))
    return rows


#: per operation: the bar's text, whether it is judged on the median (else the mean), the bound
BARS = {
    "sample_update": (
        "median sample + update at most 1.5x TorchRL's `PrioritizedSampler`, ranks exact",
        True,
        1.5,
    ),
    "cycle": (
        "the whole cycle at most TorchRL's `PrioritizedSampler` cost, on the mean, i.e. "
        "the total time, folds included",
        False,
        1.0,
    ),
}


def _verdict(op: str, name: str, med: float, mean: float, rmed: float, rmean: float) -> str:
    text, on_median, bound = BARS[op]
    judged, other = (rmed, rmean) if on_median else (rmean, rmed)
    verdict = "met" if judged <= bound else "missed"
    return (
        f"Bar ({text}): **{verdict}** here by {name}, at {judged:.2f}x "
        f"({other:.2f}x on the {'mean' if on_median else 'median'})."
    )


def run(capacity: int, batch: int, rounds: int, per_round: int, seed: int) -> str:
    """Runs the benchmark and returns the markdown section."""
    torch.set_num_threads(1)
    storage = _filled_storage(capacity)
    factories = _make_samplers(capacity)
    ref = "PrioritizedSampler (TorchRL)"
    lines = [
        "## Replay sampler",
        "",
        f"Machine: {MACHINE} ({platform.machine()}, Python {platform.python_version()}, "
        f"{_versions()}). Date: {time.strftime('%Y-%m-%d')}.",
        "",
        "Command: `python benchmarks/replay_sampler.py --write"
        + (
            ""
            if (capacity, batch, rounds, per_round) == (1_000_000, 1024, 12, 50)
            else f" --capacity {capacity} --batch {batch} --rounds {rounds} --per-round {per_round}"
        )
        + "`",
        "",
        f"Full buffer of capacity {capacity:,}, batch {batch}, alpha 0.6, offset 0.442, "
        f"beta 0.4; {rounds} interleaved rounds of {per_round} calls per sampler and "
        "operation. Milliseconds per call; the ratios are to TorchRL's "
        "`PrioritizedSampler`. The mean includes the rank sampler's periodic O(N) fold "
        "of its recent set into the sorted array, which the median hides.",
        "",
    ]
    levels = (
        (
            "Sampler level",
            "`sampler.sample(storage, 1024)` + `sampler.update_priority(index, priority)`",
            "`sampler.mark_update(index)` + `sampler.extend(index)` (what a buffer calls)",
            "the whole cycle: sample + update + mark_update + extend",
            lambda: [
                _SamplerBench(n, f(), storage, capacity, batch, seed) for n, f in factories.items()
            ],
        ),
        (
            "Through `TensorDictReplayBuffer`",
            "`rb.sample()` + `rb.update_tensordict_priority(td)`",
            "`rb.extend(td)` (1024 entries of 4 floats)",
            "the whole cycle: `rb.sample()` + `rb.update_tensordict_priority(td)` + `rb.extend(td)`",
            lambda: [_BufferBench(n, f(), capacity, batch, seed) for n, f in factories.items()],
        ),
    )
    load_before = os.getloadavg()[0]
    for title, sample_desc, extend_desc, cycle_desc, make in levels:
        benches = make()
        for op, desc in (
            ("sample_update", sample_desc),
            ("extend", extend_desc),
            ("cycle", cycle_desc),
        ):
            logger.info("measuring %s / %s", title, op)
            times = _measure(benches, op, rounds, per_round, warmup=max(5, per_round // 5))
            lines += [
                f"**{title}: {desc}**",
                "",
                "| sampler | median (ms) | mean (ms) | median / TorchRL PER | mean / TorchRL PER |",
                "|---|---:|---:|---:|---:|",
            ]
            rows = _rows(times, ref)
            for name, med, mean, rmed, rmean in rows:
                lines.append(f"| {name} | {med:.3f} | {mean:.3f} | {rmed:.2f} | {rmean:.2f} |")
            lines.append("")
            if op in BARS:
                lines += [_verdict(op, *rows[0]), ""]
        del benches
    lines += [
        "Notes: the rank sampler's ranks are exact at every sample with either backend "
        "(the tests compare its structure with a from-scratch sort after every update, "
        "and the two backends with each other). The numba backend compiles its hot loops: "
        "the rank draws and their weights (one pass: the inverse CDF, the mixture, the "
        "importance weights), the checks and keys of an update (one pass), the rank "
        "lookups, the fenced search of the 1024 new keys in the sorted array of 1e6, the "
        "stale/recent merges and the O(N) fold; numpy keeps the sorts and torch the RNG "
        "calls. The numpy backend is the reference implementation. The fold, every ~8 "
        "cycles (1-3 ms, slower when other jobs compete for memory bandwidth), is most of "
        "the gap between the mean and the median. `extend` pays a search per overwritten "
        "slot for its old position (not known from a previous sample) and one for its new "
        "one, where the sum tree writes one leaf path; most of what is left is random "
        "accesses to the per-slot table and the sorted array (8 MB each) and the O(N) fold, "
        "both bound by memory rather than by instructions.",
        "",
    ]
    lines.append(
        f"Load average (1 min) at the start and end of the run: {load_before:.1f} and "
        f"{os.getloadavg()[0]:.1f} (other jobs share the 2 cores; the interleaved rounds "
        "expose all samplers to it alike)."
    )
    return "\n".join(lines) + "\n"


FOLD_TITLE = "## Fold threshold of the rank sampler"


def run_fold_sweep(
    capacity: int, batch: int, rounds: int, per_round: int, seed: int, thresholds: list[int]
) -> str:
    """The whole cycle (sampler level) of the numba rank sampler at each fold threshold,
    beside TorchRL's ``PrioritizedSampler``, in interleaved rounds; the markdown section."""
    if not HAVE_NUMBA:
        raise SystemExit("--fold-thresholds measures the numba backend: pip install numba")
    torch.set_num_threads(1)
    storage = _filled_storage(capacity)
    default = default_fold_threshold(capacity)
    ref = "PrioritizedSampler (TorchRL)"
    factories = {
        f"fold_threshold={t}" + (" (the default)" if t == default else ""): (
            lambda t=t: RankPrioritizedSampler(
                capacity, alpha=0.6, offset=0.442, beta=0.4, backend="numba", fold_threshold=t
            )
        )
        for t in thresholds
    }
    factories[ref] = lambda: PrioritizedSampler(capacity, alpha=0.6, beta=0.4)
    load_before = os.getloadavg()[0]
    benches = [_SamplerBench(n, f(), storage, capacity, batch, seed) for n, f in factories.items()]
    times = _measure(benches, "cycle", rounds, per_round, warmup=max(5, per_round // 5))
    lines = [
        FOLD_TITLE,
        "",
        f"Machine: {MACHINE} ({platform.machine()}, Python {platform.python_version()}, "
        f"{_versions()}). Date: {time.strftime('%Y-%m-%d')}.",
        "",
        "Command: `python benchmarks/replay_sampler.py --fold-thresholds "
        + " ".join(map(str, thresholds))
        + f" --capacity {capacity} --batch {batch} --rounds {rounds} --per-round {per_round}"
        + " --write`",
        "",
        f"The whole cycle (sample + update + mark_update + extend, sampler level) at "
        f"capacity {capacity:,} and batch {batch}; the default threshold is "
        f"`max(1024, 16 sqrt(capacity))` = {default}. A larger threshold folds less often "
        "but searches and merges a larger recent set at every sample.",
        "",
        "| sampler | median (ms) | mean (ms) | median / TorchRL PER | mean / TorchRL PER |",
        "|---|---:|---:|---:|---:|",
    ]
    for name, med, mean, rmed, rmean in _rows(times, ref):
        lines.append(f"| {name} | {med:.3f} | {mean:.3f} | {rmed:.2f} | {rmean:.2f} |")
    lines += [
        "",
        f"Load average (1 min) at the start and end: {load_before:.1f} and "
        f"{os.getloadavg()[0]:.1f}.",
    ]
    return "\n".join(lines) + "\n"


def _split_results() -> tuple[str, str]:
    """The replay-sampler section and the fold-threshold section (with its reading) of
    :data:`RESULTS`; empty strings for what it does not hold yet."""
    text = RESULTS.read_text() if RESULTS.exists() else ""
    text = text.removeprefix("# Benchmark results: replay\n\n")
    main_part, sep, fold_part = text.partition(FOLD_TITLE + "\n")
    return (main_part.rstrip("\n") + "\n" if main_part.strip() else ""), sep + fold_part


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--capacity", type=int, default=1_000_000)
    parser.add_argument("--batch", type=int, default=1024)
    parser.add_argument("--rounds", type=int, default=12)
    parser.add_argument("--per-round", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--write", action="store_true", help=f"write {RESULTS.name}")
    parser.add_argument(
        "--fold-thresholds",
        type=int,
        nargs="+",
        default=None,
        help="measure only the rank sampler's whole cycle at these fold thresholds",
    )
    args = parser.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if args.fold_thresholds is not None:
        if min(args.fold_thresholds) < 1:
            parser.error(f"--fold-thresholds must be >= 1, got {args.fold_thresholds}")
        section = run_fold_sweep(
            args.capacity, args.batch, args.rounds, args.per_round, args.seed, args.fold_thresholds
        )
    else:
        section = run(args.capacity, args.batch, args.rounds, args.per_round, args.seed)
    logger.info("\n%s", section)
    if args.write:  # the section measured replaces its earlier version, the other is kept
        main_part, fold_part = _split_results()
        if args.fold_thresholds is not None:
            fold_part = section
        else:
            main_part = section
        RESULTS.write_text(
            "# Benchmark results: replay\n\n" + main_part + ("\n" + fold_part if fold_part else "")
        )
        logger.info("wrote %s", RESULTS)


if __name__ == "__main__":
    main()
