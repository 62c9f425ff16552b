"""``agv-eval``: deterministic evaluation of a checkpoint, with confidence intervals and a GIF.

Examples (shell)::

    agv-eval checkpoint=outputs/.../checkpoints/last.pt episodes=1000 seed=7
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig

from agv_torchrl.checkpoint import load_checkpoint, run_dir_of
from agv_torchrl.envs.metrics import summarize
from agv_torchrl.envs.rendering import render_frames, write_gif
from agv_torchrl.train import config_dir
from agv_torchrl.trainer import evaluate_policy

log = logging.getLogger("agv_torchrl.evaluate")


def default_out_dir(checkpoint: str | Path, seed: int, episodes: int) -> Path:
    """Where ``agv-eval`` writes without ``out_dir``: beside the run's own ``eval.json``.

    One folder per checkpoint, seed and episode count, so re-evaluating never
    replaces the final evaluation that training wrote (which ``agv-report`` reads).

    Examples:
        >>> default_out_dir("runs/a/checkpoints/last.pt", 7, 100).as_posix()
        'runs/a/evaluations/last_seed7_episodes100'
    """
    stem = Path(checkpoint).stem
    return run_dir_of(checkpoint) / "evaluations" / f"{stem}_seed{seed}_episodes{episodes}"


def evaluate_checkpoint(
    checkpoint: str | Path,
    *,
    episodes: int = 1000,
    seed: int = 2_000_003,
    gif_episodes: int = 3,
    out_dir: str | Path | None = None,
    device: str | None = None,
) -> dict:
    """Evaluates a checkpoint on ``episodes`` held-out worlds; writes ``eval.json`` (and a GIF).

    Args:
        checkpoint: a ``.pt`` file written by ``agv-train``, or its run directory.
        episodes: held-out evaluation episodes (one world each).
        seed: the evaluation worlds' seed.
        gif_episodes: episodes drawn into ``eval.gif`` (0: no GIF).
        out_dir: where ``eval.json`` and ``eval.gif`` go (default:
            :func:`default_out_dir`, inside the run).
        device: where the policy and the worlds run (default: the run's device).

    Returns:
        The summary: mean and 95% half-width of reward, coverage, collision rate,
        and ``out_dir``.

    Examples:
        >>> import tempfile
        >>> from agv_torchrl.config import Config, TrainConfig, EvalConfig
        >>> from agv_torchrl.trainer import Trainer
        >>> cfg = Config(train=TrainConfig(episodes=4, num_envs=4, progress=False),
        ...              eval=EvalConfig(interval=0, episodes=4, final_episodes=0))
        >>> cfg.logger.backend = "none"
        >>> run = tempfile.mkdtemp()
        >>> _ = Trainer(cfg, run).train()
        >>> s = evaluate_checkpoint(run, episodes=20, gif_episodes=1)
        >>> s["episodes"], 0.0 <= s["coverage"] <= 1.0
        (20, True)
    """
    if episodes < 1:
        raise ValueError(f"episodes={episodes!r}: expected an integer >= 1")
    if gif_episodes < 0:
        raise ValueError(f"gif_episodes={gif_episodes!r}: expected an integer >= 0")
    trained = load_checkpoint(checkpoint, device=device)
    state_path = trained.path
    env = trained.make_env(
        num_envs=min(episodes, 1000),
        seed=seed,
        terminate_on_completion=False,
        validate_actions=False,
    )
    summary = summarize(evaluate_policy(trained.policy, env, episodes=episodes, seed=seed))
    summary.update(
        checkpoint=str(state_path),
        seed=seed,
        algo=trained.config.algo.name,
        n_agents=trained.config.env.n_agents,
        train_episodes=trained.counters["episode"],
    )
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
            frames += render_frames(
                rollout,
                world=world,
                arena_size=gif_env.arena_size,
                goal_radius=gif_env.goal_radius,
                collision_distance=gif_env.collision_distance,
                n_moving_obstacles=gif_env.n_moving_obstacles,
            )
        summary["gif"] = str(write_gif(frames, out / "eval.gif"))
    return summary


@hydra.main(version_base="1.3", config_path=config_dir(), config_name="evaluate")
def main(cfg: DictConfig) -> dict:
    summary = evaluate_checkpoint(
        cfg.checkpoint,
        episodes=cfg.episodes,
        seed=cfg.seed,
        gif_episodes=cfg.gif_episodes,
        out_dir=cfg.out_dir,
        device=cfg.device,
    )
    for name in ("coverage", "collision_rate", "reward"):
        log.info(
            "%-15s %.4f +- %.4f (95%% CI, %d episodes)",
            name,
            summary[name],
            summary[f"{name}_ci95"],
            summary["episodes"],
        )
    log.info("wrote %s", Path(summary["out_dir"]) / "eval.json")
    return summary


if __name__ == "__main__":
    main()
