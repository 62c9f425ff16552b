"""The classical baselines on every warehouse preset: throughput, collisions, stalls.

    # evaluate the planner and the potential field on each preset, one JSON line each
    python benchmarks/warehouse_baselines.py evaluate [--presets warehouse_8 ...]
    # the table (mean and 95% Student-t half-width over worlds) and the figure
    python benchmarks/warehouse_baselines.py report [--figure docs/img/warehouse_baselines.png]
    # a GIF of one held-out world of a preset driven by a policy
    python benchmarks/warehouse_baselines.py gif --preset warehouse_8 --out docs/img/warehouse_8.gif

``evaluate`` builds each ``env=PRESET``'s env as ``agv-train`` does
(``compose_config`` and ``make_env``), under the package's default rules of the world (``env_rules=safe``: a collision halts the
AGV, ``proximity_weight=10``), on held-out worlds (seed ``--seed``, the package's
evaluation seed, disjoint from training seeds), for ``ceil(--agv-episodes / n)``
worlds: the lifelong equivalent of ``--agv-episodes`` AGV-episodes of
``max_steps`` steps each. Both policies are deterministic, so the interval is
over worlds. Per policy and preset it records the fleet metrics of
:func:`agv_torchrl.envs.metrics.fleet_metrics` and the wall time.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import time
from collections import defaultdict
from pathlib import Path

import torch

from agv_torchrl.analysis.report import mean_ci
from agv_torchrl.baselines import PlannerPolicy, PotentialFieldPolicy
from agv_torchrl.config import compose_config
from agv_torchrl.envs import AGVEnv
from agv_torchrl.envs.metrics import fleet_metrics
from agv_torchrl.training.builders import make_env

RESULTS = Path(__file__).with_name("warehouse_results.jsonl")
PRESETS = ("warehouse_8", "warehouse_16", "warehouse_32", "warehouse_64", "warehouse_map")
POLICIES = {"planner": PlannerPolicy, "potential_field": PotentialFieldPolicy}
METRICS = (
    "throughput",
    "world_throughput",
    "collision_rate",
    "static_collision_rate",
    "agv_collision_rate",
    "stall_rate",
)


def preset_env(name: str, *, num_envs: int, seed: int) -> AGVEnv:
    """``agv-train env=NAME``'s env (the default rules of the world included), episodes of ``max_steps``."""
    cfg = compose_config([f"env={name}"])
    return make_env(cfg, num_envs=num_envs, seed=seed, terminate_on_completion=False)


def timed_fleet_rollout(env: AGVEnv, policy, *, seed: int) -> tuple[dict, dict]:
    """One ``max_steps`` episode per world from ``seed``: the fleet metrics and the row's stamp.

    The stamp (seed, wall seconds, machine, date) is what every results line records.
    """
    env.set_seed(seed)
    start = time.perf_counter()
    with torch.no_grad():
        rollout = env.rollout(env.max_steps, policy, break_when_any_done=False)
    stamp = {
        "seed": seed,
        "seconds": round(time.perf_counter() - start, 1),
        "machine": f"{platform.machine()}, {torch.get_num_threads()} torch threads",
        "date": time.strftime("%Y-%m-%d"),
    }
    return fleet_metrics(rollout), stamp


def append_jsonl(path: str | Path, row: dict) -> None:
    """Appends ``row`` as one JSON line to ``path``."""
    with open(path, "a") as f:
        f.write(json.dumps(row) + "\n")


def evaluate(args: argparse.Namespace) -> None:
    torch.set_num_threads(args.threads)
    for name in args.presets:
        worlds = math.ceil(args.agv_episodes / compose_config([f"env={name}"]).env.n_agents)
        for label in args.policies:
            env = preset_env(name, num_envs=worlds, seed=args.seed)
            metrics, stamp = timed_fleet_rollout(env, POLICIES[label](env), seed=args.seed)
            seconds = stamp["seconds"]
            row = {
                "preset": name,
                "policy": label,
                "n_agents": env.n_agents,
                "layout": env.layout.name,
                "max_steps": env.max_steps,
                "worlds": worlds,
                **stamp,
                **{key: metrics[key].tolist() for key in METRICS},
            }
            append_jsonl(args.results, row)
            summary = {key: round(mean_ci(row[key])[0], 4) for key in METRICS}
            print(f"{name} {label} ({worlds} worlds, {seconds:.0f} s): {summary}", flush=True)


def _fmt(values: list[float], digits: int) -> str:
    mean, half = mean_ci(values)
    return f"{mean:.{digits}f} ± {half:.{digits}f}"


def report(args: argparse.Namespace) -> None:
    rows = {}
    for line in Path(args.results).read_text().splitlines():
        row = json.loads(line)
        rows[(row["preset"], row["policy"])] = row  # the latest line of each pair
    print(
        "| preset | AGVs | layout | steps | policy | worlds | tasks / AGV / 100 steps "
        "| tasks / world / 100 steps | collisions / AGV-step | shelves, walls | AGV-AGV "
        "| stalled |"
    )
    print("|" + "---|" * 12)
    for (name, label), row in sorted(rows.items(), key=lambda kv: (kv[1]["n_agents"], kv[0])):
        print(
            f"| {name} | {row['n_agents']} | {row['layout']} | {row['max_steps']} | {label} "
            f"| {row['worlds']} | {_fmt(row['throughput'], 3)} "
            f"| {_fmt(row['world_throughput'], 2)} | {_fmt(row['collision_rate'], 4)} "
            f"| {_fmt(row['static_collision_rate'], 4)} | {_fmt(row['agv_collision_rate'], 4)} "
            f"| {_fmt(row['stall_rate'], 3)} |"
        )
    if args.figure:
        plot(rows, Path(args.figure))


def plot(rows: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by_policy = defaultdict(list)
    for (name, label), row in rows.items():
        if name.startswith("warehouse_") and name[len("warehouse_") :].isdigit():
            by_policy[label].append(row)
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.6))
    panels = (
        ("throughput", "tasks per AGV per 100 steps"),
        ("collision_rate", "collisions per AGV-step"),
        ("stall_rate", "share of AGV-steps stalled"),
    )
    for ax, (key, title) in zip(axes, panels, strict=True):
        for label, items in sorted(by_policy.items()):
            items = sorted(items, key=lambda r: r["n_agents"])
            sizes = [r["n_agents"] for r in items]
            stats = [mean_ci(r[key]) for r in items]
            ax.errorbar(
                sizes, [m for m, _ in stats], yerr=[h for _, h in stats], marker="o", label=label
            )
        ax.set_xscale("log", base=2)
        ax.set_xticks([8, 16, 32, 64], labels=["8", "16", "32", "64"])
        ax.set_xlabel("AGVs (env=warehouse_N)")
        ax.set_title(title)
        ax.grid(alpha=0.3)
    axes[0].legend()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    print(f"figure: {path}")


def gif(args: argparse.Namespace) -> None:
    from agv_torchrl.envs.rendering import render_frames, write_gif

    env = preset_env(args.preset, num_envs=1, seed=args.seed)
    steps = args.steps or env.max_steps
    with torch.no_grad():
        rollout = env.rollout(steps, POLICIES[args.policy](env), break_when_any_done=False)
    frames = render_frames(rollout, size=args.size, **env.render_options)
    print(f"gif: {write_gif(frames[:: args.every], args.out, fps=args.fps)}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    ev = sub.add_parser("evaluate")
    ev.add_argument("--presets", nargs="+", default=list(PRESETS), choices=PRESETS)
    ev.add_argument("--policies", nargs="+", default=list(POLICIES), choices=list(POLICIES))
    ev.add_argument("--agv-episodes", type=int, default=1000)
    ev.add_argument("--seed", type=int, default=2_000_003)
    ev.add_argument("--threads", type=int, default=1)
    ev.add_argument("--results", default=str(RESULTS))
    ev.set_defaults(func=evaluate)
    rep = sub.add_parser("report")
    rep.add_argument("--results", default=str(RESULTS))
    rep.add_argument("--figure", default=None)
    rep.set_defaults(func=report)
    gf = sub.add_parser("gif")
    gf.add_argument("--preset", default="warehouse_8", choices=PRESETS)
    gf.add_argument("--policy", default="planner", choices=list(POLICIES))
    gf.add_argument("--seed", type=int, default=2_000_003)
    gf.add_argument("--steps", type=int, default=None, help="default: the preset's max_steps")
    gf.add_argument("--size", type=int, default=480)
    gf.add_argument("--every", type=int, default=2, help="keep every k-th frame")
    gf.add_argument("--fps", type=int, default=15)
    gf.add_argument("--out", default="docs/img/warehouse_8_planner.gif")
    gf.set_defaults(func=gif)
    args = parser.parse_args()
    args.func(args)


if __name__ == "__main__":
    main()
