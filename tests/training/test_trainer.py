import csv
import math
import os
import signal

import pytest
import torch

from agv_torchrl.training import (
    NonFiniteLossError,
    Trainer,
)
from agv_torchrl.training.trainer import UNREPLAYED_KEYS

ALGOS = {
    "ddpg": {"centralised": False},
    "ddpg_per": {"centralised": False},
    "maddpg": {"centralised": True},
    "maddpg_per": {"centralised": True},
}
BUFFERS = {"ddpg": "uniform", "ddpg_per": "rank", "maddpg": "uniform", "maddpg_per": "rank"}


def _rows(run):
    """metrics.csv without the wall-clock fps column."""
    with (run / "metrics.csv").open() as f:
        return [{k: v for k, v in r.items() if k != "fps"} for r in csv.DictReader(f)]


def _params(trainer):
    return {k: v.detach().clone() for k, v in trainer.loss.state_dict().items()}


class TestTrainer:
    @pytest.mark.parametrize("algo", list(ALGOS))
    @pytest.mark.parametrize("n_agents", [1, 2])
    def test_every_algorithm_trains(self, tiny_config, tmp_path, algo, n_agents):
        reduction = "agent0" if algo == "ddpg_per" else "max"
        cfg = tiny_config(
            algo={"name": algo, **ALGOS[algo]},
            env={"n_agents": n_agents},
            buffer={"sampler": BUFFERS[algo], "reduction": reduction},
        )
        trainer = Trainer(cfg, tmp_path)
        before = _params(trainer)
        summary = trainer.train()
        assert summary["episode"] == 8 and summary["updates"] > 0
        after = _params(trainer)
        actor_keys = [k for k in before if k.startswith("actor_network_params")]
        assert any(not torch.equal(before[k], after[k]) for k in actor_keys)
        rows = list(csv.DictReader((tmp_path / "metrics.csv").open()))
        assert [int(r["episode"]) for r in rows] == [4, 8]
        for col in (
            "frames",
            "reward",
            "coverage",
            "collision_rate",
            "loss_actor",
            "loss_value",
            "fps",
            "eval_coverage",
        ):
            assert col in rows[0]
        assert rows[-1]["eval_coverage"] != ""
        assert (tmp_path / "curves.png").stat().st_size > 0
        assert (tmp_path / "checkpoints" / "last.pt").is_file()
        assert (tmp_path / "checkpoints" / "episode_4.pt").is_file()

    def test_proportional_buffer_and_continuous_actions(self, tiny_config, tmp_path):
        cfg = tiny_config(buffer={"sampler": "proportional"}, env={"continuous_actions": True})
        assert Trainer(cfg, tmp_path).train()["updates"] > 0

    def test_terminate_ends_each_agvs_value_target_on_its_own(self, tiny_config, tmp_path):
        cfg = tiny_config(env={"n_agents": 2, "collision_response": "terminate"})
        trainer = Trainer(cfg, tmp_path)
        # the trainer's worlds run in lockstep (the world-level flags are not stored)
        assert not next(iter(trainer.collector))["next", "terminated"].any()
        trainer.train()
        stored = trainer.buffer.storage.get(torch.arange(len(trainer.buffer)))
        ended = stored["next", "agents", "terminated"][..., 0]  # [N, n]
        assert ended.any()  # random early actions collide
        assert (ended[:, 0] != ended[:, 1]).any()  # one AGV's end is not the other's
        # a transition of an ended AGV earns nothing
        assert (
            stored["next", "agents", "reward"][..., 0][
                stored["agents", "observation"][..., -1] == 1
            ]
            == 0
        ).all()

    def test_the_buffer_holds_only_what_the_updates_read(self, tiny_config, tmp_path):
        trainer = Trainer(tiny_config(), tmp_path)
        assert trainer.train()["updates"] > 0
        stored = trainer.buffer[:].keys(True, True)
        dropped = [key if isinstance(key, tuple) else (key,) for key in UNREPLAYED_KEYS]
        for key in stored:
            key = key if isinstance(key, tuple) else (key,)
            assert not any(key[: len(d)] == d for d in dropped), key
        for key in (("agents", "observation"), ("next", "agents", "terminated")):
            assert key in stored

    def test_non_finite_loss_stops_and_keeps_the_checkpoint(self, tiny_config, tmp_path):
        trainer = Trainer(tiny_config(train={"episodes": 16}), tmp_path)
        original = trainer.loss.forward

        def poisoned(td):
            out = original(td)
            if trainer.counters.episode > 8:
                out["loss_value"] = out["loss_value"] * math.nan
            return out

        trainer.loss.forward = poisoned
        with pytest.raises(NonFiniteLossError, match="loss_value is nan at update"):
            trainer.train()
        state = torch.load(tmp_path / "checkpoints" / "last.pt", weights_only=False)
        assert state["counters"]["episode"] == 8


def test_a_budget_below_the_learning_start_is_warned_about(tiny_config, tmp_path, caplog):
    # 8 episodes x 25 steps = 200 transitions, learning waits for 1000: no update at all
    cfg = tiny_config(train={"learning_starts": 1000}, eval={"interval": 0, "final_episodes": 0})
    with caplog.at_level("WARNING", logger="agv_torchrl.training.trainer"):
        summary = Trainer(cfg, tmp_path).train()
    assert summary["updates"] == 0
    assert "this run will not update the networks" in caplog.text
    assert "train.episodes to at least 40" in caplog.text
    caplog.clear()
    with caplog.at_level("WARNING", logger="agv_torchrl.training.trainer"):
        Trainer(tiny_config(eval={"interval": 0, "final_episodes": 0}), tmp_path / "b").train()
    assert "will not update" not in caplog.text


class TestLoggers:
    @pytest.mark.parametrize("backend", ["csv", "tensorboard", "wandb"])
    def test_torchrl_logger_receives_the_scalars(self, tiny_config, tmp_path, backend, monkeypatch):
        monkeypatch.setenv("WANDB_MODE", "offline")  # no network
        monkeypatch.setenv("WANDB_SILENT", "true")
        cfg = tiny_config(logger={"backend": backend}, eval={"final_episodes": 0})
        Trainer(cfg, tmp_path).train()
        written = [p for p in tmp_path.rglob("*") if p.is_file()]
        if backend == "csv":
            scalars = {p.stem for p in written if p.suffix == ".csv" and "logs" in p.parts}
            assert {"reward", "coverage", "collision_rate", "fps"} <= scalars
        elif backend == "tensorboard":
            assert any("tfevents" in p.name for p in written)
        else:
            assert any(p.suffix == ".wandb" for p in written)


class TestPromptStop:
    def test_a_signal_stops_between_updates_and_the_resume_is_exact(self, tiny_config, tmp_path):
        budget = {"train": {"episodes": 16, "update_every": 4}, "eval": {"final_episodes": 0}}
        full = Trainer(tiny_config(**budget), tmp_path / "full")
        full.train()
        per_batch = 4 * 25 // 4  # transitions per batch / update_every

        stopped = Trainer(tiny_config(**budget), tmp_path / "stopped")
        update = stopped._update

        def signalled_update():
            out = update()
            if stopped.counters.updates == per_batch + 3:  # inside the second batch's updates
                os.kill(os.getpid(), signal.SIGINT)
            return out

        stopped._update = signalled_update
        with pytest.raises(KeyboardInterrupt):  # the signal's own effect, after the checkpoint
            stopped.train()
        assert stopped.counters.updates == per_batch + 3  # not one update more
        state = torch.load(tmp_path / "stopped" / "checkpoints" / "last.pt", weights_only=True)
        assert state["counters"]["updates"] == per_batch + 3
        assert len(state["open_batch"]["losses"]) == 3

        cfg = tiny_config(**budget)
        cfg.resume = str(tmp_path / "stopped" / "checkpoints" / "last.pt")
        resumed = Trainer(cfg, tmp_path / "stopped")
        resumed.train()
        a, b = _params(full), _params(resumed)
        assert all(torch.equal(a[k], b[k]) for k in a)

        assert _rows(tmp_path / "stopped") == _rows(tmp_path / "full")


class TestMemory:
    def test_a_run_that_cannot_fit_is_refused_before_allocating(self, tiny_config, tmp_path):
        import agv_torchrl.training.trainer as trainer_module

        cfg = tiny_config()
        cfg.buffer.capacity = 10**12  # transitions: petabytes
        with pytest.raises(MemoryError, match=r"buffer.capacity=1000000000000 .* available"):
            Trainer(cfg, tmp_path)
        free = trainer_module.available_memory("cpu")
        assert free is None or free > 10**8  # this machine reports its memory

    def test_a_small_run_fits(self, tiny_config, tmp_path, monkeypatch):
        import agv_torchrl.training.trainer as trainer_module

        monkeypatch.setattr(trainer_module, "available_memory", lambda device: 10**5)
        with pytest.raises(MemoryError, match="train.num_envs=4"):
            Trainer(tiny_config(), tmp_path)  # 100 kB is too little even for the tiny run
        monkeypatch.setattr(trainer_module, "available_memory", lambda device: 10**9)
        assert Trainer(tiny_config(), tmp_path / "ok").counters.episode == 0


class TestDeterminism:
    def test_the_same_seed_gives_the_same_metrics(self, tiny_config, tmp_path):
        cfg = tiny_config(eval={"final_episodes": 0})
        for name in ("a", "b"):
            Trainer(cfg, tmp_path / name).train()
        assert _rows(tmp_path / "a") == _rows(tmp_path / "b")
        cfg.seed = 1
        Trainer(cfg, tmp_path / "c").train()
        assert _rows(tmp_path / "c") != _rows(tmp_path / "a")


class TestSignalInTheLastBatch:
    def test_a_finished_run_still_gets_its_final_evaluation(self, tiny_config, tmp_path):
        trainer = Trainer(tiny_config(checkpoint={"keep_buffer": False}), tmp_path)
        evaluate = trainer.evaluate

        def signalled_evaluate():
            if trainer.counters.episode == 8:  # the last batch
                os.kill(os.getpid(), signal.SIGINT)
            return evaluate()

        trainer.evaluate = signalled_evaluate
        with pytest.raises(KeyboardInterrupt):
            trainer.train()
        assert (tmp_path / "eval.json").is_file()  # the run is complete, so it is evaluated
        assert not (tmp_path / "checkpoints" / "last_buffer").exists()
