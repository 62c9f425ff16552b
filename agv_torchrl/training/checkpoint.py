"""The checkpoint file format: atomic writes, the format version, resume compatibility,
the pairing of ``last.pt`` with the replay buffer beside it, and :func:`load_checkpoint`.

What goes into a checkpoint is the :class:`~agv_torchrl.training.Trainer`'s
business (``Trainer.state_dict``); this module only writes, reads and checks
the files.
"""

from __future__ import annotations

import hashlib
import json
import logging
import pickle
import shutil
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from agv_torchrl.config import Config, config_from_dict
from agv_torchrl.training.builders import make_env, make_learner
from agv_torchrl.training.run_dir import RunDir, run_dir_of

if TYPE_CHECKING:
    from torchrl.data import ReplayBuffer

    from agv_torchrl.envs import AGVEnv

log = logging.getLogger(__name__)
FORMAT_VERSION = 1
#: the counters of the run when ``last_buffer/`` was written (inside that folder)
BUFFER_COUNTERS = "agv_counters.json"
#: beside the checkpoints once the buffer was deleted on purpose (a resume then starts empty)
BUFFER_REMOVED = "BUFFER_REMOVED"
#: what every checkpoint holds (``Trainer.state_dict``)
REQUIRED_KEYS = (
    "format_version",
    "config",
    "loss",
    "optim_actor",
    "optim_critic",
    "counters",
    "torch_rng",
    "env_rng",
    "buffer_rng",
)


class CheckpointError(ValueError):
    """A checkpoint or its replay buffer cannot be used: the message names the file and why.

    Examples:
        >>> issubclass(CheckpointError, ValueError)
        True
    """


#: config keys a resumed run may change: budget, logging, checkpoints, evaluation (none
#: of them changes what the learner sees; the device does: its random generators differ)
RESUMABLE_CHANGES = (
    "train.episodes",
    "train.progress",
    "resume",
    "logger.",
    "checkpoint.",
    "eval.",
)


def write_checkpoint(
    state: dict, run: RunDir, name: str, *, buffer: ReplayBuffer | None = None
) -> Path:
    """Writes ``checkpoints/<name>.pt`` and refreshes ``last.pt`` (and ``last_buffer/``).

    Every file is written under a temporary name and renamed, so a crash
    mid-write never leaves a truncated file. The order keeps a resumable pair
    at every moment: the new buffer is written beside the old one
    (``last_buffer.tmp``), then ``<name>.pt``; the old buffer is set aside
    (``last_buffer.old``) and the new one takes its name; then ``last.pt`` is
    replaced and the old buffer deleted. :func:`buffer_beside` picks, of
    ``last_buffer/`` and ``last_buffer.old/``, the one that pairs with the
    checkpoint being resumed. Without a buffer to write (``buffer=None`` or an
    empty one) a stale ``last_buffer/`` is deleted before ``last.pt`` is
    replaced, so that it never pairs with the wrong checkpoint.

    Examples:
        >>> import tempfile
        >>> run = RunDir(tempfile.mkdtemp())
        >>> state = {"format_version": FORMAT_VERSION, "counters": {"episode": 0}}
        >>> write_checkpoint(state, run, "start").name
        'start.pt'
        >>> sorted(p.name for p in run.checkpoints.iterdir())
        ['last.pt', 'start.pt']
    """
    directory = run.checkpoints
    directory.mkdir(parents=True, exist_ok=True)
    tmp, final, old = (directory / f"last_buffer{s}" for s in (".tmp", "", ".old"))
    shutil.rmtree(tmp, ignore_errors=True)
    with_buffer = buffer is not None and len(buffer) > 0
    if with_buffer:
        try:
            buffer.dumps(tmp)
            manifest = buffer_manifest(tmp)
            (tmp / BUFFER_COUNTERS).write_text(json.dumps(state["counters"]))
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        # the checkpoint records the size and checksum of every buffer file it pairs with
        state = {**state, "buffer_manifest": manifest}
    path = run.checkpoint(name)
    _atomic_save(state, path)
    if with_buffer:
        shutil.rmtree(old, ignore_errors=True)
        if final.is_dir():
            final.rename(old)
        tmp.rename(final)
    else:
        shutil.rmtree(final, ignore_errors=True)
    _atomic_save(state, run.last_checkpoint)
    shutil.rmtree(old, ignore_errors=True)
    (directory / BUFFER_REMOVED).unlink(missing_ok=True)
    return path


def write_best(state: dict, run: RunDir) -> Path:
    """Writes ``checkpoints/best.pt`` (no buffer; ``last.pt`` is left as it is).

    Examples:
        >>> import tempfile
        >>> run = RunDir(tempfile.mkdtemp())
        >>> write_best({"format_version": FORMAT_VERSION}, run).name, run.last_checkpoint.exists()
        ('best.pt', False)
    """
    run.checkpoints.mkdir(parents=True, exist_ok=True)
    _atomic_save(state, run.best_checkpoint)
    return run.best_checkpoint


def buffer_manifest(directory: Path) -> dict[str, list]:
    """``{relative path: [size in bytes, sha256]}`` of every file below ``directory``.

    Examples:
        >>> import tempfile
        >>> d = Path(tempfile.mkdtemp())
        >>> _ = (d / "a.bin").write_bytes(b"abc")
        >>> buffer_manifest(d)["a.bin"][0]
        3
    """
    manifest = {}
    for file in sorted(p for p in directory.rglob("*") if p.is_file()):
        digest = hashlib.sha256()
        with file.open("rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                digest.update(chunk)
        manifest[file.relative_to(directory).as_posix()] = [file.stat().st_size, digest.hexdigest()]
    return manifest


def verify_buffer(state: dict, directory: Path) -> None:
    """Checks ``last_buffer/`` against the sizes and checksums its checkpoint recorded.

    A file that is missing, truncated or changed is refused with its name and
    the ways on. Checkpoints written before checksums existed are loaded with a
    warning.
    """
    manifest = state.get("buffer_manifest")
    if manifest is None:
        log.warning(
            "%s records no checksums of %s (written by an older agv_torchrl): not verified",
            state["path"],
            directory,
        )
        return
    found = buffer_manifest(directory)
    for rel, (size, digest) in manifest.items():
        file = directory / rel
        if rel not in found:
            problem = "is missing"
        elif found[rel][0] != size:
            problem = f"has {found[rel][0]} bytes, {size} were written"
        elif found[rel][1] != digest:
            problem = "does not match the checksum written with the checkpoint"
        else:
            continue
        raise CheckpointError(
            f"replay buffer file {str(file)!r} {problem}: the buffer beside "
            f"{str(state['path'])!r} is corrupt, so the run cannot resume exactly. Delete "
            f"{str(directory)!r} to resume with an empty buffer (training goes on, not as the "
            "uninterrupted run would), or start a new run"
        )


def remove_buffer(run: RunDir) -> None:
    """Deletes ``last_buffer/`` (a finished run's checkpoints stay: a resume starts empty)."""
    run.checkpoints.mkdir(parents=True, exist_ok=True)
    (run.checkpoints / BUFFER_REMOVED).write_text(
        "the replay buffer was deleted when the run ended (checkpoint.keep_buffer=false): "
        "a resume starts with an empty buffer\n"
    )
    buffer_dir = run.checkpoints / "last_buffer"
    if buffer_dir.is_dir():
        shutil.rmtree(buffer_dir)
        log.info("removed the replay buffer %s (checkpoint.keep_buffer=true keeps it)", buffer_dir)


def _atomic_save(obj: Any, path: Path) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(obj, tmp)
    tmp.replace(path)


def read_checkpoint(path: str | Path) -> dict:
    """Reads a checkpoint (a ``.pt`` file, or a run directory: its ``last.pt``).

    The returned dict gains ``"path"``, the file that was read.

    Examples:
        >>> import tempfile
        >>> from agv_torchrl.training import Trainer
        >>> run = RunDir(tempfile.mkdtemp())
        >>> _ = Trainer(Config(), run.root).save("untrained")
        >>> state = read_checkpoint(run.root)
        >>> state["path"].name, state["counters"]["episode"]
        ('last.pt', 0)
        >>> read_checkpoint(run.root / "nope.pt")
        Traceback (most recent call last):
        ...
        FileNotFoundError: checkpoint '.../nope.pt' does not exist: ...
    """
    path = Path(path)
    if path.is_dir():
        path = (
            path / "checkpoints" / "last.pt"
            if (path / "checkpoints").is_dir()
            else path / "last.pt"
        )
    if not path.is_file():
        raise FileNotFoundError(
            f"checkpoint {str(path)!r} does not exist: expected a .pt file written by agv-train "
            "(<run>/checkpoints/last.pt or episode_N.pt) or a run directory"
        )
    try:
        # tensors and plain containers only: a .pt file from elsewhere cannot run code
        state = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        if "GLOBAL" in str(err):  # a class or function to import: not a tensor or a container
            raise CheckpointError(
                f"{str(path)!r} holds Python objects other than tensors and plain containers, "
                "which agv_torchrl checkpoints never do: it was not written by agv-train (or "
                "was altered), and loading it could run code it contains, so it is refused"
            ) from None
        raise _unreadable(path, err) from None
    except (EOFError, RuntimeError, zipfile.BadZipFile, OSError, ValueError) as err:
        raise _unreadable(path, err) from None
    if not isinstance(state, dict) or state.get("format_version") != FORMAT_VERSION:
        found = state.get("format_version") if isinstance(state, dict) else None
        raise CheckpointError(
            f"{str(path)!r} is not an agv_torchrl checkpoint of format {FORMAT_VERSION} "
            f"(found a {type(state).__name__} with format_version={found!r})"
        )
    missing = [k for k in REQUIRED_KEYS if k not in state]
    if missing:
        raise CheckpointError(
            f"{str(path)!r} lacks {', '.join(missing)}: expected a checkpoint written by "
            f"agv-train, with {', '.join(REQUIRED_KEYS)}"
        )
    state["path"] = path
    return state


def _unreadable(path: Path, err: BaseException) -> CheckpointError:
    return CheckpointError(
        f"{str(path)!r} cannot be read as a checkpoint ({type(err).__name__}: {err}): expected "
        "a .pt file written by agv-train; it may be truncated (a crash or a full disk while "
        "copying it) or another kind of file"
    )


def _buffer_counters(buffer_dir: Path, state: dict) -> dict:
    counters_file = buffer_dir / BUFFER_COUNTERS
    try:
        saved = json.loads(counters_file.read_text())
        int(saved["episode"])
        return saved
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise CheckpointError(
            f"{str(counters_file)!r} cannot be read ({type(err).__name__}: {err}): the "
            f"buffer beside {str(state['path'])!r} is corrupt. Delete {str(buffer_dir)!r} "
            "to resume with an empty buffer, or start a new run"
        ) from None


def buffer_beside(state: dict) -> Path | None:
    """The replay buffer that belongs to a checkpoint read by :func:`read_checkpoint`.

    Of ``last_buffer/`` and ``last_buffer.old/`` (left by a crash while
    :func:`write_checkpoint` swapped them), the one written with the same
    counters (episode and updates), its checksums verified. ``None`` when the
    checkpoint was written without one (``checkpoint.save_buffer=false``,
    nothing collected yet, or removed at the end of the run). A buffer of
    another moment is refused, since only the latest is kept; so is a missing
    buffer that the checkpoint was written with.
    """
    directory = state["path"].parent
    found = [d for d in (directory / "last_buffer", directory / "last_buffer.old") if d.is_dir()]
    mine = {k: state["counters"].get(k) for k in ("episode", "updates")}
    for buffer_dir in found:
        saved = _buffer_counters(buffer_dir, state)
        if {k: saved.get(k, mine[k]) for k in mine} == mine:
            verify_buffer(state, buffer_dir)
            return buffer_dir
    if found:
        saved = _buffer_counters(found[0], state)
        later = sorted(directory.glob(f"*_{saved['episode']}.pt")) + sorted(
            p for p in directory.glob("interrupted.pt")
        )
        hint = f"resume from {', '.join(str(p) for p in later)}" if later else "start a new run"
        raise CheckpointError(
            f"{str(state['path'])!r} is from episode {mine['episode']}, but the replay buffer "
            f"beside it ({found[0]}) is from episode {saved['episode']} (updates "
            f"{mine['updates']} and {saved.get('updates')}): only the latest buffer is kept, "
            f"so {hint} (or load this one's policy with load_checkpoint)"
        )
    if "buffer_manifest" in state and not (directory / BUFFER_REMOVED).exists():
        raise CheckpointError(
            f"the replay buffer written with {str(state['path'])!r} is missing (no "
            f"{directory / 'last_buffer'}): the run cannot resume exactly. To resume with an "
            f"empty buffer anyway, create the file {directory / BUFFER_REMOVED}"
        )
    return None


def _flatten(tree: dict, prefix: str = "") -> dict:
    flat = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            flat |= _flatten(value, f"{prefix}{key}.")
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def check_same_run(state: dict, config: dict) -> None:
    """Refuses to resume a checkpoint under a config that would change the learner.

    Only the keys of :data:`RESUMABLE_CHANGES` may differ.

    Examples:
        >>> state = {"config": Config().to_dict(), "path": Path("run/checkpoints/last.pt")}
        >>> check_same_run(state, Config(seed=0).to_dict())
        >>> check_same_run(state, Config(seed=3).to_dict())
        Traceback (most recent call last):
        ...
        ValueError: cannot resume 'run/checkpoints/last.pt': it was trained with seed=0 (now 3). ...
    """
    # through the schema, so keys added since the checkpoint was written get their defaults
    before, now = _flatten(config_of(state).to_dict()), _flatten(config)
    differ = sorted(
        key
        for key in before.keys() | now.keys()
        if before.get(key) != now.get(key) and not key.startswith(RESUMABLE_CHANGES)
    )
    if differ:
        changes = ", ".join(f"{k}={before.get(k)!r} (now {now.get(k)!r})" for k in differ)
        overrides = RunDir(run_dir_of(state["path"])).overrides
        hint = f"; the original overrides are in {overrides}" if overrides.is_file() else ""
        raise ValueError(
            f"cannot resume {str(state['path'])!r}: it was trained with {changes}. Repeat the "
            f"original command line and add resume=...{hint} (only {', '.join(RESUMABLE_CHANGES)}"
            " may change)"
        )


def config_of(state: dict) -> Config:
    """The run's :class:`~agv_torchrl.config.Config` from a checkpoint's ``"config"``."""
    try:
        return config_from_dict(state["config"])
    except (TypeError, ValueError, AttributeError) as err:
        raise CheckpointError(
            f"the config stored in {str(state['path'])!r} is not one this version of "
            f"agv_torchrl can rebuild ({type(err).__name__}: {err})"
        ) from None


@dataclass
class TrainedPolicy:
    """A trained policy and the scenario it was trained on.

    Attributes:
        policy: the deterministic actor, a TensorDictModule reading
            ``("agents", "observation")`` and writing ``("agents", "action")``.
        config: the run's :class:`~agv_torchrl.config.Config`.
        counters: episodes, frames and updates at the checkpoint.
        path: the checkpoint file that was read.
    """

    policy: TensorDictModuleBase
    config: Config
    counters: dict
    path: Path | None = None

    def make_env(
        self,
        num_envs: int = 1,
        seed: int = 0,
        *,
        terminate_on_completion: bool = False,
        **overrides,
    ) -> AGVEnv:
        """The :class:`~agv_torchrl.envs.AGVEnv` the policy was trained on.

        As in training and evaluation, episodes last ``max_steps`` steps whether
        or not every AGV has parked (``terminate_on_completion=False``), so
        ``env.rollout(env.max_steps, policy)`` gives whole episodes.
        """
        return make_env(
            self.config,
            num_envs=num_envs,
            seed=seed,
            terminate_on_completion=terminate_on_completion,
            **overrides,
        )


def load_checkpoint(path: str | Path, *, device: str | None = None) -> TrainedPolicy:
    """Loads a checkpoint written by ``agv-train`` for use in other code.

    Args:
        path: a ``.pt`` checkpoint or a run directory (its ``last.pt`` is used).
        device: where to put the policy (default: the run's device, or CPU if
            CUDA is unavailable).

    Examples:
        >>> import tempfile
        >>> from agv_torchrl.training import Trainer
        >>> run = tempfile.mkdtemp()
        >>> _ = Trainer(Config(), run).save("untrained")  # a run's checkpoint
        >>> trained = load_checkpoint(run)
        >>> env = trained.make_env(num_envs=3, seed=1)
        >>> trained.policy(env.reset())["agents", "action"].shape
        torch.Size([3, 2, 10])
    """
    state = read_checkpoint(path)
    cfg = config_of(state)
    if device is not None:
        cfg.device = device
    elif cfg.device.startswith("cuda") and not torch.cuda.is_available():
        cfg.device = "cpu"
    learner = make_learner(cfg, make_env(cfg, num_envs=1, seed=0))
    learner.loss.load_state_dict(state["loss"])
    learner.loss.actor_network_params.to_module(learner.actor)
    return TrainedPolicy(
        policy=DeterministicPolicy(learner.actor),
        config=cfg,
        counters=state["counters"],
        path=state["path"],
    )


class DeterministicPolicy(TensorDictModuleBase):
    """Runs the wrapped actor in ``ExplorationType.DETERMINISTIC``, without gradients.

    Examples:
        >>> from agv_torchrl.envs import AGVEnv
        >>> from agv_torchrl.modules import make_actor
        >>> env = AGVEnv(num_envs=2, n_agents=2, seed=0)
        >>> actor, _ = make_actor(env.full_action_spec, n_agents=2,
        ...                       observation_dim=env.obs_dim, continuous=False)
        >>> policy = DeterministicPolicy(actor)
        >>> policy(env.reset())["agents", "action"].sum(-1).tolist()  # one-hot arg-max rows
        [[1.0, 1.0], [1.0, 1.0]]
    """

    def __init__(self, actor: TensorDictModuleBase) -> None:
        super().__init__()
        self.actor = actor
        self.in_keys = list(actor.in_keys)
        self.out_keys = list(actor.out_keys)

    @torch.no_grad()
    def forward(self, tensordict):
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            return self.actor(tensordict)
