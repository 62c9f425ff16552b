# 64 AGVs doing lifelong pick-and-drop tasks on the warehouse_xl layout (docs/envs/warehouse.md):
# shelves and walls, no round obstacles, episodes of 500 steps, the local observation.
defaults:
  - env_schema
n_agents: 64
n_obstacles: 0
n_moving_obstacles: 0
layout: warehouse_xl
tasks: lifelong
max_steps: 500
