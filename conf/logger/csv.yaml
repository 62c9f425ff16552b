# TorchRL's csv logger.
defaults:
  - logger_schema
backend: csv
