# @package env
# The package's default rules of the world (docs/results.md#safe-agvs): the safety shield
# masks every action whose next pose would collide (envs/agv.md#safety-shield), in training
# and whenever the trained policy runs; collisions and rewards are the paper's.
# env_rules=stop halts a colliding AGV instead; env_rules=paper is the paper's world.
action_mask: true
collision_response: none
proximity_weight: 1.0
