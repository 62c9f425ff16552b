"""Shortest paths on a layout's grid: :mod:`agv_torchrl.envs.grid`, where they now live.

The env uses them too (``AGVEnv(path_hint=True)``), so they moved below the
baselines; the names stay importable from here.
"""

from agv_torchrl.envs.grid import MOVES, descend, distance_field, distance_fields

__all__ = ["MOVES", "descend", "distance_field", "distance_fields"]
