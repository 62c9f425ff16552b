"""A trained policy on held-out worlds with and without the safety shield; collisions split by what was hit.

    python benchmarks/shield_eval.py RUN/checkpoints/last.pt [--episodes 1000] [--seed 2000003]

For the checkpoint's scenario it runs ``episodes`` held-out worlds (one
``max_steps`` episode each) three times: the learned policy alone, the
learned policy with the shield (the arg-max over the actions the shield
allows: ``AGVEnv(action_mask=True)``), and the scripted ``PotentialFieldPolicy``.
It prints coverage, collisions per AGV-step and their split into static
obstacles, moving obstacles and other AGVs (from the world state at each step),
as JSON.
"""

from __future__ import annotations

import argparse
import json

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from agv_torchrl.baselines import PotentialFieldPolicy
from agv_torchrl.envs.metrics import summarize
from agv_torchrl.training import evaluate_policy, load_checkpoint


class Shielded(TensorDictModuleBase):
    """The deterministic policy's arg-max restricted to the shield's allowed actions."""

    def __init__(self, policy: TensorDictModuleBase) -> None:
        super().__init__()
        self.policy = policy
        self.in_keys = [*policy.in_keys, ("agents", "action_mask")]
        self.out_keys = list(policy.out_keys)

    @torch.no_grad()
    def forward(self, td: TensorDictBase) -> TensorDictBase:
        td = self.policy(td)
        logits = td["agents", "logits"].masked_fill(~td["agents", "action_mask"], -torch.inf)
        action = torch.nn.functional.one_hot(logits.argmax(-1), logits.shape[-1])
        td["agents", "action"] = action.to(logits.dtype)
        return td


def collision_split(env, policy, *, episodes: int, seed: int) -> dict[str, float]:
    """Collision steps per AGV-step with static obstacles, moving obstacles and other AGVs."""
    env.set_seed(seed)
    rollout = env.rollout(env.max_steps, policy, break_when_any_done=False)
    nxt = rollout["next"]
    pos = nxt["agents", "info", "position"]  # [B, T, n, 2]
    obstacles = nxt["obstacles", "position"]  # [B, T, M, 2]
    active = nxt["agents", "info", "reached"] == 0  # parked AGVs do not drive into anything
    gap = (pos.unsqueeze(-2) - obstacles.unsqueeze(-3)).norm(dim=-1)  # [B, T, n, M]
    hit = gap <= env.collision_distance
    static = hit[..., : env.n_obstacles].any(-1)
    moving = hit[..., env.n_obstacles :].any(-1)
    n = pos.shape[-2]
    pair = (pos.unsqueeze(-2) - pos.unsqueeze(-3)).norm(dim=-1)
    pair = pair + torch.eye(n) * 1e9
    agents = (pair <= env.agent_collision_distance).any(-1)
    steps = pos.shape[0] * pos.shape[1] * n
    return {
        "static_per_agv_step": float(static.sum()) / steps,
        "moving_per_agv_step": float(moving.sum()) / steps,
        "agv_per_agv_step": float(agents.sum()) / steps,
        "static_while_driving": float((static & active).sum()) / steps,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("checkpoint")
    parser.add_argument("--episodes", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=2_000_003)
    args = parser.parse_args()
    torch.set_num_threads(1)
    trained = load_checkpoint(args.checkpoint)
    env = trained.make_env(
        num_envs=args.episodes, seed=args.seed, action_mask=True, validate_actions=False
    )
    results = {}
    for name, policy in (
        ("learned", trained.policy),
        ("learned + shield", Shielded(trained.policy)),
        ("potential field", PotentialFieldPolicy(env)),
    ):
        summary = summarize(evaluate_policy(policy, env, episodes=args.episodes, seed=args.seed))
        results[name] = {
            "coverage": summary["coverage"],
            "coverage_ci95": summary["coverage_ci95"],
            "collision_rate": summary["collision_rate"],
            "collision_rate_ci95": summary["collision_rate_ci95"],
            **collision_split(env, policy, episodes=args.episodes, seed=args.seed),
        }
    print(
        json.dumps({"checkpoint": args.checkpoint, "episodes": args.episodes, **results}, indent=2)
    )


if __name__ == "__main__":
    main()
