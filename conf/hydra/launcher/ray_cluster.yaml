# Hydra's Ray launcher (pip install -e ".[ray]") on a Ray cluster that is already running:
#   agv-train -m hydra/launcher=ray_cluster hydra.launcher.ray.init.address=HEAD:6379 ...
# Each job of the sweep is one Ray task on the cluster. hydra/launcher=ray without an
# address starts a Ray instance on this machine for the sweep instead.
defaults:
  - ray

ray:
  init:
    # the cluster's address (ray start --head prints it); auto: the cluster that
    # `ray start` started on this machine, or the one RAY_ADDRESS names
    address: auto
    # the launcher asks a Ray instance it starts for a 75 MB object store; Ray refuses
    # that setting when it connects to a running cluster (whose store is its own)
    object_store_memory: null
  # ray.remote's arguments for each job, e.g. +hydra.launcher.ray.remote.num_cpus=2
  # (the default: 1 CPU per job)
  remote: {}
