import json
import math
import re
import subprocess
import sys

import pytest

from agv_torchrl.training import (
    Trainer,
    evaluate_checkpoint,
)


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

    def test_the_defaults_repeat_the_run_s_final_evaluation(
        self, tiny_config, tmp_path, monkeypatch
    ):
        # the run's own eval.final_episodes and eval.final_seed: a fleet keeps its run's size
        cfg = tiny_config(eval={"final_episodes": 12, "final_seed": 77})
        Trainer(cfg, tmp_path).train()
        summary = evaluate_checkpoint(tmp_path, gif_episodes=0)
        assert (summary["episodes"], summary["seed"]) == (12, 77)
        final = json.loads((tmp_path / "eval.json").read_text())  # the run's, of last.pt
        assert summary["coverage"] == final["coverage"] and summary["reward"] == final["reward"]
        assert summary["out_dir"] == str(tmp_path / "evaluations" / "last_seed77_episodes12")
        # a run without a final evaluation: the default eval.final_episodes
        from agv_torchrl.training import evaluation

        other = tmp_path / "other"
        Trainer(tiny_config(eval={"final_episodes": 0}), other).train()
        monkeypatch.setattr(evaluation, "DEFAULT_EPISODES", 9)
        assert evaluate_checkpoint(other, gif_episodes=0)["episodes"] == 9

    def test_large_fleets_are_evaluated_in_chunks_of_bounded_memory(
        self, tiny_config, tmp_path, monkeypatch
    ):
        # a chunk's whole rollout stays in memory: its AGV-steps are bounded, and the
        # episodes counted are exactly the ones asked for, whatever the chunking
        from agv_torchrl.training import evaluation

        assert evaluation.eval_worlds(1000, n_agents=2, max_steps=25) == 1000
        assert evaluation.eval_worlds(125, n_agents=64, max_steps=500) == 31
        assert evaluation.eval_worlds(5, n_agents=64, max_steps=10**6) == 1  # at least one
        Trainer(tiny_config(eval={"final_episodes": 0}), tmp_path).train()
        cfg = tiny_config()
        per_world = cfg.env.n_agents * cfg.env.max_steps
        monkeypatch.setattr(evaluation, "CHECKPOINT_EVAL_AGV_STEPS", 7 * per_world)
        built = []
        trained = type(evaluation.load_checkpoint(tmp_path))
        make_env = trained.make_env

        def spy(self, **kwargs):
            built.append(kwargs["num_envs"])
            return make_env(self, **kwargs)

        monkeypatch.setattr(trained, "make_env", spy)
        summary = evaluate_checkpoint(tmp_path, episodes=30, seed=5, gif_episodes=0)
        assert built == [7] and summary["episodes"] == 30

    def test_agv_eval_command_line(self, tiny_config, tmp_path):
        def agv_eval(*args):
            return subprocess.run(
                [sys.executable, "-m", "agv_torchrl.evaluate", *args],
                cwd=tmp_path,
                capture_output=True,
                text=True,
                timeout=300,
            )

        Trainer(tiny_config(eval={"final_episodes": 0}), tmp_path).train()
        out = agv_eval(
            f"checkpoint={tmp_path}/checkpoints/last.pt", "episodes=20", "seed=3", "gif_episodes=1"
        )
        assert out.returncode == 0, out.stderr[-2000:]
        summary = json.loads(
            (tmp_path / "evaluations" / "last_seed3_episodes20" / "eval.json").read_text()
        )
        assert summary["episodes"] == 20 and summary["seed"] == 3
        assert "coverage" in out.stdout and "95% CI" in out.stdout
        assert "throughput" not in out.stdout  # a layout's metric only
        missing = agv_eval(f"checkpoint={tmp_path}/nope.pt")
        assert missing.returncode != 0 and "nope.pt" in missing.stderr
        # one line that says what is wrong, no traceback; nothing logged into the working dir
        assert missing.stderr.startswith("agv-eval: error: ") and "Traceback" not in missing.stderr
        assert not (tmp_path / "evaluate.log").exists()
        bare = agv_eval()
        assert bare.returncode == 1 and "checkpoint=PATH is required" in bare.stderr
        # a typo added with + is refused, not ignored (before: the defaults ran, exit code 0)
        typo = agv_eval(f"checkpoint={tmp_path}", "+episode=5")
        assert typo.returncode == 1 and "did you mean episodes?" in typo.stderr
        # --help lists agv-eval's own keys, not agv-train's config groups beside them
        shown = agv_eval("--help").stdout
        assert "Usage: agv-eval checkpoint=PATH" in shown and "gif_episodes: 3" in shown
        assert "algo" not in shown


@pytest.mark.parametrize(
    ("kwargs", "named"),
    [
        ({"episodes": 2.5}, "episodes=2.5: expected an integer >= 1"),
        ({"episodes": 0}, "episodes=0"),
        ({"gif_episodes": -1}, "gif_episodes=-1"),
        ({"seed": -1}, "seed=-1: expected an integer >= 0"),  # before: torch's bare message
    ],
)
def test_evaluate_checkpoint_names_a_bad_argument_before_loading(tmp_path, kwargs, named):
    # no checkpoint exists: the arguments are checked first
    with pytest.raises(ValueError, match=re.escape(named)):
        evaluate_checkpoint(tmp_path / "none.pt", **kwargs)


def test_an_out_dir_that_is_a_file_is_refused_before_the_evaluation(tmp_path):
    # before: FileExistsError once the whole evaluation had run, its results lost
    (tmp_path / "taken").write_text("")
    with pytest.raises(ValueError, match="is a file: expected a directory"):
        evaluate_checkpoint(tmp_path / "none.pt", out_dir=tmp_path / "taken")
