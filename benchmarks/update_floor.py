"""How fast the default update can be on this machine: TorchRL's path beside plain torch.

The default update (MADDPG with parameter sharing, the per-AGV actor update, a
Gumbel-softmax actor, the teacher's imitation term, batch 1024) is timed three
ways on one fixed batch, in turns in the same process:

* ``trainer``: what ``agv-train`` runs, TorchRL's loss module (``MADDPGLoss`` on
  ``DDPGLoss``) and its tensordict plumbing, then the backward pass, gradient
  clipping, both Adam steps and the soft target update;
* ``trainer_softupdate``: the same with TorchRL's own ``SoftUpdate`` for the
  target networks instead of the trainer's ``ForeachSoftUpdate`` (the same
  numbers, one ``torch._foreach_lerp_`` instead of a lerp per tensor);
* ``plain``: the same operations written directly in torch on the same
  parameters and optimisers (:func:`plain_losses`: no tensordicts, no module
  swaps, no loss-module machinery), which is what any implementation of this
  model has to compute;
* ``plain_compiled``: ``plain`` under ``torch.compile`` (inductor, with
  ``fallback_random`` so that it draws the same Gumbel noise).

``plain`` gives the same losses as the trainer's loss on the same batch and
random state (tested in ``tests/test_benchmark_scripts.py``), so the ratio of
its time to the trainer's is how much of the update is TorchRL's overhead, and
its own time is the floor that a faster implementation of the same update
would reach on this CPU.

    python benchmarks/update_floor.py            # ~1 minute (plus ~15 s of compiling)
    python benchmarks/update_floor.py --no-compile
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from torchrl.objectives import SoftUpdate

from agv_torchrl.config import compose_config
from agv_torchrl.modules import GumbelOneHotCategorical
from agv_torchrl.objectives import MADDPGLoss
from agv_torchrl.training import Trainer


def _layers(params: TensorDictBase) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """The ``(weight, bias)`` of each linear layer of an MLP's parameters, in order."""
    leaves = dict(params.flatten_keys(".").items())
    names = sorted({k.rsplit(".", 1)[0] for k in leaves}, key=lambda k: int(k.rsplit(".", 1)[1]))
    return [(leaves[f"{n}.weight"], leaves[f"{n}.bias"]) for n in names]


def _mlp(layers: list[tuple[torch.Tensor, torch.Tensor]], x: torch.Tensor) -> torch.Tensor:
    for i, (weight, bias) in enumerate(layers):
        x = F.linear(x, weight, bias)
        if i < len(layers) - 1:
            x = torch.relu(x)
    return x


def _gumbel_one_hot(logits: torch.Tensor, temperature: float) -> torch.Tensor:
    """The actor's sample: the package's distribution itself, without ProbabilisticActor."""
    return GumbelOneHotCategorical(logits=logits, temperature=temperature).rsample()


def _check_default_loss(loss: MADDPGLoss) -> None:
    """:func:`plain_losses` writes out the default configuration's loss only."""
    setting = {
        "actor_update": (loss.actor_update, "per_agent"),
        "centralised": (loss.centralised, True),
        "loss_function": (loss.loss_function, "l2"),
    }
    wrong = {k: got for k, (got, want) in setting.items() if got != want}
    params = (loss.actor_network_params, loss.value_network_params)
    if any(w.dim() != 2 for p in params for w, _ in _layers(p)):
        wrong["share_params"] = False  # one set of weights per AGV
    if wrong:
        raise ValueError(f"plain_losses writes out the default loss only; this one has {wrong}")


def plain_losses(
    loss: MADDPGLoss, batch: TensorDictBase, *, gamma: float, temperature: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """The value and actor losses of ``loss`` on ``batch``, computed in plain torch.

    The default configuration's loss (centralised critic shared by the AGVs,
    per-AGV actor update, logit penalty, imitation of the teacher), on the
    loss's own parameters, drawing the Gumbel noise in the same order as
    :class:`~agv_torchrl.objectives.MADDPGLoss` (the target actor's, then the
    actor's).
    """
    actor = _layers(loss.actor_network_params)
    critic = _layers(loss.value_network_params)
    target_actor = _layers(loss.target_actor_network_params)
    target_critic = _layers(loss.target_value_network_params)
    obs, action = batch["agents", "observation"], batch["agents", "action"]
    next_obs = batch["next", "agents", "observation"]
    reward = batch["next", "agents", "reward"].squeeze(-1)
    terminated = batch["next", "agents", "terminated"].squeeze(-1)
    b, n = obs.shape[:2]
    weight = batch["priority_weight"].reshape(-1, 1).expand(b, n)

    def weighted_mean(x: torch.Tensor) -> torch.Tensor:
        """TorchRL's importance-weighted mean of a ``[B, n]`` loss."""
        return (x * weight).sum() / weight.sum()

    def q(layers, o: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """``[*B, n]``: the centralised critic reads every AGV; shared, its value is every AGV's."""
        joint = torch.cat((o, a), -1).flatten(-2)
        return _mlp(layers, joint).expand(*o.shape[:-2], n)

    # the value loss: TD(0) targets from the target actor and critic
    with torch.no_grad():
        next_action = _gumbel_one_hot(_mlp(target_actor, next_obs), temperature)
        target = reward + gamma * (~terminated) * q(target_critic, next_obs, next_action)
    predicted = q(critic, obs, action)
    loss_value = weighted_mean((predicted - target).pow(2))

    # the actor loss: each AGV valued with its own new action, the others' from the buffer
    logits = _mlp(actor, obs)
    policy = _gumbel_one_hot(logits, temperature)
    own = torch.eye(n, dtype=torch.bool, device=obs.device)
    mixed = torch.where(own[:, :, None], policy.unsqueeze(1), action.unsqueeze(1))
    detached = [(w.detach(), c.detach()) for w, c in critic]
    value = q(detached, obs.unsqueeze(1).expand(b, n, *obs.shape[1:]), mixed)
    value = value.diagonal(dim1=1, dim2=2)
    loss_actor = weighted_mean(-value) + loss.logit_penalty * logits.pow(2).mean()
    teacher = batch["agents", "teacher_action"]
    ce = F.cross_entropy(logits.flatten(0, -2), teacher.flatten(), reduction="none")
    loss_actor = loss_actor + loss.imitation_weight * weighted_mean(ce.reshape(b, n))
    return loss_value, loss_actor


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--per-round", type=int, default=20)
    parser.add_argument("--no-compile", action="store_true", help="skip plain_compiled")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    cfg = compose_config(["train.progress=false", "logger=none"])
    trainer = Trainer(cfg, tempfile.mkdtemp())
    _check_default_loss(trainer.loss)
    batches = iter(trainer.collector)
    while len(trainer.buffer) < 4 * cfg.train.batch_size:
        trainer._ingest(next(batches))
    batch = trainer.buffer.sample()
    optims = (trainer.optim_critic, trainer.optim_actor)
    loss = trainer.loss
    pairs = [  # (online, target) parameters, as TorchRL's SoftUpdate pairs them
        pair
        for online, target in (
            (loss.actor_network_params, loss.target_actor_network_params),
            (loss.value_network_params, loss.target_value_network_params),
        )
        for pair in zip(online.values(True, True), target.values(True, True), strict=True)
    ]
    step_size = 1 - trainer.target_updater.eps  # SoftUpdate's lerp weight

    def step(loss_value: torch.Tensor, loss_actor: torch.Tensor, soft_update) -> None:
        for optim in optims:
            optim.zero_grad()
        (loss_value + loss_actor).backward()
        for optim in optims:
            torch.nn.utils.clip_grad_norm_(optim.param_groups[0]["params"], cfg.algo.max_grad_norm)
            optim.step()
        soft_update()

    def trainer_update() -> None:
        losses = trainer.loss(batch)
        step(losses["loss_value"], losses["loss_actor"], trainer.target_updater.step)

    torchrl_soft_update = SoftUpdate(loss, tau=cfg.algo.tau)

    def trainer_softupdate() -> None:
        losses = trainer.loss(batch)
        step(losses["loss_value"], losses["loss_actor"], torchrl_soft_update.step)

    def plain_soft_update() -> None:
        with torch.no_grad():
            for source, target in pairs:
                target.lerp_(source, step_size)

    def plain(batch: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        return plain_losses(loss, batch, gamma=cfg.algo.gamma, temperature=cfg.algo.temperature)

    runs = {
        "trainer": trainer_update,
        "trainer_softupdate": trainer_softupdate,
        "plain": lambda: step(*plain(batch), plain_soft_update),
    }
    compile_s = None
    if not args.no_compile:
        compiled = torch.compile(plain, options={"fallback_random": True})
        start = time.perf_counter()
        step(*compiled(batch), plain_soft_update)
        compile_s = time.perf_counter() - start
        runs["plain_compiled"] = lambda: step(*compiled(batch), plain_soft_update)
    best = dict.fromkeys(runs, float("inf"))
    for _ in range(args.rounds):
        for name, update in runs.items():
            update()  # warm
            start = time.perf_counter()
            for _ in range(args.per_round):
                update()
            best[name] = min(best[name], (time.perf_counter() - start) / args.per_round)
    report = {
        "command": "python benchmarks/update_floor.py"
        + (" --no-compile" if args.no_compile else ""),
        "machine": f"{platform.machine()}, {torch.get_num_threads()} torch thread(s)",
        "torch": torch.__version__,
        "date": time.strftime("%Y-%m-%d"),
        "batch_size": cfg.train.batch_size,
        "ms_per_update": {k: round(1e3 * v, 2) for k, v in best.items()},
        "over_trainer": {k: round(v / best["trainer"], 3) for k, v in best.items()},
        "compile_s": None if compile_s is None else round(compile_s, 1),
    }
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
