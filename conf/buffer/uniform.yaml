# Uniform replay (TorchRL's RandomSampler).
defaults:
  - buffer_schema
sampler: uniform
