"""``Routes.waypoints`` of today against an earlier commit's, in turns in one process.

    python benchmarks/routes.py --against d05e17b~1     # the walk before the path table

The earlier ``agv_torchrl/envs/routes.py`` is read with ``git show REV:...`` and
loaded as a module of its own beside today's; both build their ``Routes`` on the
same floor of each ``--layouts`` preset (the warehouse preset's inflation and
horizon) and find the waypoints of the same points (``--points`` points uniformly
on the floor, random goals). The script checks that the waypoints are the same,
bit for bit, then reports milliseconds per call (best of ``--rounds`` rounds of
``--per-round`` calls, the two taking turns) and the ratio. One torch thread.
"""

from __future__ import annotations

import argparse
import platform
import sys
import time
from pathlib import Path

import torch

from agv_torchrl.envs import AGVEnv
from agv_torchrl.envs.routes import Routes

sys.path.insert(0, str(Path(__file__).parent))
from revisions import module_at  # noqa: E402 (the benchmarks' shared loader)


def routes_of(rev: str) -> type:
    """The ``Routes`` class of ``agv_torchrl/envs/routes.py`` at the commit ``rev``."""
    return module_at(rev, "agv_torchrl/envs/routes.py").Routes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--against", required=True, metavar="REV")
    parser.add_argument("--layouts", nargs="+", default=["warehouse_small", "warehouse_large"])
    parser.add_argument("--points", type=int, nargs="+", default=[128, 8192])
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--per-round", type=int, default=50)
    args = parser.parse_args()
    torch.set_num_threads(1)
    before = routes_of(args.against)
    print(f"# {platform.machine()}, 1 torch thread, torch {torch.__version__}")
    print(f"| layout | points | {args.against} (ms) | today (ms) | speed-up |")
    print("|---|---|---|---|---|")
    for layout in args.layouts:
        env = AGVEnv(
            num_envs=1, n_agents=1, n_obstacles=0, n_moving_obstacles=0, layout=layout, seed=0
        )
        kwargs = dict(inflation=2 * env.collision_distance)  # as AGVEnv(path_hint=True) builds it
        old, new = before(env.floor, **kwargs), Routes(env.floor, **kwargs)
        gen = torch.Generator().manual_seed(0)
        for count in args.points:
            floor = env.floor
            points = floor.lo + (floor.hi - floor.lo) * torch.rand(count, 2, generator=gen)
            goal = torch.randint(0, len(env.floor.goal_slots), (count,), generator=gen)
            if not torch.equal(old.waypoints(points, goal), new.waypoints(points, goal)):
                raise SystemExit(f"{layout}: the waypoints differ from {args.against}'s")
            best = {"old": float("inf"), "new": float("inf")}
            for _ in range(args.rounds):
                for name, routes in (("old", old), ("new", new)):
                    start = time.perf_counter()
                    for _ in range(args.per_round):
                        routes.waypoints(points, goal)
                    ms = 1e3 * (time.perf_counter() - start) / args.per_round
                    best[name] = min(best[name], ms)
            ratio = best["old"] / best["new"]
            print(
                f"| {layout} | {count} | {best['old']:.3f} | {best['new']:.3f} | {ratio:.2f}x |",
                flush=True,
            )


if __name__ == "__main__":
    main()
