"""``agv-eval``: deterministic evaluation of a checkpoint, with confidence intervals and a GIF.

Examples (shell)::

    agv-eval checkpoint=outputs/.../checkpoints/last.pt episodes=1000 seed=7
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from agv_torchrl.config import (
    EvaluateConfig,
    check_known_keys,
    check_override_keys,
    config_dir,
    exit_on,
    register_configs,
)
from agv_torchrl.training import evaluate_checkpoint
from agv_torchrl.training.checkpoint import CheckpointError
from agv_torchrl.training.evaluation import check_evaluation_arguments

log = logging.getLogger("agv_torchrl.evaluate")


@hydra.main(version_base="1.3", config_path=config_dir(), config_name="evaluate")
def _main(cfg: DictConfig) -> dict:
    with exit_on("agv-eval", ValueError):  # a key added with + that agv-eval does not have
        check_known_keys(cfg)
    if OmegaConf.is_missing(cfg, "checkpoint"):
        with exit_on("agv-eval", ValueError):
            raise ValueError(
                "checkpoint=PATH is required: a .pt file written by agv-train "
                "(RUN/checkpoints/last.pt, best.pt, episode_N.pt) or its run directory RUN"
            )
    with exit_on("agv-eval", ValueError):  # an argument out of range, before any work
        check_evaluation_arguments(
            episodes=cfg.episodes, seed=cfg.seed, gif_episodes=cfg.gif_episodes, out_dir=cfg.out_dir
        )
    with exit_on("agv-eval", CheckpointError, FileNotFoundError):  # a missing or corrupt file
        summary = evaluate_checkpoint(
            cfg.checkpoint,
            episodes=cfg.episodes,
            seed=cfg.seed,
            gif_episodes=cfg.gif_episodes,
            out_dir=cfg.out_dir,
            device=cfg.device,
        )
    fleet = ("throughput",) if "throughput" in summary else ()  # a layout's lifelong tasks
    for name in ("coverage", "collision_rate", "reward", *fleet):
        log.info(
            "%-15s %.4f ± %.4f (95%% CI, %d episodes)",
            name,
            summary[name],
            summary[f"{name}_ci95"],
            summary["episodes"],
        )
    log.info("wrote %s", Path(summary["out_dir"]) / "eval.json")
    return summary


def main() -> dict:
    """``agv-eval``: registers the config schemas, then runs the Hydra app."""
    register_configs()
    with exit_on("agv-eval", ValueError):  # a typo'd key: the key meant (see check_override_keys)
        check_override_keys(sys.argv[1:], EvaluateConfig)
    return _main()


if __name__ == "__main__":
    main()
