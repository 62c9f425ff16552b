"""Scenario sampling: AGV starts, headings, targets and obstacles, re-drawn each episode.

All functions are batch-first and draw from the generator they are given, so the
env's own ``torch.Generator`` makes episodes reproducible.

Spawn rules (see ``docs/envs/agv.md``, "Starting State"):

* Each AGV's target lies at a distance ``d`` in ``[min_target_distance,
  max_target_distance]`` and at a bearing ``b`` from the AGV's initial heading with
  ``|b| / omega_max + d / v_max <= reach_margin * max_steps * dt``. Turning on the
  spot then driving straight reaches it in time, so every target is reachable
  within the episode (for the unicycle model).
* Starts and targets are drawn from ``num_candidates`` candidates per AGV and
  world. Each AGV's candidates whose target lies inside the arena (with a
  margin of ``min_separation / 2``) come first; joint candidate ``c`` takes the
  ``c``-th candidate of every AGV. The first joint candidate whose targets all
  lie inside and whose starts and targets are pairwise at least
  ``min_separation`` apart is used (if none qualifies, the candidate with all
  targets inside, if any, and the largest separation is used: it still obeys the
  reachability rule above).
* Obstacles keep ``obstacle_clearance`` from every start and target: each is
  the first of ``num_candidates`` candidates that does (if none does, the one
  farthest from the starts and targets). With ``obstacles_on_path`` half of the
  candidates of static obstacle ``j`` lie near the straight path of AGV
  ``j mod n_agents`` (at 30-70% of its length, within ``obstacle_clearance / 2``
  of the line), so that avoidance matters. Moving obstacles are placed like
  off-path static ones and get a uniformly random direction.
"""

from __future__ import annotations

import math

import torch


def _uniform(shape, low, high, generator, device) -> torch.Tensor:
    return torch.rand(shape, generator=generator, device=device) * (high - low) + low


def _pairwise_min_distance(points: torch.Tensor) -> torch.Tensor:
    """Smallest distance between distinct points ``[..., n, 2]``; ``inf`` when n == 1."""
    n = points.shape[-2]
    if n < 2:
        return torch.full(points.shape[:-2], math.inf, device=points.device)
    if n == 2:  # the one pair: vector_norm gives cdist's bits (tested) at half its cost
        return torch.linalg.vector_norm(points[..., 0, :] - points[..., 1, :], dim=-1)
    dist = torch.cdist(points, points)
    eye = torch.eye(n, dtype=torch.bool, device=points.device)
    return dist.masked_fill(eye, math.inf).amin(dim=(-1, -2))


def _inside_first(inside: torch.Tensor) -> torch.Tensor:
    """The stable order along dim 1 that puts the true entries of ``inside`` first.

    The permutation ``(~inside).argsort(dim=1, stable=True)`` gives, from two
    cumulative counts instead of a sort.
    """
    count = inside.shape[1]
    rank_in = inside.cumsum(1) - 1  # rank among the inside candidates
    rank_out = (~inside).cumsum(1) - 1 + inside.sum(1, keepdim=True)
    dest = torch.where(inside, rank_in, rank_out)
    source = torch.arange(count, device=inside.device).view(1, count, *[1] * (inside.dim() - 2))
    return torch.empty_like(dest).scatter_(1, dest, source.expand_as(dest))


def _first_true(valid: torch.Tensor, fallback_score: torch.Tensor) -> torch.Tensor:
    """Index of the first valid candidate along the last dim, else of the best score."""
    first = valid.to(torch.int8).argmax(dim=-1)
    best = fallback_score.argmax(dim=-1)
    return torch.where(valid.any(dim=-1), first, best)


def sample_agents(
    num_worlds: int,
    n_agents: int,
    *,
    arena_size: float,
    min_target_distance: float,
    max_target_distance: float,
    max_target_bearing: float,
    travel_time: float,
    max_speed: float,
    max_angular_speed: float,
    min_separation: float,
    num_candidates: int,
    generator: torch.Generator,
    device: torch.device,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Draws starts ``[W, n, 2]``, headings ``[W, n]`` and targets ``[W, n, 2]``.

    Examples:
        >>> g = torch.Generator().manual_seed(0)
        >>> start, heading, target = sample_agents(
        ...     4, 2, arena_size=1.0, min_target_distance=0.3, max_target_distance=0.8,
        ...     max_target_bearing=1.57, travel_time=2.25, max_speed=0.5,
        ...     max_angular_speed=1.0, min_separation=0.2, num_candidates=16,
        ...     generator=g, device=torch.device("cpu"))
        >>> start.shape, heading.shape, target.shape
        (torch.Size([4, 2, 2]), torch.Size([4, 2]), torch.Size([4, 2, 2]))
        >>> bool(((target - start).norm(dim=-1) <= 0.8 + 1e-6).all())
        True
    """
    shape = (num_worlds, num_candidates, n_agents)
    inner = arena_size - min_separation / 2
    start = _uniform((*shape, 2), -inner, inner, generator, device)
    heading = _uniform(shape, -math.pi, math.pi, generator, device)
    distance = _uniform(shape, min_target_distance, max_target_distance, generator, device)
    # the turning time left once the straight drive is paid for
    bearing_limit = ((travel_time - distance / max_speed) * max_angular_speed).clamp(
        0.0, max_target_bearing
    )
    bearing = (torch.rand(shape, generator=generator, device=device) * 2 - 1) * bearing_limit
    direction = heading + bearing
    target = start + distance.unsqueeze(-1) * torch.stack((direction.cos(), direction.sin()), -1)

    # each AGV's candidates with a target inside the arena first (a stable sort of
    # independent draws), so that the joint candidates are mostly inside
    x_in, y_in = (target.abs() <= inner).unbind(-1)
    own_inside = x_in & y_in  # [W, C, n]
    order = _inside_first(own_inside)
    # the x, y pairs move as one complex number: a gather without an expanded index
    start = torch.view_as_real(torch.view_as_complex(start).gather(1, order))
    heading = heading.gather(1, order)
    target = torch.view_as_real(torch.view_as_complex(target.contiguous()).gather(1, order))

    inside = own_inside.gather(1, order).all(-1)
    separation = torch.minimum(_pairwise_min_distance(start), _pairwise_min_distance(target))
    valid = inside & (separation >= min_separation)
    score = separation.clamp(max=min_separation) + inside.float()
    pick = _first_true(valid, score)  # [W]
    rows = torch.arange(num_worlds, device=device)
    return start[rows, pick], heading[rows, pick], target[rows, pick]


def sample_obstacles(
    start: torch.Tensor,
    target: torch.Tensor,
    n_obstacles: int,
    *,
    arena_size: float,
    clearance: float,
    on_path: bool,
    num_candidates: int,
    generator: torch.Generator,
    device: torch.device,
) -> torch.Tensor:
    """Draws ``[W, n_obstacles, 2]`` obstacle positions clear of starts and targets.

    Examples:
        >>> g = torch.Generator().manual_seed(0)
        >>> start, target = torch.zeros(3, 1, 2), torch.full((3, 1, 2), 0.5)
        >>> obs = sample_obstacles(start, target, 2, arena_size=1.0, clearance=0.15,
        ...                        on_path=True, num_candidates=8, generator=g,
        ...                        device=torch.device("cpu"))
        >>> obs.shape
        torch.Size([3, 2, 2])
        >>> bool((torch.cdist(obs, start).amin(-1) >= 0.15).all())
        True
    """
    num_worlds, n_agents = start.shape[:2]
    if n_obstacles == 0:
        return torch.zeros(num_worlds, 0, 2, device=device)
    shape = (num_worlds, n_obstacles, num_candidates)
    candidates = _uniform((*shape, 2), -arena_size, arena_size, generator, device)
    if on_path:
        owner = torch.arange(n_obstacles, device=device) % n_agents
        a, b = start[:, owner], target[:, owner]  # [W, n_obstacles, 2]
        seg = (b - a).unsqueeze(-2)
        normal = torch.stack((-seg[..., 1], seg[..., 0]), -1)
        normal = normal / normal.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        half = num_candidates // 2
        frac = _uniform((*shape[:2], half, 1), 0.3, 0.7, generator, device)
        lateral = _uniform((*shape[:2], half, 1), -0.5, 0.5, generator, device) * clearance
        on_line = a.unsqueeze(-2) + frac * seg + lateral * normal
        candidates = torch.cat((on_line, candidates[..., half:, :]), dim=-2)
    anchors = torch.cat((start, target), dim=1)  # [W, 2n, 2]
    gap = torch.cdist(candidates.flatten(1, 2), anchors).amin(-1).view(shape)
    pick = _first_true(gap >= clearance, gap)  # [W, n_obstacles]
    return candidates.gather(2, pick[..., None, None].expand(*shape[:2], 1, 2)).squeeze(2)
