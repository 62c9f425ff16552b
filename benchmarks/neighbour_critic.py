"""The warehouse preset's update with the neighbour critic's two formulations, in one process.

    python benchmarks/neighbour_critic.py                   # 8 and 16 AGVs
    python benchmarks/neighbour_critic.py --agents 8 16 32

For each ``--agents`` N it builds the trainer of ``agv-train +experiment=warehouse
env=warehouse_N`` (MADDPG-per, the neighbour critic, the planner as teacher),
fills its buffer with collected batches, samples one batch and times, in turns
(``--rounds`` rounds of ``--per-round`` calls each, best round kept):

* the whole update (``Trainer._learn``: the losses, backward, both Adam steps,
  the target update, the priority update) with ``NeighbourCritic.values`` (as
  shipped) and with ``NeighbourCritic.values_direct`` (every linear map on the
  ``n k`` messages: the formulation before 2026-12-18);
* the critic alone, forward and backward on that batch, both ways.

Both formulations compute the same function of the same parameters (tested in
``tests/modules/test_neighbour_critic.py``), so the ratio is the speed-up of the
update and nothing else. One torch thread (``--threads``).
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from collections.abc import Callable

import torch

from agv_torchrl.config import compose_config
from agv_torchrl.modules.neighbour_critic import NeighbourCritic
from agv_torchrl.training import Trainer

FAST, DIRECT = NeighbourCritic.values, NeighbourCritic.values_direct


def _best(runs: dict[str, Callable[[], None]], rounds: int, per_round: int) -> dict[str, float]:
    """Best milliseconds per call of each run, the runs taking turns."""
    best = dict.fromkeys(runs, float("inf"))
    for _ in range(rounds):
        for name, run in runs.items():
            run()  # warm
            start = time.perf_counter()
            for _ in range(per_round):
                run()
            best[name] = min(best[name], 1e3 * (time.perf_counter() - start) / per_round)
    return best


def _with(values: Callable, run: Callable[[], None]) -> Callable[[], None]:
    def call() -> None:
        NeighbourCritic.values = values
        try:
            run()
        finally:
            NeighbourCritic.values = FAST

    return call


def measure(n_agents: int, rounds: int, per_round: int) -> dict:
    cfg = compose_config(
        [
            "+experiment=warehouse",
            f"env=warehouse_{n_agents}",
            "train.progress=false",
            "logger=none",
        ]
    )
    trainer = Trainer(cfg, tempfile.mkdtemp())
    batches = iter(trainer.collector)
    while len(trainer.buffer) < 2 * cfg.train.batch_size:
        trainer._ingest(next(batches))
    batch = trainer.buffer.sample()
    critic = trainer.loss.value_network
    obs, action = batch["agents", "observation"], batch["agents", "action"]
    index = batch["agents", "neighbour_index"]

    def critic_pass() -> None:
        critic.zero_grad()
        leaves = obs.clone().requires_grad_(True), action.float().requires_grad_(True)
        critic.values(*leaves, index).sum().backward()

    def update() -> None:
        trainer._learn(batch.clone())

    runs = {
        "update, values": _with(FAST, update),
        "update, values_direct": _with(DIRECT, update),
        "critic, values": _with(FAST, critic_pass),
        "critic, values_direct": _with(DIRECT, critic_pass),
    }
    best = _best(runs, rounds, per_round)
    return {
        "agvs": n_agents,
        "batch_size": cfg.train.batch_size,
        **{f"{name} (ms)": round(ms, 2) for name, ms in best.items()},
        "update speed-up": round(best["update, values_direct"] / best["update, values"], 2),
        "critic speed-up": round(best["critic, values_direct"] / best["critic, values"], 2),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--agents", type=int, nargs="+", default=[8, 16])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--per-round", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"# {platform.machine()}, {args.threads} torch thread(s), torch {torch.__version__}")
    for n in args.agents:
        print(json.dumps(measure(n, args.rounds, args.per_round)), flush=True)


if __name__ == "__main__":
    main()
