"""Env steps per second of AGVEnv, VMAS ``navigation`` and MPE2 ``simple_spread_v3``.

Throughput is ``num_envs * steps / seconds`` (world-steps per second) with random
actions on one CPU thread (``torch.set_num_threads(1)``).

* ``AGVEnv`` and VMAS (through TorchRL's ``VmasEnv``) are stepped on the same path,
  a tight loop of ``td = env.rand_action(td); td = env.step(td); td = step_mdp(td)``
  after one ``reset``. No reset happens inside the timed loop: AGVEnv worlds run on
  past their 25-step truncation (their physics does not change), VMAS has no step
  limit by default. Both envs keep their defaults (AGVEnv: one-hot actions with
  ``validate_actions=True``; VMAS: continuous actions, 12 lidar rays).
* MPE2 is the PettingZoo parallel API, one Python object per world: ``num_envs``
  copies are stepped in a plain sequential loop with ``action_space(a).sample()``
  actions and reset when done. Its cost grows linearly in the copies, so at most
  ``--mpe-max-copies`` copies are timed and their per-world rate is reported.

Each cell is the best of ``--repeats`` timings of at least ``--min-time`` seconds;
within a row the envs take turns (one timing each per round), so that a busy
machine slows them alike.
``--with-reset`` times ``env.step_and_maybe_reset`` instead, with 25-step episodes
(VMAS: ``max_steps=25``), the path a collector takes: partial resets included.
``--collector`` times a TorchRL ``Collector`` (the synchronous one) with a random
policy (``policy=None``), defaults otherwise, iterated for batches of
``--collector-steps`` steps of every world: the path a new user takes.
Random AGVs often reach their targets early, so some AGVEnv world resets at almost
every step; ``--lockstep`` (``terminate_on_completion=False``, as the trainer runs)
makes every world end at step 25, all at once.
``agv_unchecked`` in ``--envs`` is AGVEnv with ``validate_actions=False`` (no
check of the actions, and no host read for it: for policies whose outputs are
trusted), beside the default one.
``agv_physics`` in ``--envs`` times AGVEnv's own ``_step`` alone, called again and
again on one random action: no TorchRL ``step``, no ``rand_action``, no reset, no
``step_mdp``. No path through TorchRL can be faster, so ``physics / VMAS`` is the
ceiling of the ``AGV / VMAS`` ratio on every path at that size.
``--warehouse`` builds AGVEnv from the ``env=warehouse_N`` preset of each
``--agents`` count N (``conf/env/warehouse_N.yaml``: a layout, lifelong tasks, the
local observation), beside VMAS ``navigation`` with N agents, and adds AGVEnv's
AGV-steps per second (world-steps times N) and the bytes per world of one step's
output (observation, info, state handed out).

Usage::

    python benchmarks/env_throughput.py                      # the full table
    python benchmarks/env_throughput.py --sizes 1024 --agents 2 --envs agv vmas
    python benchmarks/env_throughput.py --warehouse --sizes 1024 --agents 8 16 32 64 \
        --envs agv vmas
    python benchmarks/env_throughput.py --device cuda --envs agv vmas --collector

``--device`` puts AGVEnv and VMAS on that device (MPE2 stays on the CPU, so it is
refused there); every timing then waits for the GPU's queued work.
"""

from __future__ import annotations

import argparse
import functools
import platform
import time
import warnings
from collections.abc import Callable

import torch
from torchrl.envs import EnvBase
from torchrl.envs.utils import step_mdp

from agv_torchrl.envs import AGVEnv

ENVS = ("agv", "vmas", "mpe2", "agv_before", "agv_unchecked", "agv_physics")


def _synchronize() -> None:
    """Waits for the GPU's queued work (a timing ends when the work has, not when it is queued)."""
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        torch.cuda.synchronize()


def _calibrate(run: Callable[[int], int], min_time: float) -> int:
    """Number of steps that ``run`` takes at least ``min_time`` seconds for."""
    run(3)  # warm-up
    steps = 4
    while True:
        _synchronize()
        start = time.perf_counter()
        run(steps)
        _synchronize()
        elapsed = time.perf_counter() - start
        if elapsed >= min_time:
            return steps
        steps = max(steps * 2, int(steps * min_time / max(elapsed, 1e-9) * 1.2))


def _time_interleaved(
    runs: dict[str, Callable[[int], int]], min_time: float, repeats: int
) -> dict[str, float]:
    """Best world-steps per second of each ``run(steps) -> world_steps``.

    The envs take turns, ``repeats`` rounds of one timing each, so that a busy
    machine slows them alike and their ratio stays fair.
    """
    steps = {name: _calibrate(run, min_time) for name, run in runs.items()}
    best = dict.fromkeys(runs, 0.0)
    for _ in range(repeats):
        for name, run in runs.items():
            _synchronize()
            start = time.perf_counter()
            done = run(steps[name])
            _synchronize()
            best[name] = max(best[name], done / (time.perf_counter() - start))
    return best


def torchrl_runner(env, *, with_reset: bool) -> Callable[[int], int]:
    """The loop timed for AGVEnv and VmasEnv: random actions, ``step``, ``step_mdp``."""
    state = {"td": env.reset()}
    worlds = env.batch_size.numel()

    def run(steps: int) -> int:
        td = state["td"]
        for _ in range(steps):
            td = env.rand_action(td)
            if with_reset:
                _, td = env.step_and_maybe_reset(td)
            else:
                td = step_mdp(env.step(td))
        state["td"] = td
        return steps * worlds

    return run


def physics_runner(env) -> Callable[[int], int]:
    """AGVEnv's ``_step`` alone, on one fixed random action (the worlds run on past their end)."""
    td = env.rand_action(env.reset())
    worlds = env.batch_size.numel()

    def run(steps: int) -> int:
        for _ in range(steps):
            env._step(td)
        return steps * worlds

    return run


def collector_runner(env, steps_per_batch: int) -> Callable[[int], int]:
    """Batches of a TorchRL ``Collector`` with a random policy and auto-resets."""
    from torchrl.collectors import Collector

    worlds = env.batch_size.numel()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # its deprecation notices of weight updaters
        collector = Collector(env, None, frames_per_batch=worlds * steps_per_batch, total_frames=-1)
    batches = iter(collector)

    def run(steps: int) -> int:
        for _ in range(steps):
            next(batches)
        return steps * steps_per_batch * worlds

    return run


def make_agv(
    num_envs: int,
    n_agents: int,
    *,
    lockstep: bool = False,
    before: bool = False,
    unchecked: bool = False,
    device: str = "cpu",
):
    env = AGVEnv(
        num_envs=num_envs,
        n_agents=n_agents,
        terminate_on_completion=not lockstep,
        validate_actions=not unchecked,
        draw_ahead=not before,
        seed=0,
        device=device,
    )
    if before:  # TorchRL's generic partial reset, a merge of the reset worlds per entry
        env.maybe_reset = functools.partial(EnvBase.maybe_reset, env)
    return env


def make_warehouse(num_envs: int, n_agents: int, device: str = "cpu") -> AGVEnv:
    """AGVEnv of the ``env=warehouse_{n_agents}`` preset, with the env's own rules of the world.

    ``env_rules=paper`` keeps ``collision_response``, ``proximity_weight`` and
    ``action_mask`` at AGVEnv's defaults, as the arena rows do.
    """
    from agv_torchrl.config import compose_config
    from agv_torchrl.training.builders import make_env

    cfg = compose_config([f"env=warehouse_{n_agents}", "env_rules=paper", f"device={device}"])
    return make_env(cfg, num_envs=num_envs, seed=0)


def make_vmas(num_envs: int, n_agents: int, max_steps: int | None = None, device: str = "cpu"):
    from torchrl.envs.libs.vmas import VmasEnv

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return VmasEnv(
            "navigation",
            num_envs=num_envs,
            n_agents=n_agents,
            max_steps=max_steps,
            device=device,
            seed=0,
        )


def mpe2_runner(num_envs: int, n_agents: int, max_copies: int) -> tuple[Callable[[int], int], int]:
    """Sequential loop over ``min(num_envs, max_copies)`` PettingZoo parallel envs."""
    from mpe2 import simple_spread_v3

    copies = min(num_envs, max_copies)
    envs = [simple_spread_v3.parallel_env(N=n_agents, max_cycles=25) for _ in range(copies)]
    for i, env in enumerate(envs):
        env.reset(seed=i)
        for agent in env.possible_agents:
            env.action_space(agent).seed(i)

    def run(steps: int) -> int:
        for _ in range(steps):
            for env in envs:
                if not env.agents:
                    env.reset()
                env.step({a: env.action_space(a).sample() for a in env.agents})
        return steps * copies

    return run, copies


def _device_name(device: str) -> str:
    return torch.cuda.get_device_name(torch.device(device)) if device.startswith("cuda") else device


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1, 64, 1024, 4096])
    parser.add_argument("--agents", type=int, nargs="+", default=[1, 2, 4])
    parser.add_argument(
        "--envs",
        nargs="+",
        default=["agv", "vmas", "mpe2"],
        choices=ENVS,
        help="agv_before: AGVEnv's earlier reset path (draw_ahead=False, TorchRL's "
        "generic maybe_reset), the same-process baseline of the reset and collector paths; "
        "agv_unchecked: AGVEnv(validate_actions=False), for trusted actions; "
        "agv_physics: AGVEnv's _step alone (the ceiling of every TorchRL path)",
    )
    parser.add_argument("--min-time", type=float, default=0.5)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--mpe-max-copies", type=int, default=64)
    parser.add_argument("--with-reset", action="store_true")
    parser.add_argument("--collector", action="store_true", help="time a TorchRL Collector")
    parser.add_argument("--collector-steps", type=int, default=16)
    parser.add_argument(
        "--lockstep", action="store_true", help="AGVEnv(terminate_on_completion=False)"
    )
    parser.add_argument(
        "--warehouse", action="store_true", help="AGVEnv of the env=warehouse_N presets"
    )
    parser.add_argument(
        "--device", default="cpu", help="AGVEnv's and VMAS's device (cpu, cuda, cuda:N)"
    )
    args = parser.parse_args()
    if args.device != "cpu" and "mpe2" in args.envs:
        parser.error("mpe2 runs on the CPU only: leave it out of --envs with --device")
    torch.set_num_threads(1)
    torch.manual_seed(0)

    print(
        f"# {platform.machine()}, {torch.get_num_threads()} torch thread, torch {torch.__version__}"
        + (f", device {args.device} ({_device_name(args.device)})" if args.device != "cpu" else "")
    )
    header = "| num_envs | AGVs | " + " | ".join(f"{e} steps/s" for e in args.envs)
    if {"agv", "vmas"} <= set(args.envs):
        header += " | AGV / VMAS"
    if {"agv", "agv_before"} <= set(args.envs):
        header += " | AGV / before"
    if {"agv", "agv_unchecked"} <= set(args.envs):
        header += " | unchecked / AGV"
    if {"agv_physics", "vmas"} <= set(args.envs):
        header += " | physics / VMAS"
    if args.warehouse:
        header += " | AGV AGV-steps/s | AGV bytes/world"
    print(header + " |")
    print("|" + "---|" * (header.count("|")))
    notes = set()
    for n_agents in args.agents:
        for num_envs in args.sizes:
            runs = {}
            episodes = args.with_reset or args.collector  # 25-step episodes, auto-reset
            for name in args.envs:
                if name == "agv_physics":  # the same world as the "agv" column
                    runs[name] = physics_runner(
                        make_warehouse(num_envs, n_agents, args.device)
                        if args.warehouse
                        else make_agv(
                            num_envs, n_agents, lockstep=args.lockstep, device=args.device
                        )
                    )
                elif name in ("agv", "agv_before", "agv_unchecked", "vmas"):
                    if name == "vmas":
                        env = make_vmas(num_envs, n_agents, 25 if episodes else None, args.device)
                    elif args.warehouse and name == "agv":
                        env = make_warehouse(num_envs, n_agents, args.device)
                        step = env.step(env.rand_action(env.reset()))
                        per_world = step.bytes() / num_envs
                    else:
                        env = make_agv(
                            num_envs,
                            n_agents,
                            lockstep=args.lockstep,
                            before=name == "agv_before",
                            unchecked=name == "agv_unchecked",
                            device=args.device,
                        )
                    if args.collector:
                        runs[name] = collector_runner(env, args.collector_steps)
                    else:
                        runs[name] = torchrl_runner(env, with_reset=args.with_reset)
                else:
                    runs[name], copies = mpe2_runner(num_envs, n_agents, args.mpe_max_copies)
                    if copies < num_envs:
                        notes.add(f"mpe2 at num_envs={num_envs}: {copies} copies timed")
            rate = _time_interleaved(runs, args.min_time, args.repeats)
            cells = [f"{rate[e]:,.0f}" for e in args.envs]
            if "agv" in rate and "vmas" in rate:
                cells.append(f"{rate['agv'] / rate['vmas']:.1f}x")
            if "agv" in rate and "agv_before" in rate:
                cells.append(f"{rate['agv'] / rate['agv_before']:.2f}x")
            if "agv" in rate and "agv_unchecked" in rate:
                cells.append(f"{rate['agv_unchecked'] / rate['agv']:.2f}x")
            if "agv_physics" in rate and "vmas" in rate:
                cells.append(f"{rate['agv_physics'] / rate['vmas']:.1f}x")
            if args.warehouse:
                cells.append(f"{rate['agv'] * n_agents:,.0f}" if "agv" in rate else "")
                cells.append(f"{per_world:,.0f}")
            print(f"| {num_envs} | {n_agents} | " + " | ".join(cells) + " |", flush=True)
    for note in sorted(notes):
        print(f"- {note}")


if __name__ == "__main__":
    main()
