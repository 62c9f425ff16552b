"""The critic factory: one code path, one flag for MADDPG's centralised critic."""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from tensordict.utils import NestedKey
from torchrl.modules import MultiAgentMLP


class _Concat(torch.nn.Module):
    def forward(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return torch.cat((observation, action.to(observation.dtype)), dim=-1)


def make_critic(
    *,
    n_agents: int,
    observation_dim: int,
    action_dim: int,
    centralised: bool,
    share_params: bool = False,
    num_cells: int = 64,
    depth: int = 2,
    observation_key: NestedKey = ("agents", "observation"),
    action_key: NestedKey = ("agents", "action"),
    value_key: NestedKey = ("agents", "state_action_value"),
    device: torch.device | str = "cpu",
) -> TensorDictSequential:
    """Builds ``Q_i(o, a)`` for every AGV ``i``, written to ``value_key`` ``[*B, n, 1]``.

    With ``centralised=True`` (MADDPG) each AGV's critic reads every AGV's
    observation and action; with ``False`` (DDPG) it reads only its own.
    TorchRL's :class:`~torchrl.modules.MultiAgentMLP` does the rest.

    Examples:
        >>> from tensordict import TensorDict
        >>> critic = make_critic(n_agents=2, observation_dim=5, action_dim=10, centralised=True)
        >>> td = TensorDict({("agents", "observation"): torch.zeros(3, 2, 5),
        ...                  ("agents", "action"): torch.zeros(3, 2, 10)}, batch_size=[3])
        >>> critic(td)["agents", "state_action_value"].shape
        torch.Size([3, 2, 1])
    """
    group = value_key[:-1] if isinstance(value_key, tuple) else ()
    joint_key = (*group, "observation_action")
    mlp = MultiAgentMLP(
        n_agent_inputs=observation_dim + action_dim,
        n_agent_outputs=1,
        n_agents=n_agents,
        centralised=centralised,
        share_params=share_params,
        depth=depth,
        num_cells=num_cells,
        activation_class=torch.nn.ReLU,
        device=device,
    )
    return TensorDictSequential(
        TensorDictModule(_Concat(), in_keys=[observation_key, action_key], out_keys=[joint_key]),
        TensorDictModule(mlp, in_keys=[joint_key], out_keys=[value_key]),
    )
