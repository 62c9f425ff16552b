"""Hydra launchers and the Optuna sweeper: real sweeps of agv-train, found by agv-report.

Each launcher runs a two-job sweep (``seed=0,1``, the tiny budget of
``test_train_cli.py``) as ``agv-train -m`` in a subprocess; the Ray test
starts a local Ray cluster of its own and points the launcher at it, as one
would at a real cluster. The sweeps of the sweeps tutorial (the basic, joblib,
submitit_local and local Ray launchers, found by agv-report) run as its
examples in ``test_docs.py``, so they are not run twice here. A launcher whose plugin is not installed is skipped
(``pip install -e ".[submitit]"``, ``".[ray]"``, ``".[optuna]"``; the ``test``
extra has them all).
"""

import contextlib
import json
import math
import os
import secrets
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
import yaml
from test_train_cli import TINY

from agv_torchrl.analysis.report import find_runs, write_report


def _train(args, cwd, env=None, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", "agv_torchrl.train", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )


def _sweep_of_two_seeds(tmp_path, launcher_args, env=None):
    """``agv-train -m LAUNCHER seed=0,1 TINY`` into ``tmp_path/sweep``; returns the sweep."""
    sweep = tmp_path / "sweep"
    out = _train(
        ["-m", *launcher_args, "seed=0,1", *TINY, f"hydra.sweep.dir={sweep}"], tmp_path, env
    )
    logs = "".join(p.read_text() for p in sorted(sweep.glob(".submitit/*/*.err")))
    assert out.returncode == 0, (out.stdout + out.stderr)[-3000:] + logs[-3000:]
    return sweep


def _assert_two_finished_runs_in_the_report(sweep):
    runs = sorted(p.parent for p in sweep.rglob("metrics.csv"))
    assert len(runs) == 2, runs
    assert all((run / "eval.json").is_file() for run in runs)
    found = find_runs(sweep)
    assert sorted(r.seed for r in found) == [0, 1]
    assert all(r.final_eval is not None and not r.problems for r in found), [
        (r.label, r.problems) for r in found
    ]
    report = write_report(sweep, window=8, bootstrap_reps=100).read_text()
    assert "2 runs read." in report
    assert "| 2 | maddpg_per | 2 |" in report  # two seeds in Table 3


class TestLaunchers:
    # joblib and submitit_local: run by docs/tutorials/04_sweeps.md (tests/test_docs.py)
    def test_ray_on_a_cluster_started_here(self, tmp_path):
        """``hydra/launcher=ray_cluster`` with the address of a running cluster (``ray start``)."""
        pytest.importorskip("hydra_plugins.hydra_ray_launcher")
        # Ray's clusters want a token (token authentication); the test's own, in the environment
        env = {**os.environ, "RAY_AUTH_TOKEN": secrets.token_hex(32)}
        with _local_ray_cluster(env) as address:
            sweep = _sweep_of_two_seeds(
                tmp_path,
                ["hydra/launcher=ray_cluster", f"hydra.launcher.ray.init.address={address}"],
                env,
            )
        _assert_two_finished_runs_in_the_report(sweep)


class TestOptuna:
    def test_a_study_of_two_trials_ends_with_the_best_value(self, tmp_path):
        pytest.importorskip("hydra_plugins.hydra_optuna_sweeper")
        sweep = tmp_path / "sweep"
        out = _train(
            [
                "-m",
                "hydra/sweeper=agv_optuna",
                "hydra.sweeper.n_trials=2",
                *TINY,
                f"hydra.sweep.dir={sweep}",
            ],
            tmp_path,
        )
        assert out.returncode == 0, (out.stdout + out.stderr)[-3000:]
        results = yaml.safe_load((sweep / "optimization_results.yaml").read_text())
        # the objective: each trial's held-out coverage (eval.json), maximised
        coverages = [json.loads(p.read_text())["coverage"] for p in sweep.rglob("eval.json")]
        assert len(coverages) == 2
        assert results["best_value"] == max(coverages)
        # the preset's search space, less train.update_every (fixed by the command line)
        assert sorted(results["best_params"]) == [
            "algo.lr_actor",
            "algo.lr_critic",
            "algo.tau",
            "env.collision_penalty",
        ]


class TestPresets:
    def test_the_slurm_preset_holds_the_keys_a_cluster_needs(self):
        pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
        launcher = _compose_hydra(["hydra/launcher=slurm", "hydra.launcher.partition=gpu"])
        assert launcher["_target_"].endswith("SlurmLauncher")
        assert launcher["partition"] == "gpu"
        assert {"timeout_min", "cpus_per_task", "gpus_per_node", "mem_gb"} <= set(launcher)
        assert launcher["array_parallelism"] == 20

    def test_the_slurm_preset_reaches_sbatch_as_these_options(self, tmp_path):
        """The real launcher against a stand-in ``sbatch`` that records its script and fails."""
        pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
        bin_dir, script = tmp_path / "bin", tmp_path / "submitted.sh"
        bin_dir.mkdir()
        (bin_dir / "srun").write_text("#!/bin/sh\nexit 1\n")  # submitit looks for it first
        (bin_dir / "sbatch").write_text(
            f'#!/bin/sh\ncp "$1" {script}\necho "sbatch: error: a test double" >&2\nexit 1\n'
        )
        for tool in bin_dir.iterdir():
            tool.chmod(0o755)
        env = {**os.environ, "PATH": f"{bin_dir}{os.pathsep}{os.environ['PATH']}"}
        out = _train(
            [
                "-m",
                "hydra/launcher=slurm",
                "hydra.launcher.partition=gpu",
                "hydra.launcher.gpus_per_node=1",
                "hydra.launcher.array_parallelism=2",
                "seed=0,1,2",
                *TINY,
                f"hydra.sweep.dir={tmp_path / 'sweep'}",
            ],
            tmp_path,
            env,
        )
        assert out.returncode != 0 and "a test double" in out.stderr, out.stderr[-3000:]
        sbatch = [line for line in script.read_text().splitlines() if line.startswith("#SBATCH")]
        for option in (
            "--partition=gpu",
            "--time=240",
            "--cpus-per-task=2",
            "--gpus-per-node=1",
            "--mem=8GB",
            "--array=0-2%2",  # three jobs, at most array_parallelism at once
        ):
            assert f"#SBATCH {option}" in sbatch, sbatch

    def test_the_ray_cluster_preset_connects_instead_of_starting_ray(self):
        pytest.importorskip("hydra_plugins.hydra_ray_launcher")
        launcher = _compose_hydra(["hydra/launcher=ray_cluster"])
        assert launcher["ray"]["init"] == {"address": "auto", "object_store_memory": None}


class TestObjective:
    """What ``_main`` returns, the objective of a sweeper."""

    def test_the_final_held_out_coverage_or_else_the_last_periodic_one(self, tmp_path, tiny_config):
        from agv_torchrl.train import _objective
        from agv_torchrl.training import RunDir

        run = RunDir(tmp_path)
        config = tiny_config()  # eval.final_episodes=8, final seed from the schema
        assert math.isnan(_objective(config, run, 8))  # no eval.json
        final = {"train_episodes": 8, "episodes": 8, "seed": config.eval.final_seed}
        run.final_eval.write_text(json.dumps({**final, "coverage": 0.25}))
        assert _objective(config, run, 8) == 0.25
        assert math.isnan(_objective(config, run, 16))  # not the final evaluation of 16 episodes
        without_final = tiny_config(eval={"final_episodes": 0})
        run.metrics.write_text("episode,eval_coverage\n4,0.5\n8,0.75\n12,\n")
        assert _objective(without_final, run, 12) == 0.75

    def test_with_lifelong_tasks_the_throughput(self, tmp_path, tiny_config):
        # a warehouse fleet never arrives for good: its coverage says nothing (0 here)
        from agv_torchrl.train import _objective
        from agv_torchrl.training import RunDir

        run = RunDir(tmp_path)
        config = tiny_config()
        config.env.tasks = "lifelong"  # only the objective reads it here
        final = {"train_episodes": 8, "episodes": 8, "seed": config.eval.final_seed}
        run.final_eval.write_text(json.dumps({**final, "coverage": 0.0, "throughput": 0.4}))
        assert _objective(config, run, 8) == 0.4
        config.eval.final_episodes = 0
        run.metrics.write_text("episode,eval_coverage,eval_throughput\n4,0.0,0.3\n8,0.0,0.35\n")
        assert _objective(config, run, 8) == 0.35


def _compose_hydra(overrides):
    """``hydra.launcher`` of agv-train's config with these overrides, as a dict."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from agv_torchrl.config import config_dir, register_configs

    register_configs()
    with initialize_config_dir(config_dir=config_dir(), version_base="1.3"):
        cfg = compose(config_name="config", overrides=overrides, return_hydra_config=True)
    return OmegaConf.to_container(cfg.hydra.launcher, resolve=False)


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def _local_ray_cluster(env):
    """A one-node Ray cluster (``ray start --head --block``); yields its address, then stops it.

    Its ports are free ones (not Ray's defaults, which another cluster on this
    machine may hold) and its files are in a temporary directory of its own
    (short: Ray's socket paths must stay under 107 characters). Stopping
    ``ray start --block`` stops the processes it started; any left, found by
    that directory in their command line, are killed by their id.
    """
    temp = Path(tempfile.mkdtemp(prefix="agvray"))
    port = _free_port()
    ports = {
        "--port": port,
        "--dashboard-port": _free_port(),
        "--dashboard-agent-listen-port": _free_port(),
        "--ray-client-server-port": _free_port(),
    }
    ray = shutil.which("ray", path=str(Path(sys.executable).parent)) or "ray"
    log_path = temp / "ray_start.log"
    with log_path.open("w") as log:
        proc = subprocess.Popen(
            [ray, "start", "--head", "--block", "--num-cpus=2", "--include-dashboard=false"]
            + [f"{flag}={value}" for flag, value in ports.items()]
            + ["--object-store-memory=100000000", "--node-ip-address=127.0.0.1"]
            + [f"--temp-dir={temp / 'ray'}", "--disable-usage-stats"],
            stdout=log,
            stderr=subprocess.STDOUT,
            env=env,
        )
    try:
        deadline = time.monotonic() + 120
        while "Ray runtime started" not in log_path.read_text(errors="replace"):
            if proc.poll() is not None or time.monotonic() > deadline:
                pytest.fail(f"ray start: no cluster\n{log_path.read_text()[-3000:]}")
            time.sleep(0.5)
        yield f"127.0.0.1:{port}"
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        for pid in _pids_mentioning(str(temp)):
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        shutil.rmtree(temp, ignore_errors=True)


def _pids_mentioning(text):
    """The processes whose command line contains ``text`` (Linux ``/proc``)."""
    pids = []
    for cmdline in Path("/proc").glob("[0-9]*/cmdline"):
        try:
            if text in cmdline.read_bytes().decode(errors="replace"):
                pids.append(int(cmdline.parent.name))
        except OSError:
            continue
    return [pid for pid in pids if pid != os.getpid()]
