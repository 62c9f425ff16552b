# agv-eval's config: agv-eval checkpoint=PATH [episodes=N] [seed=S]
defaults:
  - evaluate_schema  # the types (agv_torchrl/config.py::EvaluateConfig)
  - _self_
  # the log goes to the console only: eval.json and eval.gif go to out_dir (no evaluate.log
  # in the working directory)
  - override hydra/job_logging: stdout
checkpoint: ???        # a .pt file written by agv-train, or its run directory
episodes: null         # held-out evaluation episodes (null: the run's eval.final_episodes, 1000 if none)
seed: null             # evaluation worlds (null: the run's eval.final_seed, 2000003 by default; disjoint from training and periodic eval)
gif_episodes: 3        # episodes drawn into eval.gif (0: no GIF)
out_dir: null          # where eval.json and eval.gif go (default: RUN/evaluations/<checkpoint>_seed<seed>_episodes<episodes>)
device: null           # default: the run's device

hydra:
  help:
    app_name: agv-eval
    # agv-eval's own keys only (the config groups beside it in conf/ are agv-train's)
    template: |-
      agv-eval: evaluates a checkpoint of agv-train on held-out worlds (eval.json, eval.gif)

      Usage: agv-eval checkpoint=PATH [episodes=N] [seed=S] [gif_episodes=K] [out_dir=DIR] [device=D]

      == Config ==
      $CONFIG
      Powered by Hydra (https://hydra.cc); agv-eval --hydra-help lists Hydra's own options.
  output_subdir: null
  run:
    dir: .
  job:
    chdir: false
