# @package env
# The safe rules without the clearance reading (for continuous actions and the bicycle,
# which it does not serve): a collision halts the AGV, the proximity penalty is ten times
# Eq. 12's. The default of the package before the clearance reading (docs/results.md).
action_mask: false
collision_response: stop
proximity_weight: 10.0
clearance_horizon: 0
