# TorchRL's tensorboard logger.
defaults:
  - logger_schema
backend: tensorboard
