"""``curves.png``: the training curves of one run, from its ``metrics.csv``."""

from __future__ import annotations

from pathlib import Path

from agv_torchrl.training.run_dir import read_metrics


def plot_training_curves(metrics_csv: str | Path, out_png: str | Path) -> Path:
    """Plots reward, collision rate and coverage over episodes (training and evaluation).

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
    panels = (
        ("reward", "episode reward"),
        ("collision_rate", "collisions per AGV-step"),
        ("coverage", "target coverage"),
    )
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
