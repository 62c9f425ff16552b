# Two AGVs (the paper's N=2).
defaults:
  - env_schema
n_agents: 2
