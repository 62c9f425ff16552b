"""The figures of a sweep's report: training curves per algorithm, a band over seeds."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from agv_torchrl.analysis.report import Run

#: the paper's algorithms, in the order its tables list them
ALGO_ORDER = ("maddpg_per", "maddpg", "ddpg_per", "ddpg")


def moving_average(x: np.ndarray, window: int) -> np.ndarray:
    """Trailing moving average (the first points average what exists so far).

    Examples:
        >>> moving_average(np.array([1.0, 3.0, 5.0, 7.0]), 2).tolist()
        [1.0, 2.0, 4.0, 6.0]
    """
    c = np.cumsum(np.insert(np.asarray(x, dtype=float), 0, 0.0))
    idx = np.arange(1, len(x) + 1)
    lo = np.maximum(idx - window, 0)
    return (c[idx] - c[lo]) / (idx - lo)


def plot_figures(runs: list[Run], out_dir: Path, *, window: int) -> list[Path]:
    """Figures 2 and 3: reward, collision rate and coverage per algorithm, band = seeds' std."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for n in sorted({r.n_agents for r in runs if r.metrics is not None}):
        fig, axes = plt.subplots(1, 3, figsize=(14, 3.8))
        for algo in ALGO_ORDER + tuple(sorted({r.variant for r in runs} - set(ALGO_ORDER))):
            members = [r for r in runs if r.n_agents == n and r.variant == algo and r.metrics]
            if not members:
                continue
            length = min(len(r.metrics["episode"]) for r in members)
            ep = np.asarray(members[0].metrics["episode"][:length])
            step = np.median(np.diff(ep)) if length > 1 else 1.0
            for ax, key in zip(axes, ("reward", "collision_rate", "coverage"), strict=True):
                curves = np.stack(
                    [
                        moving_average(
                            np.asarray(r.metrics[key][:length]), max(1, round(window / step))
                        )
                        for r in members
                    ]
                )
                mu, sd = curves.mean(0), curves.std(0)
                ax.plot(
                    ep, mu, label=f"{algo} ({len(members)} seed{'s' if len(members) > 1 else ''})"
                )
                ax.fill_between(ep, mu - sd, mu + sd, alpha=0.2)
        titles = ("average reward", "collisions per AGV-step", "target coverage")
        for ax, title in zip(axes, titles, strict=True):
            ax.set_title(f"{n} AGV{'s' if n > 1 else ''}: {title}")
            ax.set_xlabel("episode")
            ax.grid(alpha=0.3)
        axes[0].legend(fontsize=8)
        fig.tight_layout()
        path = out_dir / f"figure_{n}agv.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths
