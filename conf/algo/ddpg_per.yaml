# DDPG with the paper's rank-based replay, ranked by AGV 0's TD error (as the paper's DDPG-per).
defaults:
  - algo_schema
  - override /buffer@_global_.buffer: rank_agent0
name: ddpg_per
centralised: false
