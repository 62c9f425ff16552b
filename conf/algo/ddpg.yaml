# Independent DDPG: each AGV's critic sees only its own observation and action.
defaults:
  - algo_schema
  - override /buffer@_global_.buffer: uniform
name: ddpg
centralised: false
