# A SLURM cluster through Hydra's submitit launcher (pip install -e ".[submitit]"):
#   agv-train -m hydra/launcher=slurm hydra.launcher.partition=cpu +experiment=paper_dual ...
# Each job of the sweep is one task of a SLURM job array. The keys below are those a
# cluster needs; every other key of submitit_slurm (qos, account, gres, mem_gb, setup, ...)
# can be set the same way: agv-train hydra/launcher=slurm --cfg hydra -p hydra.launcher
# lists them. hydra/launcher=submitit_local runs the same jobs on this machine.
defaults:
  - submitit_slurm

# the partition (queue) to submit to; null: the cluster's default partition
partition: null
# the time limit of each job, in minutes (sbatch --time). submitit signals a job (SIGUSR2)
# signal_delay_s (120) seconds before it; the trainer then checkpoints (interrupted.pt) and
# stops: continue a cut-off run with resume=RUN/checkpoints/last.pt (docs/tutorials/04_sweeps.md)
timeout_min: 240
# cores per job (sbatch --cpus-per-task); the trainer uses them through PyTorch's threads
cpus_per_task: 2
# GPUs per job (sbatch --gpus-per-node); null asks for none. With 1, add device=cuda
gpus_per_node: null
# memory per job in GB (sbatch --mem): the replay buffer must fit (a run that would not
# fit is refused before it allocates)
mem_gb: 8
# at most this many jobs of the array run at once (sbatch --array=...%N)
array_parallelism: 20
