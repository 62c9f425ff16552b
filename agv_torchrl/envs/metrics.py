"""Episode metrics computed from rollouts: coverage, collision rate, episode reward.

The env writes running per-episode counters under ``("agents", "info")``; the
metrics read them at the steps where an episode ends (``("next", "done")``), so
they work on ``env.rollout`` outputs and on collector batches alike, with any
leading batch dimensions and several episodes per stream. Episodes still running
at the end of the data are not counted (they have no end yet).

For episode ``e`` with ``n`` AGVs and length ``T_e``:

* coverage ``= (1/n) sum_i reached_i``: the fraction of targets reached
  (the paper's "average occupied");
* collision rate ``= (1/(n T_e)) sum_i sum_t collided_{i,t}``: collisions per
  AGV-step (the paper's "impingement rate");
* reward ``= sum_i sum_t r_{i,t}``: the team's summed return.

A warehouse world (``AGVEnv(layout=...)``) also counts tasks, collisions with
shelves, walls and obstacles, and stalls; :func:`fleet_metrics` reads them (see
``docs/envs/warehouse.md``, "Metrics"):

* throughput ``= 100 / (n T_e) sum_i tasks_i``: tasks completed per AGV per 100
  steps, and ``world_throughput = 100 / T_e sum_i tasks_i`` per world;
* ``static_collision_rate`` and ``agv_collision_rate``: collisions per AGV-step
  with shelves, walls and obstacles, and between AGVs only (they add up to the
  collision rate);
* stall rate ``= (1/(n T_e)) sum_i sum_t [v_{i,t} = 0 and not parked]``: the share
  of AGV-steps without forward motion while holding a task;
* makespan: for single tasks, the episode's length when every target was
  reached (``NaN`` otherwise; with ``terminate_on_completion`` the episode ends
  there).
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

METRIC_NAMES = ("reward", "coverage", "collision_rate", "length")
#: what :func:`fleet_metrics` adds to :data:`METRIC_NAMES`
FLEET_METRIC_NAMES = (
    "throughput",
    "world_throughput",
    "static_collision_rate",
    "agv_collision_rate",
    "stall_rate",
    "makespan",
)


def episode_metrics(
    data: TensorDictBase,
    *,
    done_key: NestedKey = ("next", "done"),
    info_key: NestedKey = ("next", "agents", "info"),
) -> dict[str, torch.Tensor]:
    """Per-episode metrics of every episode that ends in ``data``.

    Args:
        data: a rollout or collector batch with ``("next", ...)`` entries; any shape.
        done_key: key of the done flag ``[..., 1]``.
        info_key: key of the env's info tensordict ``[..., n_agents]``.

    Returns:
        A dict of 1-D tensors, one entry per finished episode: ``reward``,
        ``coverage``, ``collision_rate`` and ``length``.

    Examples:
        >>> from agv_torchrl.envs import AGVEnv
        >>> env = AGVEnv(num_envs=4, seed=0, terminate_on_completion=False)
        >>> m = episode_metrics(env.rollout(25, break_when_any_done=False))  # one episode each
        >>> m["coverage"].shape
        torch.Size([4])
        >>> bool(((m["coverage"] >= 0) & (m["coverage"] <= 1)).all())
        True
    """
    done = data.get(done_key).squeeze(-1)
    info = data.get(info_key)[done]
    reached = info.get("reached").to(torch.float32)
    collisions = info.get("episode_collisions").to(torch.float32)
    steps = info.get("episode_steps").to(torch.float32)
    return {
        "reward": info.get("episode_reward").sum(-1),
        "coverage": reached.mean(-1),
        "collision_rate": collisions.sum(-1) / (steps.sum(-1)).clamp_min(1.0),
        "length": steps[..., 0],
    }


def fleet_metrics(
    data: TensorDictBase,
    *,
    done_key: NestedKey = ("next", "done"),
    info_key: NestedKey = ("next", "agents", "info"),
) -> dict[str, torch.Tensor]:
    """:func:`episode_metrics` plus the warehouse metrics of every episode that ends in ``data``.

    Needs the counters of a world with a layout (``AGVEnv(layout=...)``);
    one entry per finished episode, as :func:`episode_metrics`.

    Examples:
        >>> from agv_torchrl.envs import AGVEnv
        >>> env = AGVEnv(num_envs=4, n_agents=4, n_obstacles=0, n_moving_obstacles=0,
        ...              layout="warehouse_small", tasks="lifelong", max_steps=20, seed=0)
        >>> m = fleet_metrics(env.rollout(20, break_when_any_done=False))
        >>> m["throughput"].shape, bool((m["stall_rate"] <= 1).all())
        (torch.Size([4]), True)
    """
    info = data.get(info_key)
    if "tasks_completed" not in info:
        raise KeyError(
            "fleet_metrics needs the task counters of a world with a layout "
            "(AGVEnv(layout=...)); episode_metrics covers the open arena"
        )
    out = episode_metrics(data, done_key=done_key, info_key=info_key)
    done = data.get(done_key).squeeze(-1)
    info = info[done]
    steps = info.get("episode_steps").to(torch.float32)
    agv_steps = steps.sum(-1).clamp_min(1.0)
    tasks = info.get("tasks_completed").sum(-1)
    static = info.get("episode_static_collisions").sum(-1) / agv_steps
    out["throughput"] = 100 * tasks / agv_steps
    out["world_throughput"] = 100 * tasks / steps[..., 0].clamp_min(1.0)
    out["static_collision_rate"] = static
    out["agv_collision_rate"] = out["collision_rate"] - static
    out["stall_rate"] = info.get("episode_stalls").sum(-1) / agv_steps
    solved = out["coverage"] >= 1.0
    out["makespan"] = torch.where(solved, out["length"], torch.nan)
    return out


def summarize(metrics: dict[str, torch.Tensor]) -> dict[str, float]:
    """Mean and 95% normal confidence half-width of each metric.

    Returns:
        ``{name: mean, name + "_ci95": half-width, "episodes": count}``.

    Examples:
        >>> s = summarize({"coverage": torch.tensor([1.0, 0.0, 1.0, 1.0])})
        >>> s["coverage"], s["episodes"]
        (0.75, 4)
    """
    out: dict[str, float] = {}
    count = 0
    for name, values in metrics.items():
        values = values.to(torch.float64)
        count = values.numel()
        out[name] = float(values.mean()) if count else float("nan")
        std = float(values.std()) if count > 1 else float("nan")
        out[f"{name}_ci95"] = 1.96 * std / count**0.5 if count > 1 else float("nan")
    out["episodes"] = count
    return out
