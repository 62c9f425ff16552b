"""The run directory's format: where every file of a run lives, and the metrics file.

One :class:`RunDir` names every path a run writes; ``agv-train`` (the
:class:`~agv_torchrl.training.Trainer`), ``agv-eval`` and ``agv-report`` all go
through it::

    RUN/
      .hydra/config.yaml        the composed config (written by Hydra)
      metrics.csv               one row per batch (METRIC_COLUMNS)
      curves.png                training curves
      timings.json              wall seconds per phase
      eval.json, eval.gif       the final held-out evaluation (what agv-report reads)
      checkpoints/              episode_N.pt, last.pt, last_buffer/ (the replay buffer),
                                best.pt (the best periodic evaluation's, checkpoint.best)
      evaluations/<ckpt>_seed<S>_episodes<N>/   later agv-eval runs
      logs/                     TorchRL logger output (logger=csv|tensorboard)
"""

from __future__ import annotations

import csv
import logging
import math
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

try:
    import fcntl
except ImportError:  # not POSIX: runs are not locked
    fcntl = None

log = logging.getLogger(__name__)

#: run directories this process holds the lock of: [locked file descriptor, holders]
_HELD: dict[str, list] = {}

#: files whose presence means a directory already holds a run
RUN_FILES = ("metrics.csv", "eval.json", "checkpoints")


class RunDirectoryError(RuntimeError):
    """A run directory cannot be used: it holds another run, or another process is using it.

    Examples:
        >>> issubclass(RunDirectoryError, RuntimeError)
        True
    """


#: The columns of ``metrics.csv``, in order (empty where a row has no value).
METRIC_COLUMNS = (
    "episode",
    "frames",
    "updates",
    "reward",
    "coverage",
    "collision_rate",
    "loss_actor",
    "loss_value",
    "fps",
    "eval_reward",
    "eval_coverage",
    "eval_collision_rate",
    # with a teacher (algo.teacher): the share of replayed AGV-steps where the actor's
    # arg-max is the teacher's choice
    "teacher_agreement",
    # on a layout: the periodic evaluation's tasks per AGV per 100 steps
    "eval_throughput",
)


class RunDir:
    """The paths of one run, and its ``metrics.csv``.

    Args:
        root: the run directory.

    Examples:
        >>> import tempfile
        >>> run = RunDir(tempfile.mkdtemp())
        >>> run.last_checkpoint.relative_to(run.root).as_posix()
        'checkpoints/last.pt'
        >>> run.append_metrics({"episode": 100, "reward": 1.5})
        >>> run.append_metrics({"episode": 200, "reward": 2.5})
        >>> run.truncate_metrics(after_episode=100)
        1
        >>> read_metrics(run.metrics)["reward"]
        [1.5]
    """

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)

    def __repr__(self) -> str:
        return f"RunDir({str(self.root)!r})"

    # ------------------------------------------------------------------ paths
    @property
    def metrics(self) -> Path:
        return self.root / "metrics.csv"

    @property
    def curves(self) -> Path:
        return self.root / "curves.png"

    @property
    def timings(self) -> Path:
        return self.root / "timings.json"

    @property
    def final_eval(self) -> Path:
        """``eval.json``: the held-out evaluation written at the end of training."""
        return self.root / "eval.json"

    @property
    def hydra_config(self) -> Path:
        return self.root / ".hydra" / "config.yaml"

    @property
    def overrides(self) -> Path:
        return self.root / ".hydra" / "overrides.yaml"

    @property
    def checkpoints(self) -> Path:
        return self.root / "checkpoints"

    @property
    def last_checkpoint(self) -> Path:
        return self.checkpoints / "last.pt"

    @property
    def best_checkpoint(self) -> Path:
        return self.checkpoints / "best.pt"

    @property
    def logs(self) -> Path:
        return self.root / "logs"

    @property
    def lock_file(self) -> Path:
        return self.root / ".agv_lock"

    def holds_run(self) -> bool:
        """Whether a run has already written here (metrics, a final evaluation, checkpoints)."""
        return any((self.root / name).exists() for name in RUN_FILES)

    def check_fresh(self, resume: str | Path | None = None) -> None:
        """Refuses to start a run here if another run has written here already.

        A resumed run may go on in the directory of its checkpoint
        (``resume``); every other run needs a directory of its own.

        Examples:
            >>> import tempfile
            >>> run = RunDir(tempfile.mkdtemp())
            >>> run.check_fresh()
            >>> run.append_metrics({"episode": 4})
            >>> run.check_fresh()
            Traceback (most recent call last):
            ...
            agv_torchrl.training.run_dir.RunDirectoryError: ... already holds a run ...
            >>> run.check_fresh(resume=run.last_checkpoint)  # that run, resumed
        """
        if not self.holds_run():
            return
        if resume is not None and Path(run_dir_of(resume)).resolve() == self.root.resolve():
            return
        found = ", ".join(name for name in RUN_FILES if (self.root / name).exists())
        raise RunDirectoryError(
            f"{str(self.root)!r} already holds a run ({found}); starting another one there "
            "would overwrite it. Continue that run with resume="
            f"{self.last_checkpoint} (and its original overrides), or give the new run a "
            "directory of its own (hydra.run.dir=... for a run, hydra.sweep.dir=... for a "
            "multirun, or another run_dir)"
        )

    @contextmanager
    def lock(self) -> Iterator[None]:
        """Holds the directory for one process: a second one is refused while this one runs.

        An advisory ``flock`` on ``.agv_lock``: the system releases it when the
        process ends, however it ends (a ``kill -9`` leaves no stale lock).

        Within one process the lock is re-entrant (a second ``Trainer`` on the
        same directory in the same program is that program's business).

        Examples:
            >>> import tempfile
            >>> run = RunDir(tempfile.mkdtemp())
            >>> with run.lock():
            ...     with run.lock():  # the same process
            ...         int(run.lock_file.read_text()) == os.getpid()
            True
        """
        key = str(self.root.resolve())
        if key not in _HELD:
            _HELD[key] = [self._acquire(), 0]
        _HELD[key][1] += 1
        try:
            yield
        finally:
            _HELD[key][1] -= 1
            if not _HELD[key][1]:  # the last holder in this process: release it
                fd, _ = _HELD.pop(key)
                if fd is not None:
                    fcntl.flock(fd, fcntl.LOCK_UN)
                    os.close(fd)

    def _acquire(self) -> int | None:
        """The file descriptor of ``.agv_lock``, locked (``None`` where there is no flock)."""
        if fcntl is None:
            return None
        self.root.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.lock_file, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
            os.close(fd)
            raise RunDirectoryError(
                f"run directory {str(self.root)!r} is in use by process {holder} (another "
                "agv-train in the same directory): wait for it to end, or give this run "
                "its own directory (hydra.run.dir=...)"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode(), 0)
        return fd

    def checkpoint(self, name: str) -> Path:
        """``checkpoints/<name>.pt``."""
        return self.checkpoints / f"{name}.pt"

    def evaluation(self, checkpoint: str | Path, seed: int, episodes: int) -> Path:
        """Where ``agv-eval`` writes for one checkpoint, seed and episode count.

        One folder each, so re-evaluating never replaces the final evaluation
        that training wrote (which ``agv-report`` reads).

        Examples:
            >>> RunDir("runs/a").evaluation("runs/a/checkpoints/last.pt", 7, 100).as_posix()
            'runs/a/evaluations/last_seed7_episodes100'
        """
        return self.root / "evaluations" / f"{Path(checkpoint).stem}_seed{seed}_episodes{episodes}"

    # ----------------------------------------------------------- metrics.csv
    def append_metrics(self, row: dict) -> None:
        """Appends one row (missing columns stay empty); writes the header first."""
        new = not self.metrics.exists()
        self.root.mkdir(parents=True, exist_ok=True)
        with self.metrics.open("a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=METRIC_COLUMNS)
            if new:
                writer.writeheader()
            writer.writerow({k: row.get(k, "") for k in METRIC_COLUMNS})

    def truncate_metrics(self, *, after_episode: int) -> int:
        """Drops the rows logged after ``after_episode`` (redone on resume); returns how many.

        A file written by an older version, whose header lacks columns this one
        logs (e.g. ``teacher_agreement``), is rewritten under today's header (its
        rows kept, the new columns empty), so that the rows appended next line up.
        """
        if not self.metrics.exists():
            return 0
        with self.metrics.open(newline="") as f:
            reader = csv.DictReader(f)
            rows = list(reader)
            header = tuple(reader.fieldnames or ())
        kept = [r for r in rows if int(float(r["episode"])) <= after_episode]
        older = header != METRIC_COLUMNS and set(header) <= set(METRIC_COLUMNS)
        if len(kept) < len(rows) or older:
            log.info(
                "metrics.csv: dropping %d rows after episode %d%s",
                len(rows) - len(kept),
                after_episode,
                " (and writing today's header)" if older else "",
            )
            tmp = self.metrics.with_suffix(".csv.tmp")
            with tmp.open("w", newline="") as f:
                writer = csv.DictWriter(f, fieldnames=METRIC_COLUMNS)
                writer.writeheader()
                writer.writerows({k: r.get(k, "") for k in METRIC_COLUMNS} for r in kept)
            os.replace(tmp, self.metrics)  # a crash keeps the old file whole
        return len(rows) - len(kept)


def write_text_atomic(path: Path, text: str) -> None:
    """Writes ``text`` to a temporary name beside ``path`` and renames it over ``path``."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def run_dir_of(checkpoint: str | Path) -> Path:
    """The run directory a checkpoint (a ``.pt`` file or a run directory) belongs to.

    Examples:
        >>> run_dir_of("outputs/run/checkpoints/last.pt").as_posix()
        'outputs/run'
        >>> run_dir_of("models/best.pt").as_posix()  # not inside a run: its own folder
        'models'
    """
    path = Path(checkpoint)
    if path.suffix == ".pt":
        path = path.parent
    return path.parent if path.name == "checkpoints" else path


def read_metrics(path: str | Path) -> dict[str, list[float]]:
    """Reads ``metrics.csv`` into columns of floats (empty cells become NaN).

    Examples:
        >>> import tempfile, os
        >>> p = os.path.join(tempfile.mkdtemp(), "m.csv")
        >>> _ = open(p, "w").write("episode,eval_coverage\\n100,\\n200,0.5\\n")
        >>> read_metrics(p)["eval_coverage"]
        [nan, 0.5]
    """
    with Path(path).open(newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{str(path)!r} has no rows")
    return {
        key: [float(r[key]) if r[key] not in ("", None) else math.nan for r in rows]
        for key in rows[0]
    }


def final_eval_problem(summary: dict, *, train_episodes: int, episodes: int, seed: int):
    """Why an ``eval.json`` is not the run's final evaluation (``None`` if it is).

    The final evaluation is of the run's end (``train_episodes`` episodes), on
    ``eval.final_episodes`` worlds seeded by ``eval.final_seed``: of the last
    checkpoint, or of ``best.pt`` (``checkpoint.best``), whose ``eval.json``
    records the run's episodes as ``run_episodes`` beside its own
    ``train_episodes``.

    Examples:
        >>> final_eval_problem({"train_episodes": 8, "episodes": 10, "seed": 3},
        ...                    train_episodes=8, episodes=10, seed=3) is None
        True
        >>> final_eval_problem({"train_episodes": 4, "episodes": 10, "seed": 3},
        ...                    train_episodes=8, episodes=10, seed=3)[:38]
        "eval.json is not the run's final evalu"
        >>> final_eval_problem({"train_episodes": 4, "run_episodes": 8, "episodes": 10, "seed": 3},
        ...                    train_episodes=8, episodes=10, seed=3) is None  # best.pt's
        True
    """
    expected = {"train_episodes": train_episodes, "episodes": episodes, "seed": seed}
    found = {k: summary.get(k) for k in expected}
    if "run_episodes" in summary:  # best.pt, selected from a run of run_episodes episodes
        found["train_episodes"] = summary["run_episodes"]
    if found == expected:
        return None
    return f"eval.json is not the run's final evaluation (found {found}, expected {expected})"
