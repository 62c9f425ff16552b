"""The geometry of warehouse worlds: the range sensor and the shelf distances, beside their pairwise forms.

In a warehouse world (``env=warehouse_N``) most of a step is the range sensor:
16 rays per AGV against its 6 near shelves (the slab test), its 4 nearest AGVs
(discs) and the floor's edges. ``agv_torchrl.envs.layout.cast_rays`` computes x
and y apart with each ray along the last dimension; ``pairwise_cast_rays``
below is the code it replaced (2026-12-23), which kept the ``(x, y)`` pair as
the last dimension of every intermediate and reduced over it. Both do the same
arithmetic on the same numbers, so they read the same distances (checked
here, and in ``tests/test_benchmark_scripts.py``; a zero reading may differ in
its sign).

``Floor.static_gap`` (the distance from points to the nearest shelf or wall:
the clearance reading's 60 arc points per AGV, the collision test, the
planner's and the shield's next poses, the route's line of sight) likewise
keeps x and y apart until the norm and gathers its rows with ``index_select``;
``pairwise_static_gap`` below is the code it replaced (the same day): the same
bits. ``PlannerPolicy`` (the preset's teacher) asks the shield for two AGV-AGV
distances with ``safe_action_masks`` in one pass; ``shield_per_distance``
below is its two ``safe_action_mask`` calls of before (the same actions).

For each ``--agents`` count N: the rays of one step of ``+experiment=warehouse
env=warehouse_N`` (``--worlds`` worlds, the inputs ``AGVEnv`` passes after a
reset and a random step) and its largest ``static_gap`` call (the clearance
reading's arc points), each function and its pairwise form in turns in one
process, best of ``--rounds`` rounds of ``--per-round`` calls; then the whole
``AGVEnv._step`` of that world with both new functions and with both old
ones, and the planner's forward with each shield. Prints a markdown table.

    python benchmarks/rays.py                            # 1024 worlds, 8 and 16 AGVs
    python benchmarks/rays.py --agents 8 16 32 64 --worlds 256
"""

from __future__ import annotations

import argparse
import math
import platform
import time
from collections.abc import Callable

import torch

import agv_torchrl.baselines.planner as planner_module
import agv_torchrl.envs.floor as floor_module
from agv_torchrl.baselines.planner import PlannerPolicy
from agv_torchrl.envs.floor import Floor
from agv_torchrl.envs.layout import cast_rays, rect_gap
from agv_torchrl.envs.shield import safe_action_mask, safe_action_masks


def pairwise_cast_rays(
    origins: torch.Tensor,
    angles: torch.Tensor,
    *,
    max_range: float,
    rectangles: torch.Tensor | None = None,
    discs: torch.Tensor | None = None,
    radius: float | torch.Tensor = 0.0,
    bounds: tuple[float, float, float, float] | None = None,
) -> torch.Tensor:
    """``cast_rays`` as it was before: the ``(x, y)`` pair last in every intermediate."""
    direction = torch.stack((angles.cos(), angles.sin()), -1)  # [..., K, 2]
    o = origins.unsqueeze(-2)  # [..., 1, 2]
    reading = torch.full(angles.shape, float(max_range), device=angles.device)
    tiny = torch.where(direction >= 0, 1e-12, -1e-12)
    safe = torch.where(direction.abs() < 1e-12, tiny, direction)
    if rectangles is not None and rectangles.shape[-2]:
        boxes = rectangles if rectangles.ndim == 2 else rectangles.unsqueeze(-3)  # [..., 1, R, 4]
        low = (boxes[..., :2] - o.unsqueeze(-2)) / safe.unsqueeze(-2)  # [..., K, R, 2]
        high = (boxes[..., 2:] - o.unsqueeze(-2)) / safe.unsqueeze(-2)
        t_in = torch.minimum(low, high).amax(-1)
        t_out = torch.maximum(low, high).amin(-1)
        hit = t_out >= t_in.clamp_min(0.0)
        t = torch.where(hit, t_in.clamp_min(0.0), math.inf)
        reading = torch.minimum(reading, t.amin(-1))
    if discs is not None and discs.shape[-2]:
        rel = o.unsqueeze(-2) - discs.unsqueeze(-3)  # [..., 1, M, 2]
        b = (direction.unsqueeze(-2) * rel).sum(-1)  # [..., K, M]
        r = torch.as_tensor(radius, dtype=rel.dtype, device=rel.device)
        if r.ndim:
            r = r.unsqueeze(-2)
        c = (rel * rel).sum(-1) - r * r
        disc = b * b - c
        t = -b - disc.clamp_min(0.0).sqrt()
        hit = (disc >= 0) & ((c <= 0) | (t >= 0))
        t = torch.where(c <= 0, 0.0, t)
        reading = torch.minimum(reading, torch.where(hit, t, math.inf).amin(-1))
    if bounds is not None:
        lo = torch.tensor(bounds[:2], dtype=o.dtype, device=o.device)
        hi = torch.tensor(bounds[2:], dtype=o.dtype, device=o.device)
        exit_t = torch.maximum((lo - o) / safe, (hi - o) / safe).amin(-1)
        reading = torch.minimum(reading, exit_t.clamp_min(0.0))
    return reading


def pairwise_static_gap(floor: Floor, points: torch.Tensor) -> torch.Tensor:
    """``Floor.static_gap`` as it was before: ``rect_gap`` on ``(x, y)`` pairs of the near rows."""
    near = floor._near_rectangles[floor._cell_index(points)]  # [..., width, 4]
    return torch.minimum(rect_gap(points, near).amin(-1), floor.wall_gap(points))


def shield_per_distance(
    *, agent_collision_distances: tuple[float, ...], **kwargs
) -> list[torch.Tensor]:
    """The planner's shield as it was before: one ``safe_action_mask`` call per distance."""
    return [
        safe_action_mask(**kwargs, agent_collision_distance=distance)
        for distance in agent_collision_distances
    ]


def check_same_plans(planner: PlannerPolicy, td) -> None:
    """The planner picks the same actions with the shield in one pass and per distance."""
    got = planner(td.clone()).get(planner.out_keys[0])
    planner_module.safe_action_masks = shield_per_distance
    try:
        want = planner(td.clone()).get(planner.out_keys[0])
    finally:
        planner_module.safe_action_masks = safe_action_masks
    if not torch.equal(got, want):
        raise AssertionError("the planner's actions differ between the two shields")


def warehouse_env(n_agents: int, worlds: int):
    """AGVEnv of ``+experiment=warehouse env=warehouse_{n_agents}``, reset, and a random action."""
    from agv_torchrl.config import compose_config
    from agv_torchrl.training.builders import make_env

    cfg = compose_config(["+experiment=warehouse", f"env=warehouse_{n_agents}"])
    env = make_env(cfg, num_envs=worlds, seed=0)
    td = env.rand_action(env.reset())
    env._step(td)
    return env, td


def ray_inputs(env) -> tuple[tuple[torch.Tensor, torch.Tensor], dict]:
    """The arguments of the ``cast_rays`` call of ``env``'s next step."""
    return _step_inputs(env)[0]


def gap_points(env) -> torch.Tensor:
    """The points of the largest ``Floor.static_gap`` call of ``env``'s next step."""
    return _step_inputs(env)[1]


def _step_inputs(env) -> tuple[tuple[tuple, dict], torch.Tensor]:
    rays, gaps = [], []

    def spy_rays(origins, angles, **kwargs):
        rays.append(((origins, angles), kwargs))
        return cast_rays(origins, angles, **kwargs)

    def spy_gap(points):
        gaps.append(points)
        return Floor.static_gap(env.floor, points)

    floor_module.cast_rays, env.floor.static_gap = spy_rays, spy_gap
    try:
        env._step(env.rand_action(env.reset()))
    finally:
        floor_module.cast_rays = cast_rays
        del env.floor.static_gap
    return rays[0], max(gaps, key=lambda p: p.numel())


def check_same_readings(args: tuple, kwargs: dict) -> None:
    """Both forms read the same distances (a zero's sign aside: ``-0.0 == 0.0``)."""
    got, want = cast_rays(*args, **kwargs), pairwise_cast_rays(*args, **kwargs)
    if not torch.equal(got, want):
        worst = (got - want).abs().max()
        raise AssertionError(f"cast_rays and pairwise_cast_rays differ by up to {worst}")


def check_same_gaps(floor: Floor, points: torch.Tensor) -> None:
    """Both forms give the same bits."""
    got, want = floor.static_gap(points), pairwise_static_gap(floor, points)
    if not torch.equal(got.view(torch.int32), want.view(torch.int32)):
        worst = (got - want).abs().max()
        raise AssertionError(f"static_gap and pairwise_static_gap differ by up to {worst}")


def _best(run: Callable[[], object], rounds: int, per_round: int) -> list[float]:
    times = []
    for _ in range(rounds):
        run()  # warm
        start = time.perf_counter()
        for _ in range(per_round):
            run()
        times.append((time.perf_counter() - start) / per_round)
    return times


def measure(n_agents: int, worlds: int, rounds: int, per_round: int) -> dict[str, float]:
    """Milliseconds per call: rays, shelf gaps and the whole step, new and pairwise, in turns."""
    env, td = warehouse_env(n_agents, worlds)
    args, kwargs = ray_inputs(env)
    points = gap_points(env)
    check_same_readings(args, kwargs)
    check_same_gaps(env.floor, points)
    forms = {
        "new": (cast_rays, lambda p: Floor.static_gap(env.floor, p)),
        "pairwise": (pairwise_cast_rays, lambda p: pairwise_static_gap(env.floor, p)),
    }
    planner, state = PlannerPolicy(env), env.reset()
    check_same_plans(planner, state)
    shields = {"new": safe_action_masks, "pairwise": shield_per_distance}
    kinds = ("rays", "gap", "step", "planner")
    best = {f"{what} {name}": math.inf for what in kinds for name in forms}
    for _ in range(rounds):
        for name, (rays_form, gap_form) in forms.items():
            times = {
                "rays": _best(lambda f=rays_form: f(*args, **kwargs), 1, per_round),
                "gap": _best(lambda f=gap_form: f(points), 1, per_round),
            }
            floor_module.cast_rays, env.floor.static_gap = rays_form, gap_form
            try:
                times["step"] = _best(lambda: env._step(td), 1, per_round)
            finally:
                floor_module.cast_rays = cast_rays
                del env.floor.static_gap
            planner_module.safe_action_masks = shields[name]
            try:
                times["planner"] = _best(lambda: planner(state.clone()), 1, per_round)
            finally:
                planner_module.safe_action_masks = safe_action_masks
            for what, time_ in times.items():
                best[f"{what} {name}"] = min(best[f"{what} {name}"], 1e3 * time_[0])
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--agents", type=int, nargs="+", default=[8, 16])
    parser.add_argument("--worlds", type=int, default=1024)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--per-round", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(
        f"{platform.machine()}, {torch.get_num_threads()} torch thread(s), torch "
        f"{torch.__version__}, {time.strftime('%Y-%m-%d')}; {args.worlds} worlds, best of "
        f"{args.rounds} rounds of {args.per_round} calls, ms per call\n"
    )
    print(
        "| AGVs | rays, pairwise | rays | ratio | shelf gaps, pairwise | shelf gaps | ratio "
        "| step, pairwise | step | ratio | planner, per distance | planner | ratio |"
    )
    print("|---|" + "---:|" * 12)
    for n in args.agents:
        t = measure(n, args.worlds, args.rounds, args.per_round)
        cells = []
        for what in ("rays", "gap", "step", "planner"):
            old, new = t[f"{what} pairwise"], t[f"{what} new"]
            cells += [f"{old:.2f}", f"{new:.2f}", f"{new / old:.2f}x"]
        print(f"| {n} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
