"""Figures. matplotlib is an optional dependency (the ``plots`` extra)."""
from __future__ import annotations

from pathlib import Path


def _pyplot():
    try:
        import matplotlib
    except ImportError:
        from .cli import UsageError

        raise UsageError("drawing a figure needs matplotlib: pip install 'roadbn[plots]'") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_domain(results, path: Path, title: str = "") -> None:
    """Three panels like the paper's Fig. 5: one bar per sensor subset, per target."""
    plt = _pyplot()
    targets = list(dict.fromkeys(r.target for r in results))
    fig, axes = plt.subplots(len(targets), 1, figsize=(10, 2.8 * len(targets)), sharex=True)
    for ax, target in zip(axes, targets):
        rows = [r for r in results if r.target == target]
        labels = [r.sensors_label for r in rows]
        values = [r.value for r in rows]
        bars = ax.bar(range(len(rows)), values, color="tab:blue")
        best = min(range(len(rows)), key=values.__getitem__)
        bars[best].set_color("tab:orange")
        ax.set_ylabel(f"{target}\navg {rows[0].metric}")
        ax.set_ylim(min(values) * 0.9, max(values) * 1.03)
        for i, v in enumerate(values):
            ax.text(i, v, f"{v:.3f}", ha="center", va="bottom", fontsize=7)
        ax.set_xticks(range(len(rows)), labels, rotation=45, ha="right")
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
