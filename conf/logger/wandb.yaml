# TorchRL's wandb logger (offline unless logger.wandb_mode=online).
defaults:
  - logger_schema
backend: wandb
