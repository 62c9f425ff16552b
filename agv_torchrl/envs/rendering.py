"""RGB frames of one world (AGVs with heading, targets, obstacles, trails) and GIFs.

A world with a layout (``AGVEnv(layout=...)``: pass ``**env.render_options``) is
drawn on its floor: shelves, pick (squares) and drop (diamonds) stations, the
AGVs in collision ringed in red, trails of the last :data:`TRAIL_STEPS` steps,
and the step and the tasks completed written on the frame, whose height follows
the floor's aspect.

Frames are drawn from the ground truth a rollout carries (``("agents", "info")``
and ``("obstacles", "position")``), so any rollout or collector batch can be
rendered after the fact (:func:`render_frames`); :func:`render_state` draws one
state, as ``AGVEnv.render`` does.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch
from PIL import Image, ImageDraw
from tensordict import TensorDictBase

from agv_torchrl.envs.layout import Layout

#: how many steps of trail a frame of a world with a layout shows
TRAIL_STEPS = 40

_COLORS = [
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (127, 127, 127),
    (188, 189, 34),
]


def render_frames(
    rollout: TensorDictBase,
    *,
    world: int = 0,
    arena_size: float = 1.0,
    goal_radius: float = 0.1,
    collision_distance: float = 0.07,
    n_moving_obstacles: int = 0,
    size: int = 256,
    layout: Layout | None = None,
) -> list[np.ndarray]:
    """Renders the time steps of one world of a rollout ``[..., T]`` as RGB frames.

    Args:
        rollout: a rollout with a time dimension last in its batch size
            (``env.rollout`` output, shape ``[num_envs, T]``) or ``[T]``.
        world: which world to draw when the rollout has a leading world dimension.
        arena_size: half-width of the arena (pass the env's).
        goal_radius: radius of the drawn targets (pass the env's).
        collision_distance: radius of the drawn obstacles (pass the env's).
        n_moving_obstacles: the last ones of the obstacle list are drawn hollow.
        size: frame width and height in pixels (with a layout: the width).
        layout: the env's layout (``env.render_options`` has it), or ``None``.

    Returns:
        ``T + 1`` frames (the initial state, then one per step), ``uint8 [size, size, 3]``.

    Examples:
        >>> from agv_torchrl.envs import AGVEnv
        >>> env = AGVEnv(num_envs=2, n_agents=2, seed=0)
        >>> frames = render_frames(env.rollout(5), size=64)
        >>> len(frames), frames[0].shape, frames[0].dtype
        (6, (64, 64, 3), dtype('uint8'))
    """
    if rollout.batch_dims == 2:
        rollout = rollout[world]
    elif rollout.batch_dims != 1:
        raise ValueError(
            f"rollout of batch size {tuple(rollout.batch_size)}: expected [T] or [num_envs, T]"
        )
    first = rollout[0]
    positions = torch.cat(
        (first["agents", "info", "position"][None], rollout["next", "agents", "info", "position"])
    ).cpu()
    headings = torch.cat(
        (first["agents", "info", "heading"][None], rollout["next", "agents", "info", "heading"])
    ).cpu()
    targets = torch.cat(
        (first["agents", "info", "target"][None], rollout["next", "agents", "info", "target"])
    ).cpu()
    reached = torch.cat(
        (first["agents", "info", "reached"][None], rollout["next", "agents", "info", "reached"])
    ).cpu()
    obstacles = torch.cat(
        (first["obstacles", "position"][None], rollout["next", "obstacles", "position"])
    ).cpu()
    done = rollout["next", "done"].squeeze(-1).cpu()
    marks = {}
    if layout is not None:
        info = rollout["next", "agents", "info"]
        marks = {
            key: torch.cat((first["agents", "info", key][None], info[key])).cpu()
            for key in ("collided", "tasks_completed", "episode_steps")
        }

    frames = []
    start = 0
    for t in range(positions.shape[0]):
        # on a layout (long lifelong episodes) the trail is the last TRAIL_STEPS steps
        first_step = start if layout is None else max(start, t + 1 - TRAIL_STEPS)
        frames.append(
            _draw(
                positions[first_step : t + 1],
                headings[t],
                targets[t],
                reached[t],
                obstacles[t],
                arena_size=arena_size,
                goal_radius=goal_radius,
                collision_distance=collision_distance,
                n_moving_obstacles=n_moving_obstacles,
                size=size,
                layout=layout,
                **{key: value[t] for key, value in marks.items()},
            )
        )
        if t >= 1 and bool(done[t - 1]):
            start = t + 1  # the episode ended at this frame: the next one starts afresh
    return frames


def render_state(
    state: TensorDictBase,
    *,
    world: int = 0,
    arena_size: float = 1.0,
    goal_radius: float = 0.1,
    collision_distance: float = 0.07,
    n_moving_obstacles: int = 0,
    size: int = 256,
    layout: Layout | None = None,
) -> np.ndarray:
    """Renders one state of one world as an RGB frame (as :func:`render_frames`, without trails).

    Args:
        state: a tensordict the env returned (``reset`` output, or ``td["next"]``
            of a step) of batch size ``[num_envs]``, or one world's ``[]``: its
            ``("agents", "info")`` and ``("obstacles", "position")`` are drawn.
        world: which world to draw when ``state`` has a world dimension.
        arena_size: half-width of the arena (pass ``**env.render_options``).
        goal_radius: radius of the drawn targets.
        collision_distance: radius of the drawn obstacles.
        n_moving_obstacles: the last ones of the obstacle list are drawn hollow.
        size: frame width and height in pixels (with a layout: the width).
        layout: the env's layout, or ``None`` (the open arena).

    Returns:
        ``uint8 [size, size, 3]`` (with a layout, ``[height, size, 3]``).

    Examples:
        >>> from agv_torchrl.envs import AGVEnv
        >>> env = AGVEnv(num_envs=2, n_agents=2, seed=0)
        >>> frame = render_state(env.reset(), world=1, size=64, **env.render_options)
        >>> frame.shape, frame.dtype
        ((64, 64, 3), dtype('uint8'))
    """
    if state.batch_dims == 1:
        state = state[world]
    elif state.batch_dims != 0:
        raise ValueError(
            f"state of batch size {tuple(state.batch_size)}: expected [] or [num_envs]"
        )
    info = state["agents", "info"]
    position = info["position"].cpu()
    marks = {}
    if layout is not None:
        marks = {k: info[k].cpu() for k in ("collided", "tasks_completed", "episode_steps")}
    return _draw(
        position[None],
        info["heading"].cpu(),
        info["target"].cpu(),
        info["reached"].cpu(),
        state["obstacles", "position"].cpu(),
        arena_size=arena_size,
        goal_radius=goal_radius,
        collision_distance=collision_distance,
        n_moving_obstacles=n_moving_obstacles,
        size=size,
        layout=layout,
        **marks,
    )


def _draw(
    trail: torch.Tensor,
    heading: torch.Tensor,
    target: torch.Tensor,
    reached: torch.Tensor,
    obstacles: torch.Tensor,
    *,
    arena_size: float,
    goal_radius: float,
    collision_distance: float,
    n_moving_obstacles: int,
    size: int,
    layout: Layout | None = None,
    collided: torch.Tensor | None = None,
    tasks_completed: torch.Tensor | None = None,
    episode_steps: torch.Tensor | None = None,
) -> np.ndarray:
    """One frame: ``trail`` ``[T, n, 2]`` ends at the current positions; the rest is now."""
    if layout is None:
        x0, y0, x1, y1 = -arena_size, -arena_size, arena_size, arena_size
    else:
        x0, y0, x1, y1 = layout.bounds
    scale = size / (x1 - x0)
    height = size if layout is None else max(1, round((y1 - y0) * scale))

    def px(point) -> tuple[float, float]:
        return (float(point[0]) - x0) * scale, (y1 - float(point[1])) * scale

    image = Image.new("RGB", (size, height), (250, 250, 250))
    draw = ImageDraw.Draw(image)
    draw.fontmode = "1"  # text without antialiasing: a frame keeps a handful of colours
    if layout is not None:
        for xa, ya, xb, yb in layout.rectangles.tolist():
            (pa, qa), (pb, qb) = px((xa, yb)), px((xb, ya))
            draw.rectangle((pa, qa, pb, qb), fill=(140, 109, 70))
        half = max(0.06 * scale, 3)
        for station in layout.pick.tolist():
            x, y = px(station)
            draw.rectangle((x - half, y - half, x + half, y + half), outline=(0, 120, 200), width=2)
        for station in layout.drop.tolist():
            x, y = px(station)
            diamond = [(x, y - half), (x + half, y), (x, y + half), (x - half, y)]
            draw.polygon(diamond, outline=(200, 60, 0), width=2)
    n_obs = obstacles.shape[0]
    r_obs = max(collision_distance * scale, 2)
    for j in range(n_obs):
        x, y = px(obstacles[j])
        moving = j >= n_obs - n_moving_obstacles
        draw.ellipse(
            (x - r_obs, y - r_obs, x + r_obs, y + r_obs),
            outline=(60, 60, 60),
            fill=None if moving else (60, 60, 60),
            width=2,
        )
    steps = trail.tolist()  # Python floats: px works them out as from the tensor, faster
    for i in range(trail.shape[1]):
        color = _COLORS[i % len(_COLORS)]
        tx, ty = px(target[i])
        r_goal = goal_radius * scale
        draw.ellipse((tx - r_goal, ty - r_goal, tx + r_goal, ty + r_goal), outline=color, width=2)
        path = [px(step[i]) for step in steps]
        if len(path) > 1:
            draw.line(path, fill=color, width=1)
        x, y = px(steps[-1][i])
        r = max(0.04 * scale, 3)
        draw.ellipse((x - r, y - r, x + r, y + r), fill=color if not reached[i] else (0, 200, 0))
        h = float(heading[i])
        draw.line((x, y, x + 2 * r * math.cos(h), y - 2 * r * math.sin(h)), fill=(0, 0, 0), width=2)
        if collided is not None and bool(collided[i]):
            ring = r + 2
            draw.ellipse((x - ring, y - ring, x + ring, y + ring), outline=(220, 0, 0), width=2)
    if layout is not None and episode_steps is not None:
        step = int(episode_steps.max()) if episode_steps.numel() else 0
        done = int(tasks_completed.sum()) if tasks_completed is not None else 0
        draw.text((4, 2), f"step {step}  tasks {done}", fill=(0, 0, 0))
    return np.asarray(image)


def write_gif(frames: list[np.ndarray], path: str | Path, *, fps: int = 10) -> Path:
    """Writes RGB frames to an animated GIF and returns its path.

    Frames of at most 256 colours in all (what :func:`render_frames` draws)
    are written with one palette of exactly their colours, so the GIF holds
    the frames pixel for pixel, without quantising each frame on its own;
    other frames (more colours, or of different sizes) are quantised by
    Pillow frame by frame.

    Examples:
        >>> import tempfile, os
        >>> frames = [np.zeros((8, 8, 3), np.uint8), np.full((8, 8, 3), 255, np.uint8)]
        >>> p = write_gif(frames, os.path.join(tempfile.mkdtemp(), "a.gif"))
        >>> p.suffix
        '.gif'
    """
    if not frames:
        raise ValueError("frames is empty: expected at least one RGB frame")
    for i, frame in enumerate(frames):
        if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[-1] != 3:
            raise ValueError(
                f"frames[{i}]: {frame.dtype} array of shape {frame.shape}; expected uint8 "
                "RGB frames [height, width, 3]"
            )
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    images = _palette_images(frames)
    if images is None:
        images = [Image.fromarray(f) for f in frames]
    images[0].save(path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0)
    return path


def _palette_images(frames: list[np.ndarray]) -> list[Image.Image] | None:
    """The frames as palette images sharing one palette of their colours; ``None`` past 256."""
    if any(f.shape != frames[0].shape for f in frames):
        return None
    present = np.zeros(1 << 24, dtype=bool)  # which 24-bit colours occur
    for frame in frames:
        present[_colour_codes(frame)] = True
    colours = np.flatnonzero(present)
    if len(colours) > 256:
        return None
    palette = Image.new("P", (1, 1))
    palette.putpalette(
        np.stack((colours >> 16, (colours >> 8) & 255, colours & 255), -1)
        .astype(np.uint8)
        .tobytes()
    )
    # each colour is in the palette, so the nearest palette entry is the colour itself
    return [Image.fromarray(f).quantize(palette=palette, dither=Image.Dither.NONE) for f in frames]


def _colour_codes(frame: np.ndarray) -> np.ndarray:
    """``[H, W]`` each pixel's colour as one 24-bit integer."""
    red, green, blue = (frame[..., c].astype(np.uint32) for c in range(3))
    return (red << 16) | (green << 8) | blue
