"""The logic of the benchmark scripts that their figures rest on (the timings are not tested)."""

import importlib.util
from pathlib import Path

from agv_torchrl.training import Trainer

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def _script(name: str):
    spec = importlib.util.spec_from_file_location(f"benchmarks_{name}", BENCHMARKS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_train_speeds_projection_counts_the_updates_the_trainer_does(tiny_config, tmp_path):
    # learning from the second batch on, an update_every that leaves remainders across batches
    cfg = tiny_config(train={"episodes": 12, "learning_starts": 150, "update_every": 30})
    summary = Trainer(cfg, tmp_path).train()
    frames, updates = _script("train_speed").default_schedule(cfg, cfg.train.episodes)
    assert (frames, updates) == (summary["frames"], summary["updates"])
    assert updates == 6  # batches 2 and 3: 100 + 110 transitions, 30 per update
