"""The critic factory: one code path, one flag for MADDPG's centralised critic.

``critic="mlp"`` (the default) is TorchRL's ``MultiAgentMLP`` over every AGV's or
the AGV's own observation and action; ``critic="neighbours"`` is the
:class:`~agv_torchrl.modules.neighbour_critic.NeighbourCritic` of a warehouse
world, whose size does not depend on the fleet.
"""

from __future__ import annotations

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from tensordict.utils import NestedKey
from torchrl.modules import MultiAgentMLP

from agv_torchrl.modules.neighbour_critic import NeighbourCritic

#: the critics ``make_critic(critic=...)`` builds (``algo.critic``)
CRITICS = ("mlp", "neighbours")


def check_critic_world(critic: str, *, layout: bool) -> None:
    """Refuses the neighbour critic for a world without a layout, which observes no neighbours.

    Examples:
        >>> check_critic_world("neighbours", layout=True)
        >>> check_critic_world("neighbours", layout=False)
        Traceback (most recent call last):
        ...
        ValueError: algo.critic='neighbours' values each AGV from its nearest AGVs, which only a world with a layout observes: use env=warehouse_N (or set env.layout), or algo.critic=mlp
    """
    if critic == "neighbours" and not layout:
        raise ValueError(
            "algo.critic='neighbours' values each AGV from its nearest AGVs, which only a "
            "world with a layout observes: use env=warehouse_N (or set env.layout), or "
            "algo.critic=mlp"
        )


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
    critic: str = "mlp",
    neighbours: slice | None = None,
    neighbour_features: int = 7,
    device: torch.device | str = "cpu",
) -> TensorDictSequential | NeighbourCritic:
    """Builds ``Q_i(o, a)`` for every AGV ``i``, written to ``value_key`` ``[*B, n, 1]``.

    With ``centralised=True`` (MADDPG) each AGV's critic reads every AGV's
    observation and action; with ``False`` (DDPG) it reads only its own.
    TorchRL's :class:`~torchrl.modules.MultiAgentMLP` does the rest.

    ``critic="neighbours"`` builds a
    :class:`~agv_torchrl.modules.neighbour_critic.NeighbourCritic` instead (one set
    of parameters for every AGV; ``share_params`` does not apply): it needs
    ``neighbours``, where the observation's neighbour blocks lie
    (``env.observation_layout()["neighbours"]`` of a world with a layout), and
    reads ``("agents", "neighbour_index")``.

    Examples:
        >>> from tensordict import TensorDict
        >>> critic = make_critic(n_agents=2, observation_dim=5, action_dim=10, centralised=True)
        >>> td = TensorDict({("agents", "observation"): torch.zeros(3, 2, 5),
        ...                  ("agents", "action"): torch.zeros(3, 2, 10)}, batch_size=[3])
        >>> critic(td)["agents", "state_action_value"].shape
        torch.Size([3, 2, 1])
    """
    if critic not in CRITICS:
        raise ValueError(f"critic={critic!r}: expected one of {CRITICS}")
    if critic == "neighbours":
        if neighbours is None:
            raise ValueError(
                "critic='neighbours' needs the observation's neighbour blocks: a world with a "
                "layout (env=warehouse_N), neighbours=env.observation_layout()['neighbours']"
            )
        return NeighbourCritic(
            observation_dim=observation_dim,
            action_dim=action_dim,
            neighbours=neighbours,
            features=neighbour_features,
            centralised=centralised,
            num_cells=num_cells,
            depth=depth,
            observation_key=observation_key,
            action_key=action_key,
            value_key=value_key,
            device=device,
        )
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
