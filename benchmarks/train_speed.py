"""Training speed: where the time of a run goes, and what a full run costs.

Runs the default trainer (``agv-train`` with no overrides but the budget) for a
short budget with learning from the first batch, reads the trainer's own timings
(collection, buffer sampling, learning, priority updates, evaluation) and
reports per-frame and per-update costs, plus the projected wall time, from those
costs, of a default run at its own budget (``train.episodes`` of
``conf/config.yaml``) and at the issue's 30000 episodes, each with the updates
the trainer would do (one per ``train.update_every`` transitions once
``train.start_after`` are collected). ``--full`` runs the 30000 episodes instead
and reports the measured time.

    python benchmarks/train_speed.py               # ~1-2 minutes
    python benchmarks/train_speed.py --full        # the whole 30000-episode run
    python benchmarks/train_speed.py --compile     # one update, eager against torch.compile

``--against REV`` times whole default runs back to back in one invocation: the
default ``agv-train`` of the commit ``REV`` (checked out in a temporary git worktree
and run from it) at 30000 episodes, today's default at 30000 episodes and
today's default at its own budget (``train.episodes`` of ``conf/config.yaml``),
each as its own ``python -m agv_torchrl.train`` process on ``--threads``
threads, one after the other, and reports each run's wall time and its
``timings.json`` split::

    python benchmarks/train_speed.py --against 4cd36f1   # the commit before issue 14

``--compile`` fills the default run's buffer with a few collected batches, samples
one batch of 1024 and times the update on it (the loss's forward and backward and
both Adam steps), eager and with the loss module under ``torch.compile``
(inductor, as ``train.compile=true`` compiles it: ``compile_loss``), in turns in the
same process; the compile time is reported apart.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import torch

from agv_torchrl.config import compose_config
from agv_torchrl.training import Trainer, compile_loss


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=3000)
    parser.add_argument("--full", action="store_true", help="run the 30000 episodes")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--algo", default="maddpg_per")
    parser.add_argument("--compile", action="store_true", help="eager vs torch.compile update")
    parser.add_argument("--against", metavar="REV", help="time default runs of REV and today")
    parser.add_argument("--device", default="cpu", help="the run's device (cpu, cuda, cuda:N)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.against:
        compare_default_runs(args)
        return
    if args.compile:
        compare_compiled_update(args)
        return
    episodes = 30_000 if args.full else args.episodes
    overrides = [
        f"algo={args.algo}",
        f"train.episodes={episodes}",
        "train.progress=false",
        "eval.interval=1000",
        "logger=none",
        f"device={args.device}",
    ]
    if not args.full:
        overrides.append("train.learning_starts=0")  # measure updates from the first batch
    cfg = compose_config(overrides)
    start = time.perf_counter()
    summary = Trainer(cfg, tempfile.mkdtemp()).train()
    wall = time.perf_counter() - start
    t = summary["timings"]
    frames, updates = summary["frames"], summary["updates"]
    per_frame = t["collect"] / frames
    per_update = (t["sample"] + t["learn"]) / updates
    eval_cost = t.get("evaluate", 0.0) / max(1, episodes // 1000)
    default = compose_config([f"algo={args.algo}"])  # the schedule the projections follow

    def projected(run_episodes: int) -> float:
        run_frames, run_updates = default_schedule(default, run_episodes)
        evaluations = run_episodes // default.eval.interval if default.eval.interval else 0
        return run_frames * per_frame + run_updates * per_update + evaluations * eval_cost

    report = {
        "command": "python benchmarks/train_speed.py" + (" --full" if args.full else ""),
        "threads": args.threads,
        "episodes": episodes,
        "frames": frames,
        "updates": updates,
        "wall_s": round(wall, 1),
        "timings_s": {k: round(v, 2) for k, v in t.items()},
        "collect_us_per_frame": round(1e6 * per_frame, 2),
        "sample_ms_per_update": round(1e3 * t["sample"] / updates, 2),
        "learn_ms_per_update": round(1e3 * (t["learn"] - t["priority"]) / updates, 2),
        "priority_ms_per_update": round(1e3 * t["priority"] / updates, 2),
        "training_fps": round(frames / t["total"], 1),
        "default_run_episodes": default.train.episodes,
        "projected_default_run_s": round(projected(default.train.episodes), 1),
        "projected_30000_episode_run_s": round(projected(30_000), 1),
    }
    print(json.dumps(report, indent=1))


def default_schedule(cfg, episodes: int) -> tuple[int, int]:
    """The frames and updates of a run of ``episodes`` under ``cfg``'s schedule.

    As the trainer counts them: batches of one episode per world; once
    ``train.start_after`` transitions are in, each batch owes its transitions,
    paid one update per ``train.update_every``.

    Examples:
        >>> cfg = compose_config([])
        >>> default_schedule(cfg, 12000)  # one update per 50 transitions, episodes 1001-12000
        (300000, 5500)
    """
    per_batch = cfg.train.num_envs * cfg.env.max_steps
    frames = updates = pending = 0
    for _ in range(episodes // cfg.train.num_envs):
        frames += per_batch
        if frames >= cfg.train.start_after:
            pending += per_batch
            updates += pending // cfg.train.update_every
            pending %= cfg.train.update_every
    return frames, updates


def _timed_run(code: Path, overrides: list[str], threads: int, out: Path) -> dict:
    """One ``agv-train`` process importing the package under ``code``; its wall time and split."""
    env = {**os.environ, "PYTHONPATH": str(code), "OMP_NUM_THREADS": str(threads)}
    command = [sys.executable, "-m", "agv_torchrl.train", *overrides]
    command += ["train.progress=false", f"hydra.run.dir={out}"]
    start = time.perf_counter()
    subprocess.run(command, cwd=code, env=env, check=True, capture_output=True)
    wall = time.perf_counter() - start
    timings = json.loads((out / "timings.json").read_text())
    return {"wall_s": round(wall, 1), "timings_s": {k: round(v, 1) for k, v in timings.items()}}


def compare_default_runs(args) -> None:
    """The default run of ``args.against`` and of today's code, back to back (see the docs)."""
    repo = Path(__file__).resolve().parents[1]
    rev = subprocess.run(
        ["git", "-C", str(repo), "rev-parse", "--short", args.against],
        check=True,
        capture_output=True,
        text=True,
    ).stdout.strip()
    today = compose_config([]).train.episodes
    with tempfile.TemporaryDirectory() as tmp:
        before = Path(tmp) / "before"
        subprocess.run(
            ["git", "-C", str(repo), "worktree", "add", "--detach", str(before), rev],
            check=True,
            capture_output=True,
        )
        try:
            runs = {
                f"{rev}, 30000 episodes": (before, ["train.episodes=30000"]),
                "today, 30000 episodes": (repo, ["train.episodes=30000"]),
                f"today, its default budget ({today} episodes)": (repo, []),
            }
            report = {
                "command": f"python benchmarks/train_speed.py --against {args.against}",
                "threads": args.threads,
            }
            for i, (name, (code, overrides)) in enumerate(runs.items()):
                report[name] = _timed_run(code, overrides, args.threads, Path(tmp) / f"run{i}")
                print(name, json.dumps(report[name]), flush=True)
        finally:
            subprocess.run(
                ["git", "-C", str(repo), "worktree", "remove", "--force", str(before)],
                check=False,
                capture_output=True,
            )
    old, new = report[f"{rev}, 30000 episodes"]["wall_s"], report["today, 30000 episodes"]["wall_s"]
    report["today_over_before_at_30000"] = round(new / old, 3)
    print(json.dumps(report, indent=1))


def compare_compiled_update(args, rounds: int = 5, per_round: int = 20) -> None:
    """Milliseconds per update on one fixed batch, eager and compiled, in turns."""
    cfg = compose_config(
        [f"algo={args.algo}", "train.progress=false", "logger=none", f"device={args.device}"]
    )
    trainer = Trainer(cfg, tempfile.mkdtemp())
    batches = iter(trainer.collector)
    while len(trainer.buffer) < 4 * cfg.train.batch_size:
        trainer._ingest(next(batches))
    batch = trainer.buffer.sample()
    optims = (trainer.optim_critic, trainer.optim_actor)

    def update(loss_fn) -> None:
        losses = loss_fn(batch)
        for optim in optims:
            optim.zero_grad()
        (losses["loss_value"] + losses["loss_actor"]).backward()
        for optim in optims:
            optim.step()

    def synchronize() -> None:  # a GPU timing ends when its queued work has
        if torch.device(args.device).type == "cuda":
            torch.cuda.synchronize()

    start = time.perf_counter()
    compiled = compile_loss(trainer.loss)  # what train.compile=true runs
    update(compiled)
    synchronize()
    compile_s = time.perf_counter() - start
    runs = {"eager": trainer.loss, "compiled": compiled}
    best = dict.fromkeys(runs, float("inf"))
    for _ in range(rounds):
        for name, loss_fn in runs.items():
            update(loss_fn)  # warm
            synchronize()
            start = time.perf_counter()
            for _ in range(per_round):
                update(loss_fn)
            synchronize()
            best[name] = min(best[name], (time.perf_counter() - start) / per_round)
    report = {
        "command": "python benchmarks/train_speed.py --compile"
        + (f" --device {args.device}" if args.device != "cpu" else ""),
        "device": args.device,
        "threads": args.threads,
        "algo": args.algo,
        "batch_size": cfg.train.batch_size,
        "compile_s": round(compile_s, 1),
        "eager_ms_per_update": round(1e3 * best["eager"], 2),
        "compiled_ms_per_update": round(1e3 * best["compiled"], 2),
        "compiled_over_eager": round(best["compiled"] / best["eager"], 3),
    }
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
