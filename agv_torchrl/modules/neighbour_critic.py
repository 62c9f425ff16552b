"""A critic whose size does not depend on the fleet: each AGV's value from itself and its nearest AGVs.

For AGV ``i`` with observation ``o_i``, action ``a_i`` and its ``k`` nearest AGVs
``j`` (``("agents", "neighbour_index")`` of a warehouse world, with the
relative state ``r_ij`` of each in ``o_i``'s ``neighbours`` block and a flag
``p_ij`` of whether it is within the sensor's range):

.. code-block:: text

    e_i  = phi(o_i, a_i)                           the AGV's own embedding
    m_ij = psi(r_ij, e_j)                          a message from neighbour j
    w_ij = softmax_j over {p_ij = 1} of (W_q e_i . W_k m_ij) / sqrt(H)
    Q_i  = rho(e_i, sum_j w_ij W_v m_ij)           (no neighbour in range: the sum is 0)

``phi``, ``psi`` and ``rho`` are MLPs shared by every AGV, so the parameters and
the input size are the same for 8 and 64 AGVs, and permuting the AGVs permutes
their values (the network is permutation-equivariant). With
``centralised=True`` (MADDPG) a neighbour's embedding ``e_j`` includes its action
``a_j``; with ``False`` (DDPG) it is built from ``o_j`` alone (``a_j`` zeroed), so
the critic uses no other AGV's action. In MADDPG's per-AGV actor update the
neighbours' actions can come from another tensor than the AGV's own
(``neighbour_action_key``): see :class:`~agv_torchrl.objectives.MADDPGLoss`.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.modules import MLP

#: where a warehouse world writes each AGV's nearest AGVs (``[*B, n, k]`` int64)
NEIGHBOUR_INDEX_KEY = ("agents", "neighbour_index")
#: where MADDPG's per-AGV actor update puts the actions the neighbours are valued with
NEIGHBOUR_ACTION_KEY = ("agents", "neighbour_action")


class NeighbourCritic(TensorDictModuleBase):
    """``Q_i`` from AGV ``i`` and its nearest AGVs, by attention (see the module).

    Args:
        observation_dim: size of one AGV's observation.
        action_dim: size of one AGV's action.
        neighbours: where the ``k`` neighbour blocks lie in the observation
            (``env.observation_layout()["neighbours"]``).
        features: entries per neighbour block, the last the in-range flag
            (:data:`~agv_torchrl.envs.agv_env.NEIGHBOUR_FEATURES`).
        centralised: value the neighbours' actions too (MADDPG).
        num_cells: hidden width ``H``.
        depth: hidden layers of ``phi`` and ``rho``.
        observation_key: where the observation is read.
        action_key: where the action is read.
        value_key: where ``Q`` is written ``[*B, n, 1]``.
        device: where the parameters live.

    Examples:
        >>> from tensordict import TensorDict
        >>> critic = NeighbourCritic(observation_dim=12, action_dim=10,
        ...                          neighbours=slice(4, 11), features=7)
        >>> td = TensorDict({("agents", "observation"): torch.zeros(3, 5, 12),
        ...                  ("agents", "action"): torch.zeros(3, 5, 10),
        ...                  ("agents", "neighbour_index"): torch.zeros(3, 5, 1, dtype=torch.long)},
        ...                 batch_size=[3])
        >>> critic(td)["agents", "state_action_value"].shape
        torch.Size([3, 5, 1])
    """

    def __init__(
        self,
        *,
        observation_dim: int,
        action_dim: int,
        neighbours: slice,
        features: int,
        centralised: bool = True,
        num_cells: int = 64,
        depth: int = 2,
        observation_key: NestedKey = ("agents", "observation"),
        action_key: NestedKey = ("agents", "action"),
        value_key: NestedKey = ("agents", "state_action_value"),
        device: torch.device | str = "cpu",
    ) -> None:
        super().__init__()
        width = neighbours.stop - neighbours.start
        if features < 1 or width % features or width == 0:
            raise ValueError(
                f"neighbours={neighbours}: expected a non-empty slice of whole blocks of "
                f"{features} features (the observation of a world with a layout and "
                "n_neighbours >= 1)"
            )
        self.k = width // features
        self.neighbours = neighbours
        self.features = features
        self.centralised = centralised
        self.in_keys = [observation_key, action_key, NEIGHBOUR_INDEX_KEY]
        self.out_keys = [value_key]
        self.action_key = action_key
        self.observation_key = observation_key
        h = num_cells
        mlp = dict(activation_class=torch.nn.ReLU, device=device)
        self.phi = MLP(
            in_features=observation_dim + action_dim, out_features=h, num_cells=[h] * depth, **mlp
        )
        self.psi = MLP(in_features=features + h, out_features=h, num_cells=[h], **mlp)
        self.query = torch.nn.Linear(h, h, device=device)
        self.key = torch.nn.Linear(h, h, device=device)
        self.value = torch.nn.Linear(h, h, device=device)
        self.rho = MLP(in_features=2 * h, out_features=1, num_cells=[h] * depth, **mlp)
        self.scale = 1.0 / math.sqrt(h)

    def values(
        self,
        observation: torch.Tensor,
        action: torch.Tensor,
        index: torch.Tensor,
        neighbour_action: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """``[*B, n, 1]`` values; ``neighbour_action`` (default ``action``) values the neighbours.

        The formulas of the module, with the linear maps moved to where they
        touch ``n`` rows instead of ``n k`` (the same function and parameters as
        :meth:`values_direct`, up to float rounding):

        * ``psi``'s first layer on ``(r_ij, e_j)`` is ``A r_ij + B e_j + c``:
          ``B e_j`` is computed once per AGV and picked for each pair;
        * ``W_q e_i . (W_k m_ij + b_k) = (W_k^T W_q e_i) . m_ij + W_q e_i . b_k``;
        * ``sum_j w_ij (W_v m_ij + b_v) = W_v (sum_j w_ij m_ij) + b_v sum_j w_ij``.
        """
        own, others, blocks, present = self._embed(observation, action, neighbour_action)
        n, h = own.shape[-2], own.shape[-1]
        first, activation, last = self.psi[0], self.psi[1], self.psi[2]
        f = self.features
        # B e_j of every AGV, then each AGV's k neighbours' rows of it
        theirs = F.linear(others, first.weight[:, f:]).reshape(-1, h)
        batch = index.shape[:-2]
        offset = torch.arange(0, theirs.shape[0], n, device=index.device).view(*batch, 1, 1)
        picked = theirs.index_select(0, (index + offset).reshape(-1))
        picked = picked.view(*batch, n, self.k, h)
        hidden = activation(F.linear(blocks, first.weight[:, :f], first.bias) + picked)
        message = last(hidden)  # m_ij [*B, n, k, H]
        query = self.query(own)
        score = (message * (query @ self.key.weight).unsqueeze(-2)).sum(-1)
        score = (score + (query * self.key.bias).sum(-1, keepdim=True)) * self.scale
        weight = self._weights(score, present)
        mixed = (weight.unsqueeze(-1) * message).sum(-2)
        context = (
            F.linear(mixed, self.value.weight) + weight.sum(-1, keepdim=True) * self.value.bias
        )
        return self.rho(torch.cat((own, context), -1))

    def values_direct(
        self,
        observation: torch.Tensor,
        action: torch.Tensor,
        index: torch.Tensor,
        neighbour_action: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """:meth:`values` term by term as the module's formulas read (each message through every map).

        Slower (every linear map runs on the ``n k`` messages); the reference
        :meth:`values` is tested and benchmarked against.
        """
        own, others, blocks, present = self._embed(observation, action, neighbour_action)
        batch = index.shape[:-2]
        n, h = own.shape[-2], own.shape[-1]
        flat = index.reshape(*batch, n * self.k, 1).expand(*batch, n * self.k, h)
        e_j = others.gather(-2, flat).view(*batch, n, self.k, h)
        message = self.psi(torch.cat((blocks, e_j), -1))  # [*B, n, k, H]
        score = (self.query(own).unsqueeze(-2) * self.key(message)).sum(-1) * self.scale
        weight = self._weights(score, present)
        context = (weight.unsqueeze(-1) * self.value(message)).sum(-2)
        return self.rho(torch.cat((own, context), -1))

    def _embed(
        self,
        observation: torch.Tensor,
        action: torch.Tensor,
        neighbour_action: torch.Tensor | None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """``e_i`` and the embeddings the neighbours are valued with, the blocks ``r_ij``, ``p_ij``."""
        action = action.to(observation.dtype)
        own = self.phi(torch.cat((observation, action), -1))  # [*B, n, H]
        if neighbour_action is None and self.centralised:
            others = own
        else:
            theirs = neighbour_action if self.centralised else torch.zeros_like(action)
            others = self.phi(torch.cat((observation, theirs.to(observation.dtype)), -1))
        blocks = observation[..., self.neighbours].unflatten(-1, (self.k, self.features))
        present = blocks[..., -1] > 0.5  # [*B, n, k]
        return own, others, blocks, present

    @staticmethod
    def _weights(score: torch.Tensor, present: torch.Tensor) -> torch.Tensor:
        # out-of-range neighbours get no weight (and none in range: all weights zero)
        return torch.softmax(score.masked_fill(~present, -1.0e9), -1) * present

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        value = self.values(
            tensordict.get(self.observation_key),
            tensordict.get(self.action_key),
            tensordict.get(NEIGHBOUR_INDEX_KEY),
            tensordict.get(NEIGHBOUR_ACTION_KEY, None),
        )
        tensordict.set(self.out_keys[0], value)
        return tensordict
