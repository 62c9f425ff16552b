import os

import pytest
import torch

os.environ.setdefault("RL_WARNINGS", "False")
torch.set_num_threads(1)

#: the longest tests (subprocesses of agv-train, the tutorials, torch.compile), longest
#: first; run first (with ``--dist worksteal``, pyproject.toml), so that ``-n 2`` ends on
#: short tests instead of one worker waiting for the other's last long test (about a
#: minute to three each on the 2-core machine)
LONG_FIRST = (
    "tests/test_docs.py::TestExamples::test_page_examples_run[tutorials/04_sweeps.md]",
    "tests/test_device_check.py",
    "tests/test_launchers.py",
    "tests/training/test_compile.py",
    "tests/test_train_cli.py",
    "tests/test_docs.py",
    "tests/training/test_evaluation.py",
    "tests/analysis/test_report.py",
)


def pytest_collection_modifyitems(items):
    """Moves the :data:`LONG_FIRST` tests to the front, in its order (the rest keep theirs)."""

    def rank(item):
        node = item.nodeid
        return next(
            (i for i, prefix in enumerate(LONG_FIRST) if node.startswith(prefix)), len(LONG_FIRST)
        )

    items.sort(key=rank)  # stable: the same order on every xdist worker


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
