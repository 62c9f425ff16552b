# 32 AGVs doing lifelong pick-and-drop tasks on the warehouse_large layout (docs/envs/warehouse.md):
# shelves and walls, no round obstacles, episodes of 400 steps, the local observation.
defaults:
  - env_schema
n_agents: 32
n_obstacles: 0
n_moving_obstacles: 0
layout: warehouse_large
tasks: lifelong
max_steps: 400
