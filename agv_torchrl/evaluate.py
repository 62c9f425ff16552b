"""``agv-eval``: deterministic evaluation of a checkpoint, with confidence intervals and a GIF.

Examples (shell)::

    agv-eval checkpoint=outputs/.../checkpoints/last.pt episodes=1000 seed=7
"""

from __future__ import annotations

import logging
from pathlib import Path

import hydra
from omegaconf import DictConfig, OmegaConf

from agv_torchrl.config import config_dir, exit_on
from agv_torchrl.training import evaluate_checkpoint
from agv_torchrl.training.checkpoint import CheckpointError

log = logging.getLogger("agv_torchrl.evaluate")


@hydra.main(version_base="1.3", config_path=config_dir(), config_name="evaluate")
def main(cfg: DictConfig) -> dict:
    if OmegaConf.is_missing(cfg, "checkpoint"):
        with exit_on("agv-eval", ValueError):
            raise ValueError(
                "checkpoint=PATH is required: a .pt file written by agv-train "
                "(RUN/checkpoints/last.pt, best.pt, episode_N.pt) or its run directory RUN"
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
    for name in ("coverage", "collision_rate", "reward"):
        log.info(
            "%-15s %.4f ± %.4f (95%% CI, %d episodes)",
            name,
            summary[name],
            summary[f"{name}_ci95"],
            summary["episodes"],
        )
    log.info("wrote %s", Path(summary["out_dir"]) / "eval.json")
    return summary


if __name__ == "__main__":
    main()
