# @package env
# The package's default rules of the world (docs/results.md#safe-agvs): a collision halts
# the AGV for the rest of its episode (an emergency stop), passing close to a body costs
# ten times Eq. 12's proximity penalty, and the observation holds a clearance reading per
# action row over the next 6 steps (envs/agv.md#clearance-readings). With the default
# teacher (teacher=potential_field) it is the setup whose learned policy touches least and
# reaches most. The clearance reading needs discrete unicycle actions: env_rules=stop is
# the same without it. env_rules=shield trains with the safety shield; env_rules=paper is
# the paper's world.
action_mask: false
collision_response: stop
proximity_weight: 10.0
clearance_horizon: 6
