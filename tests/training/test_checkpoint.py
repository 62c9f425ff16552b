import csv
import json
from pathlib import Path

import pytest
import torch

from agv_torchrl.training import (
    METRIC_COLUMNS,
    Trainer,
    load_checkpoint,
)


def _params(trainer):
    return {k: v.detach().clone() for k, v in trainer.loss.state_dict().items()}


class TestCheckpoint:
    def test_checkpoint_reload_gives_identical_parameters(self, tiny_config, tmp_path):
        trainer = Trainer(tiny_config(), tmp_path)
        trainer.train()
        trained = load_checkpoint(tmp_path / "checkpoints" / "last.pt")
        saved = torch.load(tmp_path / "checkpoints" / "last.pt", weights_only=False)["loss"]
        policy_params = dict(trained.policy.named_parameters())
        assert policy_params
        saved_actor = [v for k, v in saved.items() if k.startswith("actor_network_params")]
        assert len(saved_actor) == len(policy_params)
        for value in policy_params.values():
            assert any(torch.equal(s, value.detach()) for s in saved_actor)
        env = trained.make_env(num_envs=3, seed=1)
        out = trained.policy(env.reset())
        assert out["agents", "action"].shape == (3, 2, 10)
        torch.testing.assert_close(
            trained.policy(env.reset())["agents", "action"].sum(-1), torch.ones(3, 2)
        )
        # as in training, whole 25-step episodes: a rollout does not stop at the first parked world
        assert env.terminate_on_completion is False
        assert trained.make_env(terminate_on_completion=True).terminate_on_completion is True

    @pytest.mark.parametrize("sampler", ["uniform", "rank", "proportional"])
    def test_resume_equals_an_uninterrupted_run(self, tiny_config, tmp_path, sampler):
        buffer = {"sampler": sampler, "beta_anneal_episodes": 12}
        full = Trainer(tiny_config(train={"episodes": 16}, buffer=buffer), tmp_path / "full")
        full.train()
        half = Trainer(tiny_config(train={"episodes": 8}, buffer=buffer), tmp_path / "half")
        half.train()
        cfg = tiny_config(train={"episodes": 16}, buffer=buffer)
        cfg.resume = str(tmp_path / "half" / "checkpoints" / "last.pt")
        resumed = Trainer(cfg, tmp_path / "half")
        assert resumed.counters.episode == 8
        resumed.train()
        a, b = _params(full), _params(resumed)
        assert a.keys() == b.keys()
        for key in a:
            assert torch.equal(a[key], b[key]), key
        assert resumed.counters.updates == full.counters.updates

    def test_resume_under_another_config_is_refused(self, tiny_config, tmp_path):
        Trainer(tiny_config(train={"episodes": 8}), tmp_path / "run").train()
        cfg = tiny_config(train={"episodes": 16})
        cfg.seed, cfg.buffer.sampler = 3, "uniform"
        cfg.resume = str(tmp_path / "run" / "checkpoints" / "last.pt")
        with pytest.raises(ValueError, match=r"buffer.sampler='rank' \(now 'uniform'\), seed=0"):
            Trainer(cfg, tmp_path / "run")
        cfg.seed, cfg.buffer.sampler = 0, "rank"  # budget, logging and eval may change
        cfg.logger.backend, cfg.eval.interval = "none", 0
        assert Trainer(cfg, tmp_path / "run").counters.episode == 8

    def test_a_failed_buffer_write_keeps_the_previous_checkpoint_pair(self, tiny_config, tmp_path):
        trainer = Trainer(tiny_config(train={"episodes": 8}), tmp_path)
        trainer.train()
        trainer.counters.episode = 12

        def disk_full(path):
            (Path(path) / "partial").mkdir(parents=True)
            raise OSError(28, "No space left on device")

        trainer.buffer.dumps = disk_full
        with pytest.raises(OSError, match="No space left"):
            trainer.save("episode_12")
        ckpt = tmp_path / "checkpoints"
        state = torch.load(ckpt / "last.pt", weights_only=False)
        assert state["counters"]["episode"] == 8  # last.pt and last_buffer/ still match
        assert json.loads((ckpt / "last_buffer" / "agv_counters.json").read_text())["episode"] == 8
        assert not (ckpt / "last_buffer.tmp").exists() and not (ckpt / "episode_12.pt").exists()

    def test_resume_from_an_older_checkpoint_than_the_buffer_is_refused(
        self, tiny_config, tmp_path
    ):
        cfg = tiny_config(train={"episodes": 16}, checkpoint={"interval": 8})
        Trainer(cfg, tmp_path).train()
        cfg.resume = str(tmp_path / "checkpoints" / "episode_8.pt")
        with pytest.raises(ValueError, match="from episode 8, but the replay buffer .* episode 16"):
            Trainer(cfg, tmp_path)

    def test_resume_drops_the_metrics_logged_after_the_checkpoint(self, tiny_config, tmp_path):
        cfg = tiny_config(train={"episodes": 8})
        Trainer(cfg, tmp_path).train()
        with (tmp_path / "metrics.csv").open("a") as f:  # a crash after logging episode 12
            f.write("12" + "," * (len(METRIC_COLUMNS) - 1) + "\n")
        cfg = tiny_config(train={"episodes": 16})
        cfg.resume = str(tmp_path / "checkpoints" / "last.pt")
        Trainer(cfg, tmp_path).train()
        with (tmp_path / "metrics.csv").open() as f:
            episodes = [int(row["episode"]) for row in csv.DictReader(f)]
        assert episodes == sorted(set(episodes)) and episodes[-1] == 16

    def test_missing_checkpoint_is_a_clear_error(self, tiny_config, tmp_path):
        cfg = tiny_config()
        cfg.resume = str(tmp_path / "nope.pt")
        with pytest.raises(FileNotFoundError, match="nope.pt"):
            Trainer(cfg, tmp_path)
        with pytest.raises(FileNotFoundError, match="does not exist"):
            load_checkpoint(tmp_path / "missing")
