"""Steps per second of ``gymnasium.make_vec("agv_torchrl/AGV-v0")``: native vs ``SyncVectorEnv``.

* **native**: ``make_vec(..., vectorization_mode="vector_entry_point")``, the
  :class:`~agv_torchrl.envs.gym_vector.AGVVectorEnv`: one ``AGVEnv`` with
  ``num_envs`` worlds stepped as one batch;
* **sync**: ``make_vec(..., vectorization_mode="sync")``, Gymnasium's
  ``SyncVectorEnv`` over ``num_envs`` Python copies of ``AGVGymEnv``.

Both run the same loop: ``envs.step(actions)`` with uniformly random actions
(drawn beforehand), next-step autoresets included (random AGVs sometimes park
early, and every world truncates at step 25). Throughput is ``num_envs * steps /
seconds`` (world-steps per second), on one torch thread. Each cell is the best of
``--repeats`` timings of at least ``--min-time`` seconds; the two take turns, so
that a busy machine slows them alike.

Usage::

    python benchmarks/gym_vector.py                    # 64 and 1024 envs, under a minute
    python benchmarks/gym_vector.py --sizes 16 256 4096 --repeats 5
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import gymnasium as gym
import numpy as np
import torch

import agv_torchrl  # noqa: F401  (registers agv_torchrl/AGV-v0 and its vector entry point)

MODES = {"native": "vector_entry_point", "sync": "sync"}


def runner(envs, seed: int):
    """``run(steps) -> world_steps``: ``steps`` calls of ``envs.step`` with random actions."""
    envs.reset(seed=seed)
    rng = np.random.default_rng(seed)
    pool = rng.integers(0, envs.single_action_space.n, size=(64, envs.num_envs))

    def run(steps: int) -> int:
        for t in range(steps):
            envs.step(pool[t % len(pool)])
        return steps * envs.num_envs

    return run


def calibrate(run, min_time: float) -> int:
    """The number of steps that ``run`` takes at least ``min_time`` seconds for."""
    run(2)  # warm-up
    steps = 2
    while True:
        start = time.perf_counter()
        run(steps)
        elapsed = time.perf_counter() - start
        if elapsed >= min_time:
            return steps
        steps = max(steps * 2, int(steps * min_time / max(elapsed, 1e-9) * 1.2))


def measure(num_envs: int, min_time: float, repeats: int) -> dict[str, float]:
    """Best world-steps per second of each mode, the modes taking turns."""
    runs = {}
    for name, mode in MODES.items():
        envs = gym.make_vec("agv_torchrl/AGV-v0", num_envs=num_envs, vectorization_mode=mode)
        runs[name] = runner(envs, seed=0)
    steps = {name: calibrate(run, min_time) for name, run in runs.items()}
    best = dict.fromkeys(runs, 0.0)
    for _ in range(repeats):
        for name, run in runs.items():
            start = time.perf_counter()
            done = run(steps[name])
            best[name] = max(best[name], done / (time.perf_counter() - start))
    return best


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[64, 1024])
    parser.add_argument("--min-time", type=float, default=1.0, help="seconds per timing")
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"# {platform.machine()} {os.cpu_count()} cores, Python {platform.python_version()}, "
        f"gymnasium {gym.__version__}, torch {torch.__version__}, one torch thread, "
        f"load average {load:.1f}"
    )
    print("| num_envs | native (AGVVectorEnv) | SyncVectorEnv of AGVGymEnv | native / sync |")
    print("|---|---|---|---|")
    for n in args.sizes:
        best = measure(n, args.min_time, args.repeats)
        ratio = best["native"] / best["sync"]
        print(f"| {n} | {best['native']:,.0f} | {best['sync']:,.0f} | {ratio:,.0f}x |", flush=True)


if __name__ == "__main__":
    main()
