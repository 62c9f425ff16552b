"""A collection step of ``+experiment=warehouse``: the planner on the env's routes, or on its own.

The preset's env writes each AGV's next route waypoint into its observation
(``path_hint``) and its teacher, ``PlannerPolicy``, follows the same routes
from the same state. Since 2026-12-23 the planner takes the env's ``Routes``
(``env.routes``) when its own would be the same, and ``Routes.waypoints_to``
hands the waypoints the step worked out to the planner; before, the planner
built its own ``Routes`` and worked them out again.

For each ``--agents`` count N: two envs of ``+experiment=warehouse
env=warehouse_N`` with ``--worlds`` worlds and the same seed, one driven by a
planner on the env's routes, one by a planner on a ``Routes`` of its own (the
code of before), stepped in turns as a collector does (the planner on the
state the step handed out, then ``step_and_maybe_reset``). The script checks
that both pick the same actions at every step (so both envs go through the
same states), then reports milliseconds per step, the best of ``--rounds``
rounds of ``--steps`` steps of each. One torch thread. Prints a markdown table.

    python benchmarks/shared_routes.py                   # 16 worlds (the preset's), 8 and 16 AGVs
    python benchmarks/shared_routes.py --agents 8 16 32 64 --worlds 16 64
"""

from __future__ import annotations

import argparse
import platform
import time

import torch

from agv_torchrl.baselines.planner import PlannerPolicy
from agv_torchrl.config import compose_config
from agv_torchrl.envs.routes import Routes
from agv_torchrl.training import make_env


def pair(n_agents: int, worlds: int) -> list[tuple]:
    """``(env, planner, td)`` with the planner on the env's routes, then one on its own."""
    cfg = compose_config(["+experiment=warehouse", f"env=warehouse_{n_agents}"])
    out = []
    for shared in (True, False):
        env = make_env(cfg, num_envs=worlds, seed=0)
        planner = PlannerPolicy(env)
        if not shared:  # as before: routes of its own, built as the env's are
            planner.routes = Routes(env.floor, inflation=2 * env.collision_distance)
        out.append([env, planner, env.reset()])
    if out[0][1].routes is not out[0][0].routes:
        raise SystemExit("the planner did not take the env's routes")
    return out


def run(sides: list, steps: int) -> list[float]:
    """``steps`` collection steps of each side in turn; milliseconds per step of each."""
    ms = []
    for side in sides:
        env, planner, td = side
        start = time.perf_counter()
        for _ in range(steps):
            td = env.step_and_maybe_reset(planner(td))[1]
        side[2] = td
        ms.append(1e3 * (time.perf_counter() - start) / steps)
    return ms


def check_same_actions(sides: list, steps: int) -> None:
    """Steps both sides together and stops the script if they pick different actions."""
    (env_a, plan_a, td_a), (env_b, plan_b, td_b) = sides
    for step in range(steps):
        td_a, td_b = plan_a(td_a), plan_b(td_b)
        if not torch.equal(td_a["agents", "action"], td_b["agents", "action"]):
            raise SystemExit(f"step {step}: the planners on shared and own routes act differently")
        td_a, td_b = env_a.step_and_maybe_reset(td_a)[1], env_b.step_and_maybe_reset(td_b)[1]
    sides[0][2], sides[1][2] = td_a, td_b


def measure(n_agents: int, worlds: int, rounds: int, steps: int) -> tuple[float, float]:
    sides = pair(n_agents, worlds)
    check_same_actions(sides, steps)
    best = [float("inf"), float("inf")]
    for _ in range(rounds):
        for i, ms in enumerate(run(sides, steps)):
            best[i] = min(best[i], ms)
    return best[0], best[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--agents", type=int, nargs="+", default=[8, 16])
    parser.add_argument("--worlds", type=int, nargs="+", default=[16])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--steps", type=int, default=50)
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"# {platform.machine()}, 1 torch thread, torch {torch.__version__}")
    print("| AGVs | worlds | own routes (ms/step) | shared (ms/step) | shared / own |")
    print("|---|---|---|---|---|")
    for n in args.agents:
        for worlds in args.worlds:
            shared, own = measure(n, worlds, args.rounds, args.steps)
            print(
                f"| {n} | {worlds} | {own:.2f} | {shared:.2f} | {shared / own:.2f}x |", flush=True
            )


if __name__ == "__main__":
    main()
