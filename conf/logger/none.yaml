# TorchRL's none logger: metrics.csv only.
defaults:
  - logger_schema
backend: none
