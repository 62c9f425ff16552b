# agv-train's primary config. Every key is described in docs/configuration.md;
# the schema (types, defaults, validation) is agv_torchrl/config.py.
defaults:
  - config_schema
  - env: dual_agv
  # the rules of the world: safe (a collision halts the AGV, the clearance reading; the
  # default), stop (the same without the reading), shield or paper
  - env_rules: safe
  # each algo preset picks its buffer (override it with buffer=...); without an algo
  # ('~algo') the schema's maddpg_per trains, so its rank buffer is the default here
  - buffer: rank
  - algo: maddpg_per
  # who teaches the actor (after algo, whose schema defaults it overrides): potential_field
  # (the default), planner (warehouses) or none (learning alone; the paper presets)
  - teacher: potential_field
  - logger: none     # metrics.csv only; logger=csv|tensorboard|wandb adds a TorchRL logger
  - _self_

seed: 0
device: cpu
resume: null
# one actor and one critic for all AGVs (parameter sharing, as BenchMARL does by
# default): every AGV's experience trains the same networks (docs/results.md#safe-agvs);
# the paper presets keep one network per AGV
algo:
  share_params: true
# the default budget: with the teacher the default setup has converged by then
# (docs/results.md#safe-agvs); the paper presets keep the paper's 30000 (5000 for one AGV).
# One update per 50 collected transitions (the paper: 100): four AGVs converge within the
# budget on more seeds (docs/results.md, "Four AGVs: twice the updates")
train:
  episodes: 12000
  update_every: 50

hydra:
  help:
    app_name: agv-train
  callbacks:
    # refuses a new run in a directory that holds another one, before Hydra writes there
    guard_run_directory:
      _target_: agv_torchrl.callbacks.GuardRunDirectory
  run:
    # a new run: outputs/DATE/TIME_ALGO_ENV_seedS; a resumed one (resume=RUN/checkpoints/X.pt)
    # goes on in RUN, its log included (agv_run_dir: agv_torchrl/config.py::resumed_run_dir)
    dir: ${agv_run_dir:${resume},'outputs/${now:%Y-%m-%d}/${now:%H-%M-%S}_${hydra.runtime.choices.algo}_${hydra.runtime.choices.env}_seed${seed}'}
  # .hydra/ for a new run; a resumed run keeps the .hydra/ it has until agv-train trains,
  # and a multirun job whose directory holds a run (refused) leaves that run's .hydra/ alone
  # (agv_hydra_subdir: agv_torchrl/config.py::hydra_subdir)
  output_subdir: ${agv_hydra_subdir:${resume},${oc.select:hydra.runtime.output_dir,null}}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    # one directory per job: ENV/ALGO/<the other overrides>, e.g. dual_agv/maddpg/buffer=rank,seed=0
    subdir: ${hydra.runtime.choices.env}/${hydra.runtime.choices.algo}/${hydra.job.override_dirname}
  job:
    chdir: false
    config:
      override_dirname:
        # budget and bookkeeping keys stay out of the name (env and algo are in the path);
        # a multirun that sweeps one of them is refused (agv_torchrl/callbacks.py)
        exclude_keys: [env, algo, experiment, logger, train.progress,
                       train.episodes, train.num_envs, train.batch_size, train.learning_starts,
                       eval.interval, eval.episodes, eval.final_episodes, buffer.capacity,
                       checkpoint.interval, hydra.launcher.n_jobs]
