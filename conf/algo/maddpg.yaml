# MADDPG: centralised critics over all AGVs' observations and actions.
defaults:
  - algo_schema
  - override /buffer@_global_.buffer: uniform
name: maddpg
centralised: true
