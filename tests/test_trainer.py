import csv
import json
import math
from pathlib import Path

import pytest
import torch

from agv_torchrl.checkpoint import load_checkpoint
from agv_torchrl.evaluate import evaluate_checkpoint
from agv_torchrl.trainer import METRIC_COLUMNS, NonFiniteLossError, Trainer

ALGOS = {
    "ddpg": {"centralised": False},
    "ddpg_per": {"centralised": False},
    "maddpg": {"centralised": True},
    "maddpg_per": {"centralised": True},
}
BUFFERS = {"ddpg": "uniform", "ddpg_per": "rank", "maddpg": "uniform", "maddpg_per": "rank"}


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
        assert resumed.counters["episode"] == 8
        resumed.train()
        a, b = _params(full), _params(resumed)
        assert a.keys() == b.keys()
        for key in a:
            assert torch.equal(a[key], b[key]), key
        assert resumed.counters["updates"] == full.counters["updates"]

    def test_resume_under_another_config_is_refused(self, tiny_config, tmp_path):
        Trainer(tiny_config(train={"episodes": 8}), tmp_path / "run").train()
        cfg = tiny_config(train={"episodes": 16})
        cfg.seed, cfg.buffer.sampler = 3, "uniform"
        cfg.resume = str(tmp_path / "run" / "checkpoints" / "last.pt")
        with pytest.raises(ValueError, match=r"buffer.sampler='rank' \(now 'uniform'\), seed=0"):
            Trainer(cfg, tmp_path / "run")
        cfg.seed, cfg.buffer.sampler = 0, "rank"  # budget, logging and eval may change
        cfg.logger.backend, cfg.eval.interval = "none", 0
        assert Trainer(cfg, tmp_path / "run").counters["episode"] == 8

    def test_a_failed_buffer_write_keeps_the_previous_checkpoint_pair(self, tiny_config, tmp_path):
        trainer = Trainer(tiny_config(train={"episodes": 8}), tmp_path)
        trainer.train()
        trainer.counters["episode"] = 12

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

    def test_non_finite_loss_stops_and_keeps_the_checkpoint(self, tiny_config, tmp_path):
        trainer = Trainer(tiny_config(train={"episodes": 16}), tmp_path)
        original = trainer.loss.forward

        def poisoned(td):
            out = original(td)
            if trainer.counters["episode"] > 8:
                out["loss_value"] = out["loss_value"] * math.nan
            return out

        trainer.loss.forward = poisoned
        with pytest.raises(NonFiniteLossError, match="loss_value is nan at update"):
            trainer.train()
        state = torch.load(tmp_path / "checkpoints" / "last.pt", weights_only=False)
        assert state["counters"]["episode"] == 8

    def test_missing_checkpoint_is_a_clear_error(self, tiny_config, tmp_path):
        cfg = tiny_config()
        cfg.resume = str(tmp_path / "nope.pt")
        with pytest.raises(FileNotFoundError, match="nope.pt"):
            Trainer(cfg, tmp_path)
        with pytest.raises(FileNotFoundError, match="does not exist"):
            load_checkpoint(tmp_path / "missing")


class TestEvaluate:
    def test_eval_writes_json_and_gif(self, tiny_config, tmp_path):
        Trainer(tiny_config(), tmp_path).train()
        summary = evaluate_checkpoint(tmp_path, episodes=30, seed=5, gif_episodes=2)
        assert summary["episodes"] == 30
        for name in ("coverage", "collision_rate", "reward"):
            assert math.isfinite(summary[name]) and summary[f"{name}_ci95"] >= 0
        out = tmp_path / "evaluations" / "last_seed5_episodes30"
        assert summary["out_dir"] == str(out)
        assert (out / "eval.json").is_file() and (out / "eval.gif").is_file()
        final = json.loads((tmp_path / "eval.json").read_text())  # training's own, untouched
        assert final["episodes"] == tiny_config().eval.final_episodes
        again = evaluate_checkpoint(tmp_path, episodes=30, seed=5, gif_episodes=0)
        assert again["coverage"] == summary["coverage"]  # deterministic on fixed seeds

    def test_agv_eval_command_line(self, tiny_config, tmp_path):
        import json
        import subprocess
        import sys

        Trainer(tiny_config(eval={"final_episodes": 0}), tmp_path).train()
        out = subprocess.run(
            [
                sys.executable,
                "-m",
                "agv_torchrl.evaluate",
                f"checkpoint={tmp_path}/checkpoints/last.pt",
                "episodes=20",
                "seed=3",
                "gif_episodes=1",
            ],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert out.returncode == 0, out.stderr[-2000:]
        summary = json.loads(
            (tmp_path / "evaluations" / "last_seed3_episodes20" / "eval.json").read_text()
        )
        assert summary["episodes"] == 20 and summary["seed"] == 3
        assert "coverage" in out.stdout and "95% CI" in out.stdout
        missing = subprocess.run(
            [sys.executable, "-m", "agv_torchrl.evaluate", f"checkpoint={tmp_path}/nope.pt"],
            cwd=tmp_path,
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert missing.returncode != 0 and "nope.pt" in missing.stderr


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
