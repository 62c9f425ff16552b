"""agv-train from the command line: a run's files, errors, multirun, signals."""

import csv
import json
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

    def test_the_warehouse_experiment_trains_end_to_end(self, tmp_path):
        # +experiment=warehouse: warehouse_8, the neighbour critic, a shared actor, the planner
        # teaching, best.pt of the periodic evaluations' throughput; the budget made tiny on
        # the command line (an evaluation every 4 episodes: two, and best.pt from one of them)
        tiny = [a for a in TINY if not a.startswith("eval.interval=")]
        args = [
            "+experiment=warehouse",
            *tiny,
            "eval.interval=4",
            "env.max_steps=20",
            f"hydra.run.dir={tmp_path}/run",
        ]
        out = _run(args, cwd=tmp_path)
        assert out.returncode == 0, out.stderr[-2000:]
        # the summary line leads with what a lifelong fleet is judged by
        printed = out.stdout + out.stderr
        assert "done: 8 episodes" in printed and "eval throughput " in printed
        summary = json.loads((tmp_path / "run" / "eval.json").read_text())
        assert summary["episodes"] == 8 and 0 <= summary["stall_rate"] <= 1
        assert "throughput" in summary
        assert (tmp_path / "run" / "checkpoints" / "best.pt").exists()
        assert summary["checkpoint"].endswith("best.pt"), summary["checkpoint"]
        config = (tmp_path / "run" / ".hydra" / "config.yaml").read_text()
        for line in ("critic: neighbours", "share_params: true", "teacher: planner"):
            assert line in config, line
        with (tmp_path / "run" / "metrics.csv").open(newline="") as f:
            rows = list(csv.DictReader(f))
        agreement = [r["teacher_agreement"] for r in rows]
        assert any(0 <= float(a) <= 1 for a in agreement if a), agreement
        # both evaluations' throughput is logged beside their coverage
        throughput = [float(r["eval_throughput"]) for r in rows if r["eval_throughput"]]
        assert len(throughput) == 2 and min(throughput) >= 0, throughput

    def test_validation_error_exits_nonzero_with_the_value(self, tmp_path):
        out = _run(["env.n_agents=0", f"hydra.run.dir={tmp_path}/bad"], cwd=tmp_path)
        assert out.returncode == 1 and "env.n_agents=0" in out.stderr
        # the message alone, as docs/configuration.md shows it: no traceback
        assert out.stderr.startswith("agv-train: error: env.n_agents=0: expected an integer")
        assert "Traceback" not in out.stderr
        nomap = _run(["env=warehouse_map", f"env.layout={tmp_path}/nope.map"], cwd=tmp_path)
        assert nomap.returncode == 1 and "Traceback" not in nomap.stderr
        assert nomap.stderr.startswith("agv-train: error: map file ") and "nope.map" in nomap.stderr

    @pytest.mark.parametrize(
        ("entry_point", "argv", "message"),
        [
            (
                "train",
                ["train.num_env=8"],
                "agv-train: error: train.num_env=8: not a key of train.*; did you mean train.num_envs?",
            ),
            (
                "train",
                ["-m", "seed=0,1", "sed=2"],
                "sed=2: not a key of the config; did you mean seed?",
            ),
            (
                "evaluate",
                ["chekpoint=run"],
                "agv-eval: error: chekpoint=run: not a key of the config; did you mean checkpoint?",
            ),
        ],
        ids=["agv-train", "a-sweep", "agv-eval"],
    )
    def test_a_typo_d_key_names_the_key_meant_and_writes_nothing(
        self, tmp_path, monkeypatch, entry_point, argv, message
    ):
        # in this process (each subprocess costs seconds of imports): the entry
        # point's main() as its console script calls it; sys.exit(text) is what
        # prints the text to stderr and exits with code 1
        import importlib

        module = importlib.import_module(f"agv_torchrl.{entry_point}")
        monkeypatch.chdir(tmp_path)
        monkeypatch.setattr(sys, "argv", [f"agv-{entry_point}", *argv])
        with pytest.raises(SystemExit) as refused:
            module.main()
        assert isinstance(refused.value.code, str) and message in refused.value.code
        assert list(tmp_path.iterdir()) == []  # refused before Hydra made a run directory

    def test_multirun_of_two_jobs(self, tmp_path):
        # the basic launcher; joblib, submitit and Ray: the sweeps tutorial and test_launchers.py
        out = _run(
            ["-m", "algo=ddpg,maddpg", *TINY, f"hydra.sweep.dir={tmp_path}/sweep"], cwd=tmp_path
        )
        assert out.returncode == 0, out.stderr[-2000:]
        runs = sorted(p.parent for p in (tmp_path / "sweep").rglob("metrics.csv"))
        assert [p.parent.name for p in runs] == ["ddpg", "maddpg"]


def _signal_a_long_run(tmp_path, signum):
    """Starts a 4000-episode run, sends ``signum`` once it has logged a row; (args, stderr)."""
    args = [a for a in TINY if not a.startswith("train.episodes")]
    args += ["train.episodes=4000", f"hydra.run.dir={tmp_path}/run"]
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
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=120)
    # checkpointed first, then terminated by the signal as usual (a sweep stops too)
    assert proc.returncode == -signum, err[-2000:]
    return args


class TestSignals:
    def test_sigterm_checkpoints_and_stops(self, tmp_path):
        import torch

        args = _signal_a_long_run(tmp_path, signal.SIGTERM)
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

    def test_sigusr2_before_a_slurm_time_limit_checkpoints_too(self, tmp_path):
        _signal_a_long_run(tmp_path, signal.SIGUSR2)
        assert (tmp_path / "run" / "checkpoints" / "interrupted.pt").is_file()


def _files(run):
    """Every file of a run directory with its content (to see that nothing was touched)."""
    return {
        p.relative_to(run).as_posix(): p.read_bytes() for p in sorted(run.rglob("*")) if p.is_file()
    }


class TestFinalSummaryAndResume:
    def test_the_summary_is_the_final_held_out_evaluation_and_a_finished_run_is_left_alone(
        self, tmp_path
    ):
        import json

        out = _run([*TINY, f"hydra.run.dir={tmp_path}/run"], cwd=tmp_path)
        assert out.returncode == 0, out.stderr[-2000:]
        run = tmp_path / "run"
        final = json.loads((run / "eval.json").read_text())
        log = out.stderr + out.stdout
        expected = (
            f"eval coverage {final['coverage']:.3f} ± {final['coverage_ci95']:.3f}, eval "
            f"collision rate {final['collision_rate']:.4f} ± "
            f"{final['collision_rate_ci95']:.4f}, eval reward {final['reward']:.2f} ± "
            f"{final['reward_ci95']:.2f}: the final held-out evaluation ({run / 'eval.json'}: "
            "8 worlds, seed 2000003, checkpoint at episode 8; mean ± 95% half-width over the "
            "worlds)"
        )
        (done,) = [line for line in log.splitlines() if "done: 8 episodes, reward " in line]
        assert done.endswith(expected)
        # the same command again, resumed from the finished run: nothing to train
        before = _files(run)
        again = _run([*TINY, f"resume={run}/checkpoints/last.pt"], cwd=tmp_path)
        assert again.returncode == 0, again.stderr[-2000:]
        assert (
            f"nothing to train: {run}/checkpoints/last.pt is at episode 8 and "
            "train.episodes=8; to train further, raise train.episodes (e.g. train.episodes=16)"
        ) in again.stderr + again.stdout
        after = _files(run)
        log_lines = after.pop("train.log", b"")
        assert after == {k: v for k, v in before.items() if k != "train.log"}
        assert b"nothing to train" in log_lines  # the log of the command, in the run
        assert not (tmp_path / "outputs").exists()

    def test_a_resumed_run_logs_into_its_own_directory(self, tmp_path):
        import json

        first = _run(
            [*TINY, "eval.final_episodes=0", f"hydra.run.dir={tmp_path}/run"], cwd=tmp_path
        )
        assert first.returncode == 0, first.stderr[-2000:]
        assert (
            "eval coverage n/a, eval collision rate n/a: no final evaluation "
            "(eval.final_episodes=0, no eval.json); agv-eval "
            f"checkpoint={tmp_path / 'run' / 'checkpoints' / 'last.pt'} evaluates the policy"
        ) in first.stderr + first.stdout
        # resume without hydra.run.dir, with a path relative to the working directory
        out = _run(
            [
                *[a for a in TINY if not a.startswith("train.episodes")],
                "train.episodes=16",
                "resume=run/checkpoints/last.pt",
            ],
            cwd=tmp_path,
        )
        assert out.returncode == 0, out.stderr[-2000:]
        assert not (tmp_path / "outputs").exists()  # no stray Hydra folder
        run = tmp_path / "run"
        assert "resuming run/checkpoints/last.pt" in (run / "train.log").read_text()
        final = json.loads((run / "eval.json").read_text())
        assert final["checkpoint"] == str(run.resolve() / "checkpoints" / "last.pt")
        assert final["train_episodes"] == 16
        # the run's recorded config is the one its files now come from
        recorded = (run / ".hydra" / "config.yaml").read_text()
        assert "episodes: 16" in recorded and "resume: run/checkpoints/last.pt" in recorded
        assert "resume=run/checkpoints/last.pt" in (run / ".hydra" / "overrides.yaml").read_text()


class TestRunDirectoryGuard:
    def test_a_multirun_sweeping_a_key_its_directories_leave_out_is_refused_up_front(
        self, tmp_path
    ):
        # train.batch_size is a budget key: left out of the job directories' names
        args = ["-m", *TINY, "train.batch_size=32,64", f"hydra.sweep.dir={tmp_path}/sweep"]
        out = _run(args, tmp_path)
        assert out.returncode == 1
        assert "sweeps train.batch_size" in out.stderr and "exclude_keys=[env,algo]" in out.stderr
        assert not list((tmp_path / "sweep").rglob("metrics.csv"))
        # the way on that the message names: every override in the directory's name
        named = _run([*args, "hydra.job.config.override_dirname.exclude_keys=[env,algo]"], tmp_path)
        assert named.returncode == 0, named.stderr[-2000:]
        runs = sorted(p.parent.name for p in (tmp_path / "sweep").rglob("metrics.csv"))
        assert len(runs) == 2 and "train.batch_size=32" in runs[0], runs

    def test_a_multirun_job_over_a_run_fails_and_leaves_its_hydra_files(self, tmp_path):
        sweep = ["-m", *TINY, "seed=0", f"hydra.sweep.dir={tmp_path}/sweep"]
        first = _run(sweep, tmp_path)
        assert first.returncode == 0, first.stderr[-2000:]
        (run,) = [p.parent for p in (tmp_path / "sweep").rglob("metrics.csv")]
        files = {p: p.read_bytes() for p in (run / ".hydra").iterdir()}
        # the same job again with another final evaluation (not in the directory's name)
        again = [a for a in sweep if not a.startswith("eval.final_episodes")]
        second = _run([*again, "eval.final_episodes=16"], tmp_path)
        assert second.returncode == 1 and "already holds a run" in second.stderr
        assert "hydra.sweep.dir=" in second.stderr
        assert {p: p.read_bytes() for p in files} == files

    def test_a_new_run_over_a_finished_one_is_refused_before_hydra_writes(self, tmp_path):
        run = tmp_path / "run"
        first = _run([*TINY, f"hydra.run.dir={run}"], tmp_path)
        assert first.returncode == 0, first.stderr[-2000:]
        files = {p: p.read_bytes() for p in run.rglob("*") if p.is_file() and p.name != "train.log"}
        second = _run([*TINY, "seed=3", f"hydra.run.dir={run}"], tmp_path)
        assert second.returncode == 1
        assert "already holds a run" in second.stderr and "resume=" in second.stderr
        # nothing of the finished run changed: not its metrics, not its .hydra/config.yaml
        assert {p: p.read_bytes() for p in files} == files
