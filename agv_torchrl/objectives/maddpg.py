"""DDPG and MADDPG losses for the AGV world: one code path, TorchRL's ``DDPGLoss`` underneath."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase, unravel_key
from tensordict.nn import TensorDictModule, dispatch
from tensordict.utils import NestedKey
from torchrl.envs.utils import ExplorationType
from torchrl.objectives import DDPGLoss, ValueEstimators
from torchrl.objectives.utils import distance_loss

ACTOR_UPDATES = ("joint", "per_agent")


class MADDPGLoss(DDPGLoss):
    """TorchRL's :class:`~torchrl.objectives.DDPGLoss` with the multi-agent pieces it lacks.

    * Multi-agent keys are set (``("agents", "reward")``, ``("agents", "done")``,
      ``("agents", "terminated")``, ``("agents", "state_action_value")``).
    * The priority written to ``("agents", "td_error")`` is ``|delta|`` per AGV
      (TorchRL writes the squared error); the replay buffer reduces it over AGVs.
    * Importance weights ``[batch]`` (``"priority_weight"``) weight the per-AGV
      losses ``[batch, n_agents]``.
    * ``actor_update="per_agent"`` is the original MADDPG update: in AGV i's
      actor loss only AGV i's action comes from its current policy, the others'
      come from the buffer. ``"joint"`` re-runs every actor, as ``DDPGLoss`` does.
      With decentralised critics both are the same. With the neighbour critic
      (:class:`~agv_torchrl.modules.neighbour_critic.NeighbourCritic`) the
      per-AGV update is one pass: the neighbours' actions are handed to it from
      the buffer under ``("agents", "neighbour_action")``.
    * ``logit_penalty * mean(logits ** 2)`` is added to the actor loss (the
      original MADDPG's regulariser of discrete actors).
    * ``imitation_weight * CE(logits, teacher)`` is added to the actor loss
      where the batch holds a scripted teacher's choice under
      ``("agents", "teacher_action")`` (see
      :mod:`agv_torchrl.baselines.teacher`): the cross-entropy between each
      AGV's logits and the teacher's row of the action table, per AGV and
      importance-weighted like the other terms. Discrete actors only.

    Args:
        actor_network: the actor (writes ``("agents", "action")``).
        value_network: the critic (writes ``("agents", "state_action_value")``).
        n_agents: number of AGVs.
        gamma: discount factor.
        actor_update: ``"joint"`` or ``"per_agent"``.
        centralised: whether the critic is centralised (``per_agent`` needs it to matter).
        logit_penalty: weight of the logit regulariser (discrete actors).
        imitation_weight: weight of the cross-entropy to the teacher's choice
            (``0``: no imitation term; the batch needs no teacher key).
        loss_function: ``"l2"``, ``"l1"`` or ``"smooth_l1"``.

    Keys are TorchRL's (``loss.set_keys(...)``): those of ``DDPGLoss``, set to
    the ``"agents"`` group, plus ``action`` (``("agents", "action")``) and
    ``logits`` (``("agents", "logits")``; the logit penalty reads it when the
    actor writes it).

    Examples:
        >>> from agv_torchrl.envs import AGVEnv
        >>> from agv_torchrl.modules import make_actor, make_critic
        >>> env = AGVEnv(num_envs=8, n_agents=2, seed=0)
        >>> actor, _ = make_actor(env.full_action_spec, n_agents=2,
        ...                       observation_dim=env.obs_dim, continuous=False)
        >>> critic = make_critic(n_agents=2, observation_dim=env.obs_dim, action_dim=10,
        ...                      centralised=True)
        >>> loss = MADDPGLoss(actor, critic, n_agents=2, gamma=0.95)
        >>> td = add_agent_done(env.rollout(5, actor).reshape(-1))
        >>> out = loss(td)
        >>> sorted(k for k in out.keys() if k.startswith("loss"))
        ['loss_actor', 'loss_value']
        >>> td["agents", "td_error"].shape
        torch.Size([40, 2])
    """

    @dataclass
    class _AcceptedKeys(DDPGLoss._AcceptedKeys):
        """DDPGLoss's keys, plus where the actor writes its action and its logits.

        Attributes:
            action: the actor's action (``[*B, n_agents, A]``).
            logits: the actor's logits (discrete actors), read by the logit penalty.
            neighbour_index: a critic that reads it is a neighbour critic.
            neighbour_action: where the per-AGV update hands a neighbour critic the
                buffer's actions of the neighbours.
            teacher_action: a scripted teacher's choice (``int64 [*B, n_agents]``),
                read by the imitation term.
        """

        action: NestedKey = ("agents", "action")
        logits: NestedKey = ("agents", "logits")
        neighbour_index: NestedKey = ("agents", "neighbour_index")
        neighbour_action: NestedKey = ("agents", "neighbour_action")
        teacher_action: NestedKey = ("agents", "teacher_action")

    default_keys = _AcceptedKeys

    def __init__(
        self,
        actor_network: TensorDictModule,
        value_network: TensorDictModule,
        *,
        n_agents: int,
        gamma: float,
        actor_update: str = "per_agent",
        centralised: bool = True,
        logit_penalty: float = 0.0,
        imitation_weight: float = 0.0,
        loss_function: str = "l2",
    ) -> None:
        if actor_update not in ACTOR_UPDATES:
            raise ValueError(f"actor_update={actor_update!r}: expected one of {ACTOR_UPDATES}")
        if not 0.0 <= gamma <= 1.0:
            raise ValueError(f"gamma={gamma!r}: expected a value in [0, 1]")
        if logit_penalty < 0:
            raise ValueError(f"logit_penalty={logit_penalty!r}: expected >= 0")
        if not 0.0 <= imitation_weight < float("inf"):
            raise ValueError(f"imitation_weight={imitation_weight!r}: expected a finite value >= 0")
        super().__init__(
            actor_network,
            value_network,
            loss_function=loss_function,
            delay_actor=True,
            delay_value=True,
        )
        self.set_keys(
            reward=("agents", "reward"),
            done=("agents", "done"),
            terminated=("agents", "terminated"),
            state_action_value=("agents", "state_action_value"),
            priority=("agents", "td_error"),
        )
        self.make_value_estimator(ValueEstimators.TD0, gamma=gamma)
        # LossModule runs its losses in DETERMINISTIC mode, where a one-hot actor gives an
        # arg-max without gradient; RANDOM draws the differentiable relaxed sample (and is
        # the same as DETERMINISTIC for TanhDelta actors)
        self.deterministic_sampling_mode = ExplorationType.RANDOM
        self.n_agents = n_agents
        self.actor_update = actor_update
        self.centralised = centralised
        self.logit_penalty = logit_penalty
        self.imitation_weight = imitation_weight

    def _reduce(self, loss: torch.Tensor, tensordict: TensorDictBase) -> torch.Tensor:
        """The per-AGV losses ``[batch, n_agents]``, importance-weighted by ``[batch]`` weights."""
        weights = self._maybe_get_priority_weight(tensordict)
        if weights is not None:
            weights = weights.reshape(-1, 1)  # [batch] -> [batch, 1], broadcast over agents
        return self._reduce_loss(loss, weights=weights)

    def loss_value(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict]:
        """The critics' TD loss (Eq. 14), importance-weighted; writes the priorities.

        Side effect: ``|Q_i - y_i|`` per AGV is written in place into
        ``tensordict[tensor_keys.priority]`` (default ``("agents", "td_error")``),
        where the trainer (or ``update_tensordict_priority``) reads it.
        """
        td_copy = tensordict.select(*self.value_network.in_keys, strict=False).detach()
        with self.value_network_params.to_module(self.value_network, preserve_module_state=False):
            self.value_network(td_copy)
        predicted = td_copy.get(self.tensor_keys.state_action_value).squeeze(-1)  # [B, n]
        target = self.value_estimator.value_estimate(
            tensordict, target_params=self._cached_target_params
        ).squeeze(-1)
        loss = distance_loss(predicted, target, loss_function=self.loss_function)
        delta = (predicted - target).detach()
        tensordict.set(self.tensor_keys.priority, delta.abs(), inplace=True)
        loss = self._reduce(loss, tensordict)
        return loss, {"td_error": delta.abs().mean(), "pred_value": predicted.detach().mean()}

    def loss_actor(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict]:
        """The actors' loss ``-Q`` (Eq. 13) by :attr:`actor_update`, plus the logit penalty."""
        td_copy = tensordict.select(
            *self.actor_in_keys, *self.value_exclusive_keys, strict=False
        ).detach()
        buffer_action = tensordict.get(self.tensor_keys.action)
        with self.actor_network_params.to_module(self.actor_network, preserve_module_state=False):
            td_copy = self.actor_network(td_copy)
        neighbour_critic = self.tensor_keys.neighbour_index in self.value_network.in_keys
        if self.actor_update == "per_agent" and self.centralised and neighbour_critic:
            # each AGV valued with its own new action and its neighbours' from the buffer
            td_copy.set(self.tensor_keys.neighbour_action, buffer_action.detach())
            with self._cached_detached_value_params.to_module(
                self.value_network, preserve_module_state=False
            ):
                td_copy = self.value_network(td_copy)
            value = td_copy.get(self.tensor_keys.state_action_value).squeeze(-1)
        elif self.actor_update == "per_agent" and self.centralised and self.n_agents > 1:
            value = self._per_agent_value(td_copy, buffer_action)
        else:
            with self._cached_detached_value_params.to_module(
                self.value_network, preserve_module_state=False
            ):
                td_copy = self.value_network(td_copy)
            value = td_copy.get(self.tensor_keys.state_action_value).squeeze(-1)
        loss = self._reduce(-value, tensordict)
        metadata = {}
        logits = td_copy.get(self.tensor_keys.logits, None)
        if self.logit_penalty and logits is not None:
            penalty = logits.pow(2).mean()
            loss = loss + self.logit_penalty * penalty
            metadata["logit_penalty"] = penalty.detach()
        if self.imitation_weight:
            imitation, agreement = self._imitation(logits, tensordict)
            loss = loss + self.imitation_weight * imitation
            metadata["imitation"] = imitation.detach()
            metadata["teacher_agreement"] = agreement
        return loss, metadata

    def _imitation(
        self, logits: torch.Tensor | None, tensordict: TensorDictBase
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """The importance-weighted cross-entropy to the teacher, and the share of agreement."""
        key = self.tensor_keys.teacher_action
        if logits is None:
            raise ValueError(
                f"imitation_weight={self.imitation_weight!r} needs a discrete actor that writes "
                f"its logits under {self.tensor_keys.logits!r}"
            )
        teacher = tensordict.get(key, None)
        if teacher is None:
            raise KeyError(
                f"imitation_weight={self.imitation_weight!r} but the batch has no {key!r}: label "
                "the collected steps with agv_torchrl.baselines.label_teacher_actions"
            )
        ce = torch.nn.functional.cross_entropy(
            logits.flatten(0, -2), teacher.flatten(), reduction="none"
        ).reshape(teacher.shape)  # [B, n]
        agreement = (logits.detach().argmax(-1) == teacher).float().mean()
        return self._reduce(ce, tensordict), agreement

    def _per_agent_value(
        self, td_copy: TensorDictBase, buffer_action: torch.Tensor
    ) -> torch.Tensor:
        """``Q_i(o, a_1, .., pi_i(o_i), .., a_n)`` for every ``i`` in one batched pass."""
        n = self.n_agents
        policy_action = td_copy.get(self.tensor_keys.action)  # [B, n, A]
        own = torch.eye(n, dtype=torch.bool, device=policy_action.device)  # [copy, agent]
        mixed = torch.where(
            own[:, :, None], policy_action.unsqueeze(1), buffer_action.detach().unsqueeze(1)
        )  # [B, copy, n, A]
        copies = td_copy.unsqueeze(1).expand(td_copy.shape[0], n).clone(False)
        copies.set(self.tensor_keys.action, mixed)
        with self._cached_detached_value_params.to_module(
            self.value_network, preserve_module_state=False
        ):
            copies = self.value_network(copies)
        value = copies.get(self.tensor_keys.state_action_value).squeeze(-1)  # [B, copy, n]
        return value.diagonal(dim1=1, dim2=2)  # [B, n]: copy i, agent i

    @dispatch
    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        """``loss_actor``, ``loss_value`` and diagnostics (``td_error``, ``pred_value``)."""
        loss_value, metadata = self.loss_value(tensordict)
        loss_actor, metadata_actor = self.loss_actor(tensordict)
        return TensorDict(
            {"loss_actor": loss_actor, "loss_value": loss_value, **metadata, **metadata_actor},
            batch_size=[],
        )


def add_agent_done(
    tensordict: TensorDictBase,
    group: str = "agents",
    agent_ended_key: NestedKey | None = None,
) -> TensorDictBase:
    """Copies the root ``done``/``terminated`` of ``"next"`` into the agent group.

    TorchRL's value estimators need the done flags shaped like the per-agent
    reward ``[*B, n, 1]``; the env writes them once per world ``[*B, 1]``. With
    ``agent_ended_key`` (a ``[*B, n]`` flag under ``"next"``, e.g.
    ``("agents", "info", "stopped")`` of ``AGVEnv(collision_response="terminate")``)
    an AGV whose own episode ended is done and terminated too, so that its value
    target does not bootstrap past its end.

    Examples:
        >>> td = TensorDict({("next", "done"): torch.ones(4, 1, dtype=torch.bool),
        ...                  ("next", "terminated"): torch.zeros(4, 1, dtype=torch.bool),
        ...                  ("next", "agents", "reward"): torch.zeros(4, 2, 1)}, batch_size=[4])
        >>> add_agent_done(td)["next", "agents", "done"].shape
        torch.Size([4, 2, 1])
    """
    reward = tensordict.get(("next", group, "reward"))
    ended = None
    if agent_ended_key is not None:
        ended = tensordict.get(unravel_key(("next", agent_ended_key))).unsqueeze(-1).bool()
    for key in ("done", "terminated"):
        flag = tensordict.get(("next", key)).unsqueeze(-2).expand(reward.shape)
        tensordict.set(("next", group, key), flag if ended is None else flag | ended)
    return tensordict
