"""``agv-train``: the Hydra entry point (``python -m agv_torchrl.train``).

Examples (shell)::

    agv-train                                   # dual AGV, MADDPG-per
    agv-train env=single_agv algo=ddpg train.episodes=5000
    agv-train -m algo=ddpg,ddpg_per,maddpg,maddpg_per env=single_agv,dual_agv seed=0,1
    agv-train <the original overrides> resume=RUN/checkpoints/last.pt   # continues RUN

The last line of a run, ``done: N episodes, ...``, gives the figures the run
is judged by: those of the final held-out evaluation (``RUN/eval.json``,
``eval.final_episodes`` worlds), with their 95% half-widths and the number of
worlds, or says that there is none.

A resumed run goes on in its own directory ``RUN``, Hydra's log included
(``hydra.run.dir`` follows ``resume``, see ``conf/config.yaml``). Once it
trains, ``RUN/.hydra/config.yaml`` and ``overrides.yaml`` record the resumed
command (its budget is what the run's files now come from). Resuming a run
that has already reached ``train.episodes`` trains nothing: it says so and
exits with status 0, leaving the run's files as they are (``train.log`` gets
the message).
"""

from __future__ import annotations

import json
import logging
import math
import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from agv_torchrl.config import (
    Config,
    check_override_keys,
    config_dir,
    config_groups,
    exit_on,
    register_configs,
    to_config,
)
from agv_torchrl.training import RunDir, Trainer, run_dir_of
from agv_torchrl.training.checkpoint import CheckpointError, check_same_run, read_checkpoint
from agv_torchrl.training.run_dir import final_eval_problem, read_metrics

log = logging.getLogger("agv_torchrl.train")


@hydra.main(version_base="1.3", config_path=config_dir(), config_name="config")
def _main(cfg: DictConfig) -> float:
    """Trains one run; returns its score, the objective of a sweeper (:func:`_objective`)."""
    from hydra.core.hydra_config import HydraConfig

    # a value and what is allowed, or a missing map file: one line, no traceback
    with exit_on("agv-train", ValueError, FileNotFoundError):
        config = to_config(cfg)
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    if config.resume:  # a resumed run goes on in its own directory (metrics.csv continues)
        run_dir = run_dir_of(config.resume)
        with exit_on("agv-train", CheckpointError, FileNotFoundError, ValueError):
            state = read_checkpoint(config.resume)
            check_same_run(state, config.to_dict())
        episode = int(state["counters"]["episode"])
        if episode >= config.train.episodes:
            log.warning(
                "nothing to train: %s is at episode %d and train.episodes=%d; to train "
                "further, raise train.episodes (e.g. train.episodes=%d). The run's files "
                "are left as they are",
                config.resume,
                episode,
                config.train.episodes,
                2 * episode,
            )
            return _objective(config, RunDir(run_dir), episode)
        log.info("resuming %s (episode %d) in %s", config.resume, episode, run_dir)
    trainer = Trainer(config, run_dir)
    if config.resume:
        _record_command(cfg, RunDir(run_dir), HydraConfig.get().overrides.task)
    summary = trainer.train()
    run = RunDir(run_dir)
    # the figures the run is judged by: the final held-out evaluation, not the periodic one
    judged, level = _final_evaluation(config, run, summary["episode"])
    log.log(
        level,
        "done: %d episodes, reward %.2f (the last training batch), %s",
        summary["episode"],
        summary.get("reward", float("nan")),
        judged,
    )
    log.info("metrics: %s", run.metrics)
    log.info("curves: %s", run.curves)
    log.info("checkpoint: %s", run.last_checkpoint)
    if config.checkpoint.best != "none" and run.best_checkpoint.exists():
        log.info(
            "best checkpoint (checkpoint.best=%s): %s", config.checkpoint.best, run.best_checkpoint
        )
    return _objective(config, run, summary["episode"])


def _record_command(cfg: DictConfig, run: RunDir, overrides) -> None:
    """Writes the resumed command's config and overrides into ``RUN/.hydra/``.

    Hydra writes them for a new run; for a resumed one it does not
    (``hydra.output_subdir`` is null), so that a resume with nothing to train
    leaves the run as it is. A resume that trains records them here: the run's
    files (``eval.json``, the last rows of ``metrics.csv``) now come from it,
    and ``agv-report`` checks ``eval.json`` against this config's budget.
    """
    run.hydra_config.parent.mkdir(parents=True, exist_ok=True)
    run.hydra_config.write_text(OmegaConf.to_yaml(cfg))
    run.overrides.write_text(OmegaConf.to_yaml(OmegaConf.create(list(overrides))))


def _final_evaluation(config: Config, run: RunDir, episode: int) -> tuple[str, int]:
    """The held-out figures of ``RUN/eval.json`` as the summary line says them, and its level."""
    path, none = run.final_eval, "eval coverage n/a, eval collision rate n/a: no final evaluation"
    if not config.eval.final_episodes:
        return (
            f"{none} (eval.final_episodes=0, no eval.json); agv-eval checkpoint="
            f"{run.last_checkpoint} evaluates the policy on held-out worlds",
            logging.INFO,
        )
    if not path.is_file():
        return f"{none} ({path} was not written)", logging.WARNING
    final = json.loads(path.read_text())
    problem = final_eval_problem(
        final,
        train_episodes=episode,
        episodes=config.eval.final_episodes,
        seed=config.eval.final_seed,
    )
    if problem is not None:
        return f"{none} ({path}: {problem})", logging.WARNING
    picked = ""
    if "run_episodes" in final:
        picked = (
            f", the best of the periodic evaluations (checkpoint.best={config.checkpoint.best})"
        )
    # lifelong tasks on a layout: no AGV ever "arrives" for good, the tasks done are the figure
    lead = (
        f"eval throughput {final['throughput']:.3f} ± {final['throughput_ci95']:.3f} tasks per "
        "AGV per 100 steps, "
        if config.env.tasks == "lifelong" and "throughput" in final
        else ""
    )
    return (
        f"{lead}eval coverage {final['coverage']:.3f} ± {final['coverage_ci95']:.3f}, eval collision "
        f"rate {final['collision_rate']:.4f} ± {final['collision_rate_ci95']:.4f}, eval reward "
        f"{final['reward']:.2f} ± {final['reward_ci95']:.2f}: the final held-out evaluation "
        f"({path}: {final['episodes']} worlds, seed {final['seed']}, checkpoint at episode "
        f"{final['train_episodes']}{picked}; mean ± 95% half-width over the worlds)",
        logging.INFO,
    )


def _objective(config: Config, run: RunDir, episode: int) -> float:
    """The run's score, what ``_main`` returns: the objective of ``hydra/sweeper=optuna``.

    The coverage of the final held-out evaluation (``RUN/eval.json``) when
    ``eval.final_episodes > 0``; with ``eval.final_episodes=0``, that of the last
    periodic evaluation in ``metrics.csv``. With lifelong tasks
    (``env.tasks=lifelong``, the warehouse presets), where no AGV arrives for
    good, the throughput (tasks per AGV per 100 steps) instead. NaN when the
    run has no such evaluation (``eval.json`` missing or not the final one, no
    periodic evaluation): Optuna counts a NaN trial as failed.
    """
    lifelong = config.env.tasks == "lifelong"
    if config.eval.final_episodes:
        if not run.final_eval.is_file():
            return math.nan
        final = json.loads(run.final_eval.read_text())
        problem = final_eval_problem(
            final,
            train_episodes=episode,
            episodes=config.eval.final_episodes,
            seed=config.eval.final_seed,
        )
        if problem is not None:
            return math.nan
        return float(final.get("throughput", math.nan) if lifelong else final["coverage"])
    if not run.metrics.is_file():
        return math.nan
    column = "eval_throughput" if lifelong else "eval_coverage"
    periodic = [c for c in read_metrics(run.metrics).get(column, []) if not math.isnan(c)]
    return periodic[-1] if periodic else math.nan


def main() -> None:
    """``agv-train``: registers the config schemas, then runs the Hydra app."""
    register_configs()
    # a typo'd key (train.num_env=8): the key meant, before Hydra's advice to add it with +
    with exit_on("agv-train", ValueError):
        check_override_keys(sys.argv[1:], Config, config_groups())
    return _main()


if __name__ == "__main__":
    main()
