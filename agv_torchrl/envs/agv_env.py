"""The AGV world as a batched multi-agent TorchRL environment."""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, OneHot, Unbounded
from torchrl.envs import EnvBase

from agv_torchrl.envs.dynamics import (
    KINEMATICS,
    bicycle_step,
    paper_action_table,
    to_ego_frame,
    unicycle_step,
)
from agv_torchrl.envs.rewards import RewardWeights, agv_reward
from agv_torchrl.envs.scenario import sample_agents, sample_obstacles

INFO_KEYS = (
    "position",
    "heading",
    "speed",
    "target",
    "distance_to_target",
    "collided",
    "reached",
    "episode_collisions",
    "episode_reward",
    "episode_steps",
)


class AGVEnv(EnvBase):
    """Multi-AGV path planning: each AGV drives to its own target among obstacles.

    ``num_envs`` independent worlds are simulated as one batch
    (``batch_size == (num_envs,)``); every operation is a tensor operation over
    worlds and agents.

    **Description.** ``n_agents`` AGVs start at random poses in the arena
    ``[-arena_size, arena_size]^2``. Each must reach its own target (within
    ``goal_radius``) in at most ``max_steps`` steps while avoiding
    ``n_obstacles`` static and ``n_moving_obstacles`` moving obstacles and the
    other AGVs. An AGV that reached its target is parked there for the rest of
    the episode.

    **Action space.** Per AGV one of the 10 rows of ``action_table`` (the
    paper's Table 1 by default): one-hot ``[*B, n, 10]`` (default) or an integer
    index ``[*B, n]`` (``categorical_actions=True``). With
    ``continuous_actions=True`` the action is ``[*B, n, 2]`` (speed, angular
    velocity) bounded by the table's extremes.

    **Observation space.** ``("agents", "observation")`` ``[*B, n, obs_dim]``,
    all relative quantities in the AGV's own frame (Eq. 2-6): own position,
    heading (cos, sin) and speed (and steering angle for the bicycle), the
    target (ego x, ego y, distance), the obstacles sorted by distance (ego x,
    ego y, distance each), the other AGVs (ego x, ego y, distance each), and
    whether the AGV is parked. ``docs/envs/agv.md`` has the table.

    **Rewards.** Eq. 7-12 as continuous functions: see
    :mod:`agv_torchrl.envs.rewards`. ``("agents", "reward")`` is ``[*B, n, 1]``.

    **Starting state.** Re-drawn at every reset: see
    :mod:`agv_torchrl.envs.scenario`.

    **Episode end.** ``terminated`` when every AGV has reached its target,
    ``truncated`` after ``max_steps`` steps. Collisions do not end an episode.

    Ground truth is written at every step under ``("agents", "info", key)`` for
    ``key`` in :data:`INFO_KEYS`, and obstacle positions under
    ``("obstacles", "position")`` ``[*B, n_obstacles + n_moving_obstacles, 2]``.

    Args:
        num_envs: number of worlds in the batch.
        n_agents: number of AGVs per world (>= 1).
        n_obstacles: static obstacles per world.
        n_moving_obstacles: moving obstacles per world; they move at
            ``obstacle_speed`` in a random direction and bounce off the arena walls.
        max_steps: episode length before truncation (the paper: 25).
        kinematics: ``"unicycle"`` (default) or ``"bicycle"`` (Eq. 1).
        dt: integration step in seconds.
        action_table: ``[A, 2]`` (speed, angular velocity) rows; default Table 1.
        continuous_actions: use a bounded (speed, angular velocity) action.
        categorical_actions: integer actions instead of one-hot.
        arena_size: half-width of the square arena.
        goal_radius: distance at which a target is reached (Eq. 8).
        collision_distance: AGV-obstacle centre distance of a collision (Eq. 11).
        agent_collision_distance: AGV-AGV centre distance of a collision.
        min_target_distance, max_target_distance, max_target_bearing,
            reach_margin, min_separation: spawn rules (see :mod:`.scenario`).
        obstacle_clearance: least distance of an obstacle from starts and targets.
        obstacles_on_path: place static obstacles near the AGVs' straight paths.
        obstacle_speed: speed of moving obstacles (m/s).
        wheelbase, max_steering: bicycle parameters.
        n_observed_obstacles: how many nearest obstacles each AGV sees
            (default: all).
        arrival_reward, distance_weight, pre_arrival_radius, progress_weight,
            collision_penalty, proximity_weight, pre_collision_radius: reward
            terms (see :class:`~agv_torchrl.envs.rewards.RewardWeights`).
        validate_actions: check every action's shape, dtype, range and
            finiteness (costs a device sync per step).
        device: torch device of the simulation.
        seed: seed of the env's own generator (``None``: drawn from torch).

    Examples:
        >>> from torchrl.envs.utils import check_env_specs
        >>> env = AGVEnv(num_envs=8, n_agents=2, seed=0)
        >>> check_env_specs(env)
        >>> td = env.rollout(25)
        >>> td["next", "agents", "reward"].shape
        torch.Size([8, 25, 2, 1])
        >>> env.action_table.shape
        torch.Size([10, 2])
    """

    _batch_locked = True

    def __init__(
        self,
        *,
        num_envs: int = 1,
        n_agents: int = 1,
        n_obstacles: int = 2,
        n_moving_obstacles: int = 1,
        max_steps: int = 25,
        kinematics: str = "unicycle",
        dt: float = 0.1,
        action_table: torch.Tensor | Sequence[Sequence[float]] | None = None,
        continuous_actions: bool = False,
        categorical_actions: bool = False,
        arena_size: float = 1.0,
        goal_radius: float = 0.1,
        collision_distance: float = 0.07,
        agent_collision_distance: float = 0.07,
        min_target_distance: float = 0.3,
        max_target_distance: float = 0.8,
        max_target_bearing: float = math.pi / 2,
        reach_margin: float = 0.7,
        min_separation: float = 0.2,
        obstacle_clearance: float = 0.3,
        obstacles_on_path: bool = True,
        obstacle_speed: float = 0.1,
        wheelbase: float = 0.25,
        max_steering: float = math.pi / 4,
        n_observed_obstacles: int | None = None,
        arrival_reward: float = 100.0,
        distance_weight: float = 1.0,
        pre_arrival_radius: float = 2.0,
        progress_weight: float = 10.0,
        collision_penalty: float = 10.0,
        proximity_weight: float = 1.0,
        pre_collision_radius: float = 0.15,
        validate_actions: bool = True,
        device: torch.device | str | None = None,
        seed: int | None = None,
    ) -> None:
        device = torch.device("cpu" if device is None else device)
        _check_int("num_envs", num_envs, 1)
        _check_int("n_agents", n_agents, 1)
        _check_int("n_obstacles", n_obstacles, 0)
        _check_int("n_moving_obstacles", n_moving_obstacles, 0)
        _check_int("max_steps", max_steps, 1)
        if kinematics not in KINEMATICS:
            raise ValueError(f"kinematics={kinematics!r}: expected one of {KINEMATICS}")
        if continuous_actions and categorical_actions:
            raise ValueError(
                "continuous_actions=True and categorical_actions=True: choose at most one"
            )
        for name, value in (
            ("dt", dt),
            ("arena_size", arena_size),
            ("goal_radius", goal_radius),
            ("collision_distance", collision_distance),
            ("agent_collision_distance", agent_collision_distance),
            ("min_target_distance", min_target_distance),
            ("reach_margin", reach_margin),
            ("wheelbase", wheelbase),
            ("max_steering", max_steering),
            ("max_target_bearing", max_target_bearing),
        ):
            _check_positive(name, value)
        for name, value in (
            ("min_separation", min_separation),
            ("obstacle_clearance", obstacle_clearance),
            ("obstacle_speed", obstacle_speed),
        ):
            if not (0.0 <= value < math.inf):
                raise ValueError(f"{name}={value!r}: expected a finite value >= 0")
        if max_target_distance < min_target_distance:
            raise ValueError(
                f"max_target_distance={max_target_distance!r}: expected >= "
                f"min_target_distance={min_target_distance!r}"
            )
        if pre_collision_radius <= max(collision_distance, agent_collision_distance):
            raise ValueError(
                f"pre_collision_radius={pre_collision_radius!r}: expected > the collision "
                f"distances ({collision_distance!r}, {agent_collision_distance!r})"
            )
        table = paper_action_table() if action_table is None else torch.as_tensor(
            action_table, dtype=torch.float32
        )
        if table.ndim != 2 or table.shape[-1] != 2 or table.shape[0] < 1:
            raise ValueError(
                f"action_table of shape {tuple(table.shape)}: expected [A, 2] rows of "
                "(speed, angular velocity)"
            )
        if not torch.isfinite(table).all() or (table[:, 0] < 0).any():
            raise ValueError("action_table: expected finite rows with speed >= 0")
        self._max_speed = float(table[:, 0].max())
        self._max_angular_speed = float(table[:, 1].abs().max())
        if self._max_speed <= 0 or self._max_angular_speed <= 0:
            raise ValueError(
                "action_table: expected at least one row with speed > 0 and one with "
                "angular velocity != 0"
            )
        travel_time = reach_margin * max_steps * dt
        if min_target_distance / self._max_speed > travel_time:
            raise ValueError(
                f"min_target_distance={min_target_distance!r} cannot be reached in "
                f"reach_margin * max_steps * dt = {travel_time:.3g} s at the table's top speed "
                f"{self._max_speed:.3g} m/s"
            )
        n_bodies = n_obstacles + n_moving_obstacles
        if n_observed_obstacles is None:
            n_observed_obstacles = n_bodies
        if not 0 <= n_observed_obstacles <= n_bodies:
            raise ValueError(
                f"n_observed_obstacles={n_observed_obstacles!r}: expected 0..{n_bodies} "
                "(n_obstacles + n_moving_obstacles)"
            )
        self.reward_weights = RewardWeights(
            arrival_reward=arrival_reward,
            distance_weight=distance_weight,
            pre_arrival_radius=pre_arrival_radius,
            progress_weight=progress_weight,
            collision_penalty=collision_penalty,
            proximity_weight=proximity_weight,
            pre_collision_radius=pre_collision_radius,
        )
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.num_envs = num_envs
        self.n_agents = n_agents
        self.n_obstacles = n_obstacles
        self.n_moving_obstacles = n_moving_obstacles
        self.n_observed_obstacles = n_observed_obstacles
        self.max_steps = max_steps
        self.kinematics = kinematics
        self._dt = float(dt)
        self.action_table = table.to(device)
        self.continuous_actions = continuous_actions
        self.categorical_actions = categorical_actions
        self.arena_size = float(arena_size)
        self.goal_radius = float(goal_radius)
        self.collision_distance = float(collision_distance)
        self.agent_collision_distance = float(agent_collision_distance)
        self.obstacle_speed = float(obstacle_speed)
        self.wheelbase = float(wheelbase)
        self.max_steering = float(max_steering)
        self.validate_actions = validate_actions
        self._spawn = dict(
            arena_size=self.arena_size,
            min_target_distance=float(min_target_distance),
            max_target_distance=float(max_target_distance),
            max_target_bearing=float(max_target_bearing),
            travel_time=travel_time,
            max_speed=self._max_speed,
            max_angular_speed=self._max_angular_speed,
            min_separation=float(min_separation),
            num_candidates=32,
        )
        self._obstacle_spawn = dict(
            arena_size=self.arena_size,
            clearance=float(obstacle_clearance),
            num_candidates=8,
        )
        self.obstacles_on_path = obstacles_on_path
        # index of the other AGVs seen by each AGV, in index order: [n, n-1]
        idx = torch.arange(n_agents, device=device)
        self._others = (idx.unsqueeze(0) + idx[1:].unsqueeze(1)).T % n_agents
        self._make_specs()
        self._init_state()
        if seed is None:
            seed = int(torch.empty((), dtype=torch.int64).random_().item())
        self.set_seed(seed)

    # ------------------------------------------------------------------ specs
    @property
    def dt(self) -> float:
        """Integration step in seconds."""
        return self._dt

    @property
    def obs_dim(self) -> int:
        """Size of one AGV's observation vector."""
        return self.observation_layout()["parked"].stop

    def observation_layout(self) -> dict[str, slice]:
        """Where each part of ``("agents", "observation")`` lies in its last dimension.

        Examples:
            >>> env = AGVEnv(n_agents=2, n_obstacles=2, n_moving_obstacles=1)
            >>> layout = env.observation_layout()
            >>> layout["target"], layout["obstacles"], layout["agents"], layout["parked"]
            (slice(5, 8, None), slice(8, 17, None), slice(17, 20, None), slice(20, 21, None))
        """
        own = 5 if self.kinematics == "unicycle" else 6
        sizes = {
            "own": own,
            "target": 3,
            "obstacles": 3 * self.n_observed_obstacles,
            "agents": 3 * (self.n_agents - 1),
            "parked": 1,
        }
        layout, start = {}, 0
        for name, size in sizes.items():
            layout[name] = slice(start, start + size)
            start += size
        return layout

    def _make_specs(self) -> None:
        B, n, M = self.num_envs, self.n_agents, self.n_obstacles + self.n_moving_obstacles
        dev = self.device
        if self.continuous_actions:
            low = torch.tensor([0.0, -self._max_angular_speed], device=dev)
            high = torch.tensor([self._max_speed, self._max_angular_speed], device=dev)
            action = Bounded(low.expand(B, n, 2), high.expand(B, n, 2), shape=(B, n, 2), device=dev)
        elif self.categorical_actions:
            action = Categorical(self.action_table.shape[0], shape=(B, n), device=dev)
        else:
            action = OneHot(
                self.action_table.shape[0], shape=(B, n, self.action_table.shape[0]),
                device=dev, dtype=torch.float32,
            )
        self.action_spec = Composite(
            agents=Composite(action=action, shape=(B, n)), shape=(B,)
        )
        info = Composite(
            position=Unbounded((B, n, 2), device=dev),
            heading=Unbounded((B, n), device=dev),
            speed=Unbounded((B, n), device=dev),
            target=Unbounded((B, n, 2), device=dev),
            distance_to_target=Unbounded((B, n), device=dev),
            collided=Categorical(2, (B, n), dtype=torch.bool, device=dev),
            reached=Categorical(2, (B, n), dtype=torch.bool, device=dev),
            episode_collisions=Unbounded((B, n), dtype=torch.int64, device=dev),
            episode_reward=Unbounded((B, n), device=dev),
            episode_steps=Unbounded((B, n), dtype=torch.int64, device=dev),
            shape=(B, n),
        )
        self.observation_spec = Composite(
            agents=Composite(
                observation=Unbounded((B, n, self.obs_dim), device=dev),
                info=info,
                shape=(B, n),
            ),
            obstacles=Composite(position=Unbounded((B, M, 2), device=dev), shape=(B, M)),
            shape=(B,),
        )
        self.reward_spec = Composite(
            agents=Composite(reward=Unbounded((B, n, 1), device=dev), shape=(B, n)),
            shape=(B,),
        )
        done = Categorical(2, (B, 1), dtype=torch.bool, device=dev)
        self.done_spec = Composite(
            done=done, terminated=done.clone(), truncated=done.clone(), shape=(B,)
        )

    # ------------------------------------------------------------------ state
    def _init_state(self) -> None:
        B, n = self.num_envs, self.n_agents
        M = self.n_obstacles + self.n_moving_obstacles
        z = lambda *s, dtype=torch.float32: torch.zeros(*s, dtype=dtype, device=self.device)  # noqa: E731
        self._pos, self._heading, self._speed = z(B, n, 2), z(B, n), z(B, n)
        self._steering, self._target = z(B, n), z(B, n, 2)
        self._reached = z(B, n, dtype=torch.bool)
        self._collided = z(B, n, dtype=torch.bool)
        self._obstacles, self._obstacle_vel = z(B, M, 2), z(B, M, 2)
        self._step_count = z(B, dtype=torch.int64)
        self._ep_collisions = z(B, n, dtype=torch.int64)
        self._ep_reward = z(B, n)

    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            seed = int(torch.empty((), dtype=torch.int64).random_().item())
        self.rng = torch.Generator(device=self.device).manual_seed(int(seed))

    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(self.num_envs)
        if mask is None or bool(mask.all()):
            self._respawn(slice(None), self.num_envs)
        elif bool(mask.any()):
            idx = mask.nonzero().squeeze(-1)
            self._respawn(idx, idx.numel())
        return self._observe(
            reward=None,
            terminated=torch.zeros(self.num_envs, 1, dtype=torch.bool, device=self.device),
        )

    def _respawn(self, worlds, count: int) -> None:
        gen, dev = self.rng, self.device
        start, heading, target = sample_agents(
            count, self.n_agents, generator=gen, device=dev, **self._spawn
        )
        static = sample_obstacles(
            start, target, self.n_obstacles, on_path=self.obstacles_on_path,
            generator=gen, device=dev, **self._obstacle_spawn,
        )
        moving = sample_obstacles(
            start, target, self.n_moving_obstacles, on_path=False,
            generator=gen, device=dev, **self._obstacle_spawn,
        )
        angle = torch.rand(count, self.n_moving_obstacles, generator=gen, device=dev) * 2 * math.pi
        velocity = self.obstacle_speed * torch.stack((angle.cos(), angle.sin()), -1)
        self._pos[worlds] = start
        self._heading[worlds] = heading
        self._speed[worlds] = 0.0
        self._steering[worlds] = 0.0
        self._target[worlds] = target
        self._reached[worlds] = False
        self._collided[worlds] = False
        self._obstacles[worlds] = torch.cat((static, moving), dim=1)
        self._obstacle_vel[worlds] = torch.cat((torch.zeros_like(static), velocity), dim=1)
        self._step_count[worlds] = 0
        self._ep_collisions[worlds] = 0
        self._ep_reward[worlds] = 0.0

    # ------------------------------------------------------------------- step
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(("agents", "action"))
        speed, omega = self._decode(action)
        parked = self._reached
        speed = speed.masked_fill(parked, 0.0)
        omega = omega.masked_fill(parked, 0.0)
        previous_distance = (self._target - self._pos).norm(dim=-1)
        if self.kinematics == "unicycle":
            self._pos, self._heading = unicycle_step(self._pos, self._heading, speed, omega, self.dt)
        else:
            self._pos, self._heading, self._steering = bicycle_step(
                self._pos, self._heading, self._steering, speed, omega, self.dt,
                self.wheelbase, self.max_steering,
            )
        self._speed = speed
        self._move_obstacles()

        distance = (self._target - self._pos).norm(dim=-1)
        arrived = ~parked & (distance <= self.goal_radius)
        self._reached = parked | arrived
        obstacle_gap, agent_gap = self._gaps()
        self._collided = (obstacle_gap <= self.collision_distance) | (
            agent_gap <= self.agent_collision_distance
        )
        reward = agv_reward(
            distance=distance,
            previous_distance=previous_distance,
            arrived=arrived,
            parked=parked,
            collided=self._collided,
            nearest_body=torch.minimum(obstacle_gap, agent_gap),
            collision_distance=min(self.collision_distance, self.agent_collision_distance),
            weights=self.reward_weights,
        )
        self._step_count += 1
        self._ep_collisions += self._collided
        self._ep_reward += reward
        terminated = self._reached.all(dim=-1, keepdim=True)
        return self._observe(reward=reward, terminated=terminated)

    def _decode(self, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        if self.validate_actions:
            self._check_action(action)
        if self.continuous_actions:
            return action[..., 0], action[..., 1]
        if self.categorical_actions:
            command = self.action_table[action]
        else:
            command = action.to(self.action_table.dtype) @ self.action_table
        return command[..., 0], command[..., 1]

    def _check_action(self, action: torch.Tensor) -> None:
        n, A = self.n_agents, self.action_table.shape[0]
        B = self.num_envs
        if self.continuous_actions:
            expected = (B, n, 2)
            if tuple(action.shape) != expected or not action.is_floating_point():
                raise ValueError(
                    f"action of shape {tuple(action.shape)} and dtype {action.dtype}: expected "
                    f"a float tensor of shape {expected} (speed, angular velocity)"
                )
            if not torch.isfinite(action).all():
                raise ValueError("action contains NaN or infinite values: expected finite floats")
            spec = self.full_action_spec["agents", "action"]
            if not spec.is_in(action):
                raise ValueError(
                    f"action out of range: expected speed in [0, {self._max_speed}] and angular "
                    f"velocity in [-{self._max_angular_speed}, {self._max_angular_speed}], got "
                    f"speed in [{action[..., 0].min():.3g}, {action[..., 0].max():.3g}] and "
                    f"angular velocity in [{action[..., 1].min():.3g}, {action[..., 1].max():.3g}]"
                )
        elif self.categorical_actions:
            if tuple(action.shape) != (B, n) or action.is_floating_point() or action.dtype == torch.bool:
                raise ValueError(
                    f"action of shape {tuple(action.shape)} and dtype {action.dtype}: expected an "
                    f"integer tensor of shape {(B, n)} with values in [0, {A - 1}]"
                )
            if ((action < 0) | (action >= A)).any():
                raise ValueError(
                    f"action index out of range [{int(action.min())}, {int(action.max())}]: "
                    f"expected values in [0, {A - 1}]"
                )
        else:
            if tuple(action.shape) != (B, n, A) or action.is_complex():
                raise ValueError(
                    f"action of shape {tuple(action.shape)}: expected a one-hot tensor of shape "
                    f"{(B, n, A)}"
                )
            values = action.to(torch.float32)
            if not (((values == 0) | (values == 1)).all() and (values.sum(-1) == 1).all()):
                raise ValueError(
                    "action is not one-hot: expected exactly one 1 and zeros elsewhere in the "
                    f"last dimension (size {A}); NaN or soft probabilities are not accepted"
                )

    def _move_obstacles(self) -> None:
        if self.n_moving_obstacles == 0:
            return
        pos = self._obstacles + self._obstacle_vel * self.dt
        outside = pos.abs() > self.arena_size
        self._obstacle_vel = torch.where(outside, -self._obstacle_vel, self._obstacle_vel)
        limit = self.arena_size
        self._obstacles = torch.where(outside, pos.sign() * (2 * limit) - pos, pos)

    def _gaps(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Distance of each AGV to its nearest obstacle and nearest other AGV ``[B, n]``."""
        inf = torch.full(self._pos.shape[:2], math.inf, device=self.device)
        obstacle_gap = (
            torch.cdist(self._pos, self._obstacles).amin(-1) if self._obstacles.shape[1] else inf
        )
        if self.n_agents > 1:
            rel = self._pos[:, self._others] - self._pos.unsqueeze(2)  # [B, n, n-1, 2]
            agent_gap = rel.norm(dim=-1).amin(-1)
        else:
            agent_gap = inf
        return obstacle_gap, agent_gap

    def _observe(self, reward: torch.Tensor | None, terminated: torch.Tensor) -> TensorDictBase:
        B, n = self.num_envs, self.n_agents
        pos, cos_h, sin_h = self._pos, self._heading.cos(), self._heading.sin()
        own = [pos, cos_h.unsqueeze(-1), sin_h.unsqueeze(-1), self._speed.unsqueeze(-1)]
        if self.kinematics == "bicycle":
            own.append(self._steering.unsqueeze(-1))
        features = [torch.cat(own, -1)]

        def ego(rel: torch.Tensor) -> torch.Tensor:  # [B, n, K, 2] -> [B, n, 3K]
            local = to_ego_frame(rel, cos_h, sin_h)
            return torch.cat((local, rel.norm(dim=-1, keepdim=True)), -1).flatten(-2)

        to_target = (self._target - pos).unsqueeze(2)
        distance = to_target.squeeze(2).norm(dim=-1)
        features.append(ego(to_target))
        k = self.n_observed_obstacles
        if k:
            rel = self._obstacles.unsqueeze(1) - pos.unsqueeze(2)  # [B, n, M, 2]
            order = rel.norm(dim=-1).argsort(dim=-1)[..., :k]
            features.append(ego(rel.gather(2, order.unsqueeze(-1).expand(B, n, k, 2))))
        if n > 1:
            features.append(ego(self._pos[:, self._others] - pos.unsqueeze(2)))
        features.append(self._reached.unsqueeze(-1).to(pos.dtype))
        observation = torch.cat(features, -1)

        truncated = (self._step_count >= self.max_steps).unsqueeze(-1)
        steps = self._step_count.unsqueeze(-1).expand(B, n)
        info = TensorDict(
            position=pos.clone(),
            heading=self._heading.clone(),
            speed=self._speed.clone(),
            target=self._target.clone(),
            distance_to_target=distance,
            collided=self._collided.clone(),
            reached=self._reached.clone(),
            episode_collisions=self._ep_collisions.clone(),
            episode_reward=self._ep_reward.clone(),
            episode_steps=steps.clone(),
            batch_size=(B, n),
            device=self.device,
        )
        agents = TensorDict(observation=observation, info=info, batch_size=(B, n), device=self.device)
        if reward is not None:
            agents.set("reward", reward.unsqueeze(-1))
        out = TensorDict(
            agents=agents,
            obstacles=TensorDict(
                position=self._obstacles.clone(), batch_size=self._obstacles.shape[:2], device=self.device
            ),
            done=terminated | truncated,
            terminated=terminated,
            truncated=truncated,
            batch_size=(B,),
            device=self.device,
        )
        return out

    # --------------------------------------------------------------- helpers
    def state_snapshot(self, world: int = 0) -> dict[str, torch.Tensor]:
        """A copy of one world's state (positions, headings, targets, obstacles) for rendering."""
        return {
            "position": self._pos[world].clone(),
            "heading": self._heading[world].clone(),
            "target": self._target[world].clone(),
            "reached": self._reached[world].clone(),
            "obstacles": self._obstacles[world].clone(),
            "n_moving_obstacles": torch.tensor(self.n_moving_obstacles),
        }


def _check_int(name: str, value, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name}={value!r}: expected an integer >= {minimum}")


def _check_positive(name: str, value) -> None:
    if not (isinstance(value, (int, float)) and 0.0 < value < math.inf):
        raise ValueError(f"{name}={value!r}: expected a finite number > 0")
