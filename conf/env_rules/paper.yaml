# @package env
# The paper's rules of the world: no shield, collisions do not stop an AGV, and Eq. 12's
# proximity penalty has weight 1 (AGVEnv's own defaults). The paper presets
# (+experiment=paper_*) use these.
action_mask: false
collision_response: none
proximity_weight: 1.0
clearance_horizon: 0
