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
from collections.abc import Mapping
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
    except MemoryError:  # the machine's problem, not the file's
        raise
    except Exception as err:  # EOFError, BadZipFile, KeyError (a text file), ...: not a checkpoint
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


def _where(state: dict) -> str:
    return repr(str(state["path"])) if "path" in state else "the checkpoint"


def _tensors(tree: Any, prefix: str):
    """``(dotted name, tensor)`` of every tensor in nested dicts, lists and tuples."""
    if torch.is_tensor(tree):
        yield prefix, tree
    elif isinstance(tree, Mapping):
        for key, value in tree.items():
            yield from _tensors(value, f"{prefix}.{key}")
    elif isinstance(tree, (list, tuple)):
        for i, value in enumerate(tree):
            yield from _tensors(value, f"{prefix}.{i}")


def check_finite(state: dict, *keys: str) -> None:
    """Refuses a checkpoint whose floating-point tensors under ``keys`` hold NaN or inf.

    Examples:
        >>> state = {"path": Path("last.pt"), "loss": {"w": torch.tensor([1.0, float("nan")])}}
        >>> check_finite(state, "loss")
        Traceback (most recent call last):
        ...
        agv_torchrl.training.checkpoint.CheckpointError: 'last.pt' holds non-finite values: loss.w has 1 NaN or infinite of 2 ...
    """
    for key in keys:
        for name, value in _tensors(state[key], key):
            if value.is_floating_point() and not torch.isfinite(value).all():
                bad = int((~torch.isfinite(value)).sum())
                raise CheckpointError(
                    f"{_where(state)} holds non-finite values: {name} has {bad} NaN or infinite "
                    f"of {value.numel()} (a checkpoint holds finite values only): the run "
                    "diverged before it was written, or the file was altered; use an earlier "
                    "checkpoint of the run"
                )


def load_loss_state(loss: torch.nn.Module, state: dict) -> None:
    """Loads a checkpoint's ``"loss"`` (the networks and their targets) into ``loss``.

    Refused with the file and the first offending entries: non-finite weights,
    and weights that do not fit the networks built from the config (missing,
    unexpected, or of another shape).

    Examples:
        >>> import tempfile
        >>> from agv_torchrl.training import Trainer
        >>> trainer = Trainer(Config(), tempfile.mkdtemp())
        >>> state = {"path": Path("last.pt"), "loss": trainer.loss.state_dict()}
        >>> load_loss_state(trainer.loss, state)
        >>> _ = state["loss"].pop("_value_estimator.gamma")
        >>> load_loss_state(trainer.loss, state)
        Traceback (most recent call last):
        ...
        agv_torchrl.training.checkpoint.CheckpointError: the weights in 'last.pt' do not fit ...: _value_estimator.gamma is missing. ...
    """
    saved = state["loss"]
    if not isinstance(saved, Mapping):
        raise CheckpointError(
            f'the "loss" of {_where(state)} is a {type(saved).__name__}: expected the state '
            "dict of the networks, as agv-train writes it"
        )
    check_finite(state, "loss")
    expected = loss.state_dict()
    problems = [f"{k} is missing" for k in expected if k not in saved]
    problems += [f"{k} is not a weight of these networks" for k in saved if k not in expected]
    for key, value in expected.items():
        found = saved.get(key)
        if key not in saved or not torch.is_tensor(value):
            continue
        if not torch.is_tensor(found):
            problems.append(f"{key} is a {type(found).__name__}, not a tensor")
        elif found.shape != value.shape:
            problems.append(
                f"{key} has shape {tuple(found.shape)}, the networks take {tuple(value.shape)}"
            )
    if not problems:
        try:
            loss.load_state_dict(saved)
            return
        except (RuntimeError, ValueError, KeyError, TypeError) as err:
            problems = [f"{type(err).__name__}: {str(err).strip()[:300]}"]
    more = f" (and {len(problems) - 2} more)" if len(problems) > 2 else ""
    raise CheckpointError(
        f"the weights in {_where(state)} do not fit the networks its config builds: "
        f"{'; '.join(problems[:2])}{more}. The file was altered or its config edited; expected "
        "a checkpoint written by agv-train with the weights of its own config"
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


#: ``make_env`` overrides that never change the shapes the policy reads and writes
_SHAPE_FREE = frozenset({"validate_actions", "draw_ahead", "max_steps", "device"})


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

        ``overrides`` replace ``env.*`` fields of the trained scenario, but only
        where the observations the policy reads and the actions it writes keep
        the shapes it was trained on (``max_steps`` may change, ``n_agents`` may not).

        Examples:
            >>> import tempfile
            >>> from agv_torchrl.training import Trainer
            >>> run = tempfile.mkdtemp()
            >>> _ = Trainer(Config(), run).save("untrained")
            >>> trained = load_checkpoint(run)
            >>> trained.make_env(max_steps=50).max_steps
            50
            >>> trained.make_env(n_agents=4)
            Traceback (most recent call last):
            ...
            ValueError: make_env(n_agents=4): the policy in '...last.pt' was trained with n_agents=2, ... (agents.observation (4, 27) instead of (2, 21); ...). Only overrides that keep them are allowed ...
        """
        env = make_env(
            self.config,
            num_envs=num_envs,
            seed=seed,
            terminate_on_completion=terminate_on_completion,
            **overrides,
        )
        if set(overrides) - _SHAPE_FREE:  # else no second env to build (a layout's routes)
            trained = self._shapes(make_env(self.config, num_envs=1, seed=0))
            now = self._shapes(env)
            if now != trained:
                given = ", ".join(f"{k}={v!r}" for k, v in overrides.items())
                before = ", ".join(f"{k}={getattr(self.config.env, k, None)!r}" for k in overrides)
                differ = "; ".join(
                    f"{'.'.join(key)} {now.get(key)} instead of {shape}"
                    for key, shape in trained.items()
                    if now.get(key) != shape
                )
                source = f" in {str(self.path)!r}" if self.path is not None else ""
                raise ValueError(
                    f"make_env({given}): the policy{source} was trained with "
                    f"{before}, and these overrides change the shapes per world it reads and "
                    f"writes ({differ}). Only overrides that keep them are allowed (such as "
                    "max_steps or the rewards); another scenario needs a policy trained on it"
                )
        return env

    def _shapes(self, env: AGVEnv) -> dict[tuple, tuple | None]:
        """Per world (without the batch dimensions), the shapes the policy reads and writes."""
        specs = {key: env.full_observation_spec.get(key, None) for key in self.policy.in_keys} | {
            key: env.full_action_spec[key] for key in env.full_action_spec.keys(True, True)
        }
        batch = len(env.batch_size)
        return {
            (key,) if isinstance(key, str) else tuple(key): (
                None if spec is None else tuple(spec.shape[batch:])
            )
            for key, spec in specs.items()
        }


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
    load_loss_state(learner.loss, state)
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
