# MADDPG with the paper's rank-based prioritized replay (the paper's method).
defaults:
  - algo_schema
  - override /buffer@_global_.buffer: rank
name: maddpg_per
centralised: true
