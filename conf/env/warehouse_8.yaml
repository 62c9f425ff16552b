# 8 AGVs doing lifelong pick-and-drop tasks on the warehouse_small layout (docs/envs/warehouse.md):
# shelves and walls, no round obstacles, episodes of 300 steps, the local observation.
defaults:
  - env_schema
n_agents: 8
n_obstacles: 0
n_moving_obstacles: 0
layout: warehouse_small
tasks: lifelong
max_steps: 300
