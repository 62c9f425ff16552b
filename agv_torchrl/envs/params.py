"""The scenario parameters of :class:`~agv_torchrl.envs.AGVEnv` as a dataclass.

:class:`AGVEnvParams` is built from ``AGVEnv.__init__``'s own signature, so the
env's keyword arguments are the single definition of every ``env.*`` key
(name, type and default). The arguments that describe how a batch of worlds is
run rather than which world it is (:data:`RUNTIME_ARGUMENTS`) stay out.
"""

from __future__ import annotations

import dataclasses
import inspect
import typing

from agv_torchrl.envs.agv_env import AGVEnv

#: ``AGVEnv`` arguments that are not scenario parameters: the batch size, the
#: device, the seed, episode bookkeeping, input checks, how resets draw, and the two action
#: options that take Python objects (``action_table``) or change the action spec
#: (``categorical_actions``).
RUNTIME_ARGUMENTS = (
    "num_envs",
    "device",
    "seed",
    "terminate_on_completion",
    "validate_actions",
    "draw_ahead",
    "action_table",
    "categorical_actions",
)


#: scenario arguments whose Python type a config cannot hold, and the type it holds
#: instead: a layout is named in a config (a shipped layout or a ``.map`` path), while
#: Python code may also pass a ``Layout`` object
CONFIG_TYPES = {"layout": typing.Optional[str]}  # noqa: UP045 (a runtime type for OmegaConf)


def scenario_fields(env_cls: type[AGVEnv] = AGVEnv) -> list[tuple[str, type, dataclasses.Field]]:
    """``(name, type, field)`` of every keyword argument of ``env_cls`` that is a scenario parameter.

    Examples:
        >>> names = [name for name, _, _ in scenario_fields()]
        >>> names[:3], "num_envs" in names
        (['n_agents', 'n_obstacles', 'n_moving_obstacles'], False)
    """
    hints = typing.get_type_hints(env_cls.__init__)
    fields = []
    for name, param in inspect.signature(env_cls.__init__).parameters.items():
        if name == "self" or name in RUNTIME_ARGUMENTS or param.kind != param.KEYWORD_ONLY:
            continue
        kind = CONFIG_TYPES.get(name, hints[name])
        fields.append((name, kind, dataclasses.field(default=param.default)))
    return fields


AGVEnvParams = dataclasses.make_dataclass("AGVEnvParams", scenario_fields())
AGVEnvParams.__module__ = __name__
AGVEnvParams.__doc__ = """The scenario arguments of :class:`~agv_torchrl.envs.AGVEnv`, with its defaults.

    Built from the env's signature (see :func:`scenario_fields`); it holds values
    and does not check them: ``AGVEnv(**dataclasses.asdict(params))`` does.

    Examples:
        >>> params = AGVEnvParams(n_agents=3)
        >>> params.n_agents, params.max_steps
        (3, 25)
        >>> env = AGVEnv(num_envs=2, **dataclasses.asdict(params))
        >>> env.n_agents
        3
    """
