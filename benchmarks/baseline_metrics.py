"""Coverage, collision rate and episode reward of the scripted controller.

For each number of AGVs, ``--episodes`` worlds (default 1000) of the default
scenario are rolled out for exactly one episode length (``max_steps = 25``) with
:class:`~agv_torchrl.baselines.PotentialFieldPolicy`, without breaking on done
(``break_when_any_done=False``). Every world ends its first episode within those
25 steps (by termination, or by truncation at step 25); a world that terminates
early is reset and may finish a second, short episode before step 25, so only
the first episode of each world is counted: exactly ``--episodes`` episodes.

The metrics are those of :mod:`agv_torchrl.envs.metrics` (coverage: fraction of
targets reached; collision rate: collisions per AGV-step; reward: the team's
summed return), reported as mean +- the 95% normal confidence half-width.

Usage::

    python benchmarks/baseline_metrics.py                 # 1, 2 and 4 AGVs, 1000 episodes each
    python benchmarks/baseline_metrics.py --agents 1 --episodes 200
"""

from __future__ import annotations

import argparse

import torch
from tensordict import TensorDictBase

from agv_torchrl.baselines import PotentialFieldPolicy
from agv_torchrl.envs import AGVEnv
from agv_torchrl.envs.metrics import episode_metrics, summarize


def first_episode_metrics(rollout: TensorDictBase) -> dict[str, torch.Tensor]:
    """:func:`episode_metrics` of the first episode of each world of a ``[B, T]`` rollout."""
    done = rollout.get(("next", "done")).squeeze(-1)  # [B, T]
    first = done & (done.cumsum(-1) == 1)
    if not bool(first.any(-1).all()):
        raise ValueError("a world has no finished episode: roll out at least max_steps steps")
    rollout.set(("next", "first_done"), first.unsqueeze(-1))
    return episode_metrics(rollout, done_key=("next", "first_done"))


def evaluate(n_agents: int, episodes: int, seed: int) -> dict[str, float]:
    """Summary of ``episodes`` first episodes of the scripted controller."""
    env = AGVEnv(num_envs=episodes, n_agents=n_agents, seed=seed)
    policy = PotentialFieldPolicy(env)
    with torch.no_grad():
        rollout = env.rollout(env.max_steps, policy, break_when_any_done=False)
    metrics = first_episode_metrics(rollout)
    assert metrics["coverage"].numel() == episodes
    return summarize(metrics)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--agents", type=int, nargs="+", default=[1, 2, 4])
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(1)

    print(f"scripted controller (PotentialFieldPolicy defaults), env seed {args.seed}")
    print("| AGVs | episodes | coverage | collision rate | episode reward | length |")
    print("|---|---|---|---|---|---|")
    for n_agents in args.agents:
        s = summarize_row(evaluate(n_agents, args.episodes, args.seed))
        print(f"| {n_agents} | {args.episodes} | {s} |", flush=True)


def summarize_row(s: dict[str, float]) -> str:
    """The table cells of one summary: coverage %, collision rate, reward, length."""
    return " | ".join(
        (
            f"{100 * s['coverage']:.1f}% ± {100 * s['coverage_ci95']:.1f}",
            f"{s['collision_rate']:.4f} ± {s['collision_rate_ci95']:.4f}",
            f"{s['reward']:.1f} ± {s['reward_ci95']:.1f}",
            f"{s['length']:.1f} ± {s['length_ci95']:.1f}",
        )
    )


if __name__ == "__main__":
    main()
