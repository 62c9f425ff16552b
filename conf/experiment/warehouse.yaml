# @package _global_
# Learning fleets in the warehouse (docs/results.md#learning-fleets): the neighbour critic,
# one actor network shared by all AGVs, the next waypoint of the shortest route in the
# observation, the warehouse planner as the teacher, budgets that fit a 2-core machine
# (warehouse_16 in under 30 minutes); deploy checkpoints/best.pt.
#   agv-train +experiment=warehouse                                   # warehouse_8, seed 0
#   agv-train -m +experiment=warehouse env=warehouse_8,warehouse_16 algo=maddpg_per,ddpg_per seed=1,2,3,4,5
defaults:
  - override /env: warehouse_8
  - override /teacher: planner
env:
  path_hint: true
algo:
  critic: neighbours
  share_params: true
train:
  num_envs: 16
  episodes: 320
  batch_size: 256
  # one update per 25 world-steps (per 200 AGV-steps at 8 AGVs): on the tuning seed 0 of
  # warehouse_8 the policy alone went from 0.49x (one per 100) to 0.93x the planner's
  # throughput (docs/results.md#learning-fleets)
  update_every: 25
eval:
  # an evaluation of 16 worlds every 32 episodes; best.pt is the checkpoint of the one with
  # the highest throughput (ties: fewer collisions), the guard against a late collapse (a
  # warehouse_16 seed whose last policy only turned on the spot; docs/results.md#learning-fleets)
  interval: 32
  episodes: 16
  # 1000 AGV-episodes at 8 AGVs (125 worlds at any fleet size); benchmarks/warehouse_learning.py
  # evaluate runs ceil(1000 / n) worlds for n AGVs; agv-eval's default is this run's value
  final_episodes: 125
buffer:
  capacity: 200000
checkpoint:
  interval: 0
  best: throughput
hydra:
  sweep:
    dir: multirun/warehouse/${now:%Y-%m-%d_%H-%M-%S}
