# Hyperparameter search with Hydra's Optuna sweeper (pip install -e ".[optuna]"):
#   agv-train -m hydra/sweeper=agv_optuna +experiment=paper_single
# Each trial is one run; its score is what agv-train returns: the coverage of the run's
# final held-out evaluation (RUN/eval.json; that of the last periodic evaluation with
# eval.final_episodes=0), maximised. The study ends with SWEEP_DIR/optimization_results.yaml
# (best_params, best_value). A key given on the command line (e.g. train.update_every=25)
# is fixed and leaves the search space; a sweep there (algo.tau="interval(0.005,0.05)")
# replaces the preset's range.
defaults:
  - optuna

direction: maximize
# the number of runs of the study
n_trials: 20
# trials asked for at once and launched together: 1 with the basic launcher; with a
# parallel launcher (hydra/launcher=joblib, ray, ...) the number of jobs it runs at once
n_jobs: 1
sampler:
  # the TPE sampler (Optuna's default) with a seed: the same study proposes the same trials
  seed: 0
params:
  algo.lr_actor: tag(log, interval(1e-4, 1e-1))
  algo.lr_critic: tag(log, interval(1e-4, 1e-1))
  algo.tau: tag(log, interval(1e-3, 1e-1))
  env.collision_penalty: interval(1.0, 20.0)
  # updates: one per update_every transitions collected (the update ratio)
  train.update_every: choice(10, 25, 50, 100)
