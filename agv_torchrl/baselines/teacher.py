"""A scripted controller as a teacher: its choices written beside the learner's transitions.

Reinforcement learning from scratch explores by trial; a scripted controller
already knows a safe way in most worlds. Learning with a teacher (as in
DDPG from demonstrations, Nair et al. 2018, or PRIMAL's mix of reinforcement
and imitation for multi-robot path finding, Sartoretti et al. 2019) adds to the
actor's loss the cross-entropy between its logits and the teacher's choice on
the replayed observations; the critic learns as before, so the learned policy
is still the one that maximises the return, drawn towards the teacher's
behaviour where the two agree.

:class:`TeacherMix` is the exploration policy of a run with a teacher: it
writes the teacher's choice beside every collected step and, with probability
``share`` per AGV and step, lets the teacher drive, so that the replay holds
the teacher's way through the worlds where the learner's own exploration would
stall (the critic then learns what that way is worth).
:func:`label_teacher_actions` labels any batch of steps after the fact;
:class:`~agv_torchrl.objectives.MADDPGLoss` reads the labels.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

from agv_torchrl.baselines.planner import PlannerPolicy
from agv_torchrl.baselines.potential_field import PotentialFieldPolicy
from agv_torchrl.envs.agv_env import AGVEnv

#: the teachers a config may name (``algo.teacher``); ``"none"``: learning alone
TEACHERS = ("none", "potential_field", "planner")
#: where the teacher's choice (a row of the action table, ``int64 [*B, n_agents]``) goes
TEACHER_ACTION_KEY = ("agents", "teacher_action")


def make_teacher(
    name: str, env: AGVEnv, *, action_key: NestedKey = TEACHER_ACTION_KEY
) -> TensorDictModuleBase | None:
    """The scripted controller ``name`` of :data:`TEACHERS` for ``env`` (``None`` for ``"none"``).

    ``"potential_field"`` reads only the observation, like the learned
    policy; ``"planner"`` plans on the layout's grid from the world state
    (``("agents", "info")``), so it needs a layout.

    Examples:
        >>> env = AGVEnv(num_envs=2, seed=0)
        >>> type(make_teacher("potential_field", env)).__name__
        'PotentialFieldPolicy'
        >>> make_teacher("planner", env)
        Traceback (most recent call last):
        ...
        ValueError: teacher='planner' plans on a layout's grid: use a warehouse env (env.layout=...) or teacher='potential_field'
    """
    if name not in TEACHERS:
        raise ValueError(f"teacher={name!r}: expected one of {TEACHERS}")
    if name == "none":
        return None
    if env.continuous_actions:
        raise ValueError(
            f"teacher={name!r} with continuous actions: a teacher picks rows of the action "
            "table, so it needs discrete actions (env.continuous_actions=false)"
        )
    if name == "planner":
        if env.floor is None:
            raise ValueError(
                "teacher='planner' plans on a layout's grid: use a warehouse env "
                "(env.layout=...) or teacher='potential_field'"
            )
        return PlannerPolicy(env, action_key=action_key)
    return PotentialFieldPolicy(env, action_key=action_key)


def label_teacher_actions(
    tensordict: TensorDictBase,
    teacher: TensorDictModuleBase,
    *,
    action_key: NestedKey = TEACHER_ACTION_KEY,
) -> TensorDictBase:
    """Writes ``teacher``'s choice for every step of ``tensordict`` as table indices (in place).

    ``tensordict``: steps of any batch shape (e.g. a collector's flattened
    batch) holding what the teacher reads (the observation, or the world
    state for the planner). The teacher writes one-hot rows or indices (as the
    env's actions are); the label is always the ``int64`` index ``[*B, n]``.

    Examples:
        >>> env = AGVEnv(num_envs=3, n_agents=2, seed=0)
        >>> td = label_teacher_actions(env.reset(), make_teacher("potential_field", env))
        >>> td[TEACHER_ACTION_KEY].dtype, td[TEACHER_ACTION_KEY].shape
        (torch.int64, torch.Size([3, 2]))
    """
    out = teacher(tensordict.select(*teacher.in_keys, strict=True))
    choice = out.get(teacher.out_keys[0])
    if choice.is_floating_point():  # one-hot rows
        choice = choice.argmax(-1)
    tensordict.set(action_key, choice.long())
    return tensordict


class TeacherMix(TensorDictModuleBase):
    """An exploration policy that labels every step with a teacher's choice and lets it drive some.

    Args:
        policy: the learner's exploration policy (writes ``action_key``).
        teacher: a scripted controller from :func:`make_teacher` (writes
            :data:`TEACHER_ACTION_KEY` in the env's action format).
        share: the probability that an AGV's action at a step is the teacher's
            instead of the policy's (drawn from torch's global RNG, per AGV and
            step); ``0``: the teacher only labels.
        action_key: where the policy writes the action.

    Examples:
        >>> from agv_torchrl.modules import make_actor
        >>> env = AGVEnv(num_envs=4, n_agents=2, seed=0)
        >>> _, explore = make_actor(env.full_action_spec, n_agents=2,
        ...                         observation_dim=env.obs_dim, continuous=False)
        >>> mix = TeacherMix(explore, make_teacher("potential_field", env), share=1.0)
        >>> td = mix(env.reset())
        >>> bool((td["agents", "action"].argmax(-1) == td[TEACHER_ACTION_KEY]).all())
        True
    """

    def __init__(
        self,
        policy: TensorDictModuleBase,
        teacher: TensorDictModuleBase,
        *,
        share: float = 0.0,
        action_key: NestedKey = ("agents", "action"),
    ) -> None:
        super().__init__()
        if not 0.0 <= share <= 1.0:
            raise ValueError(f"share={share!r}: expected a probability in [0, 1]")
        if teacher.out_keys[0] != TEACHER_ACTION_KEY:
            raise ValueError(
                f"the teacher writes {teacher.out_keys[0]!r}: build it with "
                f"make_teacher(..., action_key={TEACHER_ACTION_KEY!r})"
            )
        self.policy = policy
        self.teacher = teacher
        self.share = share
        self.action_key = action_key
        self.in_keys = list(dict.fromkeys([*policy.in_keys, *teacher.in_keys]))
        self.out_keys = list(dict.fromkeys([*policy.out_keys, TEACHER_ACTION_KEY]))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict = self.policy(tensordict)
        with torch.no_grad():
            tensordict = self.teacher(tensordict)
        taught = tensordict.get(TEACHER_ACTION_KEY)  # the env's action format
        if self.share:
            own = tensordict.get(self.action_key)
            agents = taught.shape if not taught.is_floating_point() else taught.shape[:-1]
            drive = torch.rand(agents, device=taught.device) < self.share
            if taught.is_floating_point():
                drive = drive.unsqueeze(-1)
            tensordict.set(self.action_key, torch.where(drive, taught.to(own.dtype), own))
        if taught.is_floating_point():
            taught = taught.argmax(-1)
        tensordict.set(TEACHER_ACTION_KEY, taught.long())
        return tensordict
