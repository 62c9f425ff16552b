"""Structured config: the dataclass schema behind ``conf/`` (Hydra's ConfigStore).

Field names equal the constructor arguments of the components they feed (the
beta schedule keys ``buffer.beta_end`` and ``buffer.beta_anneal_episodes`` are
the trainer's). The schemas check the keys that only the trainer reads
(``train.*``, ``eval.*``, ``checkpoint.*``, ``logger.*``, the run's seed and
device, the choices of ``algo.*`` and ``buffer.*``) in ``__post_init__``; the
scenario (``env.*``) is checked by ``AGVEnv`` itself when it is built. The entry
points call :func:`to_config`, which runs both before any work.

Only :func:`register_configs` and :func:`to_config` touch Hydra or OmegaConf,
when they are called: importing this module has no side effects.
"""

from __future__ import annotations

import math
import re
import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from agv_torchrl.baselines.teacher import TEACHERS
from agv_torchrl.data.buffers import REDUCTIONS, SAMPLERS
from agv_torchrl.envs.params import AGVEnvParams, scenario_fields
from agv_torchrl.envs.validation import checked_device
from agv_torchrl.modules.critics import CRITICS, check_critic_world
from agv_torchrl.modules.distributions import GRADIENTS
from agv_torchrl.objectives.maddpg import ACTOR_UPDATES

if TYPE_CHECKING:
    from omegaconf import DictConfig

LOGGERS = ("csv", "tensorboard", "wandb", "none")
WANDB_MODES = ("offline", "online")
#: what picks ``checkpoints/best.pt`` among the periodic evaluations (``checkpoint.best``)
BEST_METRICS = ("none", "coverage", "reward", "throughput")
ALGORITHMS = ("ddpg", "ddpg_per", "maddpg", "maddpg_per")


def _positive(name: str, value: float) -> None:
    if not (isinstance(value, (int, float)) and 0 < value < math.inf):
        raise ValueError(f"{name}={value!r}: expected a finite number > 0")


def _choice(name: str, value: Any, allowed: tuple) -> None:
    if value not in allowed:
        raise ValueError(f"{name}={value!r}: expected one of {allowed}")


@dataclass
class EnvConfig(AGVEnvParams):
    """The ``env.*`` keys: the scenario arguments of :class:`~agv_torchrl.envs.AGVEnv`.

    Every field is an ``AGVEnv`` keyword argument with the env's default
    (:class:`~agv_torchrl.envs.params.AGVEnvParams`), except ``n_agents``: the
    package's default scenario has two AGVs. The env checks the values when the
    trainer builds it; :func:`check_config` does that before any work.

    Examples:
        >>> EnvConfig().n_agents, EnvConfig(n_agents=1).max_steps
        (2, 25)
    """

    n_agents: int = 2


@dataclass
class AlgoConfig:
    """The learner: networks, loss and optimiser (defaults: the original MADDPG's).

    Examples:
        >>> AlgoConfig(name="ddpg", centralised=False).lr_actor
        0.01"""

    name: str = "maddpg_per"
    centralised: bool = True
    share_params: bool = False
    critic: str = "mlp"
    actor_update: str = "per_agent"
    gradient: str = "gumbel"
    temperature: float = 1.0
    noise_sigma: float = 0.1
    num_cells: int = 64
    depth: int = 2
    lr_actor: float = 0.01
    lr_critic: float = 0.01
    gamma: float = 0.95
    tau: float = 0.01
    max_grad_norm: float = 0.5
    logit_penalty: float = 1e-3
    teacher: str = "none"
    imitation: float = 0.0
    teacher_share: float = 0.0

    def __post_init__(self) -> None:
        _choice("algo.name", self.name, ALGORITHMS)
        # the recorded name is what agv-report files the run under: it must say what trains
        centralised = self.name.startswith("maddpg")
        if self.centralised is not centralised:
            raise ValueError(
                f"algo.centralised={self.centralised!r}: expected {centralised} for "
                f"algo.name={self.name!r} (MADDPG's critics are centralised, DDPG's are not); "
                f"choose the algorithm with algo={'maddpg' if self.centralised else 'ddpg'}"
                f"{'_per' if self.name.endswith('_per') else ''} instead of setting "
                "algo.centralised"
            )
        _choice("algo.actor_update", self.actor_update, ACTOR_UPDATES)
        _choice("algo.critic", self.critic, CRITICS)
        _choice("algo.gradient", self.gradient, GRADIENTS)
        for name in ("lr_actor", "lr_critic", "temperature", "max_grad_norm"):
            _positive(f"algo.{name}", getattr(self, name))
        if not 0 <= self.gamma <= 1:
            raise ValueError(f"algo.gamma={self.gamma!r}: expected a value in [0, 1]")
        if not 0 < self.tau <= 1:
            raise ValueError(f"algo.tau={self.tau!r}: expected a value in (0, 1]")
        if self.num_cells < 1 or self.depth < 0:
            raise ValueError(
                f"algo.num_cells={self.num_cells!r}, algo.depth={self.depth!r}: expected "
                "num_cells >= 1 and depth >= 0"
            )
        if not (0 <= self.noise_sigma < math.inf and 0 <= self.logit_penalty < math.inf):
            raise ValueError(
                f"algo.noise_sigma={self.noise_sigma!r}, algo.logit_penalty="
                f"{self.logit_penalty!r}: expected finite values >= 0"
            )
        _choice("algo.teacher", self.teacher, TEACHERS)
        if not 0 <= self.imitation < math.inf:
            raise ValueError(f"algo.imitation={self.imitation!r}: expected a finite value >= 0")
        if (self.teacher == "none") != (self.imitation == 0):
            raise ValueError(
                f"algo.teacher={self.teacher!r} with algo.imitation={self.imitation!r}: a teacher "
                "needs an imitation weight > 0 and an imitation weight needs a teacher (one of "
                f"{TEACHERS[1:]}); set both, or algo.teacher=none algo.imitation=0"
            )
        if not 0 <= self.teacher_share <= 1:
            raise ValueError(
                f"algo.teacher_share={self.teacher_share!r}: expected a probability in [0, 1]"
            )
        if self.teacher_share and self.teacher == "none":
            raise ValueError(
                f"algo.teacher_share={self.teacher_share!r} with algo.teacher='none': the share "
                f"of AGV-steps a teacher drives needs a teacher (one of {TEACHERS[1:]})"
            )


@dataclass
class BufferConfig:
    """Arguments of :func:`~agv_torchrl.data.make_replay_buffer`.

    Examples:
        >>> BufferConfig(sampler="rank").offset
        0.442"""

    sampler: str = "rank"
    capacity: int = 1_000_000
    alpha: float = 0.6
    beta: float = 0.4
    offset: float = 0.442
    eps: float = 1e-6
    reduction: str = "max"
    beta_end: float = 1.0
    beta_anneal_episodes: int = 0

    def __post_init__(self) -> None:
        _choice("buffer.sampler", self.sampler, SAMPLERS)
        _choice("buffer.reduction", self.reduction, REDUCTIONS)
        if self.sampler == "uniform" and self.reduction != "max":
            raise ValueError(
                f"buffer.reduction={self.reduction!r}: expected 'max' with buffer.sampler="
                "'uniform' (the uniform sampler has no priorities, so it would ignore the "
                "reduction); pick a prioritized sampler (buffer=rank, buffer=rank_agent0, "
                "buffer=proportional) or leave buffer.reduction at 'max'"
            )
        if self.sampler == "proportional" and self.reduction == "agent0":
            raise ValueError(
                "buffer.reduction='agent0' needs buffer.sampler='rank' (TorchRL's "
                "PrioritizedSampler has no per-agent selection)"
            )
        if self.capacity < 1:
            raise ValueError(f"buffer.capacity={self.capacity!r}: expected an integer >= 1")
        if not (0 <= self.alpha < math.inf and 0 <= self.beta < math.inf):
            raise ValueError(
                f"buffer.alpha={self.alpha!r}, buffer.beta={self.beta!r}: expected finite values >= 0"
            )
        if not 0 <= self.offset <= 1:
            raise ValueError(f"buffer.offset={self.offset!r}: expected a value in [0, 1]")
        if not 0 <= self.eps < math.inf:
            raise ValueError(f"buffer.eps={self.eps!r}: expected a finite number >= 0")
        if not (self.beta_anneal_episodes >= 0 and 0 <= self.beta_end < math.inf):
            raise ValueError(
                f"buffer.beta_anneal_episodes={self.beta_anneal_episodes!r}, buffer.beta_end="
                f"{self.beta_end!r}: expected finite values >= 0 (0 episodes: constant beta)"
            )

    def beta_at(self, episode: int) -> float:
        """Importance exponent after ``episode`` episodes: linear from ``beta`` to ``beta_end``.

        The schedule depends on the episode count only (not on the budget), so a
        resumed run anneals exactly as an uninterrupted one.

        Examples:
            >>> BufferConfig(beta=0.4, beta_end=1.0, beta_anneal_episodes=100).beta_at(50)
            0.7
        """
        if not self.beta_anneal_episodes:
            return self.beta
        progress = min(episode / self.beta_anneal_episodes, 1.0)
        return self.beta + (self.beta_end - self.beta) * progress


#: ``train.compile_mode``: ``None`` (torch.compile's default) or one of torch.compile's modes.
COMPILE_MODES = (None, "default", "reduce-overhead", "max-autotune", "max-autotune-no-cudagraphs")


@dataclass
class TrainConfig:
    """The training budget and schedule (counted in episodes, as the paper does).

    ``compile=True`` runs the update's loss under ``torch.compile``
    (:func:`~agv_torchrl.training.compile_loss`; ``compile_mode`` is its
    ``mode``): the same learning up to float rounding, off by default because
    it is slower than eager on the CPUs measured (``benchmarks/RESULTS.md``).

    Examples:
        >>> TrainConfig(episodes=5000, num_envs=100).start_after  # batch_size * 25
        25600"""

    episodes: int = 30_000
    num_envs: int = 100
    batch_size: int = 1024
    update_every: int = 100
    learning_starts: int | None = None
    progress: bool = True
    compile: bool = False
    compile_mode: str | None = None

    def __post_init__(self) -> None:
        if self.compile_mode not in COMPILE_MODES:
            raise ValueError(
                f"train.compile_mode={self.compile_mode!r}: expected one of "
                f"{', '.join('null' if m is None else m for m in COMPILE_MODES)} "
                "(torch.compile's modes; null: its default)"
            )
        if self.compile_mode is not None and not self.compile:
            raise ValueError(
                f"train.compile_mode={self.compile_mode!r} with train.compile=false: "
                "set train.compile=true to compile the update"
            )
        for name in ("episodes", "num_envs", "batch_size", "update_every"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"train.{name}={value!r}: expected an integer >= 1")
        if self.episodes % self.num_envs:
            raise ValueError(
                f"train.episodes={self.episodes!r}: expected a multiple of train.num_envs="
                f"{self.num_envs!r} (every batch holds one episode of each world)"
            )
        if self.learning_starts is not None and self.learning_starts < 0:
            raise ValueError(
                f"train.learning_starts={self.learning_starts!r}: expected >= 0 or null"
            )

    @property
    def start_after(self) -> int:
        """Transitions collected before the first update (default ``batch_size * 25``)."""
        return self.batch_size * 25 if self.learning_starts is None else self.learning_starts


@dataclass
class EvalConfig:
    """Deterministic evaluation on held-out seeds: periodic, and once more at the end.

    The final one (``final_episodes`` worlds seeded by ``final_seed``) is what
    ``agv-eval`` does; it writes ``eval.json`` and ``eval.gif`` into the run.

    Examples:
        >>> EvalConfig(final_episodes=0).seed != EvalConfig().final_seed
        True
    """

    interval: int = 1000
    episodes: int = 200
    seed: int = 1_000_003
    final_episodes: int = 1000
    final_seed: int = 2_000_003

    def __post_init__(self) -> None:
        if self.interval < 0 or self.episodes < 1:
            raise ValueError(
                f"eval.interval={self.interval!r}, eval.episodes={self.episodes!r}: expected "
                "interval >= 0 (0: only at the end) and episodes >= 1"
            )
        if self.final_episodes < 0:
            raise ValueError(
                f"eval.final_episodes={self.final_episodes!r}: expected >= 0 (0: no final "
                "evaluation)"
            )
        for name in ("seed", "final_seed"):
            if getattr(self, name) < 0:
                raise ValueError(f"eval.{name}={getattr(self, name)!r}: expected an integer >= 0")


@dataclass
class CheckpointConfig:
    """When checkpoints are written (``last.pt`` always holds the latest).

    ``save_buffer`` writes the replay buffer beside ``last.pt`` (``last_buffer/``)
    so that an interrupted run resumes exactly; ``keep_buffer`` keeps it once the
    run has ended normally (by default it is deleted then: it is most of a run
    directory's size, about 0.5 GB for two AGVs).

    ``best`` keeps, besides, the policy of the best periodic evaluation
    (``eval.interval``, on the validation worlds of ``eval.seed``) in
    ``best.pt``, and the final held-out evaluation is then of ``best.pt``:
    ``coverage`` (ties: fewer collisions), ``reward``, ``throughput`` (tasks
    per AGV per 100 steps on a layout; ties: fewer collisions), or ``none``
    (the final evaluation is of ``last.pt``).

    Examples:
        >>> CheckpointConfig(interval=0).save_buffer, CheckpointConfig().keep_buffer
        (True, False)
        >>> CheckpointConfig(best="coverage").best
        'coverage'"""

    interval: int = 5000
    save_buffer: bool = True
    keep_buffer: bool = False
    best: str = "none"

    def __post_init__(self) -> None:
        if self.interval < 0:
            raise ValueError(
                f"checkpoint.interval={self.interval!r}: expected >= 0 (0: only at the end)"
            )
        _choice("checkpoint.best", self.best, BEST_METRICS)


@dataclass
class LoggerConfig:
    """Which TorchRL logger receives the scalars (``metrics.csv`` is always written).

    Examples:
        >>> LoggerConfig(backend="tensorboard").backend
        'tensorboard'"""

    backend: str = "none"
    project: str = "agv_torchrl"
    wandb_mode: str = "offline"

    def __post_init__(self) -> None:
        _choice("logger.backend", self.backend, LOGGERS)
        _choice("logger.wandb_mode", self.wandb_mode, WANDB_MODES)


@dataclass
class Config:
    """The whole run.

    Examples:
        >>> cfg = Config()
        >>> cfg.env.n_agents, cfg.algo.name, cfg.buffer.sampler
        (2, 'maddpg_per', 'rank')"""

    env: EnvConfig = field(default_factory=EnvConfig)
    algo: AlgoConfig = field(default_factory=AlgoConfig)
    buffer: BufferConfig = field(default_factory=BufferConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    checkpoint: CheckpointConfig = field(default_factory=CheckpointConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    seed: int = 0
    device: str = "cpu"
    resume: str | None = None

    def __post_init__(self) -> None:
        if self.seed < 0:
            raise ValueError(f"seed={self.seed!r}: expected an integer >= 0")
        if _device_type(self.device) not in ("cpu", "cuda"):
            # whether torch sees that CUDA device is checked where the worlds are built
            # (a checkpoint trained on a GPU still loads on a CPU-only machine)
            raise ValueError(f"device={self.device!r}: expected 'cpu', 'cuda' or 'cuda:N'")
        capacity, train = self.buffer.capacity, self.train
        per_batch = train.num_envs * self.env.max_steps
        if capacity < per_batch:
            raise ValueError(
                f"buffer.capacity={capacity!r}: expected at least train.num_envs * env.max_steps "
                f"= {train.num_envs} * {self.env.max_steps} = {per_batch} (the transitions of "
                "one collected batch; a smaller buffer overwrites a batch with itself)"
            )
        if train.batch_size > capacity:
            raise ValueError(
                f"train.batch_size={train.batch_size!r}: expected at most buffer.capacity="
                f"{capacity!r} (an update samples train.batch_size transitions from the buffer)"
            )
        teacher = self.algo.teacher
        if teacher != "none" and self.env.continuous_actions:
            raise ValueError(
                f"algo.teacher={teacher!r} with env.continuous_actions=true: a teacher picks rows "
                "of the action table; train continuous actions without one (agv-train: "
                "teacher=none env_rules=stop)"
            )
        if teacher != "none" and self.env.kinematics == "bicycle":
            raise ValueError(
                f"algo.teacher={teacher!r} with env.kinematics='bicycle': the teacher's arcs "
                "model the unicycle (a turn rate where the bicycle takes a steering rate), so "
                "its labels would be wrong; train the bicycle without one (agv-train: "
                "teacher=none env_rules=stop)"
            )
        check_critic_world(self.algo.critic, layout=self.env.layout is not None)
        if teacher == "planner" and self.env.layout is None:
            raise ValueError(
                "algo.teacher='planner' plans on a layout's grid: use env=warehouse_N (or set "
                "env.layout), or teacher=potential_field"
            )
        if self.checkpoint.best == "throughput" and self.env.layout is None:
            raise ValueError(
                "checkpoint.best='throughput' counts the tasks of a layout's lifelong worlds: use "
                "env=warehouse_N (or set env.layout), or checkpoint.best=coverage"
            )
        if self.checkpoint.best != "none" and self.eval.interval == 0:
            raise ValueError(
                f"checkpoint.best={self.checkpoint.best!r} with eval.interval=0: best.pt is "
                "picked among the periodic evaluations; set eval.interval > 0 (episodes "
                "between evaluations) or checkpoint.best=none"
            )

    def to_dict(self) -> dict:
        return asdict(self)


def config_dir() -> str:
    """``conf/``: inside the installed package, or at the top of a source checkout.

    Examples:
        >>> (Path(config_dir()) / "algo" / "maddpg_per.yaml").is_file()
        True
    """
    here = Path(__file__).resolve().parent
    for candidate in (here / "conf", here.parent / "conf"):
        if (candidate / "config.yaml").is_file():
            return str(candidate)
    raise FileNotFoundError(f"no conf/config.yaml next to {here}: the installation is broken")


def to_config(cfg: DictConfig) -> Config:
    """The composed Hydra config as a checked :class:`Config`.

    The schemas' ``__post_init__`` run, then the scenario is checked by the env
    itself (:func:`check_env`), so a bad value fails here, before any work.

    Examples:
        >>> from hydra import compose, initialize_config_dir
        >>> register_configs()
        >>> with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        ...     cfg = to_config(compose(config_name="config", overrides=["env=single_agv"]))
        >>> cfg.env.n_agents, type(cfg).__name__
        (1, 'Config')
    """
    from omegaconf import OmegaConf

    check_known_keys(cfg)
    config = OmegaConf.to_object(cfg)
    check_env(config.env)
    checked_device(config.device)  # that torch sees it here: before any work
    return config


def check_known_keys(cfg: DictConfig, prefix: str = "") -> None:
    """Refuses keys the schema does not have (a typo added with ``+``, e.g. ``+train.num_env=8``).

    Hydra accepts new keys added with ``+`` even into a structured config, and
    :func:`to_config` would drop them without a word; the run would train
    without the setting its command line asked for. Each section is compared
    with the fields of its own schema (a subclass's included), recursively.

    Examples:
        >>> from omegaconf import OmegaConf
        >>> cfg = OmegaConf.structured(Config)
        >>> OmegaConf.update(cfg, "train.num_env", 8, force_add=True)  # what + does
        >>> check_known_keys(cfg)
        Traceback (most recent call last):
        ...
        ValueError: train.num_env=8: not a key of train.*; did you mean train.num_envs? (expected one of: episodes, num_envs, batch_size, update_every, learning_starts, progress, compile, compile_mode)
    """
    import dataclasses

    from omegaconf import DictConfig, OmegaConf

    schema = OmegaConf.get_type(cfg)
    if not dataclasses.is_dataclass(schema):
        return
    names = [f.name for f in dataclasses.fields(schema)]
    for key in cfg:
        if key in names:
            continue
        node = cfg._get_node(key, validate_access=False)
        value = OmegaConf.to_container(node) if OmegaConf.is_config(node) else node._value()
        raise ValueError(_not_a_key(f"{prefix}{key}={value!r}", prefix, str(key), names))
    for name in names:
        node = cfg._get_node(name)
        if isinstance(node, DictConfig) and not node._is_none() and not node._is_missing():
            check_known_keys(node, f"{prefix}{name}.")


def _not_a_key(assignment: str, prefix: str, key: str, names: Sequence[str]) -> str:
    """Why ``assignment`` (of ``prefix + key``, not one of ``names``) is refused: the nearest name."""
    import difflib

    match = difflib.get_close_matches(key, names, n=1)
    section = f"{prefix[:-1]}.*" if prefix else "the config"
    return (
        f"{assignment}: not a key of {section}"
        + (f"; did you mean {prefix}{match[0]}?" if match else "")
        + f" (expected one of: {', '.join(names)})"
    )


def config_groups() -> list[str]:
    """The config groups of ``conf/`` (``env``, ``algo``, ...): what a bare ``name=option`` chooses.

    Examples:
        >>> {"env", "algo", "teacher"} <= set(config_groups())
        True
    """
    return sorted(p.name for p in Path(config_dir()).iterdir() if p.is_dir())


def check_override_keys(overrides: Sequence[str], schema: type, groups: Sequence[str] = ()) -> None:
    """Refuses a command line's ``key=value`` whose key ``schema`` lacks, naming the nearest.

    Hydra answers such a typo (``agv-train train.num_env=8``) with "Could not
    override 'train.num_env'. To append to your config use
    +train.num_env=8", which points away from the fix; this check, run on the
    arguments before Hydra composes the config, says which key was meant.
    ``groups`` are the config groups a bare ``name=option`` may also choose.
    Added keys (``+``, ``++``), deletions (``~``), Hydra's own keys
    (``hydra.*``, ``hydra/...``), flags and the keys below a section's fields
    are left to Hydra.

    Examples:
        >>> check_override_keys(["env=dual_agv", "train.num_envs=8", "-m"], Config, ["env"])
        >>> check_override_keys(["train.num_env=8"], Config)
        Traceback (most recent call last):
        ...
        ValueError: train.num_env=8: not a key of train.*; did you mean train.num_envs? (expected one of: episodes, num_envs, batch_size, update_every, learning_starts, progress, compile, compile_mode)
    """
    import dataclasses
    import typing

    fields = {f.name: f for f in dataclasses.fields(schema)}
    hints = typing.get_type_hints(schema)
    top = sorted({*fields, *groups})
    for override in overrides:
        key, equals, _ = override.partition("=")
        if not equals or key[:1] in "-+~" or "/" in key or key.split(".")[0] == "hydra":
            continue
        first, _, rest = key.partition(".")
        if first not in fields and first not in groups:
            raise ValueError(_not_a_key(override, "", first, top))
        section = hints.get(first)
        if not rest or not dataclasses.is_dataclass(section):
            continue
        names = [f.name for f in dataclasses.fields(section)]
        second = rest.split(".")[0]
        if second not in names:
            raise ValueError(_not_a_key(override, f"{first}.", second, names))


def compose_config(overrides: list[str] | tuple[str, ...] = ()) -> Config:
    """The checked :class:`Config` that ``agv-train <overrides>`` would run.

    Examples:
        >>> cfg = compose_config(["env=single_agv", "algo=ddpg"])
        >>> cfg.env.n_agents, cfg.algo.name, cfg.buffer.sampler
        (1, 'ddpg', 'uniform')
    """
    from hydra import compose, initialize_config_dir

    register_configs()
    with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        return to_config(compose(config_name="config", overrides=list(overrides)))


def check_env(env: EnvConfig) -> None:
    """Runs ``AGVEnv``'s own checks on the ``env.*`` keys (errors get the ``env.`` prefix).

    A subclass of :class:`EnvConfig` that adds keys for an env of its own has
    those checked by that env; here only the ``AGVEnv`` arguments are passed.

    Examples:
        >>> check_env(EnvConfig(n_agents=0))
        Traceback (most recent call last):
        ...
        ValueError: env.n_agents=0: expected an integer >= 1
    """
    from agv_torchrl.envs import AGVEnv

    own = {name: getattr(env, name) for name, _, _ in scenario_fields()}
    try:
        AGVEnv(num_envs=1, **own)  # a 1-world CPU env: about 3 ms
    except ValueError as err:
        raise ValueError(in_section("env", str(err))) from None


#: config keys that are handed to components as they are, not inside a section
TOP_LEVEL_KEYS = ("device", "seed")


def in_section(name: str, message: str) -> str:
    """A component's error ``message`` as the config section ``name`` says it.

    A message that starts with one of the component's arguments (``key=...``)
    gets the section's prefix; one about ``device`` or ``seed`` (the config's
    top-level keys) or about no argument at all (a map file, say) is kept.

    Examples:
        >>> in_section("env", "n_agents=0: expected an integer >= 1")
        'env.n_agents=0: expected an integer >= 1'
        >>> in_section("env", "seed=-1: expected an integer >= 0")
        'seed=-1: expected an integer >= 0'
        >>> in_section("env", "small.map: not a text map")
        'small.map: not a text map'
    """
    key = re.match(r"([A-Za-z_]\w*)=", message)
    if key is None or key.group(1) in TOP_LEVEL_KEYS or message.startswith(f"{name}."):
        return message
    return f"{name}.{message}"


@contextmanager
def exit_on(prog: str, *errors: type[Exception]) -> Iterator[None]:
    """Ends a single run's process on ``errors`` with ``PROG: error: <message>`` (exit code 1).

    The entry points' own checks (a config value, a checkpoint) already say
    what is wrong and what is allowed; Hydra would print them after a
    traceback. Inside a multirun the error is raised as it is, so that the
    launcher or sweeper reports (or, for Optuna, records) the failed job.

    Examples:
        >>> with exit_on("agv-train", ValueError):
        ...     raise ValueError("env.n_agents=0: expected an integer >= 1")
        Traceback (most recent call last):
        ...
        SystemExit: agv-train: error: env.n_agents=0: expected an integer >= 1
    """
    try:
        yield
    except errors as err:
        from hydra.core.hydra_config import HydraConfig
        from hydra.types import RunMode

        if HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN:
            raise
        sys.exit(f"{prog}: error: {err}")


def register_configs() -> None:
    """Registers the schemas in Hydra's ConfigStore (called by the entry points).

    Examples:
        >>> register_configs()
        >>> from hydra.core.config_store import ConfigStore
        >>> "config_schema.yaml" in ConfigStore.instance().repo
        True"""
    from hydra.core.config_store import ConfigStore
    from omegaconf import OmegaConf

    # conf/config.yaml's hydra.run.dir and hydra.output_subdir: see the two functions
    OmegaConf.register_new_resolver("agv_run_dir", resumed_run_dir, replace=True)
    OmegaConf.register_new_resolver("agv_hydra_subdir", hydra_subdir, replace=True)
    cs = ConfigStore.instance()
    cs.store(name="config_schema", node=Config)
    cs.store(name="evaluate_schema", node=EvaluateConfig)
    cs.store(group="env", name="env_schema", node=EnvConfig)
    cs.store(group="algo", name="algo_schema", node=AlgoConfig)
    cs.store(group="buffer", name="buffer_schema", node=BufferConfig)
    cs.store(group="logger", name="logger_schema", node=LoggerConfig)


def resumed_run_dir(resume: str | None, default: str) -> str:
    """``hydra.run.dir``: the resumed run's own directory, else ``default`` (a new one).

    A resumed run trains on in the directory of its checkpoint, so Hydra's own
    output (``train.log``) goes there too instead of into a new
    ``outputs/DATE/TIME...`` folder. The path rule is the one of
    ``agv_torchrl.training.run_dir.run_dir_of`` (``config`` may not import
    ``training``): ``RUN/checkpoints/X.pt`` and ``RUN`` itself give ``RUN``,
    any other ``.pt`` its folder.

    Examples:
        >>> resumed_run_dir("outputs/a/checkpoints/last.pt", "outputs/new")
        'outputs/a'
        >>> resumed_run_dir(None, "outputs/new")
        'outputs/new'
    """
    if resume is None or str(resume) == "":
        return default
    path = Path(str(resume))
    if path.suffix == ".pt":
        path = path.parent
    return str(path.parent if path.name == "checkpoints" else path)


@dataclass
class EvaluateConfig:
    """``agv-eval``'s config (``conf/evaluate.yaml``; the arguments of ``evaluate_checkpoint``).

    Examples:
        >>> print(EvaluateConfig(checkpoint="run").episodes)  # the run's own final evaluation
        None
    """

    checkpoint: str = "???"  # omegaconf.MISSING: agv-eval says that it is required
    episodes: int | None = None  # the run's eval.final_episodes (1000 if it had none)
    seed: int | None = None  # the run's eval.final_seed
    gif_episodes: int = 3
    out_dir: str | None = None
    device: str | None = None


def _device_type(device: str) -> str | None:
    """The type of ``device`` as torch parses it (``None``: torch does not parse it).

    Examples:
        >>> _device_type("cuda:1"), _device_type("cudaa")
        ('cuda', None)
    """
    import torch

    try:
        return torch.device(device).type
    except (RuntimeError, TypeError):
        return None


#: the files whose presence means a directory holds a run: ``training.run_dir.RUN_FILES``
#: (``config`` may not import ``training``; a test keeps the two the same)
_RUN_FILES = ("metrics.csv", "eval.json", "checkpoints")


def hydra_subdir(resume: str | None, output_dir: str | None = None) -> str | None:
    """``hydra.output_subdir``: ``.hydra`` for a new run, none (``null``) otherwise.

    A resumed run's directory already holds the ``.hydra/`` of the run as it
    was started; Hydra would replace it before ``agv-train`` knows whether
    there is anything left to train. ``agv-train`` records the resumed
    command's config there itself once it trains (see ``agv_torchrl.train``).
    The same holds for a new run whose ``output_dir`` (``hydra.runtime.output_dir``,
    set when the job starts) already holds a run (``metrics.csv``, ``eval.json``
    or ``checkpoints/``, the files of :data:`agv_torchrl.training.run_dir.RUN_FILES`):
    the trainer refuses that job, and the run there keeps its ``.hydra/``.

    Examples:
        >>> hydra_subdir(None), hydra_subdir("run/checkpoints/last.pt")
        ('.hydra', None)
        >>> import tempfile, pathlib
        >>> run = pathlib.Path(tempfile.mkdtemp())
        >>> hydra_subdir(None, str(run))
        '.hydra'
        >>> (run / "metrics.csv").touch()
        >>> print(hydra_subdir(None, str(run)))
        None
    """
    if resume is not None and str(resume) != "":
        return None
    if output_dir is not None and any(
        (Path(str(output_dir)) / name).exists() for name in _RUN_FILES
    ):
        return None
    return ".hydra"


def config_from_dict(data: dict) -> Config:
    """Rebuilds (and validates) a :class:`Config` from :meth:`Config.to_dict` output.

    Examples:
        >>> config_from_dict(Config().to_dict()).algo.name
        'maddpg_per'
    """
    sections = {
        "env": EnvConfig,
        "algo": AlgoConfig,
        "buffer": BufferConfig,
        "train": TrainConfig,
        "eval": EvalConfig,
        "checkpoint": CheckpointConfig,
        "logger": LoggerConfig,
    }
    kwargs = {k: sections[k](**v) if k in sections else v for k, v in data.items()}
    return Config(**kwargs)
