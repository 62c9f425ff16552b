import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            str(ROOT),
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(out),
        ],
        check=True,
        capture_output=True,
        timeout=300,
    )
    return next(out.glob("agv_torchrl-*.whl"))


class TestWheel:
    def test_conf_ships_inside_the_wheel(self, wheel):
        names = set(zipfile.ZipFile(wheel).namelist())
        for preset in sorted((ROOT / "conf").rglob("*.yaml")):
            assert f"agv_torchrl/conf/{preset.relative_to(ROOT / 'conf')}" in names

    def test_shipped_maps_are_inside_the_wheel(self, wheel):
        names = set(zipfile.ZipFile(wheel).namelist())
        maps = sorted((ROOT / "agv_torchrl" / "envs" / "maps").glob("*.map"))
        assert maps
        for path in maps:
            assert f"agv_torchrl/envs/maps/{path.name}" in names

    def test_installed_wheel_composes_from_any_directory(self, wheel, tmp_path):
        target = tmp_path / "site"
        subprocess.run(
            [
                sys.executable,
                "-m",
                "pip",
                "install",
                "--no-deps",
                "-q",
                "--target",
                str(target),
                str(wheel),
            ],
            check=True,
            capture_output=True,
            timeout=300,
        )
        env = {**os.environ, "PYTHONPATH": str(target)}
        code = (
            "import agv_torchrl, sys; print(agv_torchrl.__file__); "
            "sys.argv = ['agv-train', 'algo=ddpg', '--cfg', 'job']; "
            "from agv_torchrl.train import main; main()"
        )
        out = subprocess.run(
            [sys.executable, "-c", code],
            cwd=tmp_path,
            env=env,
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert out.returncode == 0, out.stderr[-2000:]
        assert str(target) in out.stdout.splitlines()[0]
        assert "name: ddpg" in out.stdout
