"""agv-train from the command line: a run's files, errors, multirun, signals."""

import signal
import subprocess
import sys
import time

import pytest


def _run(args, cwd):
    return subprocess.run(
        [sys.executable, "-m", "agv_torchrl.train", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=300,
    )


TINY = [
    "train.episodes=8",
    "train.num_envs=4",
    "train.batch_size=32",
    "train.learning_starts=64",
    "train.update_every=20",
    "eval.episodes=4",
    "eval.interval=0",
    "eval.final_episodes=8",
    "buffer.capacity=1000",
    "train.progress=false",
]


class TestCommandLine:
    def test_single_run_writes_metrics_curves_and_checkpoint(self, tmp_path):
        out = _run([*TINY, f"hydra.run.dir={tmp_path}/run"], cwd=tmp_path)
        assert out.returncode == 0, out.stderr[-2000:]
        run = tmp_path / "run"
        for name in ("metrics.csv", "curves.png", "checkpoints/last.pt", ".hydra/config.yaml"):
            assert (run / name).exists(), name
        assert "metrics.csv" in out.stderr + out.stdout

    def test_validation_error_exits_nonzero_with_the_value(self, tmp_path):
        out = _run(["env.n_agents=0", f"hydra.run.dir={tmp_path}/bad"], cwd=tmp_path)
        assert out.returncode != 0 and "env.n_agents=0" in out.stderr

    @pytest.mark.parametrize("launcher", ["basic", "joblib"])
    def test_multirun_of_two_jobs(self, tmp_path, launcher):
        extra = ["hydra/launcher=joblib", "hydra.launcher.n_jobs=2"] if launcher == "joblib" else []
        out = _run(
            ["-m", "algo=ddpg,maddpg", *TINY, *extra, f"hydra.sweep.dir={tmp_path}/sweep"],
            cwd=tmp_path,
        )
        assert out.returncode == 0, out.stderr[-2000:]
        runs = sorted(p.parent for p in (tmp_path / "sweep").rglob("metrics.csv"))
        assert [p.parent.name for p in runs] == ["ddpg", "maddpg"]


class TestSignals:
    def test_sigterm_checkpoints_and_stops(self, tmp_path):

        args = [a for a in TINY if not a.startswith("train.episodes")] + [
            "train.episodes=4000",
            f"hydra.run.dir={tmp_path}/run",
        ]
        proc = subprocess.Popen(
            [sys.executable, "-m", "agv_torchrl.train", *args],
            cwd=tmp_path,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        metrics = tmp_path / "run" / "metrics.csv"
        deadline = time.time() + 120
        while time.time() < deadline and not (
            metrics.exists() and len(metrics.read_text().splitlines()) > 1
        ):
            time.sleep(0.2)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
        # checkpointed first, then terminated by the signal as usual (a sweep stops too)
        assert proc.returncode == -signal.SIGTERM, err[-2000:]
        import torch

        state = torch.load(tmp_path / "run" / "checkpoints" / "interrupted.pt", weights_only=False)
        assert 0 < state["counters"]["episode"] < 4000
        assert (tmp_path / "run" / "checkpoints" / "last_buffer").is_dir()
        # the same command plus resume= goes on in the interrupted run's directory
        until = state["counters"]["episode"] + 8
        out = _run(
            [a for a in args if not a.startswith(("train.episodes", "hydra.run.dir"))]
            + [
                f"train.episodes={until}",
                f"resume={tmp_path}/run/checkpoints/interrupted.pt",
                f"hydra.run.dir={tmp_path}/resumed",
            ],
            cwd=tmp_path,
        )
        assert out.returncode == 0, out.stderr[-2000:]
        assert not (tmp_path / "resumed" / "metrics.csv").exists()
        rows = (tmp_path / "run" / "metrics.csv").read_text().splitlines()
        assert rows[-1].split(",")[0] == str(until)
        assert (tmp_path / "run" / "eval.json").is_file()
        wrong_seed = _run([*args, "seed=5", f"resume={tmp_path}/run/checkpoints/last.pt"], tmp_path)
        assert wrong_seed.returncode != 0 and "seed=0 (now 5)" in wrong_seed.stderr
