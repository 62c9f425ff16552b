"""Robust statistics of a sweep with `rliable`: IQM, mean, performance profiles, improvement.

The Student-t tables of :mod:`agv_torchrl.analysis.report` give a mean over
seeds and a half-width that assumes normally distributed scores. This module
adds the estimates that Agarwal et al. (2021, "Deep Reinforcement Learning at
the Edge of the Statistical Precipice") recommend for few runs, computed with
their library, `rliable`:

* the **interquartile mean** (IQM: the mean of the middle half of the runs,
  ``scipy.stats.trim_mean(x, 0.25)``, which cuts ``int(0.25 n)`` runs at each
  end) and the **mean**, each with a 95% **stratified-bootstrap** confidence
  interval (percentile method);
* the **performance profile** of the held-out coverage: the fraction of runs
  whose coverage is above a threshold ``tau``, for ``tau`` from 0 to 1, with
  its bootstrap band;
* the **probability of improvement** ``P(X > Y)`` (the Mann-Whitney U
  statistic divided by ``n_X n_Y``; ties count one half) of rank-based replay
  over uniform replay (``maddpg_per`` vs ``maddpg``, ``ddpg_per`` vs
  ``ddpg``) and of the centralised critic over the decentralised one
  (``maddpg`` vs ``ddpg``, ``maddpg_per`` vs ``ddpg_per``), for every pair
  whose two algorithms are in the sweep, with its bootstrap interval.

The scores are each run's final held-out evaluation (``eval.json``): the
coverage and the team reward. **Each scenario (number of AGVs) is analysed on
its own, as a single task**: the score matrix of an algorithm is ``runs x 1``
(its seeds), so the stratified bootstrap resamples the seeds. Scenarios are
not pooled into one aggregate: their rewards have different scales, and an
across-scenario matrix would need the same seeds in every scenario.

Reproducibility: the bootstrap draws with ``reps`` resamples (2000 by default)
from NumPy's global generator, which `rliable` 1.2 uses whatever
``random_state`` it is given; every estimate is computed with that generator
seeded by ``seed`` (and its previous state restored afterwards), one algorithm
or pair at a time, so a number does not depend on which other algorithms the
sweep holds.

`rliable` is optional (``pip install -e '.[rliable]'`` in the checkout): without it
:func:`rliable_report` says how to get it and the rest of the report is
unchanged.
"""

from __future__ import annotations

import csv
import json
import logging
import math
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from agv_torchrl.analysis.plotting import ALGO_ORDER

if TYPE_CHECKING:
    from agv_torchrl.analysis.report import Run

#: the final held-out scores analysed (``eval.json`` keys; higher is better for both)
SCORES = ("coverage", "reward")
#: (X, Y, what the comparison is): P(X > Y) is reported when both are in the sweep
PAIRS = (
    ("maddpg_per", "maddpg", "PER vs uniform"),
    ("ddpg_per", "ddpg", "PER vs uniform"),
    ("maddpg", "ddpg", "centralised vs decentralised"),
    ("maddpg_per", "ddpg_per", "centralised vs decentralised"),
)
#: bootstrap resamples and the seed of the report's estimates
DEFAULT_REPS = 2000
DEFAULT_SEED = 0
CONFIDENCE = 0.95
#: the thresholds of the coverage performance profile
COVERAGE_TAUS = np.linspace(0.0, 1.0, 101)
INSTALL_HINT = "pip install -e '.[rliable]' in the agv_torchrl checkout"
#: the columns of ``rliable.csv`` (see :func:`stats_rows`)
CSV_COLUMNS = (
    "n_agents",
    "score",
    "statistic",
    "algo",
    "versus",
    "runs",
    "versus_runs",
    "value",
    "ci_low",
    "ci_high",
)
#: decimals shown per score in report.md
_DIGITS = {"coverage": 3, "reward": 1}


@dataclass(frozen=True)
class Estimate:
    """A point estimate and its confidence interval ``[low, high]``."""

    value: float
    low: float
    high: float

    def __str__(self) -> str:
        """``value [low, high]``, three decimals.

        Examples:
            >>> str(Estimate(0.6, 0.5, 0.7))
            '0.600 [0.500, 0.700]'
        """
        return self.format(3)

    def format(self, digits: int) -> str:
        """``value [low, high]`` with ``digits`` decimals."""
        return f"{self.value:.{digits}f} [{self.low:.{digits}f}, {self.high:.{digits}f}]"


@dataclass
class ScenarioStats:
    """The rliable estimates of one scenario (a number of AGVs); see the module docstring."""

    n_agents: int
    #: score -> algorithm variant -> the ``runs x 1`` matrix of final held-out scores
    scores: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)
    #: score -> variant -> interquartile mean with its interval
    iqm: dict[str, dict[str, Estimate]] = field(default_factory=dict)
    #: score -> variant -> mean with its interval
    mean: dict[str, dict[str, Estimate]] = field(default_factory=dict)
    #: score -> (X, Y) -> P(X > Y) with its interval
    improvement: dict[str, dict[tuple[str, str], Estimate]] = field(default_factory=dict)
    #: the thresholds of :attr:`profiles`
    taus: np.ndarray = field(default_factory=lambda: COVERAGE_TAUS.copy())
    #: variant -> (fraction of runs with coverage > tau, band low, band high), one per tau
    profiles: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=dict)


def rliable_unavailable() -> str | None:
    """Why `rliable` cannot be used here (``None``: it can).

    Importing it can fail for more than its absence: `rliable` 1.2 needs
    ``arch<8``, and ``arch`` 7 does not import under pandas 3 (a
    ``TypeError``), hence ``pandas<3`` in the ``rliable`` extra.
    """
    try:
        import rliable.library  # noqa: F401
        import rliable.metrics  # noqa: F401
    except Exception as err:  # an absent package, or a broken dependency of it
        lines = str(err).strip().splitlines()
        return f"{type(err).__name__}: {lines[0] if lines else ''}".rstrip(": ")
    return None


def _ordered(variants: Iterable[str]) -> list[str]:
    """The paper's algorithms in its order, then the other variants alphabetically."""
    variants = set(variants)
    return [a for a in ALGO_ORDER if a in variants] + sorted(variants - set(ALGO_ORDER))


def _final_score(run: Run, score: str) -> float | None:
    value = (run.final_eval or {}).get(score)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        return None
    return float(value)


def score_matrices(runs: Iterable[Run], score: str) -> dict[int, dict[str, np.ndarray]]:
    """Per number of AGVs and algorithm variant, the ``runs x 1`` matrix of a final score.

    Rows are the runs in seed order; a run without that score in its
    ``eval.json`` (or without an ``eval.json``) is left out.

    Examples:
        >>> from agv_torchrl.analysis.report import Run
        >>> runs = [Run(Path(f"r{s}"), "ddpg", 1, s, final_eval={"coverage": c})
        ...         for s, c in ((1, 0.75), (0, 0.5))]
        >>> m = score_matrices(runs, "coverage")
        >>> list(m), list(m[1]), m[1]["ddpg"].tolist()
        ([1], ['ddpg'], [[0.5], [0.75]])
    """
    found: dict[int, dict[str, list[float]]] = {}
    for run in sorted(runs, key=lambda r: (r.n_agents, r.seed, str(r.path))):
        value = _final_score(run, score)
        if value is not None:
            found.setdefault(run.n_agents, {}).setdefault(run.variant, []).append(value)
    return {
        n: {v: np.asarray(by[v], dtype=float).reshape(-1, 1) for v in _ordered(by)}
        for n, by in sorted(found.items())
    }


@contextmanager
def _seeded_global_rng(seed: int) -> Iterator[None]:
    """NumPy's global generator seeded for the block (rliable draws from it), then restored.

    rliable's progress lines (``Calculating estimates for ...``, logged at
    INFO through absl) are held back meanwhile.
    """
    state = np.random.get_state()
    absl_log = logging.getLogger("absl")
    level = absl_log.level
    absl_log.setLevel(max(level, logging.WARNING))
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)
        absl_log.setLevel(level)


def _fraction_above(scores: np.ndarray, taus: np.ndarray) -> np.ndarray:
    """rliable's score distribution (runs and tasks pooled), vectorised over the thresholds."""
    return (np.asarray(scores).reshape(-1, 1) > np.asarray(taus).reshape(1, -1)).mean(axis=0)


def compute_stats(
    runs: Iterable[Run],
    *,
    reps: int = DEFAULT_REPS,
    seed: int = DEFAULT_SEED,
    scores: Iterable[str] = SCORES,
    taus: np.ndarray = COVERAGE_TAUS,
) -> list[ScenarioStats]:
    """IQM, mean, probabilities of improvement and coverage profiles, one entry per scenario.

    Args:
        runs: the runs of a sweep (those with a final evaluation count).
        reps: bootstrap resamples of every interval.
        seed: the seed of every bootstrap (see the module docstring).
        scores: the ``eval.json`` keys to analyse.
        taus: the coverage thresholds of the performance profiles (used when
            ``"coverage"`` is among ``scores``).

    Raises:
        ValueError: ``reps`` below 1.
        ImportError: `rliable` is not installed (see :func:`rliable_unavailable`).
    """
    if isinstance(reps, bool) or not isinstance(reps, int) or reps < 1:
        raise ValueError(f"bootstrap reps={reps!r}: expected an integer >= 1")
    from rliable import library as rly
    from rliable import metrics

    def iqm_and_mean(x: np.ndarray) -> np.ndarray:
        return np.array([metrics.aggregate_iqm(x), metrics.aggregate_mean(x)])

    runs = list(runs)
    scores = tuple(scores)
    taus = np.asarray(taus, dtype=float)
    matrices = {score: score_matrices(runs, score) for score in scores}
    out = []
    for n in sorted({n for by_n in matrices.values() for n in by_n}):
        stats = ScenarioStats(n, taus=taus.copy())
        for score in scores:
            by_algo = matrices[score].get(n, {})
            stats.scores[score] = by_algo
            stats.iqm[score], stats.mean[score], stats.improvement[score] = {}, {}, {}
            for algo, x in by_algo.items():
                with _seeded_global_rng(seed):
                    point, ci = rly.get_interval_estimates(
                        {algo: x}, iqm_and_mean, reps=reps, confidence_interval_size=CONFIDENCE
                    )
                (iqm, avg), (low, high) = point[algo], ci[algo]
                stats.iqm[score][algo] = Estimate(float(iqm), float(low[0]), float(high[0]))
                stats.mean[score][algo] = Estimate(float(avg), float(low[1]), float(high[1]))
            for x_name, y_name, _ in PAIRS:
                if x_name not in by_algo or y_name not in by_algo:
                    continue
                key = f"{x_name},{y_name}"
                with _seeded_global_rng(seed):
                    point, ci = rly.get_interval_estimates(
                        {key: (by_algo[x_name], by_algo[y_name])},
                        metrics.probability_of_improvement,
                        reps=reps,
                        confidence_interval_size=CONFIDENCE,
                    )
                low, high = np.ravel(ci[key])
                stats.improvement[score][(x_name, y_name)] = Estimate(
                    float(point[key]), float(low), float(high)
                )
        for algo, x in stats.scores.get("coverage", {}).items():
            with _seeded_global_rng(seed):
                profile, band = rly.create_performance_profile(
                    {algo: x},
                    taus,
                    custom_profile_func=_fraction_above,
                    reps=reps,
                    confidence_interval_size=CONFIDENCE,
                )
            stats.profiles[algo] = (
                np.asarray(profile[algo], dtype=float),
                np.asarray(band[algo][0], dtype=float),
                np.asarray(band[algo][1], dtype=float),
            )
        out.append(stats)
    return out


def _scenario(n: int) -> str:
    return f"{n} AGV{'s' if n != 1 else ''}"


def plot_stats(stats: list[ScenarioStats], out_dir: Path) -> list[Path]:
    """The figures of each scenario; returns their paths.

    ``rliable_intervals_<N>agv.png`` (IQM and mean with their intervals, one
    row per score), ``rliable_profile_<N>agv.png`` (the coverage performance
    profile) and, where a pair of :data:`PAIRS` is in the sweep,
    ``rliable_improvement_<N>agv.png``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir = Path(out_dir)
    paths = []
    for st in stats:
        n, scenario = st.n_agents, _scenario(st.n_agents)
        scores = [s for s in st.scores if st.scores[s]]
        algos = _ordered({a for s in scores for a in st.scores[s]})
        colours = {a: f"C{i}" for i, a in enumerate(algos)}
        if scores:
            height = 1.4 + 0.45 * len(algos) * len(scores)
            fig, axes = plt.subplots(len(scores), 2, figsize=(10, height), squeeze=False)
            for row, score in enumerate(scores):
                for col, (name, table) in enumerate((("IQM", st.iqm), ("mean", st.mean))):
                    ax = axes[row][col]
                    names = [a for a in algos if a in table[score]]
                    for i, algo in enumerate(names):
                        e = table[score][algo]
                        ax.plot([e.low, e.high], [i, i], lw=8, alpha=0.45, color=colours[algo])
                        ax.plot([e.value], [i], "|", ms=16, mew=2, color="black")
                    ax.set_yticks(range(len(names)), names)
                    ax.set_ylim(-0.6, len(names) - 0.4)
                    ax.invert_yaxis()
                    ax.set_title(f"{scenario}: {name} of the final {score}", fontsize=10)
                    ax.grid(axis="x", alpha=0.3)
            fig.suptitle(f"95% stratified-bootstrap intervals ({scenario})", fontsize=10)
            fig.tight_layout()
            path = out_dir / f"rliable_intervals_{n}agv.png"
            fig.savefig(path, dpi=110)
            plt.close(fig)
            paths.append(path)
        if st.profiles:
            fig, ax = plt.subplots(figsize=(6, 4))
            for algo in _ordered(st.profiles):
                frac, low, high = st.profiles[algo]
                runs = len(st.scores["coverage"][algo])
                ax.plot(st.taus, frac, color=colours[algo], label=f"{algo} ({runs} runs)")
                ax.fill_between(st.taus, low, high, color=colours[algo], alpha=0.2)
            ax.set_xlabel("coverage threshold τ")
            ax.set_ylabel("fraction of runs with coverage > τ")
            ax.set_title(f"{scenario}: performance profile (held-out coverage)", fontsize=10)
            ax.set_ylim(-0.02, 1.02)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
            fig.tight_layout()
            path = out_dir / f"rliable_profile_{n}agv.png"
            fig.savefig(path, dpi=110)
            plt.close(fig)
            paths.append(path)
        compared = [s for s in scores if st.improvement.get(s)]
        if compared:
            pairs = [
                (x, y) for x, y, _ in PAIRS if any((x, y) in st.improvement[s] for s in compared)
            ]
            fig, axes = plt.subplots(
                1,
                len(compared),
                figsize=(5.5 * len(compared), 1.3 + 0.5 * len(pairs)),
                squeeze=False,
            )
            for ax, score in zip(axes[0], compared, strict=True):
                for i, pair in enumerate(pairs):
                    e = st.improvement[score].get(pair)
                    if e is None:
                        continue
                    ax.plot([e.low, e.high], [i, i], lw=8, alpha=0.45, color=colours[pair[0]])
                    ax.plot([e.value], [i], "|", ms=16, mew=2, color="black")
                ax.axvline(0.5, ls="--", color="grey", lw=1)
                ax.set_xlim(-0.03, 1.03)
                ax.set_yticks(range(len(pairs)), [f"P({x} > {y})" for x, y in pairs])
                ax.set_ylim(-0.6, len(pairs) - 0.4)
                ax.invert_yaxis()
                ax.set_title(f"final {score}", fontsize=10)
                ax.grid(axis="x", alpha=0.3)
            fig.suptitle(f"{scenario}: probability of improvement, 95% intervals", fontsize=10)
            fig.tight_layout()
            path = out_dir / f"rliable_improvement_{n}agv.png"
            fig.savefig(path, dpi=110)
            plt.close(fig)
            paths.append(path)
    return paths


def stats_rows(stats: list[ScenarioStats]) -> list[dict]:
    """The rows of ``rliable.csv``: one per scenario, score, statistic and algorithm (or pair).

    Columns: ``n_agents``, ``score``, ``statistic`` (``iqm``, ``mean`` or
    ``probability_of_improvement``), ``algo``, ``versus`` (Y of ``P(X > Y)``,
    empty otherwise), ``runs``, ``versus_runs``, ``value``, ``ci_low``, ``ci_high``.
    """
    rows = []
    for st in stats:
        for score, by_algo in st.scores.items():
            for statistic, table in (("iqm", st.iqm), ("mean", st.mean)):
                for algo, e in table[score].items():
                    rows.append(
                        {
                            "n_agents": st.n_agents,
                            "score": score,
                            "statistic": statistic,
                            "algo": algo,
                            "versus": "",
                            "runs": len(by_algo[algo]),
                            "versus_runs": "",
                            "value": e.value,
                            "ci_low": e.low,
                            "ci_high": e.high,
                        }
                    )
            for (x, y), e in st.improvement[score].items():
                rows.append(
                    {
                        "n_agents": st.n_agents,
                        "score": score,
                        "statistic": "probability_of_improvement",
                        "algo": x,
                        "versus": y,
                        "runs": len(by_algo[x]),
                        "versus_runs": len(by_algo[y]),
                        "value": e.value,
                        "ci_low": e.low,
                        "ci_high": e.high,
                    }
                )
    return rows


def write_stats(stats: list[ScenarioStats], out_dir: Path, *, reps: int, seed: int) -> list[Path]:
    """``rliable.csv`` (:func:`stats_rows`) and ``rliable.json`` (the same, plus the profiles)."""
    out_dir = Path(out_dir)
    rows = stats_rows(stats)
    table = out_dir / "rliable.csv"
    with table.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=CSV_COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    doc = {
        "bootstrap": {
            "method": "stratified bootstrap, percentile intervals (rliable)",
            "reps": reps,
            "seed": seed,
            "confidence": CONFIDENCE,
        },
        "scenarios": [
            {
                "n_agents": st.n_agents,
                "scores": {
                    s: {a: x[:, 0].tolist() for a, x in by.items()} for s, by in st.scores.items()
                },
                "estimates": [r for r in rows if r["n_agents"] == st.n_agents],
                "coverage_profile": {
                    "taus": st.taus.tolist(),
                    **{
                        a: {
                            "fraction": p[0].tolist(),
                            "ci_low": p[1].tolist(),
                            "ci_high": p[2].tolist(),
                        }
                        for a, p in st.profiles.items()
                    },
                },
            }
            for st in stats
        ],
    }
    summary = out_dir / "rliable.json"
    summary.write_text(json.dumps(doc, indent=2))
    return [table, summary]


def rliable_report(
    runs: Iterable[Run], out_dir: Path, *, reps: int = DEFAULT_REPS, seed: int = DEFAULT_SEED
) -> list[str]:
    """The rliable section of ``report.md``; writes its tables and figures into ``out_dir``.

    Without `rliable` (or with a broken install of it) the section says why
    and how to install it, and nothing else is written.
    """
    if isinstance(reps, bool) or not isinstance(reps, int) or reps < 1:
        raise ValueError(f"bootstrap reps={reps!r}: expected an integer >= 1")
    head = ["", "## Robust statistics (rliable)", ""]
    reason = rliable_unavailable()
    if reason is not None:
        return head + [
            f"Not computed: rliable cannot be imported here ({reason}). `{INSTALL_HINT}` "
            "installs it; the Student-t tables above do not need it.",
        ]
    stats = compute_stats(runs, reps=reps, seed=seed)
    write_stats(stats, out_dir, reps=reps, seed=seed)
    figures = plot_stats(stats, out_dir)
    lines = head + [
        "Final held-out scores (`eval.json`) per scenario, each scenario one task and its "
        "seeds the runs: interquartile mean (IQM, the mean of the middle half of the runs) and "
        f"mean with {CONFIDENCE:.0%} stratified-bootstrap intervals (percentile, {reps} "
        f"resamples, seed {seed}), from rliable. Also in `rliable.csv` and `rliable.json`.",
        "",
        "### IQM and mean",
        "",
        "| AGVs | algorithm | runs | "
        + " | ".join(f"{s} IQM [95% CI] | {s} mean [95% CI]" for s in SCORES)
        + " |",
        "|---|---|---|" + "---|---|" * len(SCORES),
    ]
    for st in stats:
        algos = _ordered({a for by in st.scores.values() for a in by})
        for algo in algos:
            runs_n = max(len(by[algo]) for by in st.scores.values() if algo in by)
            cells = []
            for s in SCORES:
                for table in (st.iqm, st.mean):
                    e = table.get(s, {}).get(algo)
                    cells.append("n/a" if e is None else e.format(_DIGITS[s]))
            lines.append(f"| {st.n_agents} | {algo} | {runs_n} | " + " | ".join(cells) + " |")
    lines += [
        "",
        "### Probability of improvement",
        "",
        "P(X > Y): the probability that a run of X scores more than a run of Y "
        "(ties count one half), with its 95% bootstrap interval; 0.5 is no difference.",
        "",
    ]
    compared = [
        (st, x, y, what)
        for st in stats
        for x, y, what in PAIRS
        if any((x, y) in st.improvement.get(s, {}) for s in SCORES)
    ]
    if compared:
        lines += [
            "| AGVs | comparison | X | Y | " + " | ".join(f"P(X > Y), {s}" for s in SCORES) + " |",
            "|---|---|---|---|" + "---|" * len(SCORES),
        ]
        for st, x, y, what in compared:
            cells = [
                "n/a" if (e := st.improvement.get(s, {}).get((x, y))) is None else e.format(3)
                for s in SCORES
            ]
            lines.append(f"| {st.n_agents} | {what} | {x} | {y} | " + " | ".join(cells) + " |")
    else:
        lines.append(
            "No pair to compare: it needs maddpg_per and maddpg, ddpg_per and ddpg, maddpg and "
            "ddpg, or maddpg_per and ddpg_per in the same scenario."
        )
    lines += ["", "### Figures (rliable)", ""] + [f"![{p.stem}]({p.name})" for p in figures]
    return lines
