"""Checkpoints: save and resume a training run, and load a trained policy for reuse."""

from __future__ import annotations

import json
import logging
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
from tensordict.nn import TensorDictModuleBase

if TYPE_CHECKING:
    from agv_torchrl.envs import AGVEnv
    from agv_torchrl.trainer import Trainer

log = logging.getLogger(__name__)
FORMAT_VERSION = 1
#: the counters of the run when ``last_buffer/`` was written (inside that folder)
BUFFER_COUNTERS = "agv_counters.json"
#: config keys a resumed run may change: budget, logging, checkpoints, evaluation,
#: device (none of them changes what the learner sees)
RESUMABLE_CHANGES = (
    "train.episodes",
    "train.progress",
    "resume",
    "device",
    "logger.",
    "checkpoint.",
    "eval.",
)


def save_state(trainer: Trainer, name: str) -> Path:
    """Writes ``<run>/checkpoints/<name>.pt`` and refreshes ``last.pt`` (+ ``last_buffer/``).

    Files are written to a temporary name and renamed, so a crash mid-write never
    leaves a truncated checkpoint behind.

    Examples:
        >>> import tempfile
        >>> from agv_torchrl.config import Config, TrainConfig, EvalConfig
        >>> from agv_torchrl.trainer import Trainer
        >>> cfg = Config(train=TrainConfig(episodes=4, num_envs=4, progress=False),
        ...              eval=EvalConfig(interval=0, episodes=4, final_episodes=0))
        >>> cfg.logger.backend = "none"
        >>> trainer = Trainer(cfg, tempfile.mkdtemp())
        >>> save_state(trainer, "start").name
        'start.pt'
        >>> sorted(p.name for p in trainer.checkpoint_dir.iterdir())  # no data, no buffer yet
        ['last.pt', 'start.pt']
    """
    directory = trainer.checkpoint_dir
    directory.mkdir(parents=True, exist_ok=True)
    state = {
        "format_version": FORMAT_VERSION,
        "config": trainer.cfg.to_dict(),
        "loss": trainer.loss.state_dict(),
        "optim_actor": trainer.optim_actor.state_dict(),
        "optim_critic": trainer.optim_critic.state_dict(),
        "counters": dict(trainer.counters),
        "torch_rng": torch.get_rng_state(),
        "env_rng": trainer.env.rng.get_state(),
        "buffer_rng": trainer.buffer_rng.get_state(),
    }
    # the buffer (large: a disk-full error is likely there) is written first, so a
    # failure leaves the previous last.pt and last_buffer/ in place, still a pair
    tmp = directory / "last_buffer.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    keep_buffer = trainer.cfg.checkpoint.save_buffer and len(trainer.buffer)  # else nothing yet
    if keep_buffer:
        try:
            trainer.buffer.dumps(tmp)
            (tmp / BUFFER_COUNTERS).write_text(json.dumps(trainer.counters))
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
    path = directory / f"{name}.pt"
    _atomic_save(state, path)
    if keep_buffer:
        final = directory / "last_buffer"
        shutil.rmtree(final, ignore_errors=True)
        tmp.rename(final)
    _atomic_save(state, directory / "last.pt")
    return path


def _atomic_save(obj: Any, path: Path) -> None:
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(obj, tmp)
    tmp.replace(path)


def _read(path: str | Path) -> dict:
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
    state = torch.load(path, map_location="cpu", weights_only=False)
    if not isinstance(state, dict) or state.get("format_version") != FORMAT_VERSION:
        found = state.get("format_version") if isinstance(state, dict) else None
        raise ValueError(
            f"{str(path)!r} is not an agv_torchrl checkpoint of format {FORMAT_VERSION} "
            f"(found a {type(state).__name__} with format_version={found!r})"
        )
    state["path"] = path
    return state


def load_state(trainer: Trainer, path: str | Path) -> dict:
    """Restores networks, targets, optimisers, counters and the buffer into ``trainer``.

    Returns the RNG states, which the trainer applies once its collector exists.
    ``Trainer(cfg)`` with ``cfg.resume`` set calls it.

    Examples:
        >>> import tempfile
        >>> from agv_torchrl.config import Config, TrainConfig, EvalConfig
        >>> from agv_torchrl.trainer import Trainer
        >>> cfg = Config(train=TrainConfig(episodes=4, num_envs=4, progress=False),
        ...              eval=EvalConfig(interval=0, episodes=4, final_episodes=0))
        >>> cfg.logger.backend = "none"
        >>> first = Trainer(cfg, tempfile.mkdtemp())
        >>> _ = first.train()
        >>> second = Trainer(cfg, tempfile.mkdtemp())
        >>> state = load_state(second, first.checkpoint_dir / "last.pt")
        >>> second.counters["episode"], sorted(k for k in state if k.endswith("rng"))
        (4, ['buffer_rng', 'env_rng', 'torch_rng'])
    """
    state = _read(path)
    _check_same_run(state, trainer.cfg.to_dict())
    buffer_dir = state["path"].parent / "last_buffer"
    if buffer_dir.is_dir() and (buffer_dir / BUFFER_COUNTERS).is_file():
        saved = json.loads((buffer_dir / BUFFER_COUNTERS).read_text())
        if saved["episode"] != state["counters"]["episode"]:
            raise ValueError(
                f"{str(state['path'])!r} is from episode {state['counters']['episode']}, but "
                f"the replay buffer beside it ({buffer_dir}) is from episode {saved['episode']}: "
                f"only the latest buffer is kept, so resume from "
                f"{state['path'].parent / 'last.pt'} (or load this one's policy with "
                "load_checkpoint)"
            )
    trainer.loss.load_state_dict(state["loss"])
    trainer.optim_actor.load_state_dict(state["optim_actor"])
    trainer.optim_critic.load_state_dict(state["optim_critic"])
    trainer.counters.update(state["counters"])
    trainer.buffer_rng.set_state(state["buffer_rng"])
    if buffer_dir.is_dir():
        trainer.buffer.loads(buffer_dir)
    else:
        log.warning("no replay buffer next to %s: resuming with an empty buffer", state["path"])
    return state


def _flatten(tree: dict, prefix: str = "") -> dict:
    flat = {}
    for key, value in tree.items():
        if isinstance(value, dict):
            flat |= _flatten(value, f"{prefix}{key}.")
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def _check_same_run(state: dict, config: dict) -> None:
    """Refuses to resume a checkpoint under a config that would change the learner."""
    from agv_torchrl.config import config_from_dict

    # through the schema, so keys added since the checkpoint was written get their defaults
    before, now = _flatten(config_from_dict(state["config"]).to_dict()), _flatten(config)
    differ = sorted(
        key
        for key in before.keys() | now.keys()
        if before.get(key) != now.get(key) and not key.startswith(RESUMABLE_CHANGES)
    )
    if differ:
        changes = ", ".join(f"{k}={before.get(k)!r} (now {now.get(k)!r})" for k in differ)
        overrides = run_dir_of(state["path"]) / ".hydra" / "overrides.yaml"
        hint = f"; the original overrides are in {overrides}" if overrides.is_file() else ""
        raise ValueError(
            f"cannot resume {str(state['path'])!r}: it was trained with {changes}. Repeat the "
            f"original command line and add resume=...{hint} (only {', '.join(RESUMABLE_CHANGES)}"
            " may change)"
        )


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
    config: Any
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
        from agv_torchrl.trainer import make_env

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
        >>> from agv_torchrl.config import Config, TrainConfig, EvalConfig
        >>> from agv_torchrl.trainer import Trainer
        >>> cfg = Config(train=TrainConfig(episodes=4, num_envs=4, progress=False),
        ...              eval=EvalConfig(interval=0, episodes=4, final_episodes=0))
        >>> cfg.logger.backend = "none"
        >>> run = tempfile.mkdtemp()
        >>> _ = Trainer(cfg, run).train()
        >>> trained = load_checkpoint(run)
        >>> env = trained.make_env(num_envs=3, seed=1)
        >>> trained.policy(env.reset())["agents", "action"].shape
        torch.Size([3, 2, 10])
    """
    from agv_torchrl.config import Config, config_from_dict
    from agv_torchrl.trainer import make_env, make_learner

    state = _read(path)
    cfg: Config = config_from_dict(state["config"])
    if device is not None:
        cfg.device = device
    elif cfg.device.startswith("cuda") and not torch.cuda.is_available():
        cfg.device = "cpu"
    env = make_env(cfg, num_envs=1, seed=0)
    actor, _, _, loss = make_learner(cfg, env)
    loss.load_state_dict(state["loss"])
    loss.actor_network_params.to_module(actor)
    policy = _Deterministic(actor)
    return TrainedPolicy(policy=policy, config=cfg, counters=state["counters"], path=state["path"])


class _Deterministic(TensorDictModuleBase):
    """Runs the wrapped actor in ``ExplorationType.DETERMINISTIC``."""

    def __init__(self, actor: TensorDictModuleBase) -> None:
        super().__init__()
        self.actor = actor
        self.in_keys = list(actor.in_keys)
        self.out_keys = list(actor.out_keys)

    @torch.no_grad()
    def forward(self, tensordict):
        from torchrl.envs.utils import ExplorationType, set_exploration_type

        with set_exploration_type(ExplorationType.DETERMINISTIC):
            return self.actor(tensordict)
