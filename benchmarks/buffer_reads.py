"""The replay buffer's reads: TorchRL's ``LazyTensorStorage`` beside the package's ``GatherTensorStorage``.

A training update samples 1024 transitions; the sampler's part (the indices and
weights) is ``benchmarks/replay_sampler.py``'s, this script times the rest, the
storage reading the 1024 rows of every stored entry. Both storages hold the
same rows: the default run's transitions (one collected batch of ``agv-train``
with no overrides, repeated up to ``--filled`` rows, without the entries the
trainer leaves out of its buffer), and read the same random indices, in turns,
in one process:

* ``LazyTensorStorage.get``: TorchRL's read, the tensordict indexed with the
  index tensor (advanced indexing of every leaf);
* ``GatherTensorStorage.get``: ``index_select`` of every leaf's rows (what
  ``make_replay_buffer`` builds).

It checks that both read the same values, then prints a markdown table of the
median and mean milliseconds per read and their ratio.

    python benchmarks/buffer_reads.py                 # ~1 minute
    python benchmarks/buffer_reads.py --threads 2     # as agv-train runs (two threads)
"""

from __future__ import annotations

import argparse
import platform
import statistics
import tempfile
import time

import torch
from tensordict import TensorDictBase
from torchrl.data import LazyTensorStorage

from agv_torchrl.config import compose_config
from agv_torchrl.data import GatherTensorStorage
from agv_torchrl.training import Trainer
from agv_torchrl.training.trainer import UNREPLAYED_KEYS


def default_rows(overrides: list[str]) -> TensorDictBase:
    """One collected batch of the default run, as the trainer stores it."""
    cfg = compose_config(["logger=none", *overrides])
    with tempfile.TemporaryDirectory() as run_dir:
        trainer = Trainer(cfg, run_dir)
        batch = next(iter(trainer.collector))
        trainer.collector.shutdown()
    return batch.exclude(*UNREPLAYED_KEYS).reshape(-1)


def filled_storages(rows: TensorDictBase, filled: int) -> dict[str, LazyTensorStorage]:
    """Both storages, of capacity ``filled``, holding ``rows`` repeated to ``filled`` rows."""
    copies = -(-filled // rows.shape[0])
    data = torch.cat([rows] * copies)[:filled]
    storages = {
        "LazyTensorStorage (TorchRL)": LazyTensorStorage(filled),
        "GatherTensorStorage": GatherTensorStorage(filled),
    }
    for storage in storages.values():
        storage.set(torch.arange(filled), data.clone())
    return storages


def check_same_reads(storages: dict[str, LazyTensorStorage], index: torch.Tensor) -> None:
    """Raises unless every storage reads the same entries and values at ``index``."""
    reads = [storage.get(index) for storage in storages.values()]
    first = reads[0]
    for other in reads[1:]:
        if set(other.keys(True, True)) != set(first.keys(True, True)):
            raise AssertionError("the storages read different entries")
        for key in first.keys(True, True):
            if not torch.equal(first[key], other[key]):
                raise AssertionError(f"the storages read different values of {key}")


def measure(
    storages: dict[str, LazyTensorStorage], batch: int, rounds: int, per_round: int, seed: int
) -> dict[str, list[float]]:
    """Seconds per read of ``batch`` random rows, per storage, in interleaved rounds."""
    gen = torch.Generator().manual_seed(seed)
    filled = len(next(iter(storages.values())))
    times: dict[str, list[float]] = {name: [] for name in storages}
    names = list(storages)
    for r in range(rounds):
        for name in names if r % 2 == 0 else names[::-1]:
            storage = storages[name]
            for _ in range(per_round):
                index = torch.randint(0, filled, (batch,), generator=gen)
                start = time.perf_counter()
                storage.get(index)
                times[name].append(time.perf_counter() - start)
    return times


def table(times: dict[str, list[float]]) -> str:
    ref = next(iter(times))
    ref_med, ref_mean = statistics.median(times[ref]), statistics.fmean(times[ref])
    lines = [
        "| storage | median (ms) | mean (ms) | median / TorchRL's | mean / TorchRL's |",
        "|---|---:|---:|---:|---:|",
    ]
    for name, t in times.items():
        med, mean = statistics.median(t), statistics.fmean(t)
        lines.append(
            f"| {name} | {med * 1e3:.3f} | {mean * 1e3:.3f} | {med / ref_med:.2f} | "
            f"{mean / ref_mean:.2f} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--filled", type=int, default=750_000, help="rows stored (default run)")
    parser.add_argument("--batch", type=int, default=1024)
    parser.add_argument("--rounds", type=int, default=10)
    parser.add_argument("--per-round", type=int, default=50)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "overrides", nargs="*", help="Hydra overrides of the run whose transitions are stored"
    )
    args = parser.parse_args()
    if min(args.filled, args.batch, args.rounds, args.per_round, args.threads) < 1:
        parser.error("--filled, --batch, --rounds, --per-round and --threads must be >= 1")
    torch.set_num_threads(args.threads)
    rows = default_rows(args.overrides)
    storages = filled_storages(rows, args.filled)
    check_same_reads(storages, torch.randint(0, args.filled, (args.batch,)))
    times = measure(storages, args.batch, args.rounds, args.per_round, args.seed)
    row_bytes = sum(v[0].numel() * v.element_size() for v in rows.values(True, True))
    print(
        f"{args.filled} rows of {row_bytes} bytes in {len(list(rows.keys(True, True)))} "
        f"entries, batch {args.batch}, {args.threads} thread(s), {args.rounds} rounds of "
        f"{args.per_round} reads; torch {torch.__version__}, {platform.machine()}\n"
    )
    print(table(times))


if __name__ == "__main__":
    main()
