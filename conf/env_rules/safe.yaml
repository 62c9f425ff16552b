# @package env
# The package's default rules of the world (docs/results.md#safe-agvs): a collision halts
# the AGV for the rest of its episode (an emergency stop), and passing close to a body costs
# ten times Eq. 12's proximity penalty. Of the setups measured, its learned policy touches
# least on its own. env_rules=shield trains with the safety shield instead; env_rules=paper
# is the paper's world.
action_mask: false
collision_response: stop
proximity_weight: 10.0
