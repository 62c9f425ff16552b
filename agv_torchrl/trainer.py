"""The training loop: build the components, collect, update, evaluate, log, checkpoint.

Plain Python (no Hydra): :func:`agv_torchrl.train.main` composes the config and calls
:class:`Trainer`. One batch is one episode of each of the ``train.num_envs``
worlds (the training env runs with ``terminate_on_completion=False``, so every
episode lasts ``max_steps`` and the worlds stay in lockstep); after each batch
the learner does one update per ``train.update_every`` collected transitions.
"""

from __future__ import annotations

import csv
import json
import logging
import math
import signal
import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import asdict
from pathlib import Path

import torch
from tensordict import TensorDictBase
from torchrl.collectors import Collector
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import SoftUpdate

from agv_torchrl.checkpoint import load_state, save_state
from agv_torchrl.config import Config
from agv_torchrl.data import make_replay_buffer
from agv_torchrl.envs import AGVEnv
from agv_torchrl.envs.metrics import episode_metrics, summarize
from agv_torchrl.modules import make_actor, make_critic
from agv_torchrl.objectives import MADDPGLoss, add_agent_done

log = logging.getLogger(__name__)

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
)


class NonFiniteLossError(RuntimeError):
    """Raised when a loss becomes NaN or infinite; the last good checkpoint is kept.

    Examples:
        >>> issubclass(NonFiniteLossError, RuntimeError)
        True
    """


def make_env(cfg: Config, *, num_envs: int, seed: int, **overrides) -> AGVEnv:
    """The :class:`AGVEnv` a config describes (``overrides`` replace ``env.*`` fields).

    Examples:
        >>> env = make_env(Config(), num_envs=3, seed=0, n_obstacles=1)
        >>> env.batch_size, env.n_agents, env.n_obstacles
        (torch.Size([3]), 2, 1)
    """
    kwargs = asdict(cfg.env) | overrides
    return AGVEnv(num_envs=num_envs, seed=seed, device=cfg.device, **kwargs)


def make_learner(cfg: Config, env: AGVEnv):
    """Actor, exploration policy, critic and loss for ``cfg.algo`` on ``env``.

    Examples:
        >>> cfg = Config()
        >>> actor, explore, critic, loss = make_learner(cfg, make_env(cfg, num_envs=2, seed=0))
        >>> type(loss).__name__, loss.actor_update
        ('MADDPGLoss', 'per_agent')
    """
    algo = cfg.algo
    action_dim = env.full_action_spec["agents", "action"].shape[-1]
    actor, explore = make_actor(
        env.full_action_spec,
        n_agents=env.n_agents,
        observation_dim=env.obs_dim,
        continuous=env.continuous_actions,
        share_params=algo.share_params,
        num_cells=algo.num_cells,
        depth=algo.depth,
        temperature=algo.temperature,
        gradient=algo.gradient,
        noise_sigma=algo.noise_sigma,
        device=cfg.device,
    )
    critic = make_critic(
        n_agents=env.n_agents,
        observation_dim=env.obs_dim,
        action_dim=action_dim,
        centralised=algo.centralised,
        share_params=algo.share_params,
        num_cells=algo.num_cells,
        depth=algo.depth,
        device=cfg.device,
    )
    loss = MADDPGLoss(
        actor,
        critic,
        n_agents=env.n_agents,
        gamma=algo.gamma,
        actor_update=algo.actor_update,
        centralised=algo.centralised,
        logit_penalty=0.0 if env.continuous_actions else algo.logit_penalty,
    )
    return actor, explore, critic, loss


@torch.no_grad()
def evaluate_policy(policy, env: AGVEnv, *, episodes: int, seed: int) -> dict[str, torch.Tensor]:
    """Per-episode metrics of ``episodes`` deterministic episodes on seeded worlds.

    ``env`` must have ``terminate_on_completion=False`` so that each world runs
    exactly one ``max_steps`` episode; worlds are run in chunks of ``env.num_envs``.

    Examples:
        >>> from agv_torchrl.baselines import PotentialFieldPolicy
        >>> env = make_env(Config(), num_envs=50, seed=0, terminate_on_completion=False)
        >>> m = evaluate_policy(PotentialFieldPolicy(env), env, episodes=100, seed=7)
        >>> m["coverage"].shape, bool(m["coverage"].mean() > 0.9)
        (torch.Size([100]), True)
    """
    if env.terminate_on_completion:
        raise ValueError("evaluate_policy needs an env with terminate_on_completion=False")
    env.set_seed(seed)
    chunks = []
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(math.ceil(episodes / env.num_envs)):
            rollout = env.rollout(env.max_steps, policy, break_when_any_done=False)
            chunks.append(episode_metrics(rollout))
    return {k: torch.cat([c[k] for c in chunks])[:episodes] for k in chunks[0]}


class Trainer:
    """Trains one algorithm on one scenario and writes everything to ``run_dir``.

    Args:
        cfg: the validated run config.
        run_dir: where ``metrics.csv``, ``curves.png``, checkpoints and logs go.
        env_factory: builds the training and evaluation envs, called like
            :func:`make_env` (``(cfg, *, num_envs, seed, **overrides)``); pass one
            to train on an ``AGVEnv`` subclass of your own. Default: :func:`make_env`.

    Examples:
        >>> import tempfile
        >>> from agv_torchrl.config import Config, TrainConfig, EvalConfig
        >>> cfg = Config(train=TrainConfig(episodes=8, num_envs=4, batch_size=32,
        ...                                learning_starts=64, progress=False),
        ...              eval=EvalConfig(interval=0, episodes=4, final_episodes=0))
        >>> cfg.logger.backend = "none"
        >>> summary = Trainer(cfg, tempfile.mkdtemp()).train()
        >>> summary["episode"], summary["updates"] > 0
        (8, True)
    """

    def __init__(
        self,
        cfg: Config,
        run_dir: str | Path,
        *,
        env_factory: Callable[..., AGVEnv] | None = None,
    ) -> None:
        self.cfg = cfg
        self.run_dir = Path(run_dir)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        torch.manual_seed(cfg.seed)
        env_factory = make_env if env_factory is None else env_factory
        self.env = env_factory(
            cfg, num_envs=cfg.train.num_envs, seed=cfg.seed, terminate_on_completion=False
        )
        self.eval_env = env_factory(
            cfg,
            num_envs=min(cfg.eval.episodes, 500),
            seed=cfg.eval.seed,
            terminate_on_completion=False,
            validate_actions=False,
        )
        self.actor, self.explore, self.critic, self.loss = make_learner(cfg, self.env)
        self.target_updater = SoftUpdate(self.loss, tau=cfg.algo.tau)
        self.optim_actor = torch.optim.Adam(
            list(self.loss.actor_network_params.values(True, True)), lr=cfg.algo.lr_actor
        )
        self.optim_critic = torch.optim.Adam(
            list(self.loss.value_network_params.values(True, True)), lr=cfg.algo.lr_critic
        )
        self.buffer_rng = torch.Generator().manual_seed(cfg.seed)
        self.buffer = make_replay_buffer(
            cfg.buffer.sampler,
            capacity=cfg.buffer.capacity,
            batch_size=cfg.train.batch_size,
            alpha=cfg.buffer.alpha,
            beta=cfg.buffer.beta,
            offset=cfg.buffer.offset,
            eps=cfg.buffer.eps,
            reduction=cfg.buffer.reduction,
            device=cfg.device,
            generator=self.buffer_rng,
        )
        self.counters = {"episode": 0, "frames": 0, "updates": 0, "pending": 0, "batches": 0}
        #: wall seconds spent collecting, sampling, learning (priority updates included)
        #: and evaluating; written to ``timings.json`` at the end
        self.timings: dict[str, float] = {}
        self._stop_signal: int | None = None
        self.frames_per_batch = cfg.train.num_envs * self.env.max_steps
        # ground truth, obstacle positions and collector ids stay out of the buffer
        self.unreplayed_keys = [
            ("agents", "info"),
            ("next", "agents", "info"),
            "obstacles",
            ("next", "obstacles"),
            "collector",
        ]
        self.metrics_path = self.run_dir / "metrics.csv"
        self.checkpoint_dir = self.run_dir / "checkpoints"
        resumed = None
        if cfg.resume:
            resumed = load_state(self, cfg.resume)
            self._drop_metrics_after(self.counters["episode"])
        self.collector = Collector(
            self.env,
            self.explore,
            frames_per_batch=self.frames_per_batch,
            total_frames=-1,
            reset_at_each_iter=True,
            exploration_type=ExplorationType.RANDOM,
            auto_register_policy_transforms=False,  # the actors are stateless
        )
        if resumed is not None:
            # the collector's first reset drew from the env's generator: rewind it so
            # the next batch starts exactly where the interrupted run would have
            self.env.rng.set_state(resumed["env_rng"])
            torch.set_rng_state(resumed["torch_rng"])
        self.logger = self._make_logger()

    # ----------------------------------------------------------------- logging
    def _make_logger(self):
        backend = self.cfg.logger.backend
        if backend == "none":
            return None
        from torchrl.record import loggers

        needs = {"tensorboard": "tensorboard", "wandb": "wandb"}.get(backend)
        if needs is not None:
            import importlib.util

            if importlib.util.find_spec(needs) is None:
                raise ImportError(
                    f"logger.backend={backend!r} needs the {needs!r} package: "
                    f"pip install 'agv-torchrl[{needs}]' (or use logger=csv)"
                )
        name = f"{self.cfg.algo.name}_seed{self.cfg.seed}"
        if backend == "csv":
            return loggers.CSVLogger(exp_name=name, log_dir=str(self.run_dir / "logs"))
        if backend == "tensorboard":
            return loggers.TensorboardLogger(exp_name=name, log_dir=str(self.run_dir / "logs"))
        return loggers.WandbLogger(
            exp_name=name,
            save_dir=str(self.run_dir),
            project=self.cfg.logger.project,
            offline=self.cfg.logger.wandb_mode == "offline",
        )

    def _drop_metrics_after(self, episode: int) -> None:
        """Rows a crashed run logged after its last checkpoint are redone on resume."""
        if not self.metrics_path.exists():
            return
        with self.metrics_path.open(newline="") as f:
            rows = list(csv.DictReader(f))
        kept = [r for r in rows if int(float(r["episode"])) <= episode]
        if len(kept) < len(rows):
            log.info(
                "metrics.csv: dropping %d rows after episode %d", len(rows) - len(kept), episode
            )
            with self.metrics_path.open("w", newline="") as f:
                writer = csv.DictWriter(f, fieldnames=METRIC_COLUMNS)
                writer.writeheader()
                writer.writerows({k: r.get(k, "") for k in METRIC_COLUMNS} for r in kept)

    def _write_row(self, row: dict) -> None:
        new = not self.metrics_path.exists()
        with self.metrics_path.open("a", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=METRIC_COLUMNS)
            if new:
                writer.writeheader()
            writer.writerow({k: row.get(k, "") for k in METRIC_COLUMNS})
        if self.logger is not None:
            for key, value in row.items():
                if key != "episode" and value != "" and value is not None:
                    self.logger.log_scalar(key, float(value), step=row["episode"])

    # -------------------------------------------------------------- the loop
    def _update(self) -> dict[str, float]:
        algo = self.cfg.algo
        with self._timed("sample"):
            batch = self.buffer.sample()
        with self._timed("learn"):
            return self._learn(batch, algo)

    def _learn(self, batch: TensorDictBase, algo) -> dict[str, float]:
        losses = self.loss(batch)
        for name in ("loss_value", "loss_actor"):
            if not torch.isfinite(losses[name]):
                raise NonFiniteLossError(
                    f"{name} is {losses[name].item()} at update {self.counters['updates']} "
                    f"(episode {self.counters['episode']}); the last good checkpoint in "
                    f"{self.checkpoint_dir} is kept"
                )
        # the actor loss reads detached critic parameters and the value loss only target
        # actors, so one backward pass gives each optimiser exactly its own gradient
        self.optim_critic.zero_grad()
        self.optim_actor.zero_grad()
        (losses["loss_value"] + losses["loss_actor"]).backward()
        for optim in (self.optim_critic, self.optim_actor):
            torch.nn.utils.clip_grad_norm_(optim.param_groups[0]["params"], algo.max_grad_norm)
            optim.step()
        self.target_updater.step()
        # per-AGV |delta| [batch, n_agents], reduced over AGVs by buffer.reduction
        with self._timed("priority"):
            if self.cfg.buffer.sampler == "rank":  # it reduces itself (agent0 included)
                self.buffer.update_priority(batch.get("index"), batch.get(("agents", "td_error")))
            elif self.cfg.buffer.sampler == "proportional":
                self.buffer.update_tensordict_priority(batch)
        self.counters["updates"] += 1
        return {
            "loss_actor": losses["loss_actor"].item(),
            "loss_value": losses["loss_value"].item(),
        }

    @contextmanager
    def _timed(self, name: str):
        """Adds the wall time of the block to ``self.timings[name]`` (seconds)."""
        start = time.perf_counter()
        try:
            yield
        finally:
            self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - start

    def _anneal_beta(self) -> None:
        if self.cfg.buffer.sampler != "uniform":
            self.buffer.sampler.beta = self.cfg.buffer.beta_at(self.counters["episode"])

    def _process_batch(self, data: TensorDictBase) -> dict:
        data = add_agent_done(data.reshape(-1))
        self.buffer.extend(data.exclude(*self.unreplayed_keys))
        self.counters["frames"] += data.numel()
        self.counters["episode"] += self.cfg.train.num_envs
        self.counters["batches"] += 1
        row = {"episode": self.counters["episode"], "frames": self.counters["frames"]}
        row.update(
            {
                k: v
                for k, v in summarize(episode_metrics(data)).items()
                if k in ("reward", "coverage", "collision_rate")
            }
        )
        losses = []
        if self.counters["frames"] >= self.cfg.train.start_after:
            self.counters["pending"] += data.numel()
            self._anneal_beta()
            while self.counters["pending"] >= self.cfg.train.update_every:
                self.counters["pending"] -= self.cfg.train.update_every
                losses.append(self._update())
        if losses:
            # the collector runs its own copy of the policy: hand it the new weights
            self.collector.update_policy_weights_()
            row["loss_actor"] = sum(x["loss_actor"] for x in losses) / len(losses)
            row["loss_value"] = sum(x["loss_value"] for x in losses) / len(losses)
        row["updates"] = self.counters["updates"]
        return row

    def _crossed(self, interval: int, before: int) -> bool:
        return interval > 0 and before // interval != self.counters["episode"] // interval

    def evaluate(self) -> dict[str, float]:
        """Deterministic evaluation on the held-out seeds (``eval.seed``)."""
        metrics = evaluate_policy(
            self.actor, self.eval_env, episodes=self.cfg.eval.episodes, seed=self.cfg.eval.seed
        )
        return summarize(metrics)

    def train(self) -> dict:
        """Runs until ``train.episodes``; returns the last row of metrics plus the run paths."""
        from tqdm.auto import tqdm

        cfg = self.cfg
        previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}

        def on_signal(signum, frame):  # finish the batch, checkpoint, stop
            self._stop_signal = signum

        for s in previous:
            try:
                signal.signal(s, on_signal)
            except ValueError:  # not the main thread (e.g. a joblib worker)
                previous = {}
                break
        bar = tqdm(
            total=cfg.train.episodes,
            initial=self.counters["episode"],
            unit="ep",
            disable=not cfg.train.progress,
            dynamic_ncols=True,
        )
        row: dict = {}
        start, start_frames = time.perf_counter(), self.counters["frames"]
        batches = iter(self.collector)
        try:
            while True:
                with self._timed("collect"):
                    data = next(batches)
                if self.counters["episode"] >= cfg.train.episodes:
                    break
                before = self.counters["episode"]
                row = self._process_batch(data)
                elapsed = time.perf_counter() - start
                row["fps"] = (self.counters["frames"] - start_frames) / max(elapsed, 1e-9)
                last = self.counters["episode"] >= cfg.train.episodes
                if last or self._crossed(cfg.eval.interval, before):
                    with self._timed("evaluate"):
                        ev = self.evaluate()
                    row.update(
                        eval_reward=ev["reward"],
                        eval_coverage=ev["coverage"],
                        eval_collision_rate=ev["collision_rate"],
                    )
                self._write_row(row)
                bar.update(cfg.train.num_envs)
                bar.set_postfix(
                    fps=f"{row['fps']:.0f}",
                    reward=f"{row['reward']:.1f}",
                    cov=f"{row['coverage']:.2f}",
                    col=f"{row['collision_rate']:.3f}",
                )
                if last or self._crossed(cfg.checkpoint.interval, before):
                    self.save(f"episode_{self.counters['episode']}")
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
        (self.run_dir / "timings.json").write_text(json.dumps(self.timings, indent=2))
        self._finish()
        if self._stop_signal is not None:
            # checkpointed: now let the signal do what it would have done (stop a sweep too)
            signal.raise_signal(self._stop_signal)
        return {**row, **self.counters, "timings": dict(self.timings), "run_dir": str(self.run_dir)}

    def _finish(self) -> None:
        from agv_torchrl.evaluate import evaluate_checkpoint
        from agv_torchrl.plotting import plot_training_curves

        if self.metrics_path.exists():
            plot_training_curves(self.metrics_path, self.run_dir / "curves.png")
        last = self.checkpoint_dir / "last.pt"
        if self.cfg.eval.final_episodes and last.exists() and self._stop_signal is None:
            evaluate_checkpoint(
                last,
                episodes=self.cfg.eval.final_episodes,
                seed=self.cfg.eval.final_seed,
                gif_episodes=3,
                out_dir=self.run_dir,
            )

    def save(self, name: str) -> Path:
        """Writes ``checkpoints/<name>.pt`` and ``checkpoints/last.pt`` (with the buffer)."""
        return save_state(self, name)
