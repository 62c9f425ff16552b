"""Learned fleets on the warehouse presets: held-out throughput, collisions and stalls, and transfer.

    # train (one run per preset and seed; the budget of +experiment=warehouse)
    agv-train -m +experiment=warehouse env=warehouse_8,warehouse_16 seed=1,2,3,4,5
    # evaluate each run on its own preset, and on presets it never saw (layouts, fleet sizes)
    python benchmarks/warehouse_learning.py evaluate --label "maddpg_per + planner teacher" \\
        multirun/warehouse/<date>/warehouse_8/*/*/checkpoints/last.pt --on warehouse_16 warehouse_map
    # the tables (mean over training seeds, 95% Student-t half-width) and the scaling figure
    python benchmarks/warehouse_learning.py report --figure docs/img/warehouse_learning.png

``evaluate`` rebuilds each checkpoint's policy on its own preset and on every
``--on`` preset (the run's rules of the world kept: collision response,
proximity penalty, and the observation: clearance reading, path hint, rays,
neighbours); the actor is shared by all AGVs and its
observation does not grow with the fleet, so the same parameters drive any
layout and fleet size. Each preset runs ``ceil(--agv-episodes / n)`` held-out
worlds (seed ``--seed``, disjoint from training seeds and from the periodic
evaluation) for ``max_steps`` steps, as ``benchmarks/warehouse_baselines.py``
does for the planner and the potential field, with two policies: the learned
policy alone (deterministic) and the same restricted to the safety shield's
allowed actions. One JSON line per (checkpoint, preset, policy) holds the
per-world means of :func:`agv_torchrl.envs.metrics.fleet_metrics`; ``report``
averages them per run, then gives the mean and interval over runs (seeds).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from collections import defaultdict
from pathlib import Path

import torch

from agv_torchrl.analysis.report import mean_ci
from agv_torchrl.config import compose_config
from agv_torchrl.training.builders import make_env, make_learner
from agv_torchrl.training.checkpoint import (
    DeterministicPolicy,
    config_of,
    load_loss_state,
    read_checkpoint,
)

sys.path.insert(0, str(Path(__file__).parent))
from safety import Shielded  # noqa: E402 (the benchmarks' shared wrapper)
from warehouse_baselines import append_jsonl, timed_fleet_rollout  # noqa: E402

RESULTS = Path(__file__).with_name("warehouse_learning_results.jsonl")
BASELINES = Path(__file__).with_name("warehouse_results.jsonl")
METRICS = (
    "throughput",
    "world_throughput",
    "collision_rate",
    "static_collision_rate",
    "agv_collision_rate",
    "stall_rate",
)
#: what a transferred policy keeps from its training run: the rules of the world and its
#: observation (the other env keys, the layout and fleet among them, are the preset's)
RULES = (
    "collision_response",
    "proximity_weight",
    "pre_collision_radius",
    "clearance_horizon",
    "path_hint",
    "n_rays",
    "sensor_range",
    "n_neighbours",
)


def policy_on(state: dict, preset: str | None):
    """The checkpoint's deterministic actor and config, rebuilt for ``env=preset`` (None: its own)."""
    cfg = config_of(state)
    if preset is not None:
        env = compose_config([f"env={preset}"]).env
        rules = {name: getattr(cfg.env, name) for name in RULES}
        cfg = dataclasses.replace(cfg, env=dataclasses.replace(env, **rules, action_mask=False))
    learner = make_learner(cfg, make_env(cfg, num_envs=1, seed=0))
    load_loss_state(learner.loss, state)  # a layout whose shapes differ is named
    learner.loss.actor_network_params.to_module(learner.actor)
    return DeterministicPolicy(learner.actor), cfg


def evaluate(args: argparse.Namespace) -> None:
    torch.set_num_threads(args.threads)
    for checkpoint in args.checkpoints:
        state = read_checkpoint(checkpoint)
        trained = config_of(state)
        own = trained.env.layout, trained.env.n_agents
        for preset in ([] if args.transfer_only else [None]) + list(args.on):
            policy, cfg = policy_on(state, preset)
            n = cfg.env.n_agents
            worlds = math.ceil(args.agv_episodes / n)
            env = make_env(
                cfg,
                num_envs=worlds,
                seed=args.seed,
                terminate_on_completion=False,
                validate_actions=False,
                action_mask=True,
            )
            for name, run in (("learned", policy), ("learned + shield", Shielded(policy))):
                metrics, stamp = timed_fleet_rollout(env, run, seed=args.seed)
                row = {
                    "label": args.label,
                    "policy": name,
                    "algo": trained.algo.name,
                    "train_seed": trained.seed,
                    "trained_on": f"{own[0]}, {own[1]} AGVs",
                    "evaluated_on": f"{env.layout.name}, {n} AGVs",
                    "preset": preset or "own",
                    "n_agents": n,
                    "transfer": preset is not None,
                    "checkpoint": str(checkpoint),
                    "worlds": worlds,
                    **stamp,
                    **{key: float(metrics[key].mean()) for key in METRICS},
                }
                append_jsonl(args.results, row)
                brief = {
                    k: round(row[k], 4) for k in ("throughput", "collision_rate", "stall_rate")
                }
                print(f"{row['evaluated_on']} {name} seed {trained.seed}: {brief}", flush=True)


def _fmt(values: list[float], digits: int) -> str:
    mean, half = mean_ci(values)
    return f"{mean:.{digits}f}" if math.isnan(half) else f"{mean:.{digits}f} ± {half:.{digits}f}"


def _groups(path: Path) -> dict[tuple, list[dict]]:
    groups = defaultdict(dict)
    for line in path.read_text().splitlines():
        row = json.loads(line)
        key = (row["label"], row["trained_on"], row["evaluated_on"], row["policy"])
        groups[key][row["train_seed"]] = row  # the latest line of each seed
    return {key: list(rows.values()) for key, rows in groups.items()}


def _baselines(path: Path) -> dict[str, dict]:
    rows = {}
    if path.exists():
        for line in path.read_text().splitlines():
            row = json.loads(line)
            rows[(f"{row['layout']}, {row['n_agents']} AGVs", row["policy"])] = row
    return rows


def report(args: argparse.Namespace) -> None:
    groups = _groups(Path(args.results))
    baselines = _baselines(Path(args.baselines))
    print(
        "| setup | trained on | evaluated on | policy | seeds | tasks / AGV / 100 steps "
        "| vs planner | collisions / AGV-step | shelves, walls | AGV-AGV | stalled |"
    )
    print("|" + "---|" * 11)
    for (label, trained, evaluated, policy), rows in sorted(
        groups.items(), key=lambda kv: (kv[1][0]["n_agents"], kv[0])
    ):
        planner = baselines.get((evaluated, "planner"))
        ratio = ""
        if planner is not None:
            ratio = f"{mean_ci([r['throughput'] for r in rows])[0] / mean_ci(planner['throughput'])[0]:.2f}x"
        print(
            f"| {label} | {trained} | {evaluated} | {policy} | {len(rows)} "
            f"| {_fmt([r['throughput'] for r in rows], 3)} | {ratio} "
            f"| {_fmt([r['collision_rate'] for r in rows], 4)} "
            f"| {_fmt([r['static_collision_rate'] for r in rows], 4)} "
            f"| {_fmt([r['agv_collision_rate'] for r in rows], 4)} "
            f"| {_fmt([r['stall_rate'] for r in rows], 3)} |"
        )
    for (evaluated, policy), row in sorted(baselines.items(), key=lambda kv: kv[1]["n_agents"]):
        print(
            f"| {policy} (scripted) | - | {evaluated} | {policy} | - "
            f"| {_fmt(row['throughput'], 3)} | | {_fmt(row['collision_rate'], 4)} "
            f"| {_fmt(row['static_collision_rate'], 4)} | {_fmt(row['agv_collision_rate'], 4)} "
            f"| {_fmt(row['stall_rate'], 3)} |"
        )
    if args.figure:
        shown = groups
        if args.figure_setups is not None:
            unknown = set(args.figure_setups) - {key[0] for key in groups}
            if unknown:
                raise SystemExit(f"--figure-setups: no results labelled {sorted(unknown)}")
            shown = {key: rows for key, rows in groups.items() if key[0] in args.figure_setups}
        names = {}
        if args.figure_names is not None:
            if args.figure_setups is None or len(args.figure_names) != len(args.figure_setups):
                raise SystemExit(
                    f"--figure-names: {len(args.figure_names)} names for "
                    f"{len(args.figure_setups or [])} --figure-setups labels; give one per label"
                )
            names = dict(zip(args.figure_setups, args.figure_names, strict=True))
        plot(shown, baselines, Path(args.figure), names)


def plot(groups: dict, baselines: dict, path: Path, names: dict[str, str] | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(12, 4.0))
    panels = (
        ("throughput", "tasks per AGV per 100 steps"),
        ("collision_rate", "collisions per AGV-step"),
        ("stall_rate", "share of AGV-steps stalled"),
    )
    curves = defaultdict(list)  # name -> [(n, mean, half)]
    # one setup: name the curves by policy
    single = len({key[0] for key in groups if not key[0].startswith("screen")}) == 1
    for (label, trained, evaluated, policy), rows in groups.items():
        # each run on its own preset; single-seed screens (labels "screen: ...") stay in the table
        if trained == evaluated and not label.startswith("screen"):
            name = policy if single else f"{(names or {}).get(label, label)}: {policy}"
            for key, _ in panels:
                mean, half = mean_ci([r[key] for r in rows])
                curves[(name, key)].append((rows[0]["n_agents"], mean, half))
    for (_, policy), row in baselines.items():
        if row["preset"].removeprefix("warehouse_").isdigit():
            for key, _ in panels:
                mean, half = mean_ci(row[key])
                curves[(f"{policy} (scripted)", key)].append((row["n_agents"], mean, half))
    for ax, (key, title) in zip(axes, panels, strict=True):
        for (name, k), points in sorted(curves.items()):
            if k != key:
                continue
            points.sort()
            ax.errorbar(
                [p[0] for p in points],
                [p[1] for p in points],
                yerr=[0 if math.isnan(p[2]) else p[2] for p in points],
                marker="o",
                label=name,
            )
        ax.set_xscale("log", base=2)
        ax.set_xticks([8, 16, 32, 64], labels=["8", "16", "32", "64"])
        ax.set_xlabel("AGVs (env=warehouse_N)")
        ax.set_title(title)
        ax.grid(alpha=0.3)
    handles, labels = axes[0].get_legend_handles_labels()
    # one row of short names; long ones (several setups) in two columns, the figure
    # taller by the legend's rows so that nothing is cut off
    ncol = len(labels) if sum(map(len, labels)) < 110 else 2
    rows = math.ceil(len(labels) / ncol)
    fig.set_figheight(3.6 + 0.25 * rows)
    legend_share = (0.3 + 0.25 * rows) / fig.get_figheight()
    fig.legend(handles, labels, loc="lower center", ncol=ncol, fontsize=8)
    fig.tight_layout(rect=(0, legend_share, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    print(f"figure: {path}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    ev = sub.add_parser("evaluate")
    ev.add_argument("--label", required=True, help="the setup's name in the table")
    ev.add_argument(
        "--on",
        nargs="+",
        default=[],
        help="other env presets to evaluate on (after the checkpoints, or end the list with --)",
    )
    ev.add_argument(
        "--transfer-only", action="store_true", help="only the --on presets, not the run's own"
    )
    ev.add_argument("--agv-episodes", type=int, default=1000)
    ev.add_argument("--seed", type=int, default=2_000_003)
    ev.add_argument("--threads", type=int, default=1)
    ev.add_argument("--results", default=str(RESULTS))
    ev.add_argument("checkpoints", nargs="+")
    ev.set_defaults(func=evaluate)
    rep = sub.add_parser("report")
    rep.add_argument("--results", default=str(RESULTS))
    rep.add_argument("--baselines", default=str(BASELINES))
    rep.add_argument("--figure", default=None)
    rep.add_argument(
        "--figure-setups",
        nargs="+",
        default=None,
        help="the labels whose runs the figure shows (default: every label but the screens')",
    )
    rep.add_argument(
        "--figure-names",
        nargs="+",
        default=None,
        help="the legend's short name of each --figure-setups label, in the same order",
    )
    rep.set_defaults(func=report)
    args = parser.parse_args()
    args.func(args)


if __name__ == "__main__":
    main()
