"""Coverage against collisions on held-out worlds: learned policies, the safety shield, the scripted controller.

    # evaluate runs (one checkpoint per training seed), append one JSON line per policy
    python benchmarks/safety.py evaluate --label "stop" RUN_SEED0/checkpoints/last.pt ...
    # the table (mean and 95% Student-t half-width over seeds) and the trade-off figure
    python benchmarks/safety.py report [--figure docs/img/safety_tradeoff.png]

``evaluate`` runs each checkpoint's own scenario (its collision response included) on
``--episodes`` held-out worlds (one ``max_steps`` episode each, seed ``--seed``, disjoint
from training and periodic evaluation) with three policies: the learned policy alone
(deterministic; a policy trained with the shield is handed a mask that allows
every action), the learned policy with the shield (the arg-max over the actions
``AGVEnv(action_mask=True)`` allows) and the scripted ``PotentialFieldPolicy``. Per
policy it records coverage, collisions per AGV-step (as the env counts them: under
``"stop"`` and ``"terminate"`` a halted AGV's collision counts once), the share of
AGV-episodes with any collision, the share of AGVs that reached their target
without touching anything in the episode ("clean arrivals"), and the collision steps split by what was hit (from
the world state at each collision step; a step that touches two kinds counts for both).
"""

from __future__ import annotations

import argparse
import json
import math
from collections import defaultdict
from pathlib import Path

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from agv_torchrl.analysis.report import mean_ci
from agv_torchrl.baselines import PotentialFieldPolicy
from agv_torchrl.envs.metrics import episode_metrics
from agv_torchrl.training import load_checkpoint

RESULTS = Path(__file__).with_name("safety_results.jsonl")
METRICS = (
    "coverage",
    "collision_rate",
    "touched",
    "clean_arrivals",
    "static_per_agv_step",
    "moving_per_agv_step",
    "agv_per_agv_step",
)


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


class Unshielded(TensorDictModuleBase):
    """A policy trained with the shield (``env.action_mask=true``), run without it.

    Its actor masks its logits with ``("agents", "action_mask")``; this hands it a
    mask that allows every action, so that the learned policy acts alone.
    """

    def __init__(self, policy: TensorDictModuleBase) -> None:
        super().__init__()
        self.policy = policy
        self.in_keys = list(policy.in_keys)
        self.out_keys = list(policy.out_keys)

    @torch.no_grad()
    def forward(self, td: TensorDictBase) -> TensorDictBase:
        shield = td.get(("agents", "action_mask"))
        td.set(("agents", "action_mask"), torch.ones_like(shield))
        td = self.policy(td)
        td.set(("agents", "action_mask"), shield)
        return td


def held_out_metrics(env, policy, *, seed: int) -> dict[str, float]:
    """One deterministic ``max_steps`` episode in each of ``env.num_envs`` seeded worlds."""
    env.set_seed(seed)
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        rollout = env.rollout(env.max_steps, policy, break_when_any_done=False)
    per_episode = episode_metrics(rollout)
    nxt = rollout["next"]
    info = nxt["agents", "info"]
    collided = info["collided"].bool()  # [B, T, n]
    pos = info["position"]  # [B, T, n, 2]
    gap = (pos.unsqueeze(-2) - nxt["obstacles", "position"].unsqueeze(-3)).norm(dim=-1)
    hit = gap <= env.collision_distance  # [B, T, n, M]
    n = pos.shape[-2]
    pair = (pos.unsqueeze(-2) - pos.unsqueeze(-3)).norm(dim=-1) + torch.eye(n) * 1e9
    kinds = {
        "static_per_agv_step": hit[..., : env.n_obstacles].any(-1),
        "moving_per_agv_step": hit[..., env.n_obstacles :].any(-1),
        "agv_per_agv_step": (pair <= env.agent_collision_distance).any(-1),
    }
    steps = collided.numel()
    touched = info["episode_collisions"][:, -1] > 0  # [B, n]: any collision in the episode
    reached = info["reached"][:, -1].bool()
    return {
        "coverage": float(per_episode["coverage"].mean()),
        "collision_rate": float(per_episode["collision_rate"].mean()),
        "touched": float(touched.float().mean()),
        "clean_arrivals": float((reached & ~touched).float().mean()),
        **{name: float((kind & collided).sum()) / steps for name, kind in kinds.items()},
    }


def evaluate(args: argparse.Namespace) -> None:
    torch.set_num_threads(1)
    with RESULTS.open("a") as out:
        for checkpoint in args.checkpoints:
            trained = load_checkpoint(checkpoint)
            env = trained.make_env(
                num_envs=args.episodes,
                seed=args.seed,
                action_mask=True,
                terminate_on_completion=False,
                validate_actions=False,
            )
            trained_with_shield = trained.config.env.action_mask
            policies = {
                "learned": Unshielded(trained.policy) if trained_with_shield else trained.policy,
                "learned + shield": Shielded(trained.policy),
                "potential field": PotentialFieldPolicy(env),
            }
            for name, policy in policies.items():
                row = {
                    "label": args.label,
                    "policy": name,
                    "n_agents": env.n_agents,
                    "collision_response": env.collision_response,
                    "train_seed": trained.config.seed,
                    "checkpoint": str(checkpoint),
                    "episodes": args.episodes,
                    "eval_seed": args.seed,
                    **held_out_metrics(env, policy, seed=args.seed),
                }
                out.write(json.dumps(row) + "\n")
                out.flush()
                print(json.dumps(row))


def _fmt(mean: float, half: float, digits: int) -> str:
    if math.isnan(half):
        return f"{mean:.{digits}f}"
    return f"{mean:.{digits}f} ± {half:.{digits}f}"


def report(args: argparse.Namespace) -> None:
    rows = [json.loads(line) for line in RESULTS.read_text().splitlines() if line.strip()]
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for row in rows:
        groups[(row["n_agents"], row["label"], row["policy"])].append(row)
    print(
        "| AGVs | setup | policy | seeds | coverage | collisions per AGV-step | AGVs that touched "
        "anything | clean arrivals | static | moving | AGV |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    summary = {}
    for key in sorted(groups):
        group = groups[key]
        stats = {m: mean_ci([r[m] for r in group]) for m in METRICS}
        summary[key] = stats
        cells = [
            _fmt(*stats["coverage"], 3),
            _fmt(*stats["collision_rate"], 4),
            _fmt(*stats["touched"], 3),
            _fmt(*stats["clean_arrivals"], 3),
            *(_fmt(*stats[m], 4) for m in METRICS[4:]),
        ]
        print(f"| {key[0]} | {key[1]} | {key[2]} | {len(group)} | " + " | ".join(cells) + " |")
    if args.figure:
        plot(summary, Path(args.figure))


def plot(summary: dict[tuple, dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter

    fleets = sorted({key[0] for key in summary if not key[1].startswith("screen")})
    fig, axes = plt.subplots(1, len(fleets), figsize=(6.5 * len(fleets), 6.5), squeeze=False)
    markers = {"learned": "o", "learned + shield": "s", "potential field": "^"}
    for ax, fleet in zip(axes[0], fleets, strict=True):
        drawn_controller = False
        for (n, label, policy), stats in sorted(summary.items()):
            # the multi-seed setups; the scripted controller once (it is the same on each)
            if n != fleet or label.startswith("screen"):
                continue
            if policy == "potential field":
                if drawn_controller:
                    continue
                drawn_controller = True
            (x, xh), (y, yh) = stats["collision_rate"], stats["coverage"]
            name = "potential field" if policy == "potential field" else f"{label}, {policy}"
            ax.errorbar(
                max(x, 1e-5),
                y,
                xerr=None if math.isnan(xh) else xh,
                yerr=None if math.isnan(yh) else yh,
                fmt=markers[policy],
                capsize=3,
                label=name,
            )
        ax.axvline(0.002, color="grey", ls="--", lw=0.8)
        ax.axhline(0.98, color="grey", ls=":", lw=0.8)
        ax.set_xscale("log")
        ax.xaxis.set_minor_formatter(NullFormatter())  # within a decade they overlap
        ax.set_ylim(bottom=max(0.0, ax.get_ylim()[0]), top=1.01)  # coverage is a share
        ax.set_xlabel("collisions per AGV-step (held out, log)")
        ax.set_ylabel("coverage (held out)")
        ax.set_title(f"{fleet} AGVs: mean and 95% interval over seeds")
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.15), ncol=1)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    print(f"wrote {path}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    ev = sub.add_parser("evaluate", help="evaluate checkpoints, append to safety_results.jsonl")
    ev.add_argument("checkpoints", nargs="+")
    ev.add_argument("--label", required=True, help="the setup's name in the table")
    ev.add_argument("--episodes", type=int, default=1000)
    ev.add_argument("--seed", type=int, default=2_000_003)
    rep = sub.add_parser("report", help="the table and the trade-off figure")
    rep.add_argument("--figure", default=None)
    args = parser.parse_args()
    {"evaluate": evaluate, "report": report}[args.command](args)


if __name__ == "__main__":
    main()
