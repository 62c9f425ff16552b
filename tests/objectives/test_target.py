"""ForeachSoftUpdate against TorchRL's SoftUpdate."""

import copy

import pytest
import torch
from torchrl.objectives import SoftUpdate

from agv_torchrl.config import compose_config
from agv_torchrl.objectives import ForeachSoftUpdate
from agv_torchrl.training import Trainer
from agv_torchrl.training.builders import make_env, make_learner


@pytest.fixture()
def loss():
    cfg = compose_config([])
    return make_learner(cfg, make_env(cfg, num_envs=1, seed=0)).loss


def _targets(loss):
    return [
        t.clone()
        for params in (loss.target_actor_network_params, loss.target_value_network_params)
        for t in params.values(True, True)
    ]


def _move_sources(loss, seed):
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for params in (loss.actor_network_params, loss.value_network_params):
            for p in params.values(True, True):
                p.add_(torch.randn(p.shape, generator=gen))


def test_foreach_soft_update_gives_soft_updates_bits(loss):
    twin = copy.deepcopy(loss)
    ours, theirs = ForeachSoftUpdate(loss, tau=0.01), SoftUpdate(twin, tau=0.01)
    initial = _targets(loss)
    for step in range(20):
        _move_sources(loss, step)
        _move_sources(twin, step)
        ours.step()
        theirs.step()
    before = _targets(loss)
    assert all(torch.equal(a, b) for a, b in zip(before, _targets(twin), strict=True))
    assert not any(torch.equal(a, b) for a, b in zip(before, initial, strict=True))  # they moved


def test_foreach_soft_update_follows_eps_and_loaded_weights(loss):
    updater = ForeachSoftUpdate(loss, tau=0.01)
    updater.eps = 0.0  # the targets become the sources
    state = {k: v + 1 for k, v in loss.state_dict().items()}
    loss.load_state_dict(state)  # in place: the updater's pairs still are the loss's tensors
    updater.step()
    sources = [
        p
        for params in (loss.actor_network_params, loss.value_network_params)
        for p in params.values(True, True)
    ]
    assert all(torch.equal(t, s) for t, s in zip(_targets(loss), sources, strict=True))


def test_foreach_soft_update_follows_a_loss_moved_to_another_dtype(loss):
    updater = ForeachSoftUpdate(loss, tau=0.5)
    loss.to(torch.float64)
    _move_sources(loss, 0)
    before = _targets(loss)
    updater.step()
    after = _targets(loss)
    assert all(t.dtype == torch.float64 for t in after)
    assert not any(torch.equal(a, b) for a, b in zip(before, after, strict=True))


def test_foreach_soft_update_refuses_a_target_in_a_graph(loss):
    updater = ForeachSoftUpdate(loss, tau=0.01)
    updater.pairs[0][0].requires_grad_(True)
    with pytest.raises(RuntimeError, match="part of a graph"):
        updater.step()


def test_trainers_updates_are_soft_updates_bits(tmp_path):
    """The trainer's updates with ForeachSoftUpdate move every parameter as with SoftUpdate."""
    cfg = compose_config(
        ["train.num_envs=4", "train.batch_size=64", "buffer.capacity=2000", "logger=none"]
    )
    runs = []
    for ours in (True, False):
        torch.manual_seed(0)
        trainer = Trainer(cfg, tmp_path / str(ours))
        assert isinstance(trainer.target_updater, ForeachSoftUpdate)
        if not ours:
            trainer.target_updater = SoftUpdate(trainer.loss, tau=cfg.algo.tau)
        batches = iter(trainer.collector)
        while len(trainer.buffer) < 200:
            trainer._ingest(next(batches))
        for _ in range(5):
            trainer._learn(trainer.buffer.sample())
        runs.append([t.detach().clone() for t in trainer.loss.parameters()])
    assert all(torch.equal(a, b) for a, b in zip(*runs, strict=True))
