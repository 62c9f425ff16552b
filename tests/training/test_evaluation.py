import json
import math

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
