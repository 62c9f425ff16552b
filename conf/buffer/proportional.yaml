# TorchRL's proportional prioritized replay (PrioritizedSampler, a C++ sum tree).
defaults:
  - buffer_schema
sampler: proportional
alpha: 0.6
