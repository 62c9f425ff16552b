"""The AGV world as a batched multi-agent TorchRL environment."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import expand_right
from torchrl.data import Binary, Bounded, Categorical, Composite, OneHot, Unbounded
from torchrl.envs import EnvBase

from agv_torchrl.envs.dynamics import (
    KINEMATICS,
    bicycle_step,
    unicycle_step,
)
from agv_torchrl.envs.floor import Floor
from agv_torchrl.envs.info import INFO_KEYS, info_spec  # noqa: F401 (INFO_KEYS: re-exported)
from agv_torchrl.envs.layout import Layout, load_layout
from agv_torchrl.envs.rewards import RewardWeights, agv_reward
from agv_torchrl.envs.routes import Routes
from agv_torchrl.envs.scenario import sample_agents, sample_obstacles
from agv_torchrl.envs.shield import safe_action_mask_of
from agv_torchrl.envs.validation import (
    check_bool,
    check_categorical_action,
    check_continuous_action,
    check_int,
    check_positive,
    check_spawn_room,
    check_world_memory,
    checked_action_table,
    checked_device,
    decode_checked_one_hot,
)
from agv_torchrl.envs.vmas_compat import VmasCompatMixin
from agv_torchrl.envs.world import World

#: what a collision does to the AGV (``AGVEnv(collision_response=...)``)
COLLISION_RESPONSES = ("none", "stop", "terminate")
#: what the AGVs do (``AGVEnv(tasks=...)``)
TASKS = ("single", "lifelong")


#: per observed neighbour (layouts): ego x, ego y, distance, cos and sin of its
#: heading relative to the AGV's, its speed, and whether it is within the sensor's range
NEIGHBOUR_FEATURES = 7


class AGVEnv(VmasCompatMixin, EnvBase):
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
    the AGV's own world-frame position, heading (cos, sin) and speed (and
    steering angle for the bicycle); then, in the AGV's own frame (Eq. 2-6), the
    target (ego x, ego y, distance), the obstacles sorted by distance (ego x,
    ego y, distance each), the other AGVs in turn after it (``i + 1, i + 2, ...``
    mod ``n``; ego x, ego y, distance each), and whether the AGV is parked.
    ``docs/envs/agv.md`` has the table.

    **Rewards.** Eq. 7-12 as continuous functions: see
    :mod:`agv_torchrl.envs.rewards`. ``("agents", "reward")`` is ``[*B, n, 1]``.

    **Starting state.** Re-drawn at every reset: see
    :mod:`agv_torchrl.envs.scenario`.

    **Episode end.** ``terminated`` when every AGV has reached its target,
    ``truncated`` after ``max_steps`` steps. What a collision does is
    ``collision_response``: nothing (``"none"``, the paper), the AGV halts for the
    rest of the episode (``"stop"``), or the AGV's own episode ends (``"terminate"``);
    ``docs/envs/agv.md`` has the rules.

    Ground truth is written at every step under ``("agents", "info", key)`` for
    ``key`` in :data:`INFO_KEYS`, all ``float32`` as in VMAS (flags 1.0 / 0.0, counts
    as whole numbers: see :mod:`agv_torchrl.envs.info`), and obstacle positions under
    ``("obstacles", "position")`` ``[*B, n_obstacles + n_moving_obstacles, 2]``.
    These tensors are the env's own state, handed out without a copy (the env
    never writes them in place): clone them before modifying them in place.
    ``render(mode="rgb_array", env_index=0)`` and ``world.dt`` follow VMAS
    (:class:`~agv_torchrl.envs.vmas_compat.VmasCompatMixin`).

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
        min_target_distance: least start-to-target distance.
        max_target_distance: largest start-to-target distance.
        max_target_bearing: largest angle between the initial heading and the target.
        reach_margin: share of the episode a turn-then-drive path to the target may take.
        min_separation: least distance between starts and between targets
            (spawn rules: see :mod:`agv_torchrl.envs.scenario`).
        obstacle_clearance: least distance of an obstacle from starts and targets.
        obstacles_on_path: place static obstacles near the AGVs' straight paths.
        obstacle_speed: speed of moving obstacles (m/s).
        wheelbase: bicycle wheel base ``L_A``.
        max_steering: bicycle steering limit (rad).
        n_observed_obstacles: how many nearest obstacles each AGV sees
            (default: all).
        arrival_reward: bonus on reaching the target (Eq. 8).
        distance_weight: weight of the distance penalty (Eq. 9).
        pre_arrival_radius: distance at which the distance penalty saturates (Eq. 9).
        progress_weight: weight of the progress term (a departure from the paper).
        collision_penalty: penalty per step in collision (Eq. 11).
        collision_response: what a collision does to the AGV, one of
            :data:`COLLISION_RESPONSES`: ``"none"`` (it drives on; the paper),
            ``"stop"`` (it halts where it is for the rest of the episode, an obstacle
            to the others, and keeps its per-step distance penalty) or
            ``"terminate"`` (it halts and its own episode ends: no further reward,
            and ``("agents", "info", "stopped")`` marks it as the per-AGV end). With
            either of the last two a halted AGV's collision counts once, and its
            observation ends with a ``stopped`` flag.
        proximity_weight: weight of the pre-collision penalty (Eq. 12).
        pre_collision_radius: distance under which the pre-collision penalty
            applies (Eq. 12; see :class:`~agv_torchrl.envs.rewards.RewardWeights`).
        layout: the floor. ``None`` (default) is the open arena of the paper;
            otherwise a warehouse: a shipped layout's name
            (:data:`~agv_torchrl.envs.layout.LAYOUTS` or a shipped ``.map``), a path
            to a MovingAI ``.map`` file, or a :class:`~agv_torchrl.envs.layout.Layout`.
            With a layout the floor's edges are walls, its shelves are rectangular
            obstacles, AGVs start on distinct free slots, targets are goal slots at
            the stations, and the observation is the local one (target, range
            sensor, nearest AGVs) whose size does not grow with the fleet;
            ``arena_size`` and the target-distance rules do not apply
            (``docs/envs/warehouse.md``).
        tasks: ``"single"`` (one target per AGV; the episode ends as without a
            layout) or ``"lifelong"`` (needs a layout: on arrival an AGV gets its
            next goal, a pick station then a drop station, and counts a completed
            task at each drop; episodes last ``max_steps``).
        n_rays: range-sensor rays per AGV, evenly spaced around it (layouts only).
        sensor_range: how far rays and the nearest-AGV entries reach (m).
        n_neighbours: how many nearest AGVs each AGV observes (layouts only).
        station_radius: the free slots within this distance of a station are
            its goal slots (layouts only).
        clearance_horizon: ``H > 0`` adds a clearance reading per row of the
            action table to the observation (``observation_layout()["clearance"]``):
            the least free distance (distance minus the collision distance) to any
            obstacle, other AGV, shelf or wall over the next ``H`` steps if the AGV
            held that row (its arc under the env's own unicycle step; obstacles
            move at their velocity, other AGVs are taken where they are), read up
            to ``sensor_range``; ``<= 0`` means that row touches something within
            ``H`` steps. ``0`` (default): no reading. Discrete unicycle actions only.
        path_hint: (layouts only) add the next waypoint of the AGV's shortest
            route to its target to the observation (``observation_layout()["path"]``:
            ego x, ego y, distance), the route the warehouse planner follows
            (:class:`~agv_torchrl.envs.routes.Routes`: distance fields to every goal
            slot on the inflated grid, right-hand lanes, the farthest of the next 8
            cells in sight).
        terminate_on_completion: end the episode (``terminated``) once every AGV
            has reached its target; with ``False`` every episode lasts
            ``max_steps`` steps (parked AGVs wait), which keeps batched worlds in
            lockstep (the trainer uses this).
        action_mask: publish the safety shield's mask of collision-free actions as
            ``("agents", "action_mask")`` ``[*B, n, A]`` bool, for TorchRL's masked
            distributions and ``ActionMask`` transform (:mod:`agv_torchrl.envs.shield`;
            discrete actions only).
        validate_actions: check every action's shape, dtype, range and
            finiteness (costs a device sync per step).
        draw_ahead: partial resets (the worlds that end while others go on, as
            ``step_and_maybe_reset`` and TorchRL's collectors do them) take their
            new worlds from a batch of ``num_envs`` worlds drawn ahead, one draw
            per ``num_envs`` ended worlds instead of one per step, and their
            first observation is taken with that batch, so that a partial reset
            observes no world (the same entries, bit for bit); ``False``
            draws each partial reset's worlds when it happens (the order of
            draws of earlier versions). A full reset always draws every world, so
            lockstep episodes (the trainer's) are the same either way; seeds
            reproduce either way.
        device: torch device of the simulation.
        seed: seed of the env's own generator (``None``: drawn from torch).

    Examples:
        >>> from torchrl.envs.utils import check_env_specs
        >>> env = AGVEnv(num_envs=8, n_agents=2, seed=0)
        >>> check_env_specs(env)
        >>> td = env.rollout(25, break_when_any_done=False)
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
        collision_response: str = "none",
        proximity_weight: float = 1.0,
        pre_collision_radius: float = 0.15,
        layout: str | Path | Layout | None = None,
        tasks: str = "single",
        n_rays: int = 16,
        sensor_range: float = 1.0,
        n_neighbours: int = 4,
        station_radius: float = 0.35,
        clearance_horizon: int = 0,
        path_hint: bool = False,
        terminate_on_completion: bool = True,
        action_mask: bool = False,
        validate_actions: bool = True,
        draw_ahead: bool = True,
        device: torch.device | str | None = None,
        seed: int | None = None,
    ) -> None:
        device = checked_device(device)
        check_int("num_envs", num_envs, 1)
        check_int("n_agents", n_agents, 1)
        check_int("n_obstacles", n_obstacles, 0)
        check_int("n_moving_obstacles", n_moving_obstacles, 0)
        check_int("max_steps", max_steps, 1)
        check_int("n_rays", n_rays, 0)
        check_int("n_neighbours", n_neighbours, 0)
        check_int("clearance_horizon", clearance_horizon, 0)
        if seed is not None:
            check_int("seed", seed, 0)
        if n_observed_obstacles is not None:
            check_int("n_observed_obstacles", n_observed_obstacles, 0)
        for name, value in (
            ("continuous_actions", continuous_actions),
            ("categorical_actions", categorical_actions),
            ("obstacles_on_path", obstacles_on_path),
            ("path_hint", path_hint),
            ("terminate_on_completion", terminate_on_completion),
            ("action_mask", action_mask),
            ("validate_actions", validate_actions),
            ("draw_ahead", draw_ahead),
        ):
            check_bool(name, value)
        if tasks not in TASKS:
            raise ValueError(f"tasks={tasks!r}: expected one of {TASKS}")
        floor_layout = load_layout(layout)
        if floor_layout is None and tasks == "lifelong":
            raise ValueError(
                "tasks='lifelong' needs a layout: the tasks go between its pick and drop "
                "stations (e.g. layout='warehouse_small')"
            )
        if floor_layout is not None and n_moving_obstacles:
            raise ValueError(
                f"n_moving_obstacles={n_moving_obstacles!r} with layout={floor_layout.name!r}: "
                "moving obstacles bounce off the open arena's walls only; use 0 with a layout"
            )
        if kinematics not in KINEMATICS:
            raise ValueError(f"kinematics={kinematics!r}: expected one of {KINEMATICS}")
        if collision_response not in COLLISION_RESPONSES:
            raise ValueError(
                f"collision_response={collision_response!r}: expected one of {COLLISION_RESPONSES}"
            )
        if clearance_horizon and (continuous_actions or kinematics != "unicycle"):
            raise ValueError(
                f"clearance_horizon={clearance_horizon!r} reads the arcs of the action table's "
                f"rows under the unicycle model: it needs discrete actions and "
                f"kinematics='unicycle' (got continuous_actions={continuous_actions!r}, "
                f"kinematics={kinematics!r}); use clearance_horizon=0 (agv-train: "
                "env_rules=stop teacher=none, or env.clearance_horizon=0)"
            )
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
            ("max_target_distance", max_target_distance),
            ("reach_margin", reach_margin),
            ("wheelbase", wheelbase),
            ("max_steering", max_steering),
            ("max_target_bearing", max_target_bearing),
            ("sensor_range", sensor_range),
            ("station_radius", station_radius),
        ):
            check_positive(name, value)
        for name, value in (
            ("min_separation", min_separation),
            ("obstacle_clearance", obstacle_clearance),
            ("obstacle_speed", obstacle_speed),
        ):
            if not (0.0 <= value < math.inf):
                raise ValueError(f"{name}={value!r}: expected a finite value >= 0")
        if max_target_bearing > math.pi + 1e-4:  # pi as written to a few digits is pi
            raise ValueError(
                f"max_target_bearing={max_target_bearing!r}: expected at most pi (a bearing "
                "of the target from the initial heading, in radians)"
            )
        if floor_layout is None and goal_radius >= min_target_distance:
            raise ValueError(
                f"goal_radius={goal_radius!r}: expected < min_target_distance="
                f"{min_target_distance!r} (a target that close counts as reached at the start)"
            )
        if max_target_distance < min_target_distance:
            raise ValueError(
                f"max_target_distance={max_target_distance!r}: expected >= "
                f"min_target_distance={min_target_distance!r}"
            )
        check_spawn_room(arena_size, min_separation, min_target_distance)
        if pre_collision_radius <= max(collision_distance, agent_collision_distance):
            raise ValueError(
                f"pre_collision_radius={pre_collision_radius!r}: expected > the collision "
                f"distances ({collision_distance!r}, {agent_collision_distance!r})"
            )
        table, self._max_speed, self._max_angular_speed = checked_action_table(action_table)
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
        self.tasks = tasks
        self.n_rays = n_rays
        self.sensor_range = float(sensor_range)
        self.n_neighbours = n_neighbours
        self.clearance_horizon = clearance_horizon
        self.path_hint = bool(path_hint)
        self.floor = (
            None
            if floor_layout is None
            else Floor(
                floor_layout,
                clearance=1.5 * self.collision_distance,
                spacing=max(float(min_separation), 2 * self.agent_collision_distance),
                sensor_range=self.sensor_range,
                station_radius=float(station_radius),
                device=device,
            )
        )
        self.layout = floor_layout
        if self.path_hint and self.floor is None:
            raise ValueError(
                "path_hint=True follows routes on a layout's grid: build the env with layout=... "
                "(agv-train: env=warehouse_N), or path_hint=False"
            )
        self._routes = (
            Routes(self.floor, inflation=2 * self.collision_distance, device=device)
            if self.path_hint
            else None
        )
        if self.floor is not None:
            # drawn here so that a fleet the floor cannot hold fails now, naming it
            probe = torch.Generator(device=device).manual_seed(0)
            self.floor.draw_starts(1, n_agents + n_obstacles, probe)
            if tasks == "single":
                self.floor.draw_station_goals(1, n_agents, probe)
            # the rays' directions in the AGV's frame, evenly spaced from straight ahead
            self._ray_offsets = torch.arange(n_rays, device=device) * (2 * math.pi / max(n_rays, 1))
            own = torch.arange(n_agents, device=device).view(1, n_agents, 1)
            self._own_index = own.expand(num_envs, n_agents, n_neighbours)
            # the radii of the discs the rays meet: the obstacles, then the nearest AGVs
            self._ray_radii = torch.tensor(
                [self.collision_distance] * n_obstacles
                + [self.agent_collision_distance] * min(n_neighbours, n_agents - 1),
                device=device,
            )
        self.draw_ahead = bool(draw_ahead)
        # worlds drawn ahead, their first observation and its entries (see _take)
        self._ahead: dict[str, torch.Tensor] | None = None
        self._ahead_seen: dict[str, torch.Tensor] = {}
        self._ahead_keys: set = set()
        self._ahead_used = 0
        if action_mask and continuous_actions:
            raise ValueError(
                "action_mask=True with continuous_actions=True: the shield masks rows of the "
                "action table, which continuous actions do not use; turn one of them off "
                "(agv-train: env.action_mask=false, or env_rules=stop or env_rules=paper)"
            )
        self.action_mask = action_mask
        self.terminate_on_completion = terminate_on_completion
        self.collision_response = collision_response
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
            num_candidates=16,
        )
        self.obstacles_on_path = obstacles_on_path
        check_world_memory(num_envs, n_agents, self.obs_dim, n_bodies, device)
        # the other AGVs seen by AGV i, in turn after it (i + 1, i + 2, ... mod n): [n, n-1]
        idx = torch.arange(n_agents, device=device)
        self._others = (idx.unsqueeze(0) + idx[1:].unsqueeze(1)).T % n_agents
        self._make_specs()
        self._init_state()
        if seed is None:
            seed = int(torch.empty((), dtype=torch.int64, device="cpu").random_().item())
        self.set_seed(seed)

    # ------------------------------------------------------------------ specs
    @property
    def dt(self) -> float:
        """Integration step in seconds."""
        return self._dt

    @property
    def routes(self) -> Routes | None:
        """The :class:`~agv_torchrl.envs.routes.Routes` of the path hint (``None`` without it).

        :class:`~agv_torchrl.baselines.PlannerPolicy` follows these routes when
        its own would be the same, so that a step's waypoints are worked out
        once for the env and the planner (:meth:`Routes.waypoints_to
        <agv_torchrl.envs.routes.Routes.waypoints_to>`).
        """
        return self._routes

    @property
    def obs_dim(self) -> int:
        """Size of one AGV's observation vector."""
        return list(self.observation_layout().values())[-1].stop

    @property
    def render_options(self) -> dict[str, float | int]:
        """The scene geometry :func:`~agv_torchrl.envs.rendering.render_frames` draws.

        ``render_frames(rollout, **env.render_options)`` draws the env's own
        arena, targets and obstacles.

        Examples:
            >>> sorted(AGVEnv(num_envs=1).render_options)
            ['arena_size', 'collision_distance', 'goal_radius', 'n_moving_obstacles']
        """
        options = {
            "arena_size": self.arena_size,
            "goal_radius": self.goal_radius,
            "collision_distance": self.collision_distance,
            "n_moving_obstacles": self.n_moving_obstacles,
        }
        if self.layout is not None:
            options["layout"] = self.layout
        return options

    def observation_layout(self) -> dict[str, slice]:
        """Where each part of ``("agents", "observation")`` lies in its last dimension.

        Examples:
            >>> env = AGVEnv(n_agents=2, n_obstacles=2, n_moving_obstacles=1)
            >>> layout = env.observation_layout()
            >>> layout["target"], layout["obstacles"], layout["agents"], layout["parked"]
            (slice(5, 8, None), slice(8, 17, None), slice(17, 20, None), slice(20, 21, None))
        """
        own = 5 if self.kinematics == "unicycle" else 6
        if self.floor is None:
            sizes = {
                "own": own,
                "target": 3,
                "obstacles": 3 * self.n_observed_obstacles,
                "agents": 3 * (self.n_agents - 1),
                "parked": 1,
            }
        else:  # the local observation: nothing in it grows with the fleet
            sizes = {
                "own": own - 2,  # no world position: the same policy serves any layout
                "target": 3,
                "obstacles": 3 * self.n_observed_obstacles,
                "rays": self.n_rays,
                "neighbours": NEIGHBOUR_FEATURES * self.n_neighbours,
                **({"path": 3} if self.path_hint else {}),
                "carrying" if self.tasks == "lifelong" else "parked": 1,
            }
        if self.clearance_horizon:
            # before the flags: one reading per row of the action table
            flag_sizes = {k: sizes.pop(k) for k in ("parked", "carrying") if k in sizes}
            sizes["clearance"] = self.action_table.shape[0]
            sizes.update(flag_sizes)
        if self.collision_response != "none":
            sizes["stopped"] = 1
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
                self.action_table.shape[0],
                shape=(B, n, self.action_table.shape[0]),
                device=dev,
                dtype=torch.float32,
            )
        self.action_spec = Composite(agents=Composite(action=action, shape=(B, n)), shape=(B,))
        self.observation_spec = Composite(
            agents=Composite(
                observation=Unbounded((B, n, self.obs_dim), device=dev),
                info=info_spec(B, n, dev, tasks=self.floor is not None),
                shape=(B, n),
            ),
            obstacles=Composite(position=Unbounded((B, M, 2), device=dev), shape=(B, M)),
            shape=(B,),
        )
        if self.action_mask:
            A = self.action_table.shape[0]
            mask = Binary(A, shape=(B, n, A), device=dev, dtype=torch.bool)
            self.observation_spec["agents", "action_mask"] = mask
        if self.floor is not None:
            self.observation_spec["agents", "neighbour_index"] = Bounded(
                0, n - 1, shape=(B, n, self.n_neighbours), dtype=torch.int64, device=dev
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
        dev = self.device
        z = lambda *s, dtype=torch.float32: torch.zeros(*s, dtype=dtype, device=dev)  # noqa: E731
        self._world = World(
            pos=z(B, n, 2),
            heading=z(B, n),
            speed=z(B, n),
            steering=z(B, n),
            target=z(B, n, 2),
            reached=z(B, n, dtype=torch.bool),
            collided=z(B, n, dtype=torch.bool),
            stopped=z(B, n, dtype=torch.bool),
            obstacles=z(B, M, 2),
            obstacle_vel=z(B, M, 2),
            dt=self._dt,
            ep_steps=z(B, n),  # counters are float32, like every info entry
            ep_collisions=z(B, n),
            ep_reward=z(B, n),
            distance=z(B, n),
            station=z(B, n, dtype=torch.int64),
            pick=z(B, n, dtype=torch.int64),
            drop=z(B, n, dtype=torch.int64),
            stage=z(B, n, dtype=torch.bool),
            tasks_done=z(B, n),
            hit_static=z(B, n, dtype=torch.bool),
            ep_static=z(B, n),
            ep_stalls=z(B, n),
        )
        fleet = ("stage", "tasks_done", "hit_static", "ep_static", "ep_stalls")
        self._cleared = World.CLEARED + (fleet if self.floor is not None else ())
        # constants of the step, made once
        # collision distance of each body an AGV sees: the M obstacles, then the n - 1 AGVs
        self._body_radius = torch.tensor(
            [self.collision_distance] * M + [self.agent_collision_distance] * (n - 1),
            device=dev,
        )
        self._no_body = torch.full((B, n), math.inf, device=dev)
        self._no_collision = z(B, n, dtype=torch.bool)
        self._ones = torch.ones(B, n, device=dev)
        self._action_low = torch.tensor([0.0, -self._max_angular_speed], device=dev)
        self._action_high = torch.tensor([self._max_speed, self._max_angular_speed], device=dev)
        # the action table with a column of ones: one product decodes and sums a one-hot
        self._table_and_ones = torch.cat(
            (self.action_table, torch.ones(self.action_table.shape[0], 1, device=dev)), -1
        )
        # gather index of the observed bodies: target, obstacles (sorted), other AGVs
        self._target_index = torch.zeros(B, n, 1, dtype=torch.int64, device=dev)
        self._agent_index = torch.arange(1 + M, M + n, device=dev).expand(B, n, n - 1)
        self._sizes = (torch.Size([B]), torch.Size([B, n]), torch.Size([B, M]))
        if self.clearance_horizon:
            # each row's arc from the origin, heading 0, under the env's own step: [A, H]
            speed, omega = self.action_table.unbind(-1)
            at, heading, arc = torch.zeros(len(speed), 2, device=dev), torch.zeros_like(speed), []
            for _ in range(self.clearance_horizon):
                at, heading = unicycle_step(at, heading, speed, omega, self.dt)
                arc.append(torch.view_as_complex(at.contiguous()))
            self._arcs = torch.stack(arc, -1)
            self._steps_ahead = torch.arange(1, self.clearance_horizon + 1, device=dev) * self.dt

    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            seed = int(torch.empty((), dtype=torch.int64, device="cpu").random_().item())
        self.rng = torch.Generator(device=self.device).manual_seed(int(seed))
        self._ahead = None  # drawn from the previous stream

    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        self._respawn_where(mask)
        return self._observe_now()

    def maybe_reset(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Re-draws the worlds that are done and writes their first observation.

        The same result, entry for entry, as :meth:`EnvBase.maybe_reset
        <torchrl.envs.EnvBase.maybe_reset>` (which a collector's
        ``step_and_maybe_reset`` calls), without its generic merge of the reset
        worlds into ``tensordict`` (a ``torch.where`` per entry): the worlds
        that are not done have not changed since their step, so the observation
        of every world, taken now, is the merged one. With ``draw_ahead`` the
        re-drawn worlds' first observation was taken when they were drawn, so
        only their rows are written (:meth:`_write_drawn_observation`). Entries
        this env does not write (the action, a policy's outputs) are zeroed in
        the worlds that reset, as TorchRL's merge pads them (kept as they are
        when every world resets).
        """
        done = tensordict.get("done", None)
        if done is None or tuple(done.shape) != (self.num_envs, 1):
            return super().maybe_reset(tensordict)
        ended = done.reshape(self.num_envs)
        # the one host round trip of a step on a GPU: how many worlds ended, and which
        worlds = ended.nonzero().squeeze(-1)
        count = worlds.numel()
        if count == 0:
            return tensordict
        if count == self.num_envs:
            self._respawn(None, self.num_envs)
            return tensordict.update(self._observe_now())
        start = self._respawn(worlds, count)
        if start is not None and self._write_drawn_observation(tensordict, worlds, start):
            return tensordict
        fresh = self._observe_now()
        written = set(fresh.keys(True, True))
        for key in tensordict.keys(True, True):
            if key not in written:
                value = tensordict.get(key)
                tensordict.set(key, value.masked_fill(expand_right(ended, value.shape), 0))
        return tensordict.update(fresh)

    def _write_drawn_observation(
        self, tensordict: TensorDictBase, worlds: torch.Tensor, start: int
    ) -> bool:
        """Writes the first observation of the re-drawn ``worlds`` into ``tensordict``.

        Their observation was taken when their batch was drawn ahead (rows
        ``start:start + len(worlds)`` of it); the other worlds keep the
        observation ``tensordict`` holds from their step, which is their
        current one. The other entries (the infos, the obstacles, the flags)
        come from the state as a step's do. Entries this env does not write
        are zeroed in ``worlds``. ``False`` (nothing written) if
        ``tensordict`` lacks one of the AGVs' observed entries: the caller
        then observes every world.
        """
        rows, index = slice(start, start + worlds.numel()), (worlds,)
        agents = tensordict.get("agents", None)
        seen = {}
        for key, drawn in self._ahead_seen.items():
            current = None if agents is None else agents.get(key, None)
            if current is None:
                return False
            seen[key] = current.index_put(index, drawn[rows])
        terminated = torch.zeros(self.num_envs, 1, dtype=torch.bool, device=self.device)
        fresh = self._assemble(seen, reward=None, terminated=terminated)
        written = self._ahead_keys
        for key, value in list(tensordict.items(True, True)):
            if key not in written:
                tensordict.set(key, value.index_fill(0, worlds, 0))
        tensordict.update(fresh)
        return True

    def _respawn_where(self, mask: torch.Tensor | None) -> None:
        """Re-draws the worlds where ``mask`` (``[B, 1]`` or ``[B]``) is true; all if ``None``."""
        if mask is None:
            self._respawn(None, self.num_envs)
            return
        worlds = mask.reshape(self.num_envs).nonzero().squeeze(-1)
        if worlds.numel() == self.num_envs:
            self._respawn(None, self.num_envs)
        elif worlds.numel():
            self._respawn(worlds, worlds.numel())

    def _observe_now(self) -> TensorDictBase:
        """The observation of the current state, as a reset returns it."""
        rel, dist = self._relative()
        # a new tensor each time: the tensordicts hand their entries out as they are
        terminated = torch.zeros(self.num_envs, 1, dtype=torch.bool, device=self.device)
        return self._observe(rel, dist, reward=None, terminated=terminated)

    def _respawn(self, worlds: torch.Tensor | None, count: int) -> int | None:
        """Re-draws the worlds ``worlds`` (a ``[count]`` index; ``None``: all of them).

        Returns the first row of the worlds drawn ahead that they took (see
        :meth:`_take`), ``None`` if they were drawn now.
        """
        w = self._world
        start = None
        if worlds is None or not self.draw_ahead:
            drawn = self._draw(count)
        else:
            drawn, start = self._take(count)
        for name, value in drawn.items():  # out of place: see World
            current = getattr(w, name)
            setattr(w, name, value if worlds is None else current.index_put((worlds,), value))
        for name in self._cleared:
            current = getattr(w, name)
            cleared = (
                torch.zeros_like(current) if worlds is None else current.index_fill(0, worlds, 0)
            )
            setattr(w, name, cleared)
        return start

    def _take(self, count: int) -> tuple[dict[str, torch.Tensor], int]:
        """``count`` new worlds from the ones drawn ahead (a new batch when they run out).

        Returns their state (the drawn entries and their distance to the
        target) and their first row in the batch drawn ahead, whose first
        observation (``_ahead_seen``) was taken with it.
        """
        if self._ahead is None or self._ahead_used + count > self.num_envs:
            self._draw_ahead()
        start, self._ahead_used = self._ahead_used, self._ahead_used + count
        taken = {name: value[start : start + count] for name, value in self._ahead.items()}
        return taken, start

    def _draw_ahead(self) -> None:
        """Draws ``num_envs`` worlds ahead and takes their first observation, all at once."""
        drawn = self._draw(self.num_envs)
        live = self._world
        cleared = {name: torch.zeros_like(getattr(live, name)) for name in self._cleared}
        self._world = dataclasses.replace(live, **drawn, **cleared)
        try:
            first = self._observe_now()
            drawn["distance"] = self._world.distance
        finally:
            self._world = live
        self._ahead, self._ahead_used = drawn, 0
        self._ahead_seen = {key: value for key, value in first["agents"].items() if key != "info"}
        self._ahead_keys = set(first.keys(True, True))

    def _draw(self, count: int) -> dict[str, torch.Tensor]:
        """Draws ``count`` worlds: the AGVs' poses and targets, the obstacles."""
        if self.floor is not None:
            return self._draw_on_floor(count)
        gen, dev = self.rng, self.device
        start, heading, target = sample_agents(
            count, self.n_agents, generator=gen, device=dev, **self._spawn
        )
        static = sample_obstacles(
            start,
            target,
            self.n_obstacles,
            on_path=self.obstacles_on_path,
            generator=gen,
            device=dev,
            **self._obstacle_spawn,
        )
        moving = sample_obstacles(
            start,
            target,
            self.n_moving_obstacles,
            on_path=False,
            generator=gen,
            device=dev,
            **self._obstacle_spawn,
        )
        angle = torch.rand(count, self.n_moving_obstacles, generator=gen, device=dev) * 2 * math.pi
        velocity = self.obstacle_speed * torch.stack((angle.cos(), angle.sin()), -1)
        return {
            "pos": start,
            "heading": heading,
            "target": target,
            "obstacles": torch.cat((static, moving), dim=1),
            "obstacle_vel": torch.cat((torch.zeros_like(static), velocity), dim=1),
        }

    def _draw_on_floor(self, count: int) -> dict[str, torch.Tensor]:
        """Draws ``count`` worlds of a layout: starts and obstacles on free slots, station goals."""
        gen, dev, floor, n = self.rng, self.device, self.floor, self.n_agents
        points = floor.draw_starts(count, n + self.n_obstacles, gen)
        start, static = points[:, :n], points[:, n:]
        heading = (torch.rand(count, n, generator=gen, device=dev) * 2 - 1) * math.pi
        if self.tasks == "single":
            target, station = floor.draw_station_goals(count, n, gen)
            pick = drop = station
        else:
            pick = torch.randint(0, floor.n_pick, (count, n), generator=gen, device=dev)
            drop = torch.randint(
                floor.n_pick, floor.n_stations, (count, n), generator=gen, device=dev
            )
            station = pick
            target = floor.goal_at(pick, torch.rand(count, n, generator=gen, device=dev))
        return {
            "pos": start,
            "heading": heading,
            "target": target,
            "obstacles": static,
            "obstacle_vel": torch.zeros_like(static),
            "station": station,
            "pick": pick,
            "drop": drop,
        }

    def _next_tasks(self, arrived: torch.Tensor) -> None:
        """Lifelong tasks: an AGV that arrived at a pick goes to its drop; at a drop, to a new task."""
        w, floor, gen, dev = self._world, self.floor, self.rng, self.device
        shape = w.stage.shape
        finished = arrived & w.stage
        w.tasks_done = w.tasks_done + finished
        new_pick = torch.randint(0, floor.n_pick, shape, generator=gen, device=dev)
        new_drop = torch.randint(floor.n_pick, floor.n_stations, shape, generator=gen, device=dev)
        w.pick = torch.where(finished, new_pick, w.pick)
        w.drop = torch.where(finished, new_drop, w.drop)
        w.stage = w.stage ^ arrived
        w.station = torch.where(w.stage, w.drop, w.pick)
        goal = floor.goal_at(w.station, torch.rand(shape, generator=gen, device=dev))
        w.target = torch.where(arrived.unsqueeze(-1), goal, w.target)

    # ------------------------------------------------------------------- step
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        w = self._world
        parked, stopped = w.reached, w.stopped
        halted = parked | stopped if self.collision_response != "none" else parked
        command = self._decode(tensordict.get(("agents", "action")))
        speed, omega = command.masked_fill(halted.unsqueeze(-1), 0.0).unbind(-1)
        if self.kinematics == "unicycle":
            w.pos, w.heading = unicycle_step(w.pos, w.heading, speed, omega, self.dt)
        else:
            w.pos, w.heading, w.steering = bicycle_step(
                w.pos,
                w.heading,
                w.steering,
                speed,
                omega,
                self.dt,
                self.wheelbase,
                self.max_steering,
            )
        w.speed = speed
        self._move_obstacles()

        rel, dist = self._relative()
        distance = dist[..., 0]
        arrived = (distance <= self.goal_radius) & ~parked
        lifelong = self.tasks == "lifelong"
        if lifelong:  # nothing parks: an arrival hands the AGV its next goal (below)
            arrived = arrived & ~stopped
        else:
            w.reached = parked | arrived
        if dist.shape[-1] > 1:
            gaps = dist[..., 1:]  # to every obstacle and every other AGV
            w.collided = (gaps <= self._body_radius).any(-1)
            nearest_body = gaps.amin(-1)
        else:  # nothing to collide with: one AGV and no obstacles
            w.collided, nearest_body = self._no_collision, self._no_body
        if self.floor is not None:  # shelves and walls: the distance to their surface
            static = self.floor.static_gap(w.pos)
            hit_static = static <= self.collision_distance
            if dist.shape[-1] > 1 and self.n_obstacles:
                hit_static = hit_static | (
                    gaps[..., : self.n_obstacles] <= self.collision_distance
                ).any(-1)
            w.collided = w.collided | hit_static
            nearest_body = torch.minimum(nearest_body, static)
        if self.collision_response != "none":
            # a halted AGV's collision counts once; an arrival wins over a collision
            w.collided = w.collided & ~stopped
            w.stopped = stopped | (w.collided & ~w.reached)
        reward = agv_reward(
            distance=distance,
            previous_distance=w.distance,
            arrived=arrived,
            # a terminated AGV gets no further reward; a stopped one keeps its penalties
            parked=parked | stopped if self.collision_response == "terminate" else parked,
            collided=w.collided,
            nearest_body=nearest_body,
            collision_distance=min(self.collision_distance, self.agent_collision_distance),
            weights=self.reward_weights,
        )
        w.ep_steps = w.ep_steps + 1
        w.ep_collisions = w.ep_collisions + w.collided
        w.ep_reward = w.ep_reward + reward
        if self.floor is not None:
            w.hit_static = w.collided & hit_static
            w.ep_static = w.ep_static + w.hit_static
            # stalled: no forward motion while holding a task (parked AGVs hold none)
            w.ep_stalls = w.ep_stalls + ((speed == 0) & ~w.reached)
        if lifelong:
            self._next_tasks(arrived)
            rel, dist = self._relative()  # to the new goals
        ended = w.reached | w.stopped if self.collision_response == "terminate" else w.reached
        terminated = ended.all(dim=-1, keepdim=True)
        if not self.terminate_on_completion:
            terminated = torch.zeros_like(terminated)
        return self._observe(rel, dist, reward=reward, terminated=terminated)

    def _decode(self, action: torch.Tensor) -> torch.Tensor:
        """The ``[B, n, 2]`` (speed, angular velocity) command of an action."""
        table = self.action_table
        shape = (self.num_envs, self.n_agents)
        if action is None:
            spec = self.full_action_spec["agents", "action"]
            raise KeyError(
                "the step's tensordict has no ('agents', 'action') entry: expected a "
                f"{spec.dtype} tensor of shape {tuple(spec.shape)} (a policy writes it, or "
                "env.rand_action(td))"
            )
        if self.continuous_actions:
            if self.validate_actions:
                check_continuous_action(action, shape, low=self._action_low, high=self._action_high)
            return action.to(table.dtype)
        if self.categorical_actions:
            if self.validate_actions:
                check_categorical_action(action, shape, table.shape[0])
            return table[action]
        if self.validate_actions:
            return decode_checked_one_hot(action, shape, self._table_and_ones)
        return action.to(table.dtype) @ table

    def _move_obstacles(self) -> None:
        if self.n_moving_obstacles == 0:
            return
        w, limit = self._world, self.arena_size
        pos = w.obstacles + w.obstacle_vel * self.dt
        # a position that left the arena is mirrored back in, and that velocity flips
        folded = 2 * pos.clamp(-limit, limit) - pos
        w.obstacle_vel = torch.where(folded != pos, -w.obstacle_vel, w.obstacle_vel)
        w.obstacles = folded

    def _relative(self) -> tuple[torch.Tensor, torch.Tensor]:
        """Offsets from each AGV as complex numbers ``[B, n, K]``, and their lengths.

        ``K = 1 + M + (n - 1)``: the AGV's target, the ``M`` obstacles in index
        order, then the other AGVs in turn after it (``i + 1, i + 2, ...`` mod
        ``n``). ``x + iy`` keeps both coordinates in one element, so that a
        rotation is one product.
        """
        B, n, w = self.num_envs, self.n_agents, self._world
        pos = torch.view_as_complex(w.pos)
        points = [torch.view_as_complex(w.target).unsqueeze(2)]
        if w.obstacles.shape[1]:
            points.append(torch.view_as_complex(w.obstacles).unsqueeze(1).expand(B, n, -1))
        if n > 1:
            points.append(pos[:, self._others])
        rel = torch.cat(points, 2) - pos.unsqueeze(2)
        return rel, (rel * rel.conj()).real.sqrt()

    def _local_view(
        self, rel: torch.Tensor, dist: torch.Tensor, unit: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The target, obstacles, rays and nearest AGVs of the local observation ``[B, n, *]``.

        Also returns the nearest AGVs' indices ``[B, n, n_neighbours]`` (the AGV's
        own index in the slots that hold no AGV).
        """
        w, M, k = self._world, self._world.obstacles.shape[1], self.n_observed_obstacles
        B, n = self.num_envs, self.n_agents
        turn = unit.conj().unsqueeze(-1)  # rotates world offsets into each AGV's frame
        parts = []
        index = [self._target_index]
        if M:  # the k nearest obstacles, nearest first
            index.append(dist[..., 1 : 1 + M].argsort(dim=-1)[..., :k] + 1)
        index = torch.cat(index, -1)
        seen = rel.gather(-1, index) * turn
        parts.append(torch.stack((seen.real, seen.imag, dist.gather(-1, index)), -1).flatten(2))
        discs = [torch.view_as_real(rel[..., 1 : 1 + M] + torch.view_as_complex(w.pos)[..., None])]
        kk = min(self.n_neighbours, n - 1)
        neighbours = torch.zeros(B, n, NEIGHBOUR_FEATURES * self.n_neighbours, device=self.device)
        neighbour_index = self._own_index.clone()
        if kk:
            d, j = dist[..., 1 + M :].topk(kk, dim=-1, largest=False)  # [B, n, kk]
            near = rel[..., 1 + M :].gather(-1, j)
            other = self._others.expand(B, n, n - 1).gather(-1, j).flatten(1)  # [B, n * kk]
            relative = torch.polar(
                torch.ones_like(d), w.heading.gather(1, other).view(B, n, kk) - w.heading[..., None]
            )
            speed = w.speed.gather(1, other).view(B, n, kk)
            present = (d <= self.sensor_range).to(d.dtype)
            local = near * turn
            feats = torch.stack(
                (
                    local.real,
                    local.imag,
                    d,
                    relative.real,
                    relative.imag,
                    speed,
                    torch.ones_like(d),
                ),
                -1,
            ) * present.unsqueeze(-1)
            neighbours[..., : NEIGHBOUR_FEATURES * kk] = feats.flatten(2)
            neighbour_index[..., :kk] = other.view(B, n, kk)
            discs.append(torch.view_as_real(near + torch.view_as_complex(w.pos)[..., None]))
        if self.n_rays:
            angles = w.heading.unsqueeze(-1) + self._ray_offsets
            parts.append(
                self.floor.rays(
                    w.pos,
                    angles,
                    max_range=self.sensor_range,
                    discs=torch.cat(discs, -2),
                    radius=self._ray_radii,
                )
            )
        parts.append(neighbours)
        if self._routes is not None:  # the next waypoint of the route to the target
            point = self._routes.waypoints_to(w.pos, w.target)
            ahead = torch.view_as_complex((point - w.pos).contiguous()) * turn.squeeze(-1)
            parts.append(torch.stack((ahead.real, ahead.imag, ahead.abs()), -1))
        return torch.cat(parts, -1), neighbour_index

    def _clearance(self, unit: torch.Tensor) -> torch.Tensor:
        """Each AGV's least free distance along each row's arc over the horizon ``[B, n, A]``."""
        w, n = self._world, self.n_agents
        # the arcs placed at each AGV's pose, as complex points: [B, n, A, H]
        arcs = torch.view_as_complex(w.pos)[..., None, None] + self._arcs * unit[..., None, None]
        free = torch.full(arcs.shape[:-1], self.sensor_range, device=self.device)
        if w.obstacles.shape[1]:
            # obstacles where their velocity takes them at each step: [B, M, H]
            ahead = (
                torch.view_as_complex(w.obstacles)[..., None]
                + torch.view_as_complex(w.obstacle_vel)[..., None] * self._steps_ahead
            )
            gap = (arcs[:, :, :, None] - ahead[:, None, None]).abs()  # [B, n, A, M, H]
            gap = gap.amin(-1) - self.collision_distance
            free = torch.minimum(free, gap.amin(-1))
        if n > 1:
            others = torch.view_as_complex(w.pos)[:, self._others]  # [B, n, n - 1]
            gap = (arcs[..., None] - others[:, :, None, None]).abs()  # [B, n, A, H, n - 1]
            free = torch.minimum(free, gap.amin((-2, -1)) - self.agent_collision_distance)
        if self.floor is not None:
            static = self.floor.static_gap(torch.view_as_real(arcs))  # [B, n, A, H]
            free = torch.minimum(free, static.amin(-1) - self.collision_distance)
        return free

    def _observe(
        self,
        rel: torch.Tensor,
        dist: torch.Tensor,
        *,
        reward: torch.Tensor | None,
        terminated: torch.Tensor,
    ) -> TensorDictBase:
        w = self._world
        M, k = w.obstacles.shape[1], self.n_observed_obstacles
        unit = torch.polar(self._ones, w.heading)  # cos + i sin of the heading
        own = [w.pos, torch.view_as_real(unit), w.speed.unsqueeze(-1)]
        if self.kinematics == "bicycle":
            own.append(w.steering.unsqueeze(-1))
        parked = w.reached.unsqueeze(-1).to(w.pos.dtype)
        if self.floor is None:
            seen_rel, seen_dist = rel, dist
            if M > 1 or k < M:  # the k nearest obstacles, nearest first
                order = dist[..., 1 : 1 + M].argsort(dim=-1)[..., :k] + 1
                index = torch.cat((self._target_index, order, self._agent_index), -1)
                seen_rel, seen_dist = rel.gather(-1, index), dist.gather(-1, index)
            # rotating by -heading (Eq. 2, 4 and 6) is a product with conj(unit)
            local = seen_rel * unit.conj().unsqueeze(-1)
            bodies = torch.stack((local.real, local.imag, seen_dist), -1).flatten(2)
            flags = [parked]
        else:
            own = own[1:]  # no world position
            bodies, neighbour_index = self._local_view(rel, dist, unit)
            flags = [w.stage.unsqueeze(-1).to(parked.dtype) if self.tasks == "lifelong" else parked]
        if self.clearance_horizon:
            bodies = torch.cat((bodies, self._clearance(unit)), -1)
        if self.collision_response != "none":
            flags.append(w.stopped.unsqueeze(-1).to(parked.dtype))
        w.distance = dist[..., 0]
        seen = {"observation": torch.cat((*own, bodies, *flags), -1)}
        if self.floor is not None:
            seen["neighbour_index"] = neighbour_index
        if self.action_mask:
            seen["action_mask"] = safe_action_mask_of(self)
        return self._assemble(seen, reward=reward, terminated=terminated)

    def _assemble(
        self,
        seen: dict[str, torch.Tensor],
        *,
        reward: torch.Tensor | None,
        terminated: torch.Tensor,
    ) -> TensorDictBase:
        """The output tensordict: the AGVs' entries ``seen`` (observation, ...), the state, flags."""
        w = self._world
        world_size, agent_size, obstacle_size = self._sizes
        parked = w.reached.unsqueeze(-1).to(w.pos.dtype)
        # the state tensors go out as they are (see World); the tensordicts are
        # assembled without re-validation, their shapes being fixed by construction
        new, dev = TensorDict._new_unsafe, self.device
        info = new(
            {
                "position": w.pos,
                "heading": w.heading,
                "speed": w.speed,
                "target": w.target,
                "distance_to_target": w.distance,
                "collided": w.collided.to(parked.dtype),  # flags as 1.0 / 0.0 (see info.py)
                "reached": parked.squeeze(-1),
                "stopped": w.stopped.to(parked.dtype),
                "episode_collisions": w.ep_collisions,
                "episode_reward": w.ep_reward,
                "episode_steps": w.ep_steps,
                **(
                    {
                        "tasks_completed": w.tasks_done,
                        "task_stage": w.stage.to(parked.dtype),
                        "station": w.station.to(parked.dtype),
                        "collided_static": w.hit_static.to(parked.dtype),
                        "episode_static_collisions": w.ep_static,
                        "episode_stalls": w.ep_stalls,
                    }
                    if self.floor is not None
                    else {}
                ),
            },
            batch_size=agent_size,
            device=dev,
        )
        agents = {**seen, "info": info}
        if reward is not None:
            agents["reward"] = reward.unsqueeze(-1)
        truncated = w.ep_steps[:, :1] >= self.max_steps
        return new(
            {
                "agents": new(agents, batch_size=agent_size, device=dev),
                "obstacles": new({"position": w.obstacles}, batch_size=obstacle_size, device=dev),
                "done": terminated | truncated,
                "terminated": terminated,
                "truncated": truncated,
            },
            batch_size=world_size,
            device=dev,
        )
