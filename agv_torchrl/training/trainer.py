"""The training loop: collect, update, evaluate, log, checkpoint.

Plain Python (no Hydra): ``agv-train`` composes the config and calls
:class:`Trainer`. One batch is one episode of each of the ``train.num_envs``
worlds (the training env runs with ``terminate_on_completion=False``, so every
episode lasts ``max_steps`` and the worlds stay in lockstep); after each batch
the learner does one update per ``train.update_every`` collected transitions.
"""

from __future__ import annotations

import functools
import importlib.util
import json
import logging
import math
import signal
import time
from collections.abc import Callable
from contextlib import ExitStack, contextmanager
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import torch
from tensordict import TensorDictBase
from torchrl.collectors import Collector
from torchrl.data import PrioritizedSampler
from torchrl.envs.utils import ExplorationType
from torchrl.record.loggers import get_logger

from agv_torchrl.baselines import TeacherMix
from agv_torchrl.config import Config
from agv_torchrl.envs import AGVEnv
from agv_torchrl.envs.metrics import episode_metrics, summarize
from agv_torchrl.envs.validation import available_memory
from agv_torchrl.objectives import ForeachSoftUpdate, add_agent_done
from agv_torchrl.training.builders import (
    compile_loss,
    make_buffer,
    make_env,
    make_learner,
    make_optimizers,
)
from agv_torchrl.training.checkpoint import (
    FORMAT_VERSION,
    CheckpointError,
    buffer_beside,
    check_finite,
    check_same_run,
    load_loss_state,
    read_checkpoint,
    remove_buffer,
    write_best,
    write_checkpoint,
)
from agv_torchrl.training.curves import plot_training_curves
from agv_torchrl.training.evaluation import evaluate_checkpoint, evaluate_policy
from agv_torchrl.training.run_dir import RunDir, write_text_atomic

log = logging.getLogger(__name__)

#: the periodic evaluation's worlds are simulated this many at a time at most
PERIODIC_EVAL_WORLDS = 500
#: what stays out of the replay buffer, as no update reads it: the ground truth, the
#: obstacle positions, the collector's ids, the logits the actor acted on (the losses run
#: the actor again) and the world-level flags (the value targets read the per-AGV ones
#: that ``flatten_batch`` writes). Each stored entry is one more gather per sample.
UNREPLAYED_KEYS = (
    ("agents", "info"),
    ("next", "agents", "info"),
    "obstacles",
    ("next", "obstacles"),
    "collector",
    ("agents", "logits"),
    "done",
    "terminated",
    "truncated",
    ("next", "done"),
    ("next", "terminated"),
    ("next", "truncated"),
)


class NonFiniteLossError(RuntimeError):
    """Raised when a loss becomes NaN or infinite; the last good checkpoint is kept.

    Examples:
        >>> issubclass(NonFiniteLossError, RuntimeError)
        True
    """


@dataclass
class Counters:
    """How far a run has got; saved in every checkpoint.

    Attributes:
        episode: episodes collected (over all worlds).
        frames: transitions collected.
        updates: gradient updates done.
        pending: transitions collected since learning started that no update has
            consumed yet (one update per ``train.update_every``).

    Examples:
        >>> c = Counters.from_dict({"episode": 4, "frames": 100, "batches": 1})
        >>> c.episode, c.updates  # keys of older checkpoints that are not counters are ignored
        (4, 0)
    """

    episode: int = 0
    frames: int = 0
    updates: int = 0
    pending: int = 0

    @classmethod
    def from_dict(cls, data: dict) -> Counters:
        names = {f.name for f in fields(cls)}
        return cls(**{k: int(v) for k, v in data.items() if k in names})


def check_memory(cfg: Config, env: AGVEnv) -> None:
    """Refuses a run whose replay storage and collection batch would not fit in memory.

    Estimated before anything is allocated, from one step of ``env``: the
    storage holds ``buffer.capacity`` transitions (without :data:`UNREPLAYED_KEYS`),
    and one batch of ``train.num_envs * max_steps`` steps is held twice while
    it is stored.
    """
    step = env.fake_tensordict()  # one step of every world, "next" included
    per_world = step.bytes() / env.num_envs
    transition = step.exclude(*UNREPLAYED_KEYS).bytes() / env.num_envs
    frames = cfg.train.num_envs * env.max_steps
    need = cfg.buffer.capacity * transition + 2 * frames * per_world
    free = available_memory(cfg.device)
    if free is not None and need > free:
        gb = 1e9
        raise MemoryError(
            f"this run needs about {need / gb:.1f} GB ({cfg.device}): buffer.capacity="
            f"{cfg.buffer.capacity} transitions of {transition / 1e3:.1f} kB "
            f"({cfg.buffer.capacity * transition / gb:.1f} GB) and a collection batch of "
            f"train.num_envs={cfg.train.num_envs} x {env.max_steps} steps "
            f"({2 * frames * per_world / gb:.1f} GB), but {free / gb:.1f} GB are available: "
            "lower buffer.capacity or train.num_envs"
        )


def flatten_batch(batch: TensorDictBase, agent_ended_key=None) -> TensorDictBase:
    """The collector's postproc: ``[worlds, time]`` to ``[transitions]``, done flags per AGV.

    ``agent_ended_key``: the per-AGV end of an env whose AGVs' episodes end on
    their own (``collision_response="terminate"``), see :func:`add_agent_done`.
    """
    return add_agent_done(batch.reshape(-1), agent_ended_key=agent_ended_key)


class Trainer:
    """Trains one algorithm on one scenario and writes everything to ``run_dir``.

    The setup reads as its table of contents: :meth:`_setup_envs`,
    :meth:`_setup_learner`, :meth:`_setup_buffer`, :meth:`_setup_collector`,
    :meth:`_setup_logger`, then :meth:`_resume` when ``cfg.resume`` is set.
    :meth:`state_dict` / :meth:`load_state_dict` hold everything a resumed run
    needs to continue exactly (networks, targets, optimisers, counters, RNGs);
    the files are :mod:`~agv_torchrl.training.checkpoint`'s business.

    Args:
        cfg: the validated run config.
        run_dir: where ``metrics.csv``, ``curves.png``, checkpoints and logs go.
        env_factory: builds the training and evaluation envs, called like
            :func:`~agv_torchrl.training.make_env` (``(cfg, *, num_envs, seed,
            **overrides)``); pass one to train on an ``AGVEnv`` subclass of your
            own. Default: :func:`~agv_torchrl.training.make_env`.

    Examples:
        >>> import tempfile
        >>> trainer = Trainer(Config(), tempfile.mkdtemp())
        >>> trainer.counters, type(trainer.loss).__name__
        (Counters(episode=0, frames=0, updates=0, pending=0), 'MADDPGLoss')
    """

    def __init__(
        self,
        cfg: Config,
        run_dir: str | Path,
        *,
        env_factory: Callable[..., AGVEnv] | None = None,
    ) -> None:
        self.cfg = cfg
        self.run = RunDir(run_dir)
        self.run.check_fresh(cfg.resume)
        # held from here to the end of train(): another process is refused meanwhile
        self._lock = ExitStack()
        self._lock.enter_context(self.run.lock())
        try:
            self._setup(cfg, env_factory)
        except BaseException:
            self._lock.close()
            raise

    def _setup(self, cfg: Config, env_factory: Callable[..., AGVEnv] | None) -> None:
        self.counters = Counters()
        #: wall seconds spent collecting, sampling, learning (priority updates included)
        #: and evaluating; written to ``timings.json`` at the end
        self.timings: dict[str, float] = {}
        self._on_cuda = str(cfg.device).startswith("cuda")
        self._stop_signal: int | None = None
        self._hurry = False  # a second signal: nothing after the checkpoint
        #: the batch whose updates are under way: its metrics row and losses so far
        self._open_batch: dict | None = None
        self._resumed_from: Path | None = None
        #: the best periodic evaluation so far (checkpoint.best): metric, score, episode
        self.best: dict | None = None
        torch.manual_seed(cfg.seed)
        self._setup_envs(make_env if env_factory is None else env_factory)
        self._setup_learner()
        self._setup_buffer()
        self._setup_collector()
        if cfg.resume:
            self._resume(cfg.resume)
        self._setup_logger()

    # ------------------------------------------------------------------ setup
    def _setup_envs(self, env_factory: Callable[..., AGVEnv]) -> None:
        cfg = self.cfg
        self.env = env_factory(
            cfg, num_envs=cfg.train.num_envs, seed=cfg.seed, terminate_on_completion=False
        )
        self.eval_env = env_factory(
            cfg,
            num_envs=min(cfg.eval.episodes, PERIODIC_EVAL_WORLDS),
            seed=cfg.eval.seed,
            terminate_on_completion=False,
            validate_actions=False,
        )
        self.frames_per_batch = cfg.train.num_envs * self.env.max_steps

    def _setup_learner(self) -> None:
        learner = make_learner(self.cfg, self.env)
        self.actor, self.explore, self.critic, self.loss, self.teacher = (
            learner.actor,
            learner.explore,
            learner.critic,
            learner.loss,
            learner.teacher,
        )
        # SoftUpdate's lerps in one call (the same numbers, a twelfth of the time)
        self.target_updater = ForeachSoftUpdate(self.loss, tau=self.cfg.algo.tau)
        self.optim_actor, self.optim_critic = make_optimizers(self.cfg, self.loss)
        # what the update calls: the loss itself, or with train.compile the same
        # loss compiled (its modules, state and checkpoints stay self.loss's)
        train = self.cfg.train
        self._loss_step = (
            compile_loss(self.loss, train.compile_mode) if train.compile else self.loss
        )

    def _setup_buffer(self) -> None:
        check_memory(self.cfg, self.env)
        self.buffer_rng = torch.Generator().manual_seed(self.cfg.seed)
        self.buffer = make_buffer(self.cfg, generator=self.buffer_rng)

    def _setup_collector(self) -> None:
        policy = self.explore
        if self.teacher is not None:  # labels every step; drives a share of the AGV-steps
            policy = TeacherMix(policy, self.teacher, share=self.cfg.algo.teacher_share)
        self.collector = Collector(
            self.env,
            policy,
            frames_per_batch=self.frames_per_batch,
            total_frames=-1,
            reset_at_each_iter=True,
            exploration_type=ExplorationType.RANDOM,
            postproc=functools.partial(
                flatten_batch,
                agent_ended_key=(
                    ("agents", "info", "stopped")
                    if self.env.collision_response == "terminate"
                    else None
                ),
            ),
            auto_register_policy_transforms=False,  # the actors are stateless
        )

    def _setup_logger(self) -> None:
        """A TorchRL logger (``logger.backend``) besides ``metrics.csv``, or none."""
        backend = self.cfg.logger.backend
        self.logger = None
        if backend == "none":
            return
        if backend in ("tensorboard", "wandb") and importlib.util.find_spec(backend) is None:
            raise ImportError(
                f"logger.backend={backend!r} needs the {backend!r} package: "
                f"pip install -e '.[{backend}]' in the agv_torchrl checkout (or use logger=csv)"
            )
        name = f"{self.cfg.algo.name}_seed{self.cfg.seed}"
        if backend == "wandb":
            kwargs = {
                "project": self.cfg.logger.project,
                "offline": self.cfg.logger.wandb_mode == "offline",
            }
            self.logger = get_logger("wandb", str(self.run.root), name, wandb_kwargs=kwargs)
        else:
            self.logger = get_logger(backend, str(self.run.logs), name)

    # ------------------------------------------------------------- state
    def state_dict(self) -> dict:
        """Everything a checkpoint holds: config, networks, optimisers, counters, RNGs."""
        return {
            "format_version": FORMAT_VERSION,
            "config": self.cfg.to_dict(),
            "loss": self.loss.state_dict(),
            "optim_actor": self.optim_actor.state_dict(),
            "optim_critic": self.optim_critic.state_dict(),
            "counters": asdict(self.counters),
            "torch_rng": torch.get_rng_state(),
            "env_rng": self.env.rng.get_state(),
            "buffer_rng": self.buffer_rng.get_state(),
            # the Gumbel noise of exploration and of the actor loss, on a GPU
            "cuda_rng": torch.cuda.get_rng_state_all() if self._on_cuda else None,
            "open_batch": self._open_batch,
            "best": self.best,
        }

    def load_state_dict(self, state: dict) -> None:
        """Restores what :meth:`state_dict` returned (the replay buffer is loaded apart).

        The RNG states are restored last, so the next batch starts exactly where
        the interrupted run would have gone on.
        """
        load_loss_state(self.loss, state)  # refuses weights that are non-finite or do not fit
        check_finite(state, "optim_actor", "optim_critic")
        self.optim_actor.load_state_dict(state["optim_actor"])
        self.optim_critic.load_state_dict(state["optim_critic"])
        self.counters = Counters.from_dict(state["counters"])
        self._open_batch = state.get("open_batch")  # older checkpoints: None
        best = state.get("best")  # a resume under another checkpoint.best starts afresh
        self.best = (
            best if best is not None and best["metric"] == self.cfg.checkpoint.best else None
        )
        self.collector.update_policy_weights_()  # its copy of the exploration policy
        self.buffer_rng.set_state(state["buffer_rng"])
        self.env.rng.set_state(state["env_rng"])
        torch.set_rng_state(state["torch_rng"])
        if self._on_cuda and state.get("cuda_rng") is not None:
            torch.cuda.set_rng_state_all(state["cuda_rng"])

    def _resume(self, path: str | Path) -> None:
        state = read_checkpoint(path)
        check_same_run(state, self.cfg.to_dict())
        buffer_dir = buffer_beside(state)  # paired with the checkpoint, checksums verified
        if buffer_dir is not None:
            try:
                self.buffer.loads(buffer_dir)
            except Exception as err:
                raise CheckpointError(
                    f"the replay buffer {str(buffer_dir)!r} beside {str(state['path'])!r} cannot "
                    f"be loaded ({type(err).__name__}: {err}). Delete it to resume with an empty "
                    "buffer, or start a new run"
                ) from err
        else:
            log.warning("no replay buffer next to %s: resuming with an empty buffer", state["path"])
        self.load_state_dict(state)
        self._resumed_from = state["path"]
        self._set_aside_foreign_best()

    def _set_aside_foreign_best(self) -> None:
        """A ``best.pt`` that this resumed run's record does not name (written after the
        checkpoint resumed from, on a path the run no longer takes) becomes
        ``best_superseded.pt``, so that it is never delivered as this run's best."""
        path = self.run.best_checkpoint
        if not path.exists():
            return
        on_disk = read_checkpoint(path)["counters"]["episode"]
        if self.best is None or on_disk != self.best["episode"]:
            aside = path.with_name("best_superseded.pt")
            path.replace(aside)
            log.warning(
                "%s (episode %d) is not the best of the run resumed at episode %d: moved to %s",
                path,
                on_disk,
                self.counters.episode,
                aside,
            )

    def save(self, name: str, *, with_buffer: bool = True) -> Path:
        """Writes ``checkpoints/<name>.pt`` and ``checkpoints/last.pt`` (with the buffer)."""
        buffer = self.buffer if self.cfg.checkpoint.save_buffer and with_buffer else None
        return write_checkpoint(self.state_dict(), self.run, name, buffer=buffer)

    # -------------------------------------------------------------- the loop
    def _update(self) -> dict[str, float]:
        with self._timed("sample"):
            batch = self.buffer.sample()
        with self._timed("learn"):
            return self._learn(batch)

    def _learn(self, batch: TensorDictBase) -> dict[str, float]:
        losses = self._loss_step(batch)
        # the logged numbers, read on the host at once (one synchronisation on a GPU)
        names = [n for n in ("loss_value", "loss_actor", "teacher_agreement") if n in losses]
        read = torch.stack([losses[n].detach() for n in names]).tolist()
        values = dict(zip(names, read, strict=True))
        for name in ("loss_value", "loss_actor"):
            if not math.isfinite(values[name]):
                raise NonFiniteLossError(
                    f"{name} is {values[name]} at update {self.counters.updates} "
                    f"(episode {self.counters.episode}); the last good checkpoint in "
                    f"{self.run.checkpoints} is kept"
                )
        # the actor loss reads detached critic parameters and the value loss only target
        # actors, so one backward pass gives each optimiser exactly its own gradient
        self.optim_critic.zero_grad()
        self.optim_actor.zero_grad()
        (losses["loss_value"] + losses["loss_actor"]).backward()
        for optim in (self.optim_critic, self.optim_actor):
            torch.nn.utils.clip_grad_norm_(
                optim.param_groups[0]["params"], self.cfg.algo.max_grad_norm
            )
            optim.step()
        self.target_updater.step()
        # per-AGV |delta| [batch, n_agents]; the buffer reduces it over AGVs itself
        with self._timed("priority"):
            self.buffer.update_tensordict_priority(batch)
        self.counters.updates += 1
        return {name: values[name] for name in ("loss_actor", "loss_value", *names[2:])}

    @contextmanager
    def _timed(self, name: str):
        """Adds the wall time of the block to ``self.timings[name]`` (seconds)."""
        start = time.perf_counter()
        try:
            yield
        finally:
            self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - start

    def _anneal_beta(self) -> None:
        if isinstance(self.buffer.sampler, PrioritizedSampler):
            self.buffer.sampler.beta = self.cfg.buffer.beta_at(self.counters.episode)

    def _ingest(self, data: TensorDictBase) -> None:
        """Stores a collected batch and opens its row; counts the updates it owes."""
        self.buffer.extend(data.exclude(*UNREPLAYED_KEYS))
        self.counters.frames += data.numel()
        self.counters.episode += self.cfg.train.num_envs
        row = {"episode": self.counters.episode, "frames": self.counters.frames}
        row.update(
            {
                k: v
                for k, v in summarize(episode_metrics(data)).items()
                if k in ("reward", "coverage", "collision_rate")
            }
        )
        if self.counters.frames >= self.cfg.train.start_after:
            self.counters.pending += data.numel()
            self._anneal_beta()
        self._open_batch = {"row": row, "losses": []}

    def _run_updates(self) -> bool:
        """The updates the open batch owes; ``False`` if a signal stopped them part-way.

        A stopped batch stays open: its row and the losses so far are part of
        the checkpoint, and a resumed run does the remaining updates first.
        """
        losses = self._open_batch["losses"]
        while self.counters.pending >= self.cfg.train.update_every:
            if self._stop_signal is not None:
                return False
            self.counters.pending -= self.cfg.train.update_every
            losses.append(self._update())
        return True

    def _close_batch(self) -> dict:
        row, losses = self._open_batch["row"], self._open_batch["losses"]
        self._open_batch = None
        if losses:
            # the collector runs its own copy of the policy: hand it the new weights
            self.collector.update_policy_weights_()
            for key in losses[0]:
                row[key] = sum(x[key] for x in losses) / len(losses)
        row["updates"] = self.counters.updates
        return row

    def _crossed(self, interval: int, before: int) -> bool:
        return interval > 0 and before // interval != self.counters.episode // interval

    def evaluate(self) -> dict[str, float]:
        """Deterministic evaluation on the held-out seeds (``eval.seed``)."""
        metrics = evaluate_policy(
            self.actor, self.eval_env, episodes=self.cfg.eval.episodes, seed=self.cfg.eval.seed
        )
        return summarize(metrics)

    def _keep_best(self, ev: dict[str, float]) -> None:
        """Writes ``best.pt`` when this periodic evaluation beats the best so far."""
        metric = self.cfg.checkpoint.best
        if metric == "none":
            return
        # coverage and throughput ties go to the fewer collisions; equal scores to the earlier
        # evaluation
        score = [ev["reward"]] if metric == "reward" else [ev[metric], -ev["collision_rate"]]
        if self.best is None or score > self.best["score"]:
            self.best = {"metric": metric, "score": score, "episode": self.counters.episode}
            write_best(self.state_dict(), self.run)

    def _log(self, row: dict) -> None:
        self.run.append_metrics(row)
        if self.logger is not None:
            for key, value in row.items():
                if key != "episode" and value != "" and value is not None:
                    self.logger.log_scalar(key, float(value), step=row["episode"])

    def train(self) -> dict:
        """Runs until ``train.episodes``; returns the last row of metrics plus the run paths.

        The run directory is locked while it runs: a second process that tries
        to train in it is refused.
        """
        try:
            with self.run.lock():
                if self._resumed_from is not None:  # rows logged after the checkpoint are redone
                    self.run.truncate_metrics(after_episode=self.counters.episode)
                    self._resumed_from = None
                return self._train()
        finally:
            self.close()

    def close(self) -> None:
        """Releases the run directory (``train`` does it when it ends)."""
        self._lock.close()

    def __del__(self) -> None:
        lock = getattr(self, "_lock", None)
        if lock is not None:
            lock.close()

    def _train(self) -> dict:
        from tqdm.auto import tqdm

        cfg = self.cfg
        budget = cfg.train.episodes * self.env.max_steps  # transitions of the whole run
        if budget < cfg.train.start_after:
            log.warning(
                "train.episodes=%d collects %d transitions (episodes x env.max_steps), fewer "
                "than the %d that learning waits for (train.learning_starts; by default "
                "train.batch_size * 25): this run will not update the networks. Raise "
                "train.episodes to at least %d, or lower train.learning_starts",
                cfg.train.episodes,
                budget,
                cfg.train.start_after,
                -(-cfg.train.start_after // self.env.max_steps),
            )
        # SIGUSR2: what submitit sends before a SLURM time limit (POSIX only)
        stops = [signal.SIGINT, signal.SIGTERM]
        if hasattr(signal, "SIGUSR2"):
            stops.append(signal.SIGUSR2)
        previous = {s: signal.getsignal(s) for s in stops}

        def on_signal(signum, frame):  # stop at the next update, checkpoint, end
            if self._stop_signal is not None:  # a second one: end right after the checkpoint
                self._hurry = True
            self._stop_signal = signum

        for s in previous:
            try:
                signal.signal(s, on_signal)
            except ValueError:  # not the main thread (e.g. a joblib worker)
                previous = {}
                break
        bar = tqdm(
            total=cfg.train.episodes,
            initial=self.counters.episode,
            unit="ep",
            disable=not cfg.train.progress,
            dynamic_ncols=True,
        )
        row: dict = {}
        start, start_frames = time.perf_counter(), self.counters.frames
        if self._open_batch is not None:  # its frames were collected before the interruption
            start_frames = self._open_batch["row"]["frames"] - self.frames_per_batch
        batches = iter(self.collector)
        try:
            while True:
                if self._open_batch is None:  # else: a resumed run finishes its batch first
                    with self._timed("collect"):
                        data = next(batches)
                    if self.counters.episode >= cfg.train.episodes:
                        break
                    self._ingest(data)
                elif self.counters.frames >= cfg.train.start_after:
                    self._anneal_beta()  # resumed in the middle of a batch's updates
                before = self._open_batch["row"]["episode"] - cfg.train.num_envs
                if not self._run_updates():
                    log.warning(
                        "signal %s: stopped after update %d, checkpointing",
                        self._stop_signal,
                        self.counters.updates,
                    )
                    self.save("interrupted")
                    break
                row = self._close_batch()
                elapsed = time.perf_counter() - start
                row["fps"] = (self.counters.frames - start_frames) / max(elapsed, 1e-9)
                last = self.counters.episode >= cfg.train.episodes
                if last or self._crossed(cfg.eval.interval, before):
                    with self._timed("evaluate"):
                        ev = self.evaluate()
                        self._keep_best(ev)
                    row.update(
                        eval_reward=ev["reward"],
                        eval_coverage=ev["coverage"],
                        eval_collision_rate=ev["collision_rate"],
                    )
                    if "throughput" in ev:
                        row["eval_throughput"] = ev["throughput"]
                self._log(row)
                bar.update(cfg.train.num_envs)
                bar.set_postfix(
                    fps=f"{row['fps']:.0f}",
                    reward=f"{row['reward']:.1f}",
                    cov=f"{row['coverage']:.2f}",
                    col=f"{row['collision_rate']:.3f}",
                )
                if last or self._crossed(cfg.checkpoint.interval, before):
                    # the last checkpoint of a run whose buffer goes at the end: no buffer
                    ending = last and not cfg.checkpoint.keep_buffer
                    self.save(f"episode_{self.counters.episode}", with_buffer=not ending)
                if self._stop_signal is not None:
                    log.warning("signal %s: checkpointing and stopping", self._stop_signal)
                    self.save("interrupted")
                    break
                if last:
                    break
        finally:
            bar.close()
            self.collector.shutdown()
            for s, handler in previous.items():
                signal.signal(s, handler)
        self.timings["total"] = time.perf_counter() - start
        if not self._hurry:
            write_text_atomic(self.run.timings, json.dumps(self.timings, indent=2))
            self._finish()
        if self._stop_signal is not None:
            # checkpointed: now let the signal do what it would have done (stop a sweep too)
            signal.raise_signal(self._stop_signal)
        return {
            **row,
            **asdict(self.counters),
            "timings": dict(self.timings),
            "run_dir": str(self.run.root),
        }

    @property
    def final_checkpoint(self) -> Path:
        """What the run delivers: ``best.pt`` under ``checkpoint.best``, else ``last.pt``."""
        if self.cfg.checkpoint.best != "none" and self.run.best_checkpoint.exists():
            return self.run.best_checkpoint
        return self.run.last_checkpoint

    def _finish(self) -> None:
        """Training curves; after a normal end, the final held-out evaluation of
        :attr:`final_checkpoint` (``eval.json``), and the replay buffer goes unless
        ``checkpoint.keep_buffer``."""
        if self.run.metrics.exists():
            plot_training_curves(self.run.metrics, self.run.curves)
        done = self._open_batch is None and self.counters.episode >= self.cfg.train.episodes
        if self._stop_signal is not None and not done:  # interrupted: keep what a resume needs
            return
        final = self.final_checkpoint
        if self.cfg.eval.final_episodes and final.exists():
            evaluate_checkpoint(
                final,
                # best.pt: the run it was picked from (its own episode is in its counters)
                run_episodes=self.counters.episode if final != self.run.last_checkpoint else None,
                episodes=self.cfg.eval.final_episodes,
                seed=self.cfg.eval.final_seed,
                gif_episodes=3,
                out_dir=self.run.root,
            )
        if not self.cfg.checkpoint.keep_buffer:
            remove_buffer(self.run)
