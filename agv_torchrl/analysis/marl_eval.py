"""Every run's evaluations in marl-eval's raw-data JSON (``marl_eval.json``).

marl-eval (InstaDeep's ``id-marl-eval``; Gorsane et al., 2022, "Towards a
Standardised Performance Evaluation Protocol for Cooperative MARL") reads one
JSON document per study, nested as environment, task, algorithm,
run, evaluation step::

    {"agv_torchrl": {                                  environment
        "1agv": {                                      task: the number of AGVs
            "maddpg_per": {                            algorithm: the run's variant
                "seed_0": {                            run: its seed
                    "step_0": {"step_count": 250,      a periodic evaluation (episode 250)
                               "return": [...], "coverage": [...], "collision_rate": [...]},
                    ...
                    "absolute_metrics": {"return": [...], "coverage": [...],
                                         "collision_rate": [...]}}}}}}

The mapping:

* environment ``agv_torchrl``; task ``<N>agv`` (the grouping of the report's
  tables, whatever the env preset's name); algorithm the run's
  :attr:`~agv_torchrl.analysis.report.Run.variant` in lower case, with
  anything but letters, digits and ``_ = . -`` replaced by ``_``
  (marl-eval refuses commas: ``ddpg (buffer=rank, max)`` becomes
  ``ddpg_buffer=rank_max``); run ``seed_<S>`` as marl-eval's own JSON logger
  names them (``seed_<S>_2`` and so on for another run with the same seed).
* one ``step_<i>`` per periodic evaluation, the rows of ``metrics.csv`` that
  have them, in order from ``step_0``; ``step_count`` is the training episode
  of that row (the paper's x-axis; ``frames`` would be the environment steps).
  Metrics: ``return`` (``eval_reward``, the team's summed reward),
  ``coverage`` (``eval_coverage``), ``collision_rate``
  (``eval_collision_rate``).
* ``absolute_metrics``: the same three from the final held-out evaluation,
  ``eval.json``, always the run's last key (the loader of marl-eval takes the
  last key of a run as its absolute metrics).
* each list holds one number, the evaluation's mean over its worlds: the runs
  save means, not one value per evaluation episode.

Only complete runs are exported (a ``metrics.csv`` and the final
``eval.json`` with the three numbers), as in the report's tables. marl-eval
expects every algorithm of a task to have the same runs and every run the same
number of steps: a sweep gives that when all its jobs share seeds and budgets.
"""

from __future__ import annotations

import json
import logging
import math
import re
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING

from agv_torchrl.analysis.plotting import ALGO_ORDER

if TYPE_CHECKING:
    from agv_torchrl.analysis.report import Run

log = logging.getLogger(__name__)

#: the environment name of every entry
ENV_NAME = "agv_torchrl"
#: ``eval.json`` key (``metrics.csv``: ``eval_<key>``) -> marl-eval metric name
METRICS = {"reward": "return", "coverage": "coverage", "collision_rate": "collision_rate"}


def task_name(n_agents: int) -> str:
    """The marl-eval task of a scenario.

    Examples:
        >>> task_name(2)
        '2agv'
    """
    return f"{n_agents}agv"


def algorithm_name(variant: str) -> str:
    """A run's variant as a marl-eval algorithm name (lower case, no commas or spaces).

    Examples:
        >>> algorithm_name("maddpg_per")
        'maddpg_per'
        >>> algorithm_name("ddpg (buffer=rank, max)")
        'ddpg_buffer=rank_max'
    """
    return re.sub(r"[^a-z0-9_=.\-]+", "_", variant.lower()).strip("_")


def _number(value) -> float | None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        return None
    return float(value)


def run_data(run: Run) -> dict | None:
    """One run's entry: a ``step_<i>`` per periodic evaluation, then ``absolute_metrics``.

    ``None`` for a run that cannot be exported (no ``metrics.csv``, no final
    evaluation, or a final evaluation without one of the three numbers).

    Examples:
        >>> from agv_torchrl.analysis.report import Run
        >>> nan = float("nan")
        >>> run = Run(Path("r"), "ddpg", 1, 0, final_eval={
        ...     "reward": 80.0, "coverage": 0.9, "collision_rate": 0.01})
        >>> run.metrics = {"episode": [100.0, 200.0], "eval_reward": [nan, 70.0],
        ...                "eval_coverage": [nan, 0.8], "eval_collision_rate": [nan, 0.02]}
        >>> run_data(run)
        {'step_0': {'step_count': 200, 'return': [70.0], 'coverage': [0.8], 'collision_rate': [0.02]}, 'absolute_metrics': {'return': [80.0], 'coverage': [0.9], 'collision_rate': [0.01]}}
    """
    if run.metrics is None or run.final_eval is None:
        return None
    final = {name: _number(run.final_eval.get(key)) for key, name in METRICS.items()}
    if any(v is None for v in final.values()):
        return None
    cols = run.metrics
    columns = [cols.get(f"eval_{key}") for key in METRICS]
    data: dict = {}
    if "episode" in cols and all(c is not None for c in columns):
        for row, episode in enumerate(cols["episode"]):
            values = [_number(c[row]) for c in columns]
            if _number(episode) is None or any(v is None for v in values):
                continue  # a row of training metrics only
            step = {"step_count": int(episode)}
            step.update({name: [v] for name, v in zip(METRICS.values(), values, strict=True)})
            data[f"step_{len(data)}"] = step
    data["absolute_metrics"] = {name: [v] for name, v in final.items()}
    return data


def marl_eval_data(runs: Iterable[Run]) -> dict:
    """The marl-eval document of a sweep's runs (see the module docstring).

    Tasks are in order of the number of AGVs, algorithms in the paper's order
    then alphabetically, runs in seed order.
    """
    order = {a: i for i, a in enumerate(ALGO_ORDER)}
    ordered = sorted(
        runs,
        key=lambda r: (
            r.n_agents,
            order.get(r.variant, len(order)),
            r.variant,
            r.seed,
            str(r.path),
        ),
    )
    tasks: dict = {}
    for run in ordered:
        data = run_data(run)
        if data is None:
            log.info("marl_eval.json: %s left out (not a complete run)", run.path)
            continue
        entries = tasks.setdefault(task_name(run.n_agents), {}).setdefault(
            algorithm_name(run.variant), {}
        )
        name, k = f"seed_{run.seed}", 1
        while name in entries:
            k += 1
            name = f"seed_{run.seed}_{k}"
        entries[name] = data
    return {ENV_NAME: tasks}


def write_marl_eval(runs: Iterable[Run], path: str | Path) -> Path:
    """Writes :func:`marl_eval_data` as JSON to ``path`` (strict JSON: no NaN); returns it."""
    path = Path(path)
    path.write_text(json.dumps(marl_eval_data(runs), indent=2, allow_nan=False) + "\n")
    return path
