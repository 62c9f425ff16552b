"""Training: builders, the :class:`Trainer`, checkpoints, evaluation and the run directory.

It wires the components (``envs``, ``modules``, ``objectives``, ``data``)
together from a :class:`~agv_torchrl.config.Config`; the entry points
(``agv-train``, ``agv-eval``) call it, and it never imports them.
"""

from agv_torchrl.training.builders import (
    Learner,
    compile_loss,
    make_buffer,
    make_env,
    make_learner,
    make_optimizers,
)
from agv_torchrl.training.checkpoint import (
    CheckpointError,
    TrainedPolicy,
    load_checkpoint,
    read_checkpoint,
)
from agv_torchrl.training.evaluation import evaluate_checkpoint, evaluate_policy
from agv_torchrl.training.run_dir import (
    METRIC_COLUMNS,
    RunDir,
    RunDirectoryError,
    read_metrics,
    run_dir_of,
)
from agv_torchrl.training.trainer import Counters, NonFiniteLossError, Trainer

__all__ = [
    "CheckpointError",
    "RunDirectoryError",
    "read_checkpoint",
    "Counters",
    "Learner",
    "METRIC_COLUMNS",
    "NonFiniteLossError",
    "RunDir",
    "TrainedPolicy",
    "Trainer",
    "compile_loss",
    "evaluate_checkpoint",
    "evaluate_policy",
    "load_checkpoint",
    "make_buffer",
    "make_env",
    "make_learner",
    "make_optimizers",
    "read_metrics",
    "run_dir_of",
]
