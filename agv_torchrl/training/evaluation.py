"""Deterministic evaluation on seeded, held-out worlds: of a policy, and of a checkpoint."""

from __future__ import annotations

import json
import math
from pathlib import Path

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from agv_torchrl.envs import AGVEnv
from agv_torchrl.envs.metrics import episode_metrics, fleet_metrics, summarize
from agv_torchrl.envs.rendering import render_frames, write_gif
from agv_torchrl.envs.validation import check_int
from agv_torchrl.training.checkpoint import load_checkpoint
from agv_torchrl.training.run_dir import RunDir, run_dir_of

#: worlds simulated at once by :func:`evaluate_checkpoint` (more episodes run in chunks)
CHECKPOINT_EVAL_WORLDS = 1000
#: :func:`evaluate_checkpoint`'s episodes for a run that had no final evaluation
#: (``eval.final_episodes=0``): the default ``eval.final_episodes``
DEFAULT_EPISODES = 1000
#: AGV-steps one chunk of :func:`evaluate_checkpoint` may hold (its rollout is kept whole
#: in memory: 125 worlds x 500 steps x 64 AGVs would be 4e6, several GB beside the run's
#: replay buffer)
CHECKPOINT_EVAL_AGV_STEPS = 1_000_000


def eval_worlds(episodes: int, n_agents: int, max_steps: int) -> int:
    """Worlds :func:`evaluate_checkpoint` simulates at once: all ``episodes`` up to
    :data:`CHECKPOINT_EVAL_WORLDS`, and no more than :data:`CHECKPOINT_EVAL_AGV_STEPS`
    AGV-steps (at least one world).

    Examples:
        >>> eval_worlds(1000, n_agents=2, max_steps=25)
        1000
        >>> eval_worlds(125, n_agents=64, max_steps=500)
        31
    """
    per_world = n_agents * max_steps
    return max(1, min(episodes, CHECKPOINT_EVAL_WORLDS, CHECKPOINT_EVAL_AGV_STEPS // per_world))


@torch.no_grad()
def evaluate_policy(policy, env: AGVEnv, *, episodes: int, seed: int) -> dict[str, torch.Tensor]:
    """Per-episode metrics of ``episodes`` deterministic episodes on seeded worlds.

    ``env`` must have ``terminate_on_completion=False`` so that each world runs
    exactly one ``max_steps`` episode; worlds are run in chunks of ``env.num_envs``.
    On a layout the fleet metrics are added (throughput, collision split, stall
    rate: :func:`~agv_torchrl.envs.metrics.fleet_metrics`, without the makespan,
    which needs episodes that end on completion).

    Examples:
        >>> from agv_torchrl.baselines import PotentialFieldPolicy
        >>> env = AGVEnv(num_envs=50, n_agents=2, seed=0, terminate_on_completion=False)
        >>> m = evaluate_policy(PotentialFieldPolicy(env), env, episodes=100, seed=7)
        >>> m["coverage"].shape, bool(m["coverage"].mean() > 0.9)
        (torch.Size([100]), True)
    """
    if env.terminate_on_completion:
        raise ValueError("evaluate_policy needs an env with terminate_on_completion=False")
    env.set_seed(seed)
    chunks = []
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(math.ceil(episodes / env.num_envs)):
            rollout = env.rollout(env.max_steps, policy, break_when_any_done=False)
            if env.floor is None:
                chunks.append(episode_metrics(rollout))
            else:
                metrics = fleet_metrics(rollout)
                del metrics["makespan"]  # NaN: every episode here lasts max_steps
                chunks.append(metrics)
    return {k: torch.cat([c[k] for c in chunks])[:episodes] for k in chunks[0]}


def default_out_dir(checkpoint: str | Path, seed: int, episodes: int) -> Path:
    """Where ``agv-eval`` writes without ``out_dir``: beside the run's own ``eval.json``.

    Examples:
        >>> default_out_dir("runs/a/checkpoints/last.pt", 7, 100).as_posix()
        'runs/a/evaluations/last_seed7_episodes100'
    """
    return RunDir(run_dir_of(checkpoint)).evaluation(checkpoint, seed, episodes)


def check_evaluation_arguments(
    *, episodes: int | None, seed: int | None, gif_episodes: int, out_dir: str | Path | None
) -> None:
    """Refuses the arguments of :func:`evaluate_checkpoint` that it could not use, before any work.

    Examples:
        >>> check_evaluation_arguments(episodes=0, seed=1, gif_episodes=0, out_dir=None)
        Traceback (most recent call last):
        ...
        ValueError: episodes=0: expected an integer >= 1
    """
    if episodes is not None:  # None: the run's own (see evaluate_checkpoint)
        check_int("episodes", episodes, 1)
    check_int("gif_episodes", gif_episodes, 0)
    if seed is not None:
        check_int("seed", seed, 0)
    if out_dir is not None and Path(out_dir).exists() and not Path(out_dir).is_dir():
        raise ValueError(
            f"out_dir={str(out_dir)!r} is a file: expected a directory (or a new path)"
        )


def evaluate_checkpoint(
    checkpoint: str | Path,
    *,
    episodes: int | None = None,
    seed: int | None = None,
    gif_episodes: int = 3,
    out_dir: str | Path | None = None,
    device: str | None = None,
    run_episodes: int | None = None,
) -> dict:
    """Evaluates a checkpoint on ``episodes`` held-out worlds; writes ``eval.json`` (and a GIF).

    Args:
        checkpoint: a ``.pt`` file written by ``agv-train``, or its run directory.
        episodes: held-out evaluation episodes (one world each); ``None``: the
            run's own final evaluation's, ``eval.final_episodes`` (1000 if the
            run had none), so that a fleet's evaluation keeps its run's size.
        seed: the evaluation worlds' seed; ``None``: the run's
            ``eval.final_seed``, so that the defaults repeat the run's final
            evaluation on its worlds.
        gif_episodes: episodes drawn into ``eval.gif`` (0: no GIF).
        out_dir: where ``eval.json`` and ``eval.gif`` go (default:
            :func:`default_out_dir`, inside the run).
        device: where the policy and the worlds run (default: the run's device).
        run_episodes: the episodes of the run the checkpoint was picked from
            (``best.pt``), recorded in ``eval.json`` beside the checkpoint's own
            ``train_episodes``.

    Returns:
        The summary: mean and 95% half-width of reward, coverage, collision rate,
        and ``out_dir``.
    """
    check_evaluation_arguments(
        episodes=episodes, seed=seed, gif_episodes=gif_episodes, out_dir=out_dir
    )
    trained = load_checkpoint(checkpoint, device=device)
    run_eval = trained.config.eval
    if episodes is None:
        episodes = run_eval.final_episodes or DEFAULT_EPISODES
    if seed is None:
        seed = run_eval.final_seed
    state_path = trained.path
    scenario = trained.config.env
    env = trained.make_env(
        num_envs=eval_worlds(episodes, scenario.n_agents, scenario.max_steps),
        seed=seed,
        terminate_on_completion=False,
        validate_actions=False,
    )
    summary = summarize(evaluate_policy(trained.policy, env, episodes=episodes, seed=seed))
    summary.update(
        checkpoint=str(Path(state_path).resolve()),
        seed=seed,
        algo=trained.config.algo.name,
        n_agents=trained.config.env.n_agents,
        train_episodes=trained.counters["episode"],
    )
    if run_episodes is not None:
        summary["run_episodes"] = int(run_episodes)
    out = Path(out_dir) if out_dir is not None else default_out_dir(state_path, seed, episodes)
    out.mkdir(parents=True, exist_ok=True)
    summary["out_dir"] = str(out)
    (out / "eval.json").write_text(json.dumps(summary, indent=2))
    if gif_episodes:
        gif_env = trained.make_env(num_envs=gif_episodes, seed=seed, terminate_on_completion=False)
        with torch.no_grad():
            rollout = gif_env.rollout(gif_env.max_steps, trained.policy)
        frames = []
        for world in range(gif_episodes):
            frames += render_frames(rollout, world=world, **gif_env.render_options)
        summary["gif"] = str(write_gif(frames, out / "eval.gif"))
    return summary
