# @package algo
# Learning alone, as the paper does (the paper presets use it).
teacher: none
imitation: 0.0
teacher_share: 0.0
