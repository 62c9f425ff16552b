"""Drawing and writing the evaluation GIF of today against an earlier commit's, in turns in one process.

Every ``agv-train`` run ends, and every ``agv-eval`` writes, ``eval.gif``: the
first ``gif_episodes`` (3) episodes drawn by ``render_frames`` and written by
``write_gif``. Since 2026-12-23 ``render_frames`` converts each frame's trail
to Python floats once (the same pixel arithmetic: the same frames) and draws
its text without antialiasing, so a floor's frames hold a handful of colours,
and ``write_gif`` writes them as palette images sharing one palette of
exactly those colours; before, each RGB frame went to Pillow, which
quantises every frame on its own.

    python benchmarks/eval_gif.py --against cf813b2     # the drawing and writing before

The earlier ``agv_torchrl/envs/rendering.py`` is read with ``git show
REV:...`` and loaded as a module of its own beside today's. For each
``--presets`` env (``env=warehouse_8``: 3 episodes of 300 steps, 903 frames;
``env=dual_agv``: 3 of 25), the planner (warehouse) or the potential field
(arena) drives ``gif_episodes`` worlds for an episode; then each module draws
the frames and writes the GIF, in turns, best of ``--rounds``. The script
checks that today's GIF reads back as today's frames, pixel for pixel, and
that the two modules' frames differ at most in the text's pixels (top left).
Reports seconds for drawing and writing, and the file sizes. One torch
thread. Prints a markdown table.
"""

from __future__ import annotations

import argparse
import platform
import sys
import tempfile
import time
from pathlib import Path
from types import ModuleType

import numpy as np
import torch
from PIL import Image, ImageSequence

import agv_torchrl.envs.rendering as today
from agv_torchrl.baselines import PlannerPolicy, PotentialFieldPolicy
from agv_torchrl.config import compose_config
from agv_torchrl.training import make_env

#: rows and columns of the frame corner where a floor's text is written
TEXT_CORNER = (14, 120)

sys.path.insert(0, str(Path(__file__).parent))
from revisions import module_at  # noqa: E402 (the benchmarks' shared loader)


def eval_rollout(preset: str, episodes: int):
    """``episodes`` episodes of ``env=preset`` as ``evaluate_checkpoint`` rolls them out, and the env."""
    cfg = compose_config([f"env={preset}"])
    env = make_env(cfg, num_envs=episodes, seed=0, terminate_on_completion=False)
    policy = PlannerPolicy(env) if env.floor is not None else PotentialFieldPolicy(env)
    with torch.no_grad():
        return env.rollout(env.max_steps, policy), env


def draw_and_write(module: ModuleType, rollout, env, episodes: int, path: Path):
    """The frames and the GIF of ``evaluate_checkpoint``, by ``module``; seconds of each part."""
    start = time.perf_counter()
    frames = []
    for world in range(episodes):
        frames += module.render_frames(rollout, world=world, **env.render_options)
    drawn = time.perf_counter()
    module.write_gif(frames, path)
    return frames, drawn - start, time.perf_counter() - drawn


def check(frames: list[np.ndarray], before: list[np.ndarray], path: Path) -> None:
    """Today's GIF reads back as today's frames; the frames differ from before only in the text."""
    with Image.open(path) as gif:
        back = [np.asarray(frame.convert("RGB")) for frame in ImageSequence.Iterator(gif)]
    if len(back) != len(frames) or any(
        not np.array_equal(a, b) for a, b in zip(frames, back, strict=True)
    ):
        raise SystemExit(f"{path}: the GIF does not read back as its frames")
    rows, cols = TEXT_CORNER
    for t, (a, b) in enumerate(zip(frames, before, strict=True)):
        differ = (a != b).any(-1)
        differ[:rows, :cols] = False
        if differ.any():
            raise SystemExit(f"frame {t}: drawn otherwise than before outside the text")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--against", required=True, metavar="REV")
    parser.add_argument("--presets", nargs="+", default=["warehouse_8", "dual_agv"])
    parser.add_argument("--episodes", type=int, default=3)
    parser.add_argument("--rounds", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(1)
    before = module_at(args.against, "agv_torchrl/envs/rendering.py")
    out = Path(tempfile.mkdtemp())
    print(f"# {platform.machine()}, 1 torch thread, torch {torch.__version__}")
    print(
        f"| env | frames | colours ({args.against} / today) | drawing (s) | writing (s) "
        f"| both: {args.against} / today (s) | ratio | file (kB) |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for preset in args.presets:
        rollout, env = eval_rollout(preset, args.episodes)
        best = {}
        for _ in range(args.rounds):
            for name, module in (("old", before), ("new", today)):
                path = out / f"{preset}_{name}.gif"
                frames, draw, write = draw_and_write(module, rollout, env, args.episodes, path)
                if name not in best or draw + write < sum(best[name][1:3]):
                    best[name] = (frames, draw, write, path.stat().st_size / 1e3)
        check(best["new"][0], best["old"][0], out / f"{preset}_new.gif")
        colours = [
            len(np.unique(np.stack(best[k][0]).reshape(-1, 3), axis=0)) for k in ("old", "new")
        ]
        (_, d0, w0, s0), (_, d1, w1, s1) = best["old"], best["new"]
        print(
            f"| {preset} | {len(best['new'][0])} | {colours[0]} / {colours[1]} "
            f"| {d0:.2f} / {d1:.2f} | {w0:.2f} / {w1:.2f} | {d0 + w0:.2f} / {d1 + w1:.2f} "
            f"| {(d1 + w1) / (d0 + w0):.2f}x | {s0:.0f} / {s1:.0f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
