# Rank-based replay ranked by AGV 0's TD error alone: the paper's DDPG-per, which
# "takes the sample importance measure only for the critic input of one AGV".
defaults:
  - rank
reduction: agent0
