"""Decentralised actors (one per AGV) built from TorchRL modules."""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from tensordict.utils import NestedKey
from torchrl.data import Composite
from torchrl.envs.utils import ExplorationType
from torchrl.modules import AdditiveGaussianModule, MultiAgentMLP, ProbabilisticActor, TanhDelta

from agv_torchrl.modules.distributions import GumbelOneHotCategorical


def make_actor(
    action_spec: Composite,
    *,
    n_agents: int,
    observation_dim: int,
    continuous: bool,
    share_params: bool = False,
    num_cells: int = 64,
    depth: int = 2,
    temperature: float = 1.0,
    gradient: str = "gumbel",
    noise_sigma: float = 0.1,
    observation_key: NestedKey = ("agents", "observation"),
    action_key: NestedKey = ("agents", "action"),
    mask_key: NestedKey | None = None,
    device: torch.device | str = "cpu",
) -> tuple[ProbabilisticActor, TensorDictModule]:
    """Builds the actor and its exploration policy.

    Discrete actions (one-hot rows of the action table): an MLP per AGV writes
    logits; the actor samples a :class:`GumbelOneHotCategorical` in
    ``ExplorationType.RANDOM`` (exploration and the actor loss) and takes the
    arg-max in ``ExplorationType.DETERMINISTIC`` (evaluation). The exploration
    policy is the actor itself.

    Continuous actions: the MLP writes ``param`` squashed by ``TanhDelta`` into
    the action bounds; exploration adds Gaussian noise of std ``noise_sigma``
    (``AdditiveGaussianModule``, clipped to the spec by TorchRL).

    Args:
        action_spec: the env's full action spec (``env.full_action_spec``).
        n_agents: number of AGVs.
        observation_dim: size of one AGV's observation.
        continuous: whether the action is continuous.
        share_params: one network for all AGVs (else one per AGV).
        num_cells: hidden width.
        depth: number of hidden layers.
        temperature: Gumbel-softmax temperature (unused with
            ``gradient="pass_through"``).
        gradient: ``"gumbel"`` (straight-through Gumbel-softmax) or ``"pass_through"``.
        noise_sigma: exploration noise of the continuous actor.
        observation_key: where the observation is read.
        action_key: where the action is written.
        mask_key: where a boolean ``[*B, n_agents, A]`` action mask is read (e.g.
            ``("agents", "action_mask")``, the env's safety shield): masked rows
            are never chosen, in exploration, deterministic mode and the actor
            loss. ``None``: no mask. Discrete actions only.
        device: parameter device.

    Returns:
        ``(actor, exploration_policy)``.

    Examples:
        >>> from agv_torchrl.envs import AGVEnv
        >>> env = AGVEnv(num_envs=4, n_agents=2)
        >>> actor, explore = make_actor(env.full_action_spec, n_agents=2,
        ...                             observation_dim=env.obs_dim, continuous=False)
        >>> explore(env.reset())["agents", "action"].shape
        torch.Size([4, 2, 10])
    """
    spec = action_spec[action_key]
    group = action_key[:-1] if isinstance(action_key, tuple) else ()
    n_out = spec.shape[-1]
    mlp = MultiAgentMLP(
        n_agent_inputs=observation_dim,
        n_agent_outputs=n_out,
        n_agents=n_agents,
        centralised=False,
        share_params=share_params,
        depth=depth,
        num_cells=num_cells,
        activation_class=torch.nn.ReLU,
        device=device,
    )
    if continuous and mask_key is not None:
        raise ValueError(
            f"mask_key={mask_key!r} with continuous=True: an action mask selects rows of the "
            "action table, so it needs discrete actions"
        )
    if continuous:
        param_key = (*group, "param")
        net = TensorDictModule(mlp, in_keys=[observation_key], out_keys=[param_key])
        actor = ProbabilisticActor(
            net,
            in_keys={"param": param_key},
            out_keys=[action_key],
            spec=spec,
            distribution_class=TanhDelta,
            # the bounds of one AGV's action (the spec repeats them over worlds and AGVs)
            distribution_kwargs={
                "low": spec.space.low.reshape(-1, n_out)[0],
                "high": spec.space.high.reshape(-1, n_out)[0],
            },
            default_interaction_type=ExplorationType.DETERMINISTIC,
            return_log_prob=False,
        )
        noise = AdditiveGaussianModule(
            spec=spec,
            sigma_init=noise_sigma,
            sigma_end=noise_sigma,
            annealing_num_steps=1,
            action_key=action_key,
            device=device,
        )
        return actor, TensorDictSequential(actor, noise)
    logits_key = (*group, "logits")
    net = TensorDictModule(mlp, in_keys=[observation_key], out_keys=[logits_key])
    dist_key = logits_key
    if mask_key is not None:
        # the distribution reads masked logits; the loss's logit penalty the raw ones
        dist_key = (*group, "masked_logits")
        net = TensorDictSequential(
            net,
            TensorDictModule(MaskLogits(), in_keys=[logits_key, mask_key], out_keys=[dist_key]),
        )
    actor = ProbabilisticActor(
        net,
        in_keys={"logits": dist_key},
        out_keys=[action_key],
        spec=spec,
        distribution_class=GumbelOneHotCategorical,
        distribution_kwargs={"temperature": temperature, "gradient": gradient},
        default_interaction_type=ExplorationType.RANDOM,
        return_log_prob=False,
    )
    return actor, actor


class MaskLogits(torch.nn.Module):
    """Logits with the masked-out actions pushed to a very low value (never sampled).

    Examples:
        >>> MaskLogits()(torch.zeros(1, 3), torch.tensor([[True, False, True]])).tolist()
        [[0.0, -1000000000.0, 0.0]]
    """

    #: low enough that softmax gives exactly 0, finite so that no NaN can arise
    LOW = -1e9

    def forward(self, logits: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        return logits.masked_fill(~mask, self.LOW)
