# One AGV (the paper's N=1).
defaults:
  - env_schema
n_agents: 1
