# @package _global_
# Beyond the paper: four AGVs and three static obstacles, 30000 episodes.
#   agv-train -m +experiment=paper_quad algo=ddpg,ddpg_per,maddpg,maddpg_per seed=0,1,2,3,4
defaults:
  - override /env: quad_agv
  - override /env_rules: paper
  - override /teacher: none
# the paper trains one network per AGV
algo:
  share_params: false
train:
  episodes: 30000
  update_every: 100
eval:
  interval: 1000
  episodes: 200
checkpoint:
  interval: 10000
hydra:
  sweep:
    dir: multirun/paper_quad/${now:%Y-%m-%d_%H-%M-%S}
