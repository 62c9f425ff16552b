"""``benchmarks/device_check.py``, the script prepared for a GPU, run on the CPU."""

import subprocess
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]


def test_the_device_check_runs_its_checks_and_writes_its_report(tmp_path):
    script = ROOT / "benchmarks" / "device_check.py"
    done = subprocess.run(
        [sys.executable, str(script), "--device", "cpu", "--quick", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    report = (tmp_path / "device_check.md").read_text()
    for title in ("env on the device", "training on the device", "exact resume on the device"):
        assert f"**{title}**: ok" in report
    assert "AGV / VMAS" in report and "learn_ms_per_update" in report
    assert "FAILED" not in report


@pytest.mark.skipif(torch.cuda.is_available(), reason="this machine has a CUDA device")
def test_the_device_check_refuses_a_device_torch_does_not_see(tmp_path):
    script = ROOT / "benchmarks" / "device_check.py"
    done = subprocess.run(
        [sys.executable, str(script), "--device", "cuda", "--out", str(tmp_path)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 2  # argparse's error, naming the device
    assert "--device cuda" in done.stderr and "no CUDA device" in done.stderr
