import csv
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
import torch

from agv_torchrl.training import (
    METRIC_COLUMNS,
    CheckpointError,
    RunDirectoryError,
    Trainer,
    load_checkpoint,
    read_checkpoint,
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

    def test_resuming_a_run_logged_by_an_older_version_lines_its_columns_up(
        self, tiny_config, tmp_path
    ):
        cfg = tiny_config(train={"episodes": 8})
        Trainer(cfg, tmp_path).train()
        with (tmp_path / "metrics.csv").open(newline="") as f:  # as a version before the teacher
            old = [
                {k: v for k, v in r.items() if k != "teacher_agreement"} for r in csv.DictReader(f)
            ]
        with (tmp_path / "metrics.csv").open("w", newline="") as f:
            writer = csv.DictWriter(
                f, fieldnames=[c for c in METRIC_COLUMNS if c != "teacher_agreement"]
            )
            writer.writeheader()
            writer.writerows(old)
        cfg = tiny_config(train={"episodes": 16})
        cfg.resume = str(tmp_path / "checkpoints" / "last.pt")
        Trainer(cfg, tmp_path).train()
        with (tmp_path / "metrics.csv").open(newline="") as f:
            reader = csv.DictReader(f)
            rows = list(reader)
        assert tuple(reader.fieldnames) == METRIC_COLUMNS
        assert all(None not in r for r in rows)  # no row longer than the header
        assert [int(r["episode"]) for r in rows] == [4, 8, 12, 16]
        assert rows[0]["frames"] == old[0]["frames"]

    def test_missing_checkpoint_is_a_clear_error(self, tiny_config, tmp_path):
        cfg = tiny_config()
        cfg.resume = str(tmp_path / "nope.pt")
        with pytest.raises(FileNotFoundError, match="nope.pt"):
            Trainer(cfg, tmp_path)
        with pytest.raises(FileNotFoundError, match="does not exist"):
            load_checkpoint(tmp_path / "missing")


def _finished_run(tiny_config, path, **sections):
    cfg = tiny_config(**sections)
    Trainer(cfg, path).train()
    return cfg


class TestRunDirectory:
    def test_a_directory_that_holds_a_run_is_refused(self, tiny_config, tmp_path):
        cfg = _finished_run(tiny_config, tmp_path, eval={"final_episodes": 0})
        before = (tmp_path / "metrics.csv").read_text()
        with pytest.raises(RunDirectoryError, match="already holds a run") as err:
            Trainer(cfg, tmp_path)
        assert "resume=" in str(err.value) and "hydra.run.dir" in str(err.value)
        assert (tmp_path / "metrics.csv").read_text() == before

    def test_resume_may_go_on_in_its_own_directory_only(self, tiny_config, tmp_path):
        _finished_run(tiny_config, tmp_path / "a", eval={"final_episodes": 0})
        _finished_run(tiny_config, tmp_path / "b", eval={"final_episodes": 0})
        cfg = tiny_config(train={"episodes": 12}, eval={"final_episodes": 0})
        cfg.resume = str(tmp_path / "a" / "checkpoints" / "last.pt")
        with pytest.raises(RunDirectoryError, match="already holds a run"):
            Trainer(cfg, tmp_path / "b")  # b's own files would be overwritten
        assert Trainer(cfg, tmp_path / "a").counters.episode == 8

    def test_a_second_process_in_the_same_directory_is_refused(self, tiny_config, tmp_path):
        holder = subprocess.Popen(
            [
                sys.executable,
                "-c",
                "import sys, time; from agv_torchrl.training import RunDir\n"
                f"with RunDir({str(tmp_path)!r}).lock():\n"
                "    print('locked', flush=True); time.sleep(120)",
            ],
            stdout=subprocess.PIPE,
            text=True,
        )
        try:
            assert holder.stdout.readline().strip() == "locked"
            with pytest.raises(RunDirectoryError, match=f"in use by process {holder.pid}"):
                Trainer(tiny_config(), tmp_path)
        finally:
            holder.kill()  # kill -9: the lock goes with the process
            holder.wait()
        assert Trainer(tiny_config(), tmp_path).counters.episode == 0

    def test_the_lock_is_held_from_setup_to_the_end_of_training(self, tiny_config, tmp_path):
        import fcntl

        def held() -> bool:  # as another process sees it: a lock of its own on the file
            with open(tmp_path / ".agv_lock") as f:
                try:
                    fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except BlockingIOError:
                    return True
                fcntl.flock(f, fcntl.LOCK_UN)
                return False

        trainer = Trainer(tiny_config(), tmp_path)
        assert held()  # already while resuming or loading, before train()
        seen = []
        ingest = trainer._ingest

        def probe(data):
            seen.append(held())
            return ingest(data)

        trainer._ingest = probe
        trainer.train()
        assert seen == [True, True] and not held()


def _corrupt(path: Path, how: str) -> None:
    data = path.read_bytes()
    if how == "truncate":
        path.write_bytes(data[: len(data) // 2])
    else:  # same size, one byte changed
        path.write_bytes(data[:-1] + bytes([data[-1] ^ 0xFF]))


class TestVerifiedBuffer:
    @pytest.mark.parametrize("how", ["truncate", "flip"])
    def test_every_corrupted_buffer_file_is_refused_by_name(self, tiny_config, tmp_path, how):
        _finished_run(tiny_config, tmp_path / "run", eval={"final_episodes": 0})
        buffer = tmp_path / "run" / "checkpoints" / "last_buffer"
        files = [p for p in sorted(buffer.rglob("*")) if p.is_file() and p.stat().st_size]
        files = [p for p in files if p.name != "agv_counters.json"]
        assert len(files) >= 3  # storage tensors, sampler state, metadata
        for file in files:
            saved = file.read_bytes()
            _corrupt(file, how)
            cfg = tiny_config(train={"episodes": 16}, eval={"final_episodes": 0})
            cfg.resume = str(tmp_path / "run" / "checkpoints" / "last.pt")
            with pytest.raises(CheckpointError, match=re.escape(str(file))) as err:
                Trainer(cfg, tmp_path / "run")
            assert "Delete" in str(err.value)
            file.write_bytes(saved)
        assert Trainer(cfg, tmp_path / "run").counters.episode == 8  # intact again

    def test_a_corrupted_counters_file_is_refused(self, tiny_config, tmp_path):
        _finished_run(tiny_config, tmp_path, eval={"final_episodes": 0})
        counters = tmp_path / "checkpoints" / "last_buffer" / "agv_counters.json"
        counters.write_text('{"episo')
        cfg = tiny_config(train={"episodes": 16})
        cfg.resume = str(tmp_path / "checkpoints" / "last.pt")
        with pytest.raises(CheckpointError, match="agv_counters.json"):
            Trainer(cfg, tmp_path)


class _RunsCode:
    def __reduce__(self):
        return (os.system, (f"touch {MARKER}",))


MARKER = Path(tempfile.gettempdir()) / "agv_torchrl_unsafe_load_ran"


class TestSafeLoading:
    def test_a_checkpoint_that_would_run_code_is_refused(self, tmp_path):
        MARKER.unlink(missing_ok=True)
        path = tmp_path / "evil.pt"
        torch.save({"format_version": 1, "config": _RunsCode()}, path)
        for load in (read_checkpoint, load_checkpoint):
            with pytest.raises(CheckpointError, match="could run code"):
                load(path)
        assert not MARKER.exists()

    @pytest.mark.parametrize(
        "content,match",
        [
            (b"", "cannot be read as a checkpoint"),
            (b"\x80\x04not a pickle at all", "cannot be read as a checkpoint"),
            (b"hello world\n", r"cannot be read as a checkpoint \(KeyError"),  # a text file
            ("half", "cannot be read as a checkpoint"),
            ("no_config", "lacks config"),
            ("not_a_dict", "found a list"),
        ],
    )
    def test_bad_checkpoint_files_name_the_file(self, tiny_config, tmp_path, content, match):
        path = tmp_path / "bad.pt"
        if content == "half":
            _finished_run(tiny_config, tmp_path / "run", eval={"final_episodes": 0})
            full = (tmp_path / "run" / "checkpoints" / "last.pt").read_bytes()
            path.write_bytes(full[: len(full) // 2])
        elif content == "no_config":
            torch.save({"format_version": 1, "loss": {}}, path)
        elif content == "not_a_dict":
            torch.save([1, 2], path)
        else:
            path.write_bytes(content)
        with pytest.raises(CheckpointError, match=match) as err:
            load_checkpoint(path)
        assert str(path) in str(err.value)
        cfg = tiny_config()
        cfg.resume = str(path)
        with pytest.raises(CheckpointError, match=match):
            Trainer(cfg, tmp_path / "elsewhere")


def _untrained(tiny_config, run: Path, **sections) -> tuple[Path, dict]:
    path = Trainer(tiny_config(**sections), run).save("untrained")
    return path, torch.load(path, weights_only=True)


class TestBadWeights:
    """Weights that are not finite or do not fit the config are refused, naming the file."""

    def _refused(self, tiny_config, path, match, **sections):
        with pytest.raises(CheckpointError, match=match) as err:
            load_checkpoint(path)
        assert str(path) in str(err.value)
        cfg = tiny_config(**sections)
        cfg.resume = str(path)
        with pytest.raises(CheckpointError, match=match):
            Trainer(cfg, path.parent / "elsewhere")
        return str(err.value)

    def test_weights_of_another_n_agents_are_refused(self, tiny_config, tmp_path):
        _, state = _untrained(tiny_config, tmp_path / "run")
        state["config"]["env"]["n_agents"] = 4
        torch.save(state, tmp_path / "edited.pt")
        message = self._refused(
            tiny_config, tmp_path / "edited.pt", "do not fit the networks", env={"n_agents": 4}
        )
        assert "has shape (2, 64, 21), the networks take (4, 64, 27)" in message

    def test_missing_weights_are_refused_by_name(self, tiny_config, tmp_path):
        _, state = _untrained(tiny_config, tmp_path / "run")
        dropped = [k for k in state["loss"] if k.startswith("value_network_params")][:3]
        for key in dropped:
            del state["loss"][key]
        torch.save(state, tmp_path / "dropped.pt")
        message = self._refused(tiny_config, tmp_path / "dropped.pt", "do not fit the networks")
        assert f"{dropped[0]} is missing" in message and "(and 1 more)" in message

    @pytest.mark.parametrize("value", [float("nan"), float("inf")])
    def test_non_finite_weights_are_refused(self, tiny_config, tmp_path, value):
        _, state = _untrained(tiny_config, tmp_path / "run")
        key = next(k for k in state["loss"] if k.startswith("actor_network_params"))
        state["loss"][key].view(-1)[5] = value
        torch.save(state, tmp_path / "diverged.pt")
        message = self._refused(tiny_config, tmp_path / "diverged.pt", "holds non-finite values")
        assert f"loss.{key} has 1 NaN or infinite" in message

    def test_make_env_refuses_overrides_that_change_the_policy_s_shapes(
        self, tiny_config, tmp_path
    ):
        path, state = _untrained(tiny_config, tmp_path / "run")
        trained = load_checkpoint(path)
        with pytest.raises(ValueError, match=r"make_env\(n_agents=4\): the policy in") as err:
            trained.make_env(num_envs=2, n_agents=4)
        assert str(path) in str(err.value) and "trained with n_agents=2" in str(err.value)
        assert "agents.observation (4, 27) instead of (2, 21)" in str(err.value)
        n_obstacles = state["config"]["env"]["n_obstacles"]
        with pytest.raises(ValueError, match=f"trained with n_obstacles={n_obstacles}"):
            trained.make_env(n_obstacles=n_obstacles + 2)  # more obstacles observed
        env = trained.make_env(num_envs=2, max_steps=40)  # the shapes stay: allowed
        assert env.max_steps == 40
        assert trained.policy(env.reset())["agents", "action"].shape == (2, 2, 10)


class TestSmallRunDirectories:
    def test_a_finished_run_drops_its_buffer_by_default(self, tiny_config, tmp_path):
        cfg = tiny_config(checkpoint={"keep_buffer": False})
        Trainer(cfg, tmp_path).train()
        assert not (tmp_path / "checkpoints" / "last_buffer").exists()
        assert (tmp_path / "checkpoints" / "BUFFER_REMOVED").is_file()
        # the last checkpoint was written without the buffer it would delete at once
        last = torch.load(tmp_path / "checkpoints" / "last.pt", weights_only=True)
        assert "buffer_manifest" not in last
        size = sum(p.stat().st_size for p in tmp_path.rglob("*") if p.is_file())
        assert size < 50e6
        # extending it resumes with an empty buffer (a warning says so)
        cfg = tiny_config(train={"episodes": 12}, checkpoint={"keep_buffer": False})
        cfg.resume = str(tmp_path / "checkpoints" / "last.pt")
        resumed = Trainer(cfg, tmp_path)
        assert resumed.counters.episode == 8 and len(resumed.buffer) == 0

    def test_an_interrupted_run_keeps_its_buffer(self, tiny_config, tmp_path):
        cfg = tiny_config(train={"episodes": 16}, checkpoint={"keep_buffer": False})
        trainer = Trainer(cfg, tmp_path)
        ingest = trainer._ingest

        def interrupt(data):
            ingest(data)
            if trainer.counters.episode == 8:
                os.kill(os.getpid(), signal.SIGINT)

        trainer._ingest = interrupt
        with pytest.raises(KeyboardInterrupt):
            trainer.train()
        assert (tmp_path / "checkpoints" / "last_buffer").is_dir()
        cfg.resume = str(tmp_path / "checkpoints" / "last.pt")
        resumed = Trainer(cfg, tmp_path)
        assert len(resumed.buffer) == len(trainer.buffer) > 0


class TestCrashWindows:
    def test_a_crash_between_the_buffer_swap_and_last_pt_keeps_a_pair(
        self, tiny_config, tmp_path, monkeypatch
    ):
        import agv_torchrl.training.checkpoint as checkpoint

        trainer = Trainer(tiny_config(eval={"final_episodes": 0}), tmp_path)
        trainer.train()
        real = checkpoint._atomic_save

        def killed_before_last(obj, path):
            if path.name == "last.pt":
                raise OSError("killed")
            real(obj, path)

        monkeypatch.setattr(checkpoint, "_atomic_save", killed_before_last)
        trainer.counters.episode = 12
        with pytest.raises(OSError, match="killed"):
            trainer.save("episode_12")
        monkeypatch.undo()
        ckpt = tmp_path / "checkpoints"
        assert (ckpt / "last_buffer.old").is_dir() and (ckpt / "episode_12.pt").is_file()
        for name, episode in (("last.pt", 8), ("episode_12.pt", 12)):  # each finds its buffer
            cfg = tiny_config(train={"episodes": 16}, eval={"final_episodes": 0})
            cfg.resume = str(ckpt / name)
            resumed = Trainer(cfg, tmp_path)
            assert resumed.counters.episode == episode and len(resumed.buffer) > 0

    def test_a_missing_buffer_is_refused_unless_removed_on_purpose(self, tiny_config, tmp_path):
        Trainer(tiny_config(eval={"final_episodes": 0}), tmp_path).train()
        ckpt = tmp_path / "checkpoints"
        shutil.rmtree(ckpt / "last_buffer")
        cfg = tiny_config(train={"episodes": 16})
        cfg.resume = str(ckpt / "last.pt")
        with pytest.raises(CheckpointError, match="is missing"):
            Trainer(cfg, tmp_path)
        (ckpt / "BUFFER_REMOVED").touch()
        assert len(Trainer(cfg, tmp_path).buffer) == 0

    def test_a_checkpoint_without_a_buffer_drops_a_stale_one(self, tiny_config, tmp_path):
        Trainer(tiny_config(eval={"final_episodes": 0}), tmp_path).train()
        cfg = tiny_config(train={"episodes": 12}, eval={"final_episodes": 0})
        cfg.checkpoint.save_buffer = False
        cfg.resume = str(tmp_path / "checkpoints" / "last.pt")
        Trainer(cfg, tmp_path).train()  # its checkpoints carry no buffer
        assert not (tmp_path / "checkpoints" / "last_buffer").exists()
        cfg = tiny_config(train={"episodes": 16}, eval={"final_episodes": 0})
        cfg.resume = str(tmp_path / "checkpoints" / "last.pt")
        assert Trainer(cfg, tmp_path).counters.episode == 12  # not refused as stale


class TestBestCheckpoint:
    """``checkpoint.best``: best.pt holds the best periodic evaluation's policy."""

    def test_best_pt_follows_the_best_score_and_the_final_evaluation_reads_it(
        self, tiny_config, tmp_path, monkeypatch
    ):
        cfg = tiny_config(train={"episodes": 12}, checkpoint={"best": "coverage"})
        trainer = Trainer(cfg, tmp_path)
        scores = iter([0.5, 0.75, 0.75])  # the second is best; the third only ties
        monkeypatch.setattr(
            trainer,
            "evaluate",
            lambda: {"coverage": next(scores), "collision_rate": 0.01, "reward": 1.0},
        )
        trainer.train()
        best = read_checkpoint(tmp_path / "checkpoints" / "best.pt")
        assert best["counters"]["episode"] == 8
        assert best["best"] == {"metric": "coverage", "score": [0.75, -0.01], "episode": 8}
        assert trainer.final_checkpoint == tmp_path / "checkpoints" / "best.pt"
        final = json.loads((tmp_path / "eval.json").read_text())
        assert (final["train_episodes"], final["run_episodes"]) == (8, 12)
        assert Path(final["checkpoint"]).name == "best.pt"
        # the same weights as the checkpoint at that episode
        at_8 = read_checkpoint(tmp_path / "checkpoints" / "episode_8.pt")["loss"]
        assert all(torch.equal(at_8[k], v) for k, v in best["loss"].items())

    def test_coverage_ties_go_to_fewer_collisions_and_reward_is_its_own_metric(
        self, tiny_config, tmp_path
    ):
        trainer = Trainer(tiny_config(checkpoint={"best": "coverage"}), tmp_path / "a")
        for episode, ev in enumerate(
            [(0.5, 0.02, 9.0), (0.5, 0.01, 1.0), (0.5, 0.03, 9.0)], start=1
        ):
            trainer.counters.episode = episode
            trainer._keep_best(dict(zip(("coverage", "collision_rate", "reward"), ev, strict=True)))
        assert trainer.best["episode"] == 2
        trainer = Trainer(tiny_config(checkpoint={"best": "reward"}), tmp_path / "b")
        for episode, reward in enumerate([1.0, 3.0, 2.0], start=1):
            trainer.counters.episode = episode
            trainer._keep_best({"coverage": 1.0 - episode, "collision_rate": 0.0, "reward": reward})
        assert trainer.best["episode"] == 2
        trainer = Trainer(tiny_config(checkpoint={"best": "throughput"}), tmp_path / "c")
        for episode, ev in enumerate(
            [(0.2, 0.002, 9.0), (0.3, 0.002, 1.0), (0.3, 0.001, 1.0), (0.1, 0.0, 9.0)], start=1
        ):
            trainer.counters.episode = episode
            keys = ("throughput", "collision_rate", "reward")
            trainer._keep_best({"coverage": 1.0, **dict(zip(keys, ev, strict=True))})
        assert trainer.best == {"metric": "throughput", "score": [0.3, -0.001], "episode": 3}

    def test_without_it_no_best_pt_and_last_pt_is_evaluated(self, tiny_config, tmp_path):
        trainer = Trainer(tiny_config(), tmp_path)
        trainer.train()
        assert not (tmp_path / "checkpoints" / "best.pt").exists()
        final = json.loads((tmp_path / "eval.json").read_text())
        assert Path(final["checkpoint"]).name == "last.pt" and "run_episodes" not in final

    def test_the_best_record_resumes_and_a_later_branch_s_best_is_set_aside(
        self, tiny_config, tmp_path
    ):
        cfg = tiny_config(train={"episodes": 12}, checkpoint={"best": "coverage"})
        Trainer(cfg, tmp_path).train()
        ckpt = tmp_path / "checkpoints"
        record = read_checkpoint(ckpt / "best.pt")["best"]
        cfg = tiny_config(train={"episodes": 16}, checkpoint={"best": "coverage"})
        cfg.resume = str(ckpt / "last.pt")
        assert Trainer(cfg, tmp_path).best == record  # from last.pt; best.pt stays
        assert (ckpt / "best.pt").exists()
        # resumed at episode 4 while best.pt is of a later episode: not this branch's best
        later = read_checkpoint(ckpt / "best.pt")
        later["counters"] = {**later["counters"], "episode": 12}
        later["best"] = {**later["best"], "episode": 12}
        later.pop("path")  # read_checkpoint adds it
        torch.save(later, ckpt / "best.pt")
        shutil.rmtree(ckpt / "last_buffer")  # an older checkpoint resumes without its buffer
        (ckpt / "BUFFER_REMOVED").touch()
        cfg.resume = str(ckpt / "episode_4.pt")
        resumed = Trainer(cfg, tmp_path)
        assert not (ckpt / "best.pt").exists() and (ckpt / "best_superseded.pt").exists()
        assert resumed.best is None or resumed.best["episode"] <= 4

    def test_neither_the_periodic_evaluation_nor_the_selection_changes_the_learning(
        self, tiny_config, tmp_path
    ):
        plain = Trainer(tiny_config(train={"episodes": 12}), tmp_path / "plain")
        plain.train()
        picky = tiny_config(train={"episodes": 12}, eval={"episodes": 9, "interval": 4})
        picky.checkpoint.best = "coverage"
        picked = Trainer(picky, tmp_path / "picked")
        picked.train()
        a, b = _params(plain), _params(picked)
        assert all(torch.equal(a[k], b[k]) for k in a)

    def test_an_unknown_metric_names_the_allowed_ones(self):
        from agv_torchrl.config import CheckpointConfig

        with pytest.raises(ValueError, match=r"checkpoint.best='loss': expected one of"):
            CheckpointConfig(best="loss")

    def test_throughput_needs_a_layout_and_any_metric_periodic_evaluations(self):
        from agv_torchrl.config import CheckpointConfig, Config, EnvConfig, EvalConfig

        with pytest.raises(ValueError, match=r"checkpoint.best='throughput' counts the tasks"):
            Config(checkpoint=CheckpointConfig(best="throughput"))
        with pytest.raises(ValueError, match=r"checkpoint.best='coverage' with eval.interval=0"):
            Config(checkpoint=CheckpointConfig(best="coverage"), eval=EvalConfig(interval=0))
        cfg = Config(
            env=EnvConfig(
                layout="warehouse_small", tasks="lifelong", n_obstacles=0, n_moving_obstacles=0
            ),
            checkpoint=CheckpointConfig(best="throughput"),
        )
        assert cfg.checkpoint.best == "throughput"
