"""Hydra callbacks of ``agv-train`` (listed under ``hydra.callbacks`` in ``conf/config.yaml``)."""

from __future__ import annotations

import sys
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

from agv_torchrl.training.run_dir import RunDir, RunDirectoryError


class GuardRunDirectory(Callback):
    """Refuses a run whose directory would already hold another run, before Hydra writes there.

    Hydra writes ``.hydra/config.yaml`` into the run directory before the job
    starts; over a finished run that would replace the config its results are
    read with. For a single run this check runs first (``on_run_start``) and
    ends the process (exit code 1, the reason on stderr). A multirun is refused
    up front (``on_multirun_start``) when it sweeps a key that the jobs'
    directory names leave out (``hydra.job.config.override_dirname.exclude_keys``),
    since its jobs would then share one directory; a job whose own directory
    already holds a run gets no ``.hydra/`` written (``hydra.output_subdir``:
    :func:`agv_torchrl.config.hydra_subdir`) and is refused by the trainer,
    which checks again for Python users too.
    """

    def on_run_start(self, config: DictConfig, **kwargs: Any) -> None:
        try:
            RunDir(str(config.hydra.run.dir)).check_fresh(config.get("resume"))
        except RunDirectoryError as err:
            # Hydra turns a callback's exception into a warning and goes on: exit instead
            sys.exit(f"agv-train: error: {err}")

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        clash = unnamed_sweeps(config)
        if clash:
            keys = ", ".join(clash)
            sys.exit(
                f"agv-train: error: this multirun sweeps {keys}, which the jobs' directory "
                "names leave out (hydra.job.config.override_dirname.exclude_keys in "
                "conf/config.yaml: budget and bookkeeping keys), so its jobs would share one "
                "directory. Name the directories by every override with "
                "hydra.job.config.override_dirname.exclude_keys=[env,algo], or give each job "
                "a directory of its own with hydra.sweep.subdir=..., e.g. "
                "'hydra.sweep.subdir=${hydra.job.num}'"
            )


def unnamed_sweeps(config: DictConfig) -> list[str]:
    """The swept keys that a multirun's job directories would not be named by.

    A key is swept if its command-line override is a sweep (``a,b``,
    ``range(...)``, ``choice(...)``, a glob) or if ``hydra.sweeper.params``
    sweeps it (Optuna's search space). It is left out of the name if it is in
    ``hydra.job.config.override_dirname.exclude_keys``, the directory pattern
    ``hydra.sweep.subdir`` uses ``hydra.job.override_dirname``, does not name the
    job by its number or id and does not name the key itself. ``env`` and
    ``algo`` are in the default pattern's path, and each ``experiment`` preset
    picks its own env and sweep directory, so they count as named.

    Examples:
        >>> from omegaconf import OmegaConf
        >>> cfg = OmegaConf.create({"hydra": {
        ...     "overrides": {"task": ["train.batch_size=32,64", "seed=0,1", "train.episodes=8"]},
        ...     "sweep": {"subdir": "${hydra.job.override_dirname}"},
        ...     "sweeper": {"params": None},
        ...     "job": {"config": {"override_dirname": {
        ...         "exclude_keys": ["train.batch_size", "train.episodes"]}}}}})
        >>> unnamed_sweeps(cfg)
        ['train.batch_size']
    """
    from hydra.core.override_parser.overrides_parser import OverridesParser

    hydra_cfg = config.hydra
    subdir = str(OmegaConf.to_container(hydra_cfg.sweep, resolve=False).get("subdir", ""))
    if "hydra.job.override_dirname" not in subdir:
        return []
    if "hydra.job.num" in subdir or "hydra.job.id" in subdir:
        return []
    # env and algo are in the default path; each experiment preset names its env (and sweep dir)
    excluded = set(hydra_cfg.job.config.override_dirname.exclude_keys) - {
        "env",
        "algo",
        "experiment",
    }
    lines = [str(line) for line in hydra_cfg.overrides.task]
    params = hydra_cfg.sweeper.get("params", None) if "sweeper" in hydra_cfg else None
    lines += [f"{key}={value}" for key, value in (params or {}).items()]
    parser = OverridesParser.create()
    swept = []
    for line in lines:
        try:
            (override,) = parser.parse_overrides([line])
        except Exception:  # not ours to judge: Hydra reports a malformed override itself
            continue
        key = override.key_or_group
        if override.is_sweep_override() and key in excluded and f"${{{key}}}" not in subdir:
            swept.append(key)
    return sorted(set(swept))
