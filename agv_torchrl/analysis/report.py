"""The report of a sweep: the paper's Tables 3-4 and Figures 2-3 from a multirun's saved files.

It reads only what runs wrote: ``.hydra/config.yaml`` (which algorithm, how many
AGVs, which seed), ``metrics.csv`` (the curves) and ``eval.json`` (the final
held-out evaluation). It writes ``report.md``, ``table3.csv``, ``table4.csv``
and one ``figure_<N>agv.png`` per number of AGVs into the sweep directory,
beside them the rliable statistics (:mod:`agv_torchrl.analysis.rliable_stats`:
``rliable.csv``, ``rliable.json``, ``rliable_*_<N>agv.png``) and every run's
evaluations for marl-eval (:mod:`agv_torchrl.analysis.marl_eval`:
``marl_eval.json``).

A bad file spoils its own run only: a run whose ``.hydra/config.yaml`` or
``eval.json`` cannot be read, or whose ``metrics.csv`` has a malformed row, is
listed under "Missing or incomplete runs" and left out of the tables. A
``metrics.csv`` whose last row was cut while it was written (fewer cells than
the header, or no line end) keeps its complete rows: the cut row is dropped,
and the run is both counted and listed with that problem.

Convergence rule (configurable): smooth the training reward with a moving
average over ``window`` episodes; its plateau is the mean of the smoothed curve
over the last ``final_fraction`` of training; the run has converged at the first
episode after which the smoothed curve stays within ``band`` times the curve's
range (max - min of the smoothed curve) of the plateau. The converged reward is
the mean smoothed reward from there to the end.
"""

from __future__ import annotations

import csv
import json
import logging
import math
from dataclasses import dataclass, field
from pathlib import Path
from statistics import NormalDist, mean, stdev

import numpy as np

from agv_torchrl.analysis.marl_eval import write_marl_eval
from agv_torchrl.analysis.plotting import ALGO_ORDER, moving_average, plot_figures
from agv_torchrl.analysis.rliable_stats import DEFAULT_REPS, DEFAULT_SEED, rliable_report
from agv_torchrl.training.run_dir import RunDir, final_eval_problem, read_metrics

log = logging.getLogger(__name__)

#: The paper's Tables 3 and 4: (converged at episode, reward, coverage, collision rate).
PAPER = {
    (1, "maddpg_per"): (2650, 159.63, 0.781, 0.048),
    (1, "maddpg"): (2700, 154.83, 0.754, 0.052),
    (1, "ddpg_per"): (2770, 153.52, 0.734, 0.062),
    (1, "ddpg"): (2800, 151.52, 0.732, 0.069),
    (2, "maddpg_per"): (16000, 515.0, 0.766, 0.026),
    (2, "maddpg"): (18500, 395.0, 0.654, 0.027),
    (2, "ddpg"): (26000, 355.0, 0.628, 0.029),
    (2, "ddpg_per"): (27000, 350.0, 0.591, 0.029),
}
#: the buffer (sampler, reduction) each algo preset picks; other buffers get their own rows
DEFAULT_BUFFER = {
    "ddpg": ("uniform", "max"),
    "maddpg": ("uniform", "max"),
    "ddpg_per": ("rank", "agent0"),
    "maddpg_per": ("rank", "max"),
}
# two-sided 95% Student-t quantiles for 1..30 degrees of freedom
_T95 = (
    12.706,
    4.303,
    3.182,
    2.776,
    2.571,
    2.447,
    2.365,
    2.306,
    2.262,
    2.228,
    2.201,
    2.179,
    2.160,
    2.145,
    2.131,
    2.120,
    2.110,
    2.101,
    2.093,
    2.086,
    2.080,
    2.074,
    2.069,
    2.064,
    2.060,
    2.056,
    2.052,
    2.048,
    2.045,
    2.042,
)


@dataclass
class Run:
    """One finished (or crashed) run of a sweep.

    Examples:
        >>> Run(Path("r"), "maddpg", 2, 0, buffer=("rank", "max")).variant
        'maddpg (buffer=rank, max)'
        >>> Run(Path("r"), "maddpg_per", 2, 0, buffer=("rank", "max")).variant
        'maddpg_per'
        >>> Run(Path("r"), "maddpg_per", 2, 0, buffer=("uniform", "max")).variant  # not the paper's
        'maddpg_per (buffer=uniform)'
    """

    path: Path
    algo: str
    n_agents: int
    seed: int
    buffer: tuple[str, str] = ("uniform", "max")
    metrics: dict[str, list[float]] | None = None
    final_eval: dict | None = None
    problems: list[str] = field(default_factory=list)
    #: False when ``.hydra/config.yaml`` could not be read (algo, AGVs and seed unknown)
    readable: bool = True

    @property
    def label(self) -> str:
        """``algo, N AGVs, seed S`` as the report lists the run (``config unreadable``)."""
        if not self.readable:
            return "config unreadable"
        return f"{self.algo}, {self.n_agents} AGVs, seed {self.seed}"

    @property
    def variant(self) -> str:
        """The algorithm, plus its buffer when that is not the algorithm's own."""
        if DEFAULT_BUFFER.get(self.algo) in (None, self.buffer):
            return self.algo
        sampler, reduction = self.buffer
        return f"{self.algo} (buffer={sampler}" + (
            f", {reduction})" if sampler != "uniform" else ")"
        )


def mean_ci(values: list[float]) -> tuple[float, float]:
    """Mean and 95% Student-t half-width over seeds (NaN half-width for one value).

    Examples:
        >>> m, h = mean_ci([1.0, 2.0, 3.0])
        >>> m, round(h, 3)
        (2.0, 2.484)
    """
    values = [v for v in values if v == v]
    if not values:
        return math.nan, math.nan
    if len(values) == 1:
        return values[0], math.nan
    df = len(values) - 1
    t = _T95[df - 1] if df <= len(_T95) else NormalDist().inv_cdf(0.975)
    return mean(values), t * stdev(values) / math.sqrt(len(values))


def convergence(
    episodes: list[float],
    reward: list[float],
    *,
    window: int,
    band: float,
    final_fraction: float,
) -> tuple[float, float]:
    """Episode of convergence and converged reward by the module's stated rule.

    Args:
        episodes: the episode count of each point.
        reward: the training reward of each point.
        window: moving-average window, in episodes.
        band: half-width of the plateau band, as a fraction of the curve's range.
        final_fraction: share of the run whose mean is the plateau.

    Examples:
        >>> ep = list(range(100, 10_100, 100))
        >>> r = [min(e, 5000) / 50 for e in ep]   # rises to 100 at episode 5000, then flat
        >>> episode, value = convergence(ep, r, window=100, band=0.05, final_fraction=0.2)
        >>> episode, round(value, 1)  # the first point within 5% of the range of the plateau
        (4800, 99.9)
    """
    if len(episodes) != len(reward) or not episodes:
        raise ValueError("episodes and reward must be non-empty and of equal length")
    if not (0 < final_fraction <= 1 and band > 0 and window > 0):
        raise ValueError(
            f"window={window!r}, band={band!r}, final_fraction={final_fraction!r}: expected "
            "window > 0, band > 0 and 0 < final_fraction <= 1"
        )
    ep = np.asarray(episodes, dtype=float)
    step = np.median(np.diff(ep)) if len(ep) > 1 else 1.0
    smooth = moving_average(np.asarray(reward, dtype=float), max(1, round(window / step)))
    tail = ep >= ep[-1] - final_fraction * (ep[-1] - ep[0])
    plateau = smooth[tail].mean()
    spread = smooth.max() - smooth.min()
    outside = (
        np.abs(smooth - plateau) > band * spread if spread > 0 else np.zeros_like(smooth, bool)
    )
    last_out = np.nonzero(outside)[0]
    first = 0 if last_out.size == 0 else min(last_out[-1] + 1, len(ep) - 1)
    return int(ep[first]), float(smooth[first:].mean())


def find_runs(sweep: Path) -> list[Run]:
    """Every directory below ``sweep`` with a ``.hydra/config.yaml``.

    Examples:
        >>> import tempfile
        >>> find_runs(Path(tempfile.mkdtemp()))
        []
    """
    unreadable = _unreadable_errors()
    runs = []
    for cfg_path in sorted(sweep.rglob(".hydra/config.yaml")):
        run_dir = RunDir(cfg_path.parent.parent)
        try:
            run, expected = _run_of_config(run_dir, cfg_path)
        except unreadable as err:  # this run is broken, not the report
            run = Run(run_dir.root, "?", 0, -1, readable=False)
            run.problems.append(f".hydra/config.yaml cannot be read ({_reason(err)})")
            runs.append(run)
            continue
        if run_dir.metrics.is_file():
            run.metrics, problems = read_run_metrics(run_dir.metrics)
            run.problems += problems
        else:
            run.problems.append("no metrics.csv")
        if run_dir.final_eval.is_file():
            try:
                run.final_eval = json.loads(run_dir.final_eval.read_text())
                problem = final_eval_problem(run.final_eval, **expected)
                lacking = [
                    k
                    for k in ("coverage", "collision_rate")
                    if not isinstance(run.final_eval.get(k), (int, float))
                ]
                if problem is None and lacking:
                    problem = f"eval.json has no number under {', '.join(lacking)}"
            except (OSError, UnicodeDecodeError, ValueError, AttributeError) as err:
                run.final_eval, problem = None, f"eval.json cannot be read ({_reason(err)})"
            if problem is not None:  # e.g. replaced by another evaluation: not Table 4's
                run.final_eval = None
                run.problems.append(problem)
        else:
            run.problems.append("no eval.json (crashed or unfinished)")
        runs.append(run)
    return runs


def _reason(err: BaseException) -> str:
    """The first line of an error, with its type: ``ParserError: while parsing ...``."""
    lines = str(err).strip().splitlines()
    return f"{type(err).__name__}: {lines[0] if lines else ''}".rstrip(": ")


def _unreadable_errors() -> tuple[type[BaseException], ...]:
    """What reading a damaged ``.hydra/config.yaml`` can raise (YAML, missing keys, types)."""
    import yaml
    from omegaconf.errors import OmegaConfBaseException

    return (
        OSError,
        UnicodeDecodeError,
        yaml.YAMLError,
        OmegaConfBaseException,
        AttributeError,
        KeyError,
        TypeError,
        ValueError,
    )


def _run_of_config(run_dir: RunDir, cfg_path: Path) -> tuple[Run, dict]:
    """The :class:`Run` a ``.hydra/config.yaml`` describes, and what its ``eval.json`` must say."""
    from omegaconf import OmegaConf

    cfg = OmegaConf.load(cfg_path)
    run = Run(
        run_dir.root,
        str(cfg.algo.name),
        int(cfg.env.n_agents),
        int(cfg.seed),
        buffer=(str(cfg.buffer.sampler), str(cfg.buffer.reduction)),
    )
    expected = {
        "train_episodes": int(cfg.train.episodes),
        "episodes": int(cfg.eval.final_episodes),
        "seed": int(cfg.eval.final_seed),
    }
    return run, expected


def read_run_metrics(path: Path) -> tuple[dict[str, list[float]] | None, list[str]]:
    """A run's ``metrics.csv`` as columns, and its problems (``None``: no usable rows).

    The file is checked row by row before
    :func:`~agv_torchrl.training.run_dir.read_metrics` reads it: a last row
    cut while it was written (fewer cells than the header, or no line end: a
    crash, a full disk) is dropped and said; any other row whose cell count is
    not the header's makes the file unusable.

    Examples:
        >>> import tempfile
        >>> p = Path(tempfile.mkdtemp()) / "metrics.csv"
        >>> _ = p.write_text("episode,reward\\r\\n4,1.5\\r\\n8,2.5\\r\\n12")
        >>> columns, problems = read_run_metrics(p)
        >>> columns["reward"], problems
        ([1.5, 2.5], ['metrics.csv: the last row (line 4) was cut while it was written (1 of 2 cells, no line end) and is dropped; the 2 complete rows are used'])
    """
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        return None, [f"metrics.csv cannot be read ({_reason(err)})"]
    rows = [(n, row) for n, row in enumerate(csv.reader(text.splitlines()), 1) if row]
    if len(rows) < 2:
        return None, ["metrics.csv has no rows"]
    width = len(rows[0][1])
    for n, row in rows[1:-1]:
        if len(row) != width:
            return None, [f"metrics.csv line {n} has {len(row)} cells, expected {width}"]
    last_line, last = rows[-1]
    ended = text.endswith(("\n", "\r"))
    if len(last) > width:
        return None, [f"metrics.csv line {last_line} has {len(last)} cells, expected {width}"]
    cut = len(last) < width or not ended
    try:
        columns = read_metrics(path)
    except (ValueError, TypeError) as err:
        return None, [str(err)]
    if not cut:
        return columns, []
    complete = len(rows) - 2
    how = f"{len(last)} of {width} cells" + ("" if ended else ", no line end")
    problem = (
        f"metrics.csv: the last row (line {last_line}) was cut while it was written ({how}) "
        f"and is dropped; the {complete} complete rows are used"
    )
    if not complete:
        return None, [problem.split("; ")[0] + "; no complete row is left"]
    return {key: values[:-1] for key, values in columns.items()}, [problem]


def _eval_at(run: Run, episode: float, key: str) -> float:
    cols = run.metrics
    pts = [(e, v) for e, v in zip(cols["episode"], cols[f"eval_{key}"], strict=True) if v == v]
    if not pts:
        return math.nan
    return min(pts, key=lambda p: abs(p[0] - episode))[1]


def build_tables(runs: list[Run], *, window: int, band: float, final_fraction: float):
    """Rows of Table 3 and Table 4 (one per number of AGVs and algorithm variant).

    See :func:`write_report`, which calls it on the runs of a sweep.
    """
    groups: dict[tuple[int, str], list[Run]] = {}
    for run in runs:
        if run.metrics is not None:
            groups.setdefault((run.n_agents, run.variant), []).append(run)
    order = {a: i for i, a in enumerate(ALGO_ORDER)}
    table3, table4 = [], []
    for (n, algo), members in sorted(
        groups.items(), key=lambda kv: (kv[0][0], order.get(kv[0][1], 9))
    ):
        conv = [
            convergence(
                r.metrics["episode"],
                r.metrics["reward"],
                window=window,
                band=band,
                final_fraction=final_fraction,
            )
            for r in members
        ]
        paper = PAPER.get((n, algo), (math.nan,) * 4)  # only the paper's own variants
        ce, ce_h = mean_ci([c[0] for c in conv])
        cr, cr_h = mean_ci([c[1] for c in conv])
        table3.append(
            {
                "n_agents": n,
                "algo": algo,
                "seeds": len(members),
                "converged_episode": ce,
                "converged_episode_ci95": ce_h,
                "converged_reward": cr,
                "converged_reward_ci95": cr_h,
                "paper_episode": paper[0],
                "paper_reward": paper[1],
            }
        )
        row = {"n_agents": n, "algo": algo, "seeds": len(members)}
        for key in ("coverage", "collision_rate"):
            at_conv = [_eval_at(r, c[0], key) for r, c in zip(members, conv, strict=True)]
            at_end = [r.final_eval[key] for r in members if r.final_eval is not None]
            row[f"{key}_at_convergence"], row[f"{key}_at_convergence_ci95"] = mean_ci(at_conv)
            row[f"{key}_final"], row[f"{key}_final_ci95"] = mean_ci(at_end)
        row["paper_coverage"], row["paper_collision_rate"] = paper[2], paper[3]
        table4.append(row)
    return table3, table4


def _fmt(value: float, half: float, digits: int) -> str:
    if value != value:
        return "n/a"
    text = f"{value:.{digits}f}"
    return text if half != half else f"{text} ± {half:.{digits}f}"


def write_report(
    sweep: str | Path,
    *,
    window: int = 500,
    band: float = 0.05,
    final_fraction: float = 0.2,
    bootstrap_reps: int = DEFAULT_REPS,
    bootstrap_seed: int = DEFAULT_SEED,
    baselines: bool = True,
) -> Path:
    """Writes ``report.md``, ``table3.csv``, ``table4.csv`` and the figures; returns report.md.

    Also the rliable section (``bootstrap_reps`` resamples seeded by
    ``bootstrap_seed``, see :func:`~agv_torchrl.analysis.rliable_stats.rliable_report`),
    ``marl_eval.json``, and for runs trained on a warehouse layout the fleet
    section (:mod:`~agv_torchrl.analysis.fleet`: ``fleet.csv``, ``fleet.png``;
    ``baselines`` evaluates the planner and the potential field beside them).

    Examples:
        >>> import tempfile
        >>> write_report(tempfile.mkdtemp())  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: no runs in ...: expected run directories (from agv-train -m) with .hydra/config.yaml and metrics.csv
    """
    sweep = Path(sweep)
    if not sweep.is_dir():
        what = "is a file" if sweep.exists() else "does not exist"
        raise FileNotFoundError(
            f"sweep directory {str(sweep)!r} {what}: expected the directory of a multirun "
            "(hydra.sweep.dir of agv-train -m) or of one run"
        )
    runs = find_runs(sweep)
    # a run without its final evaluation is unfinished (or crashed): listed, not counted
    usable = [r for r in runs if r.metrics is not None and r.final_eval is not None]
    if not runs:
        raise ValueError(
            f"no runs in {str(sweep)!r}: expected run directories (from agv-train -m) with "
            ".hydra/config.yaml and metrics.csv"
        )
    if not usable:
        problems = "; ".join(f"{r.path.name}: {', '.join(r.problems)}" for r in runs[:5])
        raise ValueError(
            f"{len(runs)} run directories in {str(sweep)!r}, but none is complete ({problems}"
            f"{', ...' if len(runs) > 5 else ''}): a run is complete when it has metrics.csv "
            "and the final evaluation eval.json (eval.final_episodes > 0)"
        )
    table3, table4 = build_tables(usable, window=window, band=band, final_fraction=final_fraction)
    for name, rows in (("table3.csv", table3), ("table4.csv", table4)):
        with (sweep / name).open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
    figures = plot_figures(usable, sweep, window=window)
    lines = [
        f"# Report: {sweep}",
        "",
        f"{len(usable)} runs read. Mean ± 95% confidence half-width over seeds (Student t).",
        f"Convergence: moving average over {window} episodes stays within {band:g} x its range "
        f"of the plateau (the mean over the last {final_fraction:.0%} of training).",
        "",
        "## Table 3: reward convergence",
        "",
        "| AGVs | algorithm | seeds | converged at episode | converged reward | paper: episode | paper: reward |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in table3:
        lines.append(
            f"| {r['n_agents']} | {r['algo']} | {r['seeds']} | "
            f"{_fmt(r['converged_episode'], r['converged_episode_ci95'], 0)} | "
            f"{_fmt(r['converged_reward'], r['converged_reward_ci95'], 1)} | "
            f"{_fmt(r['paper_episode'], math.nan, 0)} | {_fmt(r['paper_reward'], math.nan, 2)} |"
        )
    lines += [
        "",
        "## Table 4: task metrics (held-out evaluation)",
        "",
        "| AGVs | algorithm | coverage at convergence | coverage at end | collision rate at convergence "
        "| collision rate at end | paper: coverage | paper: collision rate |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in table4:
        lines.append(
            f"| {r['n_agents']} | {r['algo']} | "
            f"{_fmt(r['coverage_at_convergence'], r['coverage_at_convergence_ci95'], 3)} | "
            f"{_fmt(r['coverage_final'], r['coverage_final_ci95'], 3)} | "
            f"{_fmt(r['collision_rate_at_convergence'], r['collision_rate_at_convergence_ci95'], 4)} | "
            f"{_fmt(r['collision_rate_final'], r['collision_rate_final_ci95'], 4)} | "
            f"{_fmt(r['paper_coverage'], math.nan, 3)} | {_fmt(r['paper_collision_rate'], math.nan, 3)} |"
        )
    lines += rliable_report(usable, sweep, reps=bootstrap_reps, seed=bootstrap_seed)
    from agv_torchrl.analysis.fleet import fleet_section  # it reads this module's Run

    lines += fleet_section(usable, sweep, baselines=baselines)
    write_marl_eval(usable, sweep / "marl_eval.json")
    lines += ["", "## Figures", ""] + [f"![{p.stem}]({p.name})" for p in figures]
    broken = [r for r in runs if r.problems]
    if broken:
        lines += ["", "## Missing or incomplete runs", ""]
        lines += [
            f"- `{r.path.relative_to(sweep)}` ({r.label}): {'; '.join(r.problems)}" for r in broken
        ]
    report = sweep / "report.md"
    report.write_text("\n".join(lines) + "\n")
    return report
