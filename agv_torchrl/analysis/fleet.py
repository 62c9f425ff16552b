"""The warehouse section of ``agv-report``: learned fleets beside the planner and the potential field.

For the runs of a sweep trained on a layout (their ``eval.json`` holds the
fleet metrics of :func:`~agv_torchrl.envs.metrics.fleet_metrics`), it tabulates
per fleet size and algorithm the mean over seeds (95% Student-t half-width) of
the throughput (tasks per AGV per 100 steps), collisions per AGV-step (all,
shelves and walls, AGV-AGV) and the share of AGV-steps stalled. Beside them it
evaluates the two scripted controllers, :class:`~agv_torchrl.baselines.PlannerPolicy`
and :class:`~agv_torchrl.baselines.PotentialFieldPolicy`, on exactly the
held-out worlds of the runs' final evaluation (the same scenario, seed and
number of worlds, so the comparison is paired; interval over worlds), unless
``baselines=False``. It writes ``fleet.csv`` and ``fleet.png`` (the three
metrics against the number of AGVs).
"""

from __future__ import annotations

import csv
import math
from collections import defaultdict
from pathlib import Path

from agv_torchrl.analysis.report import Run, mean_ci

#: the fleet metrics of a run's eval.json that the table shows
FLEET_KEYS = (
    "throughput",
    "collision_rate",
    "static_collision_rate",
    "agv_collision_rate",
    "stall_rate",
)


def is_fleet_run(run: Run) -> bool:
    """Whether a run's final evaluation holds the fleet metrics (trained on a layout)."""
    return run.final_eval is not None and all(
        isinstance(run.final_eval.get(k), (int, float)) for k in FLEET_KEYS
    )


def learned_rows(runs: list[Run]) -> list[dict]:
    """One row per (AGVs, algorithm): the fleet metrics' mean and half-width over seeds."""
    groups: dict[tuple[int, str], list[Run]] = defaultdict(list)
    for run in runs:
        if is_fleet_run(run):
            groups[(run.n_agents, run.variant)].append(run)
    rows = []
    for (n, variant), group in sorted(groups.items()):
        row = {"n_agents": n, "policy": variant, "seeds": len(group), "worlds": ""}
        for key in FLEET_KEYS:
            row[key], row[f"{key}_ci95"] = mean_ci([r.final_eval[key] for r in group])
        rows.append(row)
    return rows


def scripted_rows(runs: list[Run]) -> list[dict]:
    """The planner and the potential field on each fleet scenario's held-out worlds."""
    import torch
    from omegaconf import OmegaConf

    from agv_torchrl.baselines import PlannerPolicy, PotentialFieldPolicy
    from agv_torchrl.config import config_from_dict
    from agv_torchrl.training.builders import make_env
    from agv_torchrl.training.evaluation import evaluate_policy

    scenarios = {}
    for run in runs:
        if not is_fleet_run(run):
            continue
        cfg = config_from_dict(
            OmegaConf.to_container(OmegaConf.load(run.path / ".hydra" / "config.yaml"))
        )
        key = (run.n_agents, repr(cfg.env), cfg.eval.final_episodes, cfg.eval.final_seed)
        scenarios.setdefault(key, cfg)
    rows = []
    for (n, _, episodes, seed), cfg in sorted(scenarios.items(), key=lambda kv: kv[0][0]):
        for name, policy_class in (
            ("planner", PlannerPolicy),
            ("potential field", PotentialFieldPolicy),
        ):
            env = make_env(cfg, num_envs=episodes, seed=seed, terminate_on_completion=False)
            with torch.no_grad():
                metrics = evaluate_policy(policy_class(env), env, episodes=episodes, seed=seed)
            row = {"n_agents": n, "policy": f"{name} (scripted)", "seeds": "", "worlds": episodes}
            for key in FLEET_KEYS:
                row[key], row[f"{key}_ci95"] = mean_ci(metrics[key].tolist())
            rows.append(row)
    return rows


def _fmt(value: float, half: float, digits: int) -> str:
    if math.isnan(half):
        return f"{value:.{digits}f}"
    return f"{value:.{digits}f} ± {half:.{digits}f}"


def fleet_section(runs: list[Run], sweep: Path, *, baselines: bool = True) -> list[str]:
    """The report's lines for the warehouse runs (none without such runs); writes the files."""
    rows = learned_rows(runs)
    if not rows:
        return []
    if baselines:
        rows += scripted_rows(runs)
    rows.sort(key=lambda r: (r["n_agents"], "scripted" in r["policy"], r["policy"]))
    with (sweep / "fleet.csv").open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    figure = plot_fleet(rows, sweep / "fleet.png")
    lines = [
        "",
        "## Warehouse fleets (held-out evaluation)",
        "",
        "Learned policies: mean ± 95% half-width over seeds of each run's `eval.json`. "
        "Scripted controllers: the same held-out worlds, interval over worlds.",
        "",
        "| AGVs | policy | seeds | tasks / AGV / 100 steps | collisions / AGV-step "
        "| shelves, walls | AGV-AGV | stalled |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['n_agents']} | {r['policy']} | {r['seeds'] or '-'} | "
            f"{_fmt(r['throughput'], r['throughput_ci95'], 3)} | "
            f"{_fmt(r['collision_rate'], r['collision_rate_ci95'], 4)} | "
            f"{_fmt(r['static_collision_rate'], r['static_collision_rate_ci95'], 4)} | "
            f"{_fmt(r['agv_collision_rate'], r['agv_collision_rate_ci95'], 4)} | "
            f"{_fmt(r['stall_rate'], r['stall_rate_ci95'], 3)} |"
        )
    lines += ["", f"![fleet]({figure.name})"]
    return lines


def plot_fleet(rows: list[dict], path: Path) -> Path:
    """Throughput, collisions and stalls against the number of AGVs, one line per policy."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = (
        ("throughput", "tasks per AGV per 100 steps"),
        ("collision_rate", "collisions per AGV-step"),
        ("stall_rate", "share of AGV-steps stalled"),
    )
    by_policy: dict[str, list[dict]] = defaultdict(list)
    for row in rows:
        by_policy[row["policy"]].append(row)
    sizes = sorted({row["n_agents"] for row in rows})
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.8))
    for ax, (key, title) in zip(axes, panels, strict=True):
        for policy, items in sorted(by_policy.items()):
            items = sorted(items, key=lambda r: r["n_agents"])
            half = [0.0 if math.isnan(r[f"{key}_ci95"]) else r[f"{key}_ci95"] for r in items]
            ax.errorbar(
                [r["n_agents"] for r in items],
                [r[key] for r in items],
                yerr=half,
                marker="o",
                capsize=3,
                ls="--" if "scripted" in policy else "-",
                label=policy,
            )
        ax.set_xscale("log", base=2)
        ax.set_xticks(sizes, labels=[str(s) for s in sizes])
        ax.set_xlabel("AGVs")
        ax.set_title(title)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
