import os

import pytest
import torch

os.environ.setdefault("RL_WARNINGS", "False")
torch.set_num_threads(1)


def make_tiny_config(**sections):
    """A run of a few seconds: 4 worlds, 8 episodes, small batches and buffer.

    Keyword arguments override fields per section: ``make_tiny_config(env={"n_agents": 1})``.
    """
    from agv_torchrl.config import (
        BufferConfig,
        CheckpointConfig,
        Config,
        EvalConfig,
        LoggerConfig,
        TrainConfig,
    )

    cfg = Config(
        train=TrainConfig(
            episodes=8,
            num_envs=4,
            batch_size=32,
            update_every=10,
            learning_starts=64,
            progress=False,
        ),
        eval=EvalConfig(interval=4, episodes=4, final_episodes=8),
        buffer=BufferConfig(capacity=1000),
        # the tests resume and extend finished runs: keep their buffers (the default drops them)
        checkpoint=CheckpointConfig(interval=4, keep_buffer=True),
        logger=LoggerConfig(backend="none"),
    )
    for name, values in sections.items():
        for key, value in values.items():
            setattr(getattr(cfg, name), key, value)
    return cfg


@pytest.fixture(scope="session")
def tiny_config():
    """:func:`make_tiny_config`, the factory of tiny run configs."""
    return make_tiny_config
