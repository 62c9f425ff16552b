# @package algo
# The warehouse planner teaches the actor (layouts only: env=warehouse_N), with the same
# weights as teacher=potential_field. It plans on the layout's grid from the world state.
teacher: planner
imitation: 10.0
teacher_share: 0.25
