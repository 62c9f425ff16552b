# 8 AGVs doing lifelong tasks on a layout read from a MovingAI .map file: the shipped
# warehouse_small_grid.map (agv_torchrl/envs/maps; pass env.layout=/path/to/your.map for
# your own). The map's stations: one pick on its left edge, one drop on its right.
defaults:
  - env_schema
n_agents: 8
n_obstacles: 0
n_moving_obstacles: 0
layout: warehouse_small_grid
tasks: lifelong
max_steps: 300
