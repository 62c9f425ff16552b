"""``agv-train``: the Hydra entry point (``python -m agv_torchrl.train``).

Examples (shell)::

    agv-train                                   # dual AGV, MADDPG-per
    agv-train env=single_agv algo=ddpg train.episodes=5000
    agv-train -m algo=ddpg,ddpg_per,maddpg,maddpg_per env=single_agv,dual_agv seed=0,1
    agv-train <the original overrides> resume=RUN/checkpoints/last.pt   # continues RUN
"""

from __future__ import annotations

import logging
from pathlib import Path

import hydra
from omegaconf import DictConfig

from agv_torchrl.config import config_dir, register_configs, to_config
from agv_torchrl.training import RunDir, Trainer, run_dir_of

log = logging.getLogger("agv_torchrl.train")


@hydra.main(version_base="1.3", config_path=config_dir(), config_name="config")
def _main(cfg: DictConfig) -> dict:
    from hydra.core.hydra_config import HydraConfig

    config = to_config(cfg)
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    if config.resume:  # a resumed run goes on in its own directory (metrics.csv continues)
        run_dir = run_dir_of(config.resume)
        log.info("resuming %s in %s", config.resume, run_dir)
    summary = Trainer(config, run_dir).train()
    run = RunDir(run_dir)
    log.info(
        "done: %d episodes, reward %.2f, eval coverage %s, eval collision rate %s",
        summary["episode"],
        summary.get("reward", float("nan")),
        summary.get("eval_coverage"),
        summary.get("eval_collision_rate"),
    )
    log.info("metrics: %s", run.metrics)
    log.info("curves: %s", run.curves)
    log.info("checkpoint: %s", run.last_checkpoint)
    return summary


def main() -> dict:
    """``agv-train``: registers the config schemas, then runs the Hydra app."""
    register_configs()
    return _main()


if __name__ == "__main__":
    main()
