"""Motion models of the AGV (the paper's Eq. 1) and its action table (Table 1).

Two readings of Eq. 1 are offered (see ``docs/envs/agv.md``):

* ``"unicycle"`` (default): the action sets speed ``v`` and angular velocity
  ``omega`` directly, ``x' = v cos(theta)``, ``y' = v sin(theta)``,
  ``theta' = omega``. This is what Table 1's (speed, angular velocity) pairs mean.
* ``"bicycle"``: the kinematic bicycle of Eq. 1. The second action entry is the
  steering rate ``phi' = omega``; the heading follows
  ``theta' = v tan(phi) / L_A`` with wheel base ``L_A``. The steering angle is
  limited to ``|phi| <= max_steering`` (a mechanical stop).

Both are integrated with one explicit Euler step of length ``dt``.
"""

from __future__ import annotations

import torch

KINEMATICS = ("unicycle", "bicycle")

#: The paper's Table 1, in its order: (speed m/s, angular velocity rad/s).
PAPER_ACTION_TABLE: tuple[tuple[float, float], ...] = (
    (0.5, -1.0),
    (0.2, -1.0),
    (0.0, -1.0),
    (0.5, -0.5),
    (0.5, 0.0),
    (0.2, 0.0),
    (0.5, 0.5),
    (0.5, 1.0),
    (0.2, 1.0),
    (0.0, 1.0),
)


def paper_action_table(device: torch.device | str | None = None) -> torch.Tensor:
    """Returns Table 1 as a ``[10, 2]`` float tensor of (speed, angular velocity).

    Examples:
        >>> table = paper_action_table()
        >>> table.shape
        torch.Size([10, 2])
        >>> table[4].tolist()  # straight ahead at full speed
        [0.5, 0.0]
    """
    return torch.tensor(PAPER_ACTION_TABLE, dtype=torch.float32, device=device)


def unicycle_step(
    position: torch.Tensor,
    heading: torch.Tensor,
    speed: torch.Tensor,
    angular_velocity: torch.Tensor,
    dt: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """One Euler step of the unicycle model.

    Args:
        position: ``[..., 2]`` positions.
        heading: ``[...]`` headings in radians.
        speed: ``[...]`` speeds (m/s).
        angular_velocity: ``[...]`` angular velocities (rad/s).
        dt: step length in seconds.

    Returns:
        The new position ``[..., 2]`` and the new heading wrapped to ``(-pi, pi]``.

    Examples:
        >>> pos, th = unicycle_step(torch.zeros(1, 2), torch.zeros(1),
        ...                         torch.tensor([0.5]), torch.zeros(1), 0.1)
        >>> pos
        tensor([[0.0500, 0.0000]])
    """
    return _advance(position, heading, speed, dt), wrap_angle(heading + angular_velocity * dt)


def bicycle_step(
    position: torch.Tensor,
    heading: torch.Tensor,
    steering: torch.Tensor,
    speed: torch.Tensor,
    steering_rate: torch.Tensor,
    dt: float,
    wheelbase: float,
    max_steering: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """One Euler step of the kinematic bicycle of Eq. 1.

    Returns:
        The new position, heading and steering angle.

    Examples:
        >>> pos, th, phi = bicycle_step(torch.zeros(1, 2), torch.zeros(1), torch.zeros(1),
        ...                             torch.tensor([0.5]), torch.tensor([1.0]), 0.1, 0.25, 0.8)
        >>> round(phi.item(), 3)
        0.1
    """
    new_steering = (steering + steering_rate * dt).clamp(-max_steering, max_steering)
    new_position = _advance(position, heading, speed, dt)
    new_heading = wrap_angle(heading + speed * torch.tan(new_steering) / wheelbase * dt)
    return new_position, new_heading, new_steering


def _advance(
    position: torch.Tensor, heading: torch.Tensor, speed: torch.Tensor, dt: float
) -> torch.Tensor:
    """``position + speed dt (cos heading, sin heading)``, the Euler step of ``x`` and ``y``."""
    # polar(r, theta) = r (cos theta + i sin theta): the step as one complex number
    return position + torch.view_as_real(torch.polar(speed * dt, heading.to(speed.dtype)))


def wrap_angle(angle: torch.Tensor) -> torch.Tensor:
    """Wraps angles to ``(-pi, pi]``.

    Examples:
        >>> import math
        >>> round(wrap_angle(torch.tensor(3 * math.pi / 2)).item(), 4)  # -pi/2
        -1.5708
    """
    return torch.atan2(angle.sin(), angle.cos())


def to_ego_frame(relative: torch.Tensor, cos_h: torch.Tensor, sin_h: torch.Tensor) -> torch.Tensor:
    """Rotates world-frame offsets by ``-heading`` (Eq. 2, 4 and 6).

    Args:
        relative: ``[..., K, 2]`` offsets ``other - self`` in the world frame.
        cos_h: ``[...]`` cosine of the observer's heading.
        sin_h: ``[...]`` sine of the observer's heading.

    Returns:
        ``[..., K, 2]`` offsets in the observer's frame (x forward, y left).

    Examples:
        >>> import math
        >>> rel = torch.tensor([[[0.0, 1.0]]])  # straight "north" of the observer
        >>> h = torch.tensor([math.pi / 2])     # observer faces north
        >>> local = to_ego_frame(rel, h.cos(), h.sin())  # straight ahead
        >>> torch.allclose(local, torch.tensor([[[1.0, 0.0]]]), atol=1e-6)
        True
    """
    c = cos_h.unsqueeze(-1)
    s = sin_h.unsqueeze(-1)
    rx, ry = relative[..., 0], relative[..., 1]
    return torch.stack((c * rx + s * ry, -s * rx + c * ry), dim=-1)
