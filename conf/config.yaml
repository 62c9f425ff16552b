# agv-train's primary config. Every key is described in docs/configuration.md;
# the schema (types, defaults, validation) is agv_torchrl/config.py.
defaults:
  - config_schema
  - env: dual_agv
  - buffer: uniform
  - algo: maddpg_per   # each algo preset picks its buffer (override it with buffer=...)
  - logger: none     # metrics.csv only; logger=csv|tensorboard|wandb adds a TorchRL logger
  - _self_

seed: 0
device: cpu
resume: null

hydra:
  run:
    dir: outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}_${hydra.runtime.choices.algo}_${hydra.runtime.choices.env}_seed${seed}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    # one directory per job: ENV/ALGO/<the other overrides>, e.g. dual_agv/maddpg/buffer=rank,seed=0
    subdir: ${hydra.runtime.choices.env}/${hydra.runtime.choices.algo}/${hydra.job.override_dirname}
  job:
    chdir: false
    config:
      override_dirname:
        # budget and bookkeeping keys stay out of the name (env and algo are in the path)
        exclude_keys: [env, algo, +experiment, experiment, logger, train.progress,
                       train.episodes, train.num_envs, train.batch_size, train.learning_starts,
                       eval.interval, eval.episodes, eval.final_episodes, buffer.capacity,
                       checkpoint.interval, hydra.launcher.n_jobs]
