# Four AGVs (beyond the paper).
defaults:
  - env_schema
n_agents: 4
n_obstacles: 3
