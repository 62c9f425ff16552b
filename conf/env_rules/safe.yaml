# @package env
# The package's default rules of the world (docs/results.md#safe-agvs): a collision halts
# the AGV for the rest of its episode (an emergency stop) and passing close to a body
# costs ten times the paper's proximity penalty (Eq. 12). env_rules=paper restores the
# paper's rules.
collision_response: stop
proximity_weight: 10.0
