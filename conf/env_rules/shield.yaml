# @package env
# The paper's rules with the safety shield: it masks every action whose next pose would
# collide (envs/agv.md#safety-shield), in training and whenever the trained policy runs.
action_mask: true
collision_response: none
proximity_weight: 1.0
clearance_horizon: 0
