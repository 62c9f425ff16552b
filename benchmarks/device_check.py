"""The checks and speed runs to do on a GPU, prepared as one command.

The development machine has no GPU; a session that is lent one has minutes of
it. This script is what to run there::

    python benchmarks/device_check.py --device cuda --out "$OUT"

It checks, on ``--device``, what the CPU tests can only stand in for, and
exits non-zero if a check fails:

* the env's paths (reset, step, partial resets; the arena and the
  ``env=warehouse_8`` preset) hand out every tensor on the device, with finite
  observations;
* a short training run on the device trains, evaluates and writes a checkpoint
  whose policy acts on the device;
* a run resumed from its checkpoint ends where the uninterrupted run does, bit
  for bit, on the device;
* the compiled update (``train.compile``) gives the eager update's losses.

Then it times, as subprocesses whose output goes into the report, AGVEnv against
VMAS ``navigation`` on the device (lockstep, ``step_and_maybe_reset``, a TorchRL
``Collector``), the eager against the compiled update, and the default run's
cost per frame and per update. Everything goes to ``OUT/device_check.md``
(and the terminal). ``--quick`` shrinks every part (the CPU test of the script,
``tests/test_device_check.py``).

On this workplace's GPU machines (no network; Python 3.12 with its own torch),
the package's other requirements travel as wheels: ``pip download --no-deps
--only-binary=:all: --python-version 3.12 ...`` of torchrl, tensordict,
hydra-core, omegaconf, antlr4-python3-runtime, gymnasium and vmas into an
ignored folder that the call carries, installed there with ``pip install
--no-deps --target``. That image's torch (2.11 when last read) is older than the
``torch>=2.14`` this package requires, and TorchRL's C++ extension (needed only
by TorchRL's own ``PrioritizedSampler``, not by the rank sampler) may not load
with it: the first run there should say whether the package imports at all.
"""

from __future__ import annotations

import argparse
import platform
import subprocess
import sys
import tempfile
import time
import traceback
from collections.abc import Callable
from pathlib import Path

import torch

from agv_torchrl.config import compose_config
from agv_torchrl.envs import AGVEnv
from agv_torchrl.training import Trainer, compile_loss, load_checkpoint, make_env

HERE = Path(__file__).resolve().parent


def _require(condition: bool, message: str) -> None:
    """A check that ``python -O`` keeps (an ``assert`` would be dropped)."""
    if not condition:
        raise AssertionError(message)


def _off_device(td, device: torch.device) -> list[str]:
    return [
        str(key)
        for key, value in td.items(True, True)
        if value.device.type != device.type
        or (device.index is not None and value.device.index != device.index)
    ]


def check_env(device: torch.device, quick: bool) -> str:
    lines, num_envs = [], 16 if quick else 256
    warehouse = compose_config(["env=warehouse_8", f"device={device}"])  # the preset as it ships
    for name, env in (
        ("arena", AGVEnv(num_envs=num_envs, n_agents=2, seed=0, device=device)),
        ("warehouse_8", make_env(warehouse, num_envs=num_envs, seed=0)),
    ):
        td = env.reset()
        for _ in range(30):  # 25-step episodes: partial and full resets
            _, td = env.step_and_maybe_reset(env.rand_action(td))
        off = _off_device(td, device)
        _require(not off, f"{name}: entries off {device}: {off}")
        obs = td["agents", "observation"]
        _require(torch.isfinite(obs).all(), f"{name}: non-finite observations")
        lines.append(f"{name}: 30 steps with resets, every entry on {device}, finite")
    return "\n".join(lines)


def _small_run(device: torch.device, episodes: int) -> list[str]:
    return [
        f"device={device}",
        f"train.episodes={episodes}",
        "train.num_envs=4",
        "train.batch_size=32",
        "train.update_every=10",
        "train.learning_starts=64",
        "train.progress=false",
        "eval.interval=4",
        "eval.episodes=4",
        "eval.final_episodes=8",
        "buffer.capacity=1000",
        "checkpoint.keep_buffer=true",  # the resume check extends a finished run
        "logger=none",
    ]


def check_training(device: torch.device, quick: bool, root: Path) -> str:
    cfg = compose_config(_small_run(device, 16 if quick else 40))
    summary = Trainer(cfg, root / "run").train()
    trained = load_checkpoint(root / "run" / "checkpoints" / "last.pt", device=str(device))
    env = trained.make_env(num_envs=3, seed=1)
    action = trained.policy(env.reset())["agents", "action"]
    _require(action.device.type == device.type, f"the policy acts on {action.device}")
    _require((root / "run" / "eval.json").is_file(), "no eval.json")
    return (
        f"{summary['episode']} episodes, {summary['updates']} updates; checkpoint policy acts "
        f"on {action.device}"
    )


def check_resume(device: torch.device, root: Path) -> str:
    full = Trainer(compose_config(_small_run(device, 16)), root / "full")
    full.train()
    Trainer(compose_config(_small_run(device, 8)), root / "half").train()
    cfg = compose_config(_small_run(device, 16))
    cfg.resume = str(root / "half" / "checkpoints" / "last.pt")
    resumed = Trainer(cfg, root / "half")
    resumed.train()
    a, b = full.loss.state_dict(), resumed.loss.state_dict()
    differ = [k for k in a if not torch.equal(a[k], b[k])]
    _require(not differ, f"resumed parameters differ: {differ[:5]}")
    _require(resumed.counters.updates == full.counters.updates, "the update counts differ")
    return f"16 episodes at once == 8 + resume + 8, {len(a)} tensors bit for bit"


def check_compiled(device: torch.device, root: Path) -> str:
    trainer = Trainer(compose_config(_small_run(device, 8)), root / "compiled")
    batches = iter(trainer.collector)
    while len(trainer.buffer) < 2 * trainer.cfg.train.batch_size:
        trainer._ingest(next(batches))
    batch = trainer.buffer.sample()
    losses = {}
    for name, fn in (("eager", trainer.loss), ("compiled", compile_loss(trainer.loss))):
        torch.manual_seed(3)
        out = fn(batch.clone())
        losses[name] = torch.stack([out["loss_value"], out["loss_actor"]]).detach()
    torch.testing.assert_close(losses["compiled"], losses["eager"], rtol=1e-4, atol=1e-5)
    return f"eager {losses['eager'].tolist()}, compiled {losses['compiled'].tolist()}"


def speed_runs(device: str, quick: bool) -> list[tuple[str, list[str]]]:
    sizes = ["64"] if quick else ["1024", "4096"]
    agents = ["2"] if quick else ["2", "4"]
    timing = ["--min-time", "0.05", "--repeats", "1"] if quick else ["--repeats", "3"]
    env = [sys.executable, str(HERE / "env_throughput.py"), "--device", device, "--envs"]
    env += ["agv", "vmas", "--sizes", *sizes, "--agents", *agents, *timing]
    runs = [("env, TorchRL Collector", [*env, "--collector"])]
    train = [sys.executable, str(HERE / "train_speed.py"), "--device", device]
    if not quick:
        runs[:0] = [
            ("env, lockstep", [*env, "--lockstep"]),
            ("env, step_and_maybe_reset", [*env, "--with-reset"]),
        ]
        runs.append(("update, eager against compiled", [*train, "--compile"]))
    episodes = "100" if quick else "1000"
    runs.append(("default run, cost per frame and update", [*train, "--episodes", episodes]))
    return runs


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--device", default="cuda", help="cuda, cuda:N (or cpu, to try it)")
    parser.add_argument("--out", type=Path, default=Path("."), help="where the report goes")
    parser.add_argument("--quick", action="store_true", help="tiny sizes: the script's own test")
    parser.add_argument("--timeout", type=float, default=240, help="seconds per speed run")
    args = parser.parse_args()
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        parser.error(f"--device {args.device}: torch sees no CUDA device here")
    name = (
        torch.cuda.get_device_name(device)
        if device.type == "cuda"
        else platform.processor() or platform.machine()
    )
    report = [
        f"# Device check: {args.device} ({name})",
        "",
        f"`python benchmarks/device_check.py --device {args.device}"
        + (" --quick" if args.quick else "")
        + f"`, {time.strftime('%Y-%m-%d %H:%M')}, torch {torch.__version__}, "
        f"{platform.machine()}",
        "",
        "## Checks",
        "",
    ]
    failed = 0
    with tempfile.TemporaryDirectory() as tmp:
        checks: list[tuple[str, Callable[[], str]]] = [
            ("env on the device", lambda: check_env(device, args.quick)),
            ("training on the device", lambda: check_training(device, args.quick, Path(tmp))),
            ("exact resume on the device", lambda: check_resume(device, Path(tmp))),
        ]
        if not args.quick:
            checks.append(("compiled update", lambda: check_compiled(device, Path(tmp))))
        for title, check in checks:
            start = time.perf_counter()
            try:
                result, verdict = check(), "ok"
            except Exception:  # noqa: BLE001 - every failure goes into the report
                result, verdict = traceback.format_exc(limit=4), "FAILED"
                failed += 1
            seconds = time.perf_counter() - start
            report += [f"- **{title}**: {verdict} ({seconds:.0f} s)", "", "```", result, "```", ""]
            print("\n".join(report[-6:]), flush=True)
    report += ["## Speed", ""]
    for title, command in speed_runs(args.device, args.quick):
        start = time.perf_counter()
        try:
            done = subprocess.run(
                command, capture_output=True, text=True, timeout=args.timeout, check=False
            )
            output = done.stdout + (
                f"\n(exit {done.returncode})\n{done.stderr[-2000:]}" if done.returncode else ""
            )
        except subprocess.TimeoutExpired:
            output = f"(stopped after {args.timeout:.0f} s)"
        seconds = time.perf_counter() - start
        shown = " ".join(Path(c).name if c.endswith(".py") else c for c in command[1:])
        report += [f"### {title} ({seconds:.0f} s)", "", f"`{shown}`", "", output.strip(), ""]
        print("\n".join(report[-6:]), flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "device_check.md").write_text("\n".join(report) + "\n")
    print(f"wrote {args.out / 'device_check.md'}; {failed} check(s) failed")
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
