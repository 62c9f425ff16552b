"""``curves.png``: the training curves of one run, from its ``metrics.csv``."""

from __future__ import annotations

from pathlib import Path

from agv_torchrl.training.run_dir import read_metrics


def curve_panels(cols: dict[str, list[float]]) -> tuple[tuple[str, str], ...]:
    """The ``(metric, title)`` of each panel of ``curves.png`` for the columns ``cols``.

    Examples:
        >>> curve_panels({"eval_throughput": [float("nan"), 0.2]})[2]
        ('throughput', 'tasks per AGV per 100 steps')
        >>> curve_panels({"eval_coverage": [0.9]})[2]
        ('coverage', 'target coverage')
    """
    on_layout = any(v == v for v in cols.get("eval_throughput", []))
    third = (
        ("throughput", "tasks per AGV per 100 steps")
        if on_layout
        else ("coverage", "target coverage")
    )
    return (("reward", "episode reward"), ("collision_rate", "collisions per AGV-step"), third)


def plot_training_curves(metrics_csv: str | Path, out_png: str | Path) -> Path:
    """Plots reward, collision rate and coverage over episodes (training and evaluation).

    A run on a layout (its ``metrics.csv`` has ``eval_throughput`` values) gets
    the evaluations' throughput in the third panel instead of the coverage.

    Examples:
        >>> import tempfile, os
        >>> d = tempfile.mkdtemp()
        >>> p = os.path.join(d, "m.csv")
        >>> _ = open(p, "w").write("episode,reward,coverage,collision_rate\\n1,1,0.5,0.1\\n2,2,0.6,0.0\\n")
        >>> plot_training_curves(p, os.path.join(d, "c.png")).name
        'c.png'
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = read_metrics(metrics_csv)
    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    panels = curve_panels(cols)
    for ax, (key, title) in zip(axes, panels, strict=True):
        if key in cols:
            ax.plot(cols["episode"], cols[key], lw=0.8, alpha=0.6, label="training")
        eval_key = f"eval_{key}"
        if eval_key in cols:
            pts = [(e, v) for e, v in zip(cols["episode"], cols[eval_key], strict=True) if v == v]
            if pts:
                ax.plot(*zip(*pts, strict=True), "o-", ms=3, label="evaluation")
        ax.set_title(title)
        ax.set_xlabel("episode")
        ax.grid(alpha=0.3)
    axes[0].legend()
    fig.tight_layout()
    out_png = Path(out_png)
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return out_png
