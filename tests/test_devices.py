"""Every tensor the package creates names its device (the CPU stand-in for a GPU check).

This machine has no GPU. What breaks first on one is a tensor created without
``device=``: it lands on the CPU while the rest of the world is on the GPU. A
torch function mode records every tensor factory called from the package's own
code without a device, over the env's paths (reset, step, partial resets, the
shield) and a short training run; there must be none.
"""

from __future__ import annotations

import contextlib
import sys

import pytest
import torch
from torch.overrides import TorchFunctionMode

from agv_torchrl.config import compose_config
from agv_torchrl.envs import AGVEnv
from agv_torchrl.training import Trainer

FACTORIES = {
    torch.arange,
    torch.as_tensor,
    torch.empty,
    torch.eye,
    torch.full,
    torch.linspace,
    torch.ones,
    torch.rand,
    torch.randint,
    torch.randn,
    torch.randperm,
    torch.tensor,
    torch.triu_indices,
    torch.zeros,
}


class FactoriesWithoutDevice(TorchFunctionMode):
    """Records ``file:line factory`` for each factory called without a device from ``where``."""

    def __init__(self, where: str = "/agv_torchrl/") -> None:
        super().__init__()
        self.where = where
        self.calls: set[str] = set()

    def __torch_function__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        converts = func is torch.as_tensor and args and isinstance(args[0], torch.Tensor)
        if func in FACTORIES and kwargs.get("device") is None and not converts:
            caller = sys._getframe(1).f_code.co_filename
            if self.where in caller:
                self.calls.add(f"{caller}:{sys._getframe(1).f_lineno} {func.__name__}")
        return func(*args, **kwargs)


@pytest.mark.parametrize(
    "variant",
    [
        {},
        {
            "collision_response": "stop",
            "action_mask": True,
            "draw_ahead": False,
            "clearance_horizon": 6,
        },
        {"n_agents": 4, "kinematics": "bicycle", "continuous_actions": True},
        {"categorical_actions": True, "collision_response": "terminate"},
        # a warehouse world: the floor's lookups, rays, neighbours, lifelong tasks, the shield
        {
            "n_agents": 6,
            "n_obstacles": 1,
            "n_moving_obstacles": 0,
            "layout": "warehouse_small",
            "tasks": "lifelong",
            "action_mask": True,
            "collision_response": "stop",
            "clearance_horizon": 4,
            "path_hint": True,
        },
    ],
)
def test_the_env_names_the_device_of_every_tensor_it_creates(variant):
    mode = FactoriesWithoutDevice()
    with mode:
        env = AGVEnv(num_envs=8, n_agents=variant.pop("n_agents", 2), device="cpu", **variant)
        td = env.reset()
        for _ in range(40):  # 25-step episodes: partial and full resets
            _, td = env.step_and_maybe_reset(env.rand_action(td))
    assert not mode.calls, sorted(mode.calls)


def test_training_names_the_device_of_every_tensor_it_creates(tmp_path):
    cfg = compose_config(
        [
            "train.episodes=200",
            "train.num_envs=100",
            "train.batch_size=64",
            "train.learning_starts=64",
            "train.update_every=25",
            "train.progress=false",
            "eval.episodes=4",
            "eval.final_episodes=8",
            "buffer.capacity=5000",
            "logger=none",
        ]
    )
    mode = FactoriesWithoutDevice()
    with mode:
        Trainer(cfg, tmp_path / "run").train()
    assert not mode.calls, sorted(mode.calls)


def test_the_planner_and_the_neighbour_critic_name_the_device_of_their_tensors():
    from agv_torchrl.baselines import PlannerPolicy
    from agv_torchrl.modules import make_critic

    mode = FactoriesWithoutDevice()
    env = AGVEnv(
        num_envs=4, n_agents=6, n_obstacles=0, n_moving_obstacles=0, layout="warehouse_small",
        tasks="lifelong", device="cpu",
    )  # fmt: skip
    critic = make_critic(
        n_agents=6, observation_dim=env.obs_dim, action_dim=10, centralised=True,
        critic="neighbours", neighbours=env.observation_layout()["neighbours"],
    )  # fmt: skip
    with mode:
        planner = PlannerPolicy(env)
        td = env.reset()
        for _ in range(5):
            td = env.step(planner(td))["next"]
        critic(planner(td))
    assert not mode.calls, sorted(mode.calls)


def test_the_check_catches_a_tensor_created_without_a_device():
    mode = FactoriesWithoutDevice(where="test_devices.py")
    with mode:
        torch.zeros(3, device="cpu")
        torch.as_tensor(torch.ones(2, device="cpu"))  # a conversion keeps its input's device
        assert not mode.calls
        torch.zeros(3)
    assert [call.split()[-1] for call in mode.calls] == ["zeros"]


class HostRoundTrips(TorchFunctionMode):
    """Counts, per ``(function, call)``, the package's calls that read a tensor on the host.

    On a GPU each is a synchronisation: ``bool(t)``, ``t.item()``, ``t.tolist()``,
    ``t.nonzero()`` (its size depends on the values), boolean-mask indexing...
    """

    READS = {
        torch.Tensor.__bool__,
        torch.Tensor.__int__,
        torch.Tensor.__float__,
        torch.Tensor.__index__,
        torch.Tensor.item,
        torch.Tensor.tolist,
        torch.Tensor.numpy,
        torch.Tensor.cpu,
        torch.Tensor.nonzero,
        torch.nonzero,
        torch.Tensor.masked_select,
        torch.masked_select,
        torch.unique,
        torch.Tensor.unique,
    }

    def __init__(self) -> None:
        super().__init__()
        self.calls: dict[tuple[str, str], int] = {}

    def __torch_function__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        read = func in self.READS
        if func in (torch.Tensor.__getitem__, torch.Tensor.__setitem__) and len(args) > 1:
            index = args[1] if isinstance(args[1], tuple) else (args[1],)
            read = any(isinstance(i, torch.Tensor) and i.dtype == torch.bool for i in index)
        caller = sys._getframe(1).f_code
        if read and "/agv_torchrl/" in caller.co_filename:
            key = (caller.co_name, getattr(func, "__name__", str(func)))
            self.calls[key] = self.calls.get(key, 0) + 1
        return func(*args, **kwargs)


@pytest.mark.parametrize("warehouse", [False, True])
def test_a_step_reads_on_the_host_only_which_worlds_ended(warehouse, monkeypatch):
    # what a GPU step waits for: maybe_reset's one nonzero (which worlds to
    # re-draw), and the action check's one bool when actions are validated;
    # the shield's fall-back, branched on the host on the CPU, is computed
    # outright elsewhere (HOST_BRANCHES) and gives the same masks
    from agv_torchrl.envs import shield

    variant = (
        dict(
            n_agents=6,
            n_obstacles=1,
            n_moving_obstacles=0,
            layout="warehouse_small",
            tasks="lifelong",
            action_mask=True,
            collision_response="stop",
            clearance_horizon=4,
        )  # fmt: skip
        if warehouse
        else {}
    )
    runs = {}
    for branches in (("cpu",), ()):
        monkeypatch.setattr(shield, "HOST_BRANCHES", branches)
        for validate in (False, True):
            env = AGVEnv(num_envs=16, seed=0, validate_actions=validate, **variant)
            td = env.reset()
            trips, masks = HostRoundTrips(), []
            torch.manual_seed(0)
            for _ in range(40):
                with trips if not branches else contextlib.nullcontext():
                    _, td = env.step_and_maybe_reset(env.rand_action(td))
                masks.append(td.get(("agents", "action_mask"), torch.zeros(())).clone())
            runs[branches, validate] = masks
            if not branches:
                expect = {("maybe_reset", "nonzero"): 40}
                if validate:
                    expect[("decode_checked_one_hot", "__bool__")] = 40
                assert trips.calls == expect
    for masks in runs.values():
        assert all(torch.equal(a, b) for a, b in zip(masks, runs[("cpu",), False], strict=True))
    # the fall-back itself: an AGV on top of an obstacle has no safe action
    boxed = dict(
        position=torch.zeros(2, 1, 2), heading=torch.zeros(2, 1), speed=torch.zeros(2, 1),
        parked=torch.zeros(2, 1, dtype=torch.bool), obstacle_velocity=torch.zeros(2, 1, 2),
        obstacles=torch.tensor([[[0.01, 0.0]], [[0.5, 0.5]]]), n_static=1,
        action_table=torch.tensor([[0.5, 0.0], [0.0, 1.0], [-0.5, 0.0]]), dt=0.1,
        collision_distance=0.07, agent_collision_distance=0.07,
    )  # fmt: skip
    masks = []
    for branches in (("cpu",), ()):
        monkeypatch.setattr(shield, "HOST_BRANCHES", branches)
        masks.append(shield.safe_action_mask(**boxed))
    assert torch.equal(masks[0], masks[1])
    assert masks[0][0].sum() == 1 and masks[0][1].all()  # the most room; all clear
