"""A module of this repository as it was at an earlier commit, loaded beside today's.

The benchmarks that time today's code against an earlier commit's in one
process (``routes.py``, ``eval_gif.py``) read the earlier source with ``git
show REV:PATH`` and load it as a module of its own name.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import tempfile
from pathlib import Path
from types import ModuleType

REPO = Path(__file__).resolve().parents[1]


def module_at(rev: str, path: str) -> ModuleType:
    """The module ``path`` (e.g. ``agv_torchrl/envs/routes.py``) at the commit ``rev``."""
    source = subprocess.run(
        ["git", "-C", str(REPO), "show", f"{rev}:{path}"],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    name = f"{Path(path).stem}_before"
    file = Path(tempfile.mkdtemp()) / f"{name}.py"
    file.write_text(source)
    spec = importlib.util.spec_from_file_location(name, file)
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module
    spec.loader.exec_module(module)
    return module
