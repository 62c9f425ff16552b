"""A scripted controller in the spirit of the artificial potential field.

It is a small dynamic-window controller with tangent detours: a target hidden
behind obstacles or AGVs is replaced by the tangent point that passes them (a
cluster of overlapping bodies is passed as a whole, on the side of the smaller
turn), then for every AGV it rolls each row of the action table forward for
``horizon`` steps (a constant arc, in the AGV's own frame), scores the arc and
takes the first step of the best one:

.. code-block:: text

    score(a) = min_{h free} [ h dt + d_h / v_max + |b_h| / omega_max ]   (time-to-go)
             + repulsion_weight * sum_j relu(R - o_j) ** 2 / (R - c) ** 2

where ``d_h``, ``b_h`` are the distance and bearing of the target after ``h``
steps, the minimum runs over the arc's prefix that keeps ``c + safety_margin``
from every body, ``o_j`` is the distance after the first step to obstacle or AGV
``j`` (bodies are assumed still), ``R`` the influence radius and ``c`` the
collision distance. An arc blocked at its first step scores
``collision_weight`` plus its repulsion, a last resort.
It reads only the ego-frame observation, like a learned decentralised policy. In
a warehouse world (``AGVEnv(layout=...)``, the local observation) the bodies are
the observed obstacles, the nearest AGVs within the sensor's range and the
points where the range sensor's rays meet something (shelves and walls
included); it knows no map, so aisles can trap it where the way to the target
leads around a shelf (:class:`~agv_torchrl.baselines.planner.PlannerPolicy`
plans on the layout's grid instead).
"""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

from agv_torchrl.envs.agv_env import AGVEnv


class PotentialFieldPolicy(TensorDictModuleBase):
    """Greedy time-to-go controller with obstacle and AGV repulsion.

    Args:
        env: the :class:`~agv_torchrl.envs.AGVEnv` whose action table, timing and
            observation layout the policy uses (discrete-action envs only).
        horizon: number of steps each action's arc is rolled forward.
        influence_radius: distance under which obstacles and AGVs repel.
        repulsion_weight: weight of the repulsive term.
        collision_weight: penalty of an action whose next position is within
            ``collision_distance + safety_margin`` of a body.
        safety_margin: extra distance kept from bodies.
        observation_key: where the observation is read.
        action_key: where the action is written.

    Examples:
        >>> from agv_torchrl.envs import AGVEnv
        >>> from agv_torchrl.envs.metrics import episode_metrics
        >>> env = AGVEnv(num_envs=64, seed=0)
        >>> td = env.rollout(25, PotentialFieldPolicy(env), break_when_any_done=False)
        >>> bool(episode_metrics(td)["coverage"].mean() > 0.9)
        True
    """

    def __init__(
        self,
        env: AGVEnv,
        *,
        horizon: int = 6,
        influence_radius: float = 0.15,
        repulsion_weight: float = 0.1,
        collision_weight: float = 10.0,
        safety_margin: float = 0.01,
        observation_key: NestedKey = ("agents", "observation"),
        action_key: NestedKey = ("agents", "action"),
    ) -> None:
        super().__init__()
        if env.continuous_actions:
            raise ValueError("continuous_actions=True: PotentialFieldPolicy picks table rows")
        if influence_radius <= env.collision_distance:
            raise ValueError(
                f"influence_radius={influence_radius!r}: expected > collision_distance "
                f"({env.collision_distance})"
            )
        self.in_keys = [observation_key]
        self.out_keys = [action_key]
        self.register_buffer("table", env.action_table.clone())
        self.dt = env.dt
        self.layout = env.observation_layout()
        self.local = env.floor is not None
        if self.local:
            self.register_buffer("ray_offsets", env._ray_offsets.clone())
            self.sensor_range = env.sensor_range
        self.categorical = env.categorical_actions
        self.collision_distance = min(env.collision_distance, env.agent_collision_distance)
        self.max_speed = float(env.action_table[:, 0].max())
        self.max_angular_speed = float(env.action_table[:, 1].abs().max())
        self.influence_radius = influence_radius
        self.repulsion_weight = repulsion_weight
        self.collision_weight = collision_weight
        self.safety_margin = safety_margin
        if horizon < 1:
            raise ValueError(f"horizon={horizon!r}: expected an integer >= 1")
        points, headings = self._arcs(horizon)
        self.register_buffer("arc_points", points)
        self.register_buffer("arc_headings", headings)

    def _arcs(self, horizon: int) -> tuple[torch.Tensor, torch.Tensor]:
        """Ego-frame positions ``[A, H, 2]`` and headings ``[A, H]`` along each action's arc."""
        speed, omega = self.table[:, 0], self.table[:, 1]
        points, headings = [], []
        pos = torch.zeros(self.table.shape[0], 2, device=self.table.device)
        heading = torch.zeros(self.table.shape[0], device=self.table.device)
        for _ in range(horizon):  # the same Euler step as the env
            pos = pos + (speed * self.dt).unsqueeze(-1) * torch.stack(
                (heading.cos(), heading.sin()), -1
            )
            heading = heading + omega * self.dt
            points.append(pos)
            headings.append(heading)
        return torch.stack(points, 1), torch.stack(headings, 1)

    def _detour(self, target: torch.Tensor, bodies: torch.Tensor) -> torch.Tensor:
        """Replaces a target hidden behind bodies by the tangent point that passes them.

        Each body nearer than the target blocks the bearings within
        ``asin(keep_out / distance)`` of its own (``keep_out = collision_distance
        + 2 safety_margin``). Starting from the target's bearing, the blocked
        intervals are swept to the left and to the right, chaining overlapping
        ones, so that a cluster of bodies is passed as a whole; the side with the
        smaller turn wins, and the goal becomes the tangent point of the body
        that bounds the sweep on that side.
        """
        keep_out = self.collision_distance + 2 * self.safety_margin
        goal_bearing = torch.atan2(target[..., 1], target[..., 0])  # [..., n]
        goal_distance = target.norm(dim=-1)
        body_distance = bodies.norm(dim=-1)  # [..., n, K]
        body_bearing = torch.atan2(bodies[..., 1], bodies[..., 0])
        half = torch.asin((keep_out / body_distance.clamp_min(1e-6)).clamp(max=1.0))
        tangent = (body_distance**2 - keep_out**2).clamp_min(0).sqrt().clamp_min(2 * keep_out)
        offset = body_bearing - goal_bearing.unsqueeze(-1)
        offset = torch.atan2(offset.sin(), offset.cos())  # bearing relative to the goal
        ahead = body_distance < goal_distance.unsqueeze(-1)
        low = (offset - half).masked_fill(~ahead, math.inf)
        high = (offset + half).masked_fill(~ahead, -math.inf)
        zero = torch.zeros_like(goal_bearing)
        left, right = zero, zero  # the sweeps, relative to the goal bearing
        left_distance, right_distance = goal_distance, goal_distance
        for _ in range(bodies.shape[-2]):  # each pass can only chain one more body
            inside = (low <= left.unsqueeze(-1)) & (left.unsqueeze(-1) <= high)
            bound, body = high.masked_fill(~inside, -math.inf).max(-1)
            moved = bound > left
            left = torch.where(moved, bound, left)
            left_distance = torch.where(
                moved, tangent.gather(-1, body.unsqueeze(-1)).squeeze(-1), left_distance
            )
            inside = (low <= right.unsqueeze(-1)) & (right.unsqueeze(-1) <= high)
            bound, body = low.masked_fill(~inside, math.inf).min(-1)
            moved = bound < right
            right = torch.where(moved, bound, right)
            right_distance = torch.where(
                moved, tangent.gather(-1, body.unsqueeze(-1)).squeeze(-1), right_distance
            )
        go_left = left.abs() <= right.abs()
        bearing = goal_bearing + torch.where(go_left, left, right)
        distance = torch.where(go_left, left_distance, right_distance)
        return distance.unsqueeze(-1) * torch.stack((bearing.cos(), bearing.sin()), -1)

    def _local_bodies(self, obs: torch.Tensor) -> torch.Tensor:
        """Ego-frame bodies of the local observation: obstacles, near AGVs, ray hits ``[..., n, K, 2]``."""
        far = 1.0e3  # what is not seen lies far away: it neither blocks nor repels
        obstacles = obs[..., self.layout["obstacles"]].unflatten(-1, (-1, 3))[..., :2]
        neighbours = obs[..., self.layout["neighbours"]].unflatten(-1, (-1, 7))
        seen = neighbours[..., 6:7] > 0.5
        agents = torch.where(seen, neighbours[..., :2], far)
        rays = obs[..., self.layout["rays"]]
        hits = rays.unsqueeze(-1) * torch.stack(
            (self.ray_offsets.cos(), self.ray_offsets.sin()), -1
        )
        hits = torch.where((rays < self.sensor_range).unsqueeze(-1), hits, far)
        return torch.cat((obstacles, agents, hits), -2)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(self.in_keys[0])
        target = obs[..., self.layout["target"]][..., :2]  # [..., n, 2], ego frame
        if self.local:
            bodies = self._local_bodies(obs)
        else:
            bodies = torch.cat(
                (obs[..., self.layout["obstacles"]], obs[..., self.layout["agents"]]), -1
            ).unflatten(-1, (-1, 3))[..., :2]  # [..., n, K, 2]
        if bodies.shape[-2]:
            target = self._detour(target, bodies)
        H = self.arc_points.shape[1]
        # target relative to each arc pose, rotated into that pose's frame: [..., n, A, H, 2]
        rel = target[..., None, None, :] - self.arc_points
        c, s = self.arc_headings.cos(), self.arc_headings.sin()
        gx = c * rel[..., 0] + s * rel[..., 1]
        gy = -s * rel[..., 0] + c * rel[..., 1]
        elapsed = torch.arange(1, H + 1, device=obs.device) * self.dt
        to_go = (
            elapsed
            + torch.hypot(gx, gy) / self.max_speed
            + torch.atan2(gy, gx).abs() / self.max_angular_speed
        )
        if bodies.shape[-2]:
            # distance of every arc point to every body: [..., n, K, A, H]
            gaps = (bodies[..., None, None, :] - self.arc_points).norm(dim=-1)
            R, col = self.influence_radius, self.collision_distance
            hit = (gaps <= col + self.safety_margin).any(-3)  # [..., n, A, H]
            # only the arc's collision-free prefix counts toward the target
            blocked = hit.cumsum(-1) > 0
            to_go = to_go.masked_fill(blocked, float("inf"))
            push = ((R - gaps).clamp_min(0) / (R - col)) ** 2
            repulsion = push[..., 0].sum(-2)  # at the first step
            score = to_go.amin(-1) + self.repulsion_weight * repulsion
            # an arc blocked at its first step: only as a last resort
            score = torch.where(blocked[..., 0], self.collision_weight + repulsion, score)
        else:
            score = to_go.amin(-1)  # [..., n, A]
        choice = score.argmin(-1)
        if self.categorical:
            action = choice
        else:
            action = torch.nn.functional.one_hot(choice, self.table.shape[0]).to(obs.dtype)
        tensordict.set(self.out_keys[0], action)
        return tensordict
