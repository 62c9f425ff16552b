"""Hydra callbacks of ``agv-train`` (listed under ``hydra.callbacks`` in ``conf/config.yaml``)."""

from __future__ import annotations

import sys
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig

from agv_torchrl.training.run_dir import RunDir, RunDirectoryError


class GuardRunDirectory(Callback):
    """Refuses a single run whose directory already holds another run, before Hydra writes there.

    Hydra writes ``.hydra/config.yaml`` into the run directory before the job
    starts; over a finished run that would replace the config its results are
    read with. This check runs first (``on_run_start``) and ends the process
    (exit code 1, the reason on stderr); the trainer checks again for Python
    users and for the jobs of a multirun (whose directories are new by default).
    """

    def on_run_start(self, config: DictConfig, **kwargs: Any) -> None:
        try:
            RunDir(str(config.hydra.run.dir)).check_fresh(config.get("resume"))
        except RunDirectoryError as err:
            # Hydra turns a callback's exception into a warning and goes on: exit instead
            sys.exit(f"agv-train: error: {err}")
