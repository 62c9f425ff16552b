# @package algo
# The default: the scripted potential field teaches the actor (docs/algorithms.md#learning-with-a-teacher).
# It labels every collected step with its choice, drives a quarter of the collected
# AGV-steps, and the actor's loss adds 10 x the cross-entropy to its choice. It reads only
# the observation, so it teaches in any world with discrete unicycle actions.
teacher: potential_field
imitation: 10.0
teacher_share: 0.25
