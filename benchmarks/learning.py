"""Learning benchmark: train with the defaults, evaluate on 1000 held-out episodes.

Each run is exactly ``agv-train +experiment=paper_<setup> algo=<algo> seed=<seed>``
(same config, composed by Hydra), then the final held-out evaluation
(``eval.final_episodes`` = 1000 worlds seeded by ``eval.final_seed``, disjoint
from training). The scripted controller is evaluated on the same held-out worlds.
Results are appended to ``benchmarks/learning_results.jsonl``.

    python benchmarks/learning.py --setup single --algos maddpg_per maddpg --seeds 0
    python benchmarks/learning.py --setup dual --algos maddpg_per --seeds 0 --episodes 30000
    python benchmarks/learning.py --from-sweep multirun/paper_dual/<date>   # summarize a sweep

``--from-sweep`` reads the runs of an ``agv-train -m +experiment=paper_<setup>`` sweep
(their ``eval.json``, ``timings.json``, ``metrics.csv``) instead of training again:
the same command, the same numbers.
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from datetime import date
from pathlib import Path

import torch

from agv_torchrl.analysis import convergence
from agv_torchrl.baselines import PotentialFieldPolicy
from agv_torchrl.config import compose_config
from agv_torchrl.envs.metrics import summarize
from agv_torchrl.training import Trainer, evaluate_policy, make_env, read_metrics

HERE = Path(__file__).resolve().parent


def scripted(cfg) -> dict:
    env = make_env(cfg, num_envs=1000, seed=cfg.eval.final_seed, terminate_on_completion=False)
    metrics = evaluate_policy(
        PotentialFieldPolicy(env), env, episodes=cfg.eval.final_episodes, seed=cfg.eval.final_seed
    )
    return summarize(metrics)


def record_of(run_dir: Path, cfg, *, setup: str, command: str, wall: float | None) -> dict:
    """One result record from a finished run directory."""
    final = json.loads((run_dir / "eval.json").read_text())
    timings = json.loads((run_dir / "timings.json").read_text())
    cols = read_metrics(run_dir / "metrics.csv")
    conv_episode, conv_reward = convergence(
        cols["episode"], cols["reward"], window=500, band=0.05, final_fraction=0.2
    )
    return {
        "date": str(date.today()),
        "machine": f"{platform.machine()}, 2 cores, torch {torch.__version__}",
        "command": command,
        "setup": setup,
        "algo": cfg.algo.name,
        "seed": cfg.seed,
        "episodes": int(cols["episode"][-1]),
        "updates": int(cols["updates"][-1]),
        "wall_s": wall if wall is not None else timings["total"],
        "fps": cols["frames"][-1] / timings["total"],
        "timings": timings,
        "converged_episode": conv_episode,
        "converged_reward": conv_reward,
        "eval": {
            k: final[k]
            for k in (
                "coverage",
                "coverage_ci95",
                "collision_rate",
                "collision_rate_ci95",
                "reward",
                "reward_ci95",
                "episodes",
            )
        },
        "scripted": {
            k: v
            for k, v in scripted(cfg).items()
            if k.split("_ci95")[0] in ("coverage", "collision_rate", "reward")
        },
    }


def from_sweep(sweep: Path, results: Path) -> None:
    from omegaconf import OmegaConf

    from agv_torchrl.config import config_from_dict

    recorded = set()
    if results.is_file():  # a sweep summarised again adds only the runs not yet recorded
        for line in results.read_text().splitlines():
            old = json.loads(line)
            recorded.add((old["setup"], old["algo"], old["seed"], old["command"]))
    for cfg_path in sorted(sweep.rglob(".hydra/config.yaml")):
        run_dir = cfg_path.parent.parent
        if not (run_dir / "eval.json").is_file():
            print(f"skipping {run_dir}: unfinished")
            continue
        cfg = config_from_dict(OmegaConf.to_container(OmegaConf.load(cfg_path), resolve=True))
        setup = {1: "single", 2: "dual", 4: "quad"}.get(cfg.env.n_agents, str(cfg.env.n_agents))
        command = (
            f"agv-train -m +experiment=paper_{setup} algo={cfg.algo.name} "
            f"seed={cfg.seed}; python benchmarks/learning.py --from-sweep {sweep}"
        )
        if (setup, cfg.algo.name, cfg.seed, command) in recorded:  # before the scripted eval
            print(f"skipping {run_dir}: already in {results.name}")
            continue
        rec = record_of(run_dir, cfg, setup=setup, wall=None, command=command)
        with results.open("a") as f:
            f.write(json.dumps(rec) + "\n")
        print(json.dumps({k: rec[k] for k in ("setup", "algo", "seed", "wall_s", "eval")}))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--setup", choices=("single", "dual", "quad"), default="single")
    parser.add_argument("--algos", nargs="+", default=["maddpg_per", "maddpg", "ddpg_per", "ddpg"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0])
    parser.add_argument("--episodes", type=int, default=None, help="override train.episodes")
    parser.add_argument("--out", default=str(HERE / "runs"), help="run directories go here")
    parser.add_argument("--from-sweep", default=None, help="summarize this sweep instead")
    parser.add_argument(
        "overrides", nargs="*", help="extra Hydra overrides, e.g. train.update_every=25"
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    results = HERE / "learning_results.jsonl"
    if args.from_sweep:
        from_sweep(Path(args.from_sweep), results)
        return
    for algo in args.algos:
        for seed in args.seeds:
            overrides = [
                f"+experiment=paper_{args.setup}",
                f"algo={algo}",
                f"seed={seed}",
                "train.progress=false",
            ]
            if args.episodes:
                overrides.append(f"train.episodes={args.episodes}")
            overrides += args.overrides
            cfg = compose_config(overrides)
            tag = "_".join(o.replace("=", "-") for o in args.overrides)
            run_dir = Path(args.out) / f"{args.setup}_{algo}_seed{seed}{'_' + tag if tag else ''}"
            start = time.perf_counter()
            Trainer(cfg, run_dir).train()
            wall = time.perf_counter() - start
            command = "python benchmarks/learning.py " + " ".join(
                [f"--setup {args.setup}", f"--algos {algo}", f"--seeds {seed}"]
                + ([f"--episodes {args.episodes}"] if args.episodes else [])
                + args.overrides
            )
            record = record_of(run_dir, cfg, setup=args.setup, command=command, wall=wall)
            with results.open("a") as f:
                f.write(json.dumps(record) + "\n")
            print(json.dumps(record, indent=1))


if __name__ == "__main__":
    main()
