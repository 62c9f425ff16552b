"""Training cost against the fleet size: collection, updates and memory at 8 to 64 AGVs.

    python benchmarks/fleet_scaling.py                       # 8, 16, 32, 64 AGVs, both critics
    python benchmarks/fleet_scaling.py --agents 8 16 --critics neighbours

Each configuration trains ``agv-train env=warehouse_N algo=maddpg_per`` (the
actor's parameters shared across AGVs, ``algo.share_params=true``) in a child
process for ``--batches`` collected batches of ``--num-envs`` worlds, learning
from the first batch, and reports the trainer's own timings: microseconds of
collection per world-step (all AGVs of a world), milliseconds per update (batch
``--batch-size`` world-steps, sampling included), and the child's peak resident
memory. A configuration that runs out of memory or time is reported as such.
``algo.critic=mlp`` is MADDPG's centralised critic (every AGV's observation and
action, one network per AGV, and the per-AGV actor update's copy of the batch
per AGV); ``neighbours`` the neighbour critic.
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import subprocess
import sys
import tempfile
import time


def child(args: argparse.Namespace) -> None:
    import torch

    from agv_torchrl.config import compose_config
    from agv_torchrl.training import Trainer

    torch.set_num_threads(args.threads)
    cfg = compose_config(
        [
            f"env=warehouse_{args.n}",
            "algo=maddpg_per",
            f"algo.critic={args.critic}",
            "algo.share_params=true",
            f"train.num_envs={args.num_envs}",
            f"train.episodes={args.num_envs * args.batches}",
            f"train.batch_size={args.batch_size}",
            "train.learning_starts=0",
            "train.progress=false",
            "eval.interval=0",
            "eval.final_episodes=1",
            "buffer.capacity=100000",
            "logger=none",
        ]
    )
    start = time.perf_counter()
    summary = Trainer(cfg, tempfile.mkdtemp()).train()
    t = summary["timings"]
    frames, updates = summary["frames"], max(1, summary["updates"])
    print(
        json.dumps(
            {
                "n_agents": args.n,
                "critic": args.critic,
                "frames": frames,
                "updates": summary["updates"],
                "wall_s": round(time.perf_counter() - start, 1),
                "collect_us_per_frame": round(1e6 * t["collect"] / frames, 1),
                "ms_per_update": round(1e3 * (t["sample"] + t["learn"]) / updates, 1),
                "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024),
            }
        )
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents", type=int, nargs="+", default=[8, 16, 32, 64])
    parser.add_argument("--critics", nargs="+", default=["neighbours", "mlp"])
    parser.add_argument("--num-envs", type=int, default=8)
    parser.add_argument("--batches", type=int, default=2)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--timeout", type=int, default=900)
    parser.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--n", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--critic", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        child(args)
        return
    print(f"# {platform.machine()}, {args.threads} torch thread(s), {time.strftime('%Y-%m-%d')}")
    print(
        "| AGVs | critic | world-steps | updates | collection µs / world-step "
        "| ms / update | peak memory (MB) |"
    )
    print("|---|---|---|---|---|---|---|")
    for n in args.agents:
        for critic in args.critics:
            command = [
                sys.executable, __file__, "--child", "--n", str(n), "--critic", critic,
                "--num-envs", str(args.num_envs), "--batches", str(args.batches),
                "--batch-size", str(args.batch_size), "--threads", str(args.threads),
            ]  # fmt: skip
            try:
                out = subprocess.run(
                    command, capture_output=True, text=True, timeout=args.timeout, check=False
                )
            except subprocess.TimeoutExpired:
                print(f"| {n} | {critic} | over {args.timeout} s | | | | |", flush=True)
                continue
            lines = [line for line in out.stdout.splitlines() if line.startswith("{")]
            if out.returncode != 0 or not lines:
                reason = "out of memory" if out.returncode in (-9, 137) else "failed"
                tail = out.stderr.strip().splitlines()[-1:] or [""]
                print(f"| {n} | {critic} | {reason}: {tail[0][:80]} | | | | |", flush=True)
                continue
            r = json.loads(lines[-1])
            print(
                f"| {n} | {critic} | {r['frames']} | {r['updates']} | {r['collect_us_per_frame']} "
                f"| {r['ms_per_update']} | {r['peak_rss_mb']} |",
                flush=True,
            )


if __name__ == "__main__":
    main()
