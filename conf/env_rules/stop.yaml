# @package env
# A collision halts the AGV for the rest of its episode (an emergency stop), and passing
# close to a body costs ten times Eq. 12's proximity penalty. The learned policy alone
# touches least of the setups measured, but reaches fewer targets (docs/results.md#safe-agvs).
action_mask: false
collision_response: stop
proximity_weight: 10.0
