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
from omegaconf import DictConfig, OmegaConf

from agv_torchrl.config import Config, register_configs


def config_dir() -> str:
    """``conf/``: inside the installed package, or at the top of a source checkout.

    Examples:
        >>> from pathlib import Path
        >>> (Path(config_dir()) / "algo" / "maddpg_per.yaml").is_file()
        True
    """
    here = Path(__file__).resolve().parent
    for candidate in (here / "conf", here.parent / "conf"):
        if (candidate / "config.yaml").is_file():
            return str(candidate)
    raise FileNotFoundError(f"no conf/config.yaml next to {here}: the installation is broken")


register_configs()
log = logging.getLogger("agv_torchrl.train")


def to_config(cfg: DictConfig) -> Config:
    """Validates the composed config (``__post_init__`` of every schema) and returns it.

    Examples:
        >>> from hydra import compose, initialize_config_dir
        >>> with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        ...     cfg = to_config(compose(config_name="config", overrides=["env=single_agv"]))
        >>> cfg.env.n_agents, type(cfg).__name__
        (1, 'Config')
    """
    return OmegaConf.to_object(cfg)


@hydra.main(version_base="1.3", config_path=config_dir(), config_name="config")
def main(cfg: DictConfig) -> dict:
    from hydra.core.hydra_config import HydraConfig

    from agv_torchrl.trainer import Trainer

    config = to_config(cfg)
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    if config.resume:  # a resumed run goes on in its own directory (metrics.csv continues)
        from agv_torchrl.checkpoint import run_dir_of

        run_dir = run_dir_of(config.resume)
        log.info("resuming %s in %s", config.resume, run_dir)
    summary = Trainer(config, run_dir).train()
    log.info(
        "done: %d episodes, reward %.2f, eval coverage %s, eval collision rate %s",
        summary["episode"],
        summary.get("reward", float("nan")),
        summary.get("eval_coverage"),
        summary.get("eval_collision_rate"),
    )
    log.info("metrics: %s", run_dir / "metrics.csv")
    log.info("curves: %s", run_dir / "curves.png")
    log.info("checkpoint: %s", run_dir / "checkpoints" / "last.pt")
    return summary


if __name__ == "__main__":
    main()
