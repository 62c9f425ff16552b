# @package _global_
# The paper's single-AGV setup (Tables 3-4, Figure 2): N=1, 5000 episodes, its
# hyperparameters (lr 0.01, batch 1024, buffer 1e6, gamma 0.95, alpha 0.6, offset 0.442).
#   agv-train -m +experiment=paper_single algo=ddpg,ddpg_per,maddpg,maddpg_per seed=0,1,2,3,4
defaults:
  - override /env: single_agv
  - override /env_rules: paper
  - override /teacher: none
# the paper trains one network per AGV
algo:
  share_params: false
train:
  episodes: 5000
  # a departure: 4 updates per 100 transitions. The paper does not give its update
  # ratio; the original MADDPG's 1 per 100 leaves ~1000 updates in 5000 single-AGV
  # episodes, too few to converge (docs/results.md measures both).
  update_every: 25
eval:
  interval: 250
  episodes: 200
checkpoint:
  interval: 0
hydra:
  sweep:
    dir: multirun/paper_single/${now:%Y-%m-%d_%H-%M-%S}
