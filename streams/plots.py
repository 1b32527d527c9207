"""Figures. matplotlib is an optional dependency (the ``plots`` extra)."""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from .files import atomic_file

if TYPE_CHECKING:
    import pyarrow as pa

    from dbn.domain import DomainResult

    from .evaluation import Evaluation


#: The colour of each pavement and weather state in every figure.
COLOURS = {"asphalt": "0.3", "concrete": "tab:orange", "cobblestone": "tab:brown",
           "dry": "gold", "wet": "tab:blue", "snow": "lightsteelblue"}


class MissingExtra(ImportError):
    """An optional dependency that a command needs is not installed; the message says which extra."""


def _save(fig, path: Path, dpi: int) -> None:
    with atomic_file(Path(path)) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")


def _pyplot():
    try:
        import matplotlib
    except ImportError:
        raise MissingExtra("drawing a figure needs matplotlib: pip install 'roadbn[plots]'") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_domain(results: Sequence[DomainResult], path: Path, title: str = "") -> None:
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
    _save(fig, path, 120)
    plt.close(fig)


def plot_drive(truth: pa.Table, estimates: dict[str, pa.Table], path: Path, labels: dict, title: str = "") -> None:
    """The drive over distance: pavement and weather probabilities and the mu_max band of each
    method, with the truth as a coloured strip beneath."""
    import numpy as np

    plt = _pyplot()
    t_truth = truth.column("t").to_numpy()
    dist = truth.column("distance").to_numpy()
    methods = list(estimates)
    fig, axes = plt.subplots(3, len(methods), figsize=(5 * len(methods), 8.4), sharex=True, squeeze=False)
    for j, method in enumerate(methods):
        table = estimates[method]
        s = np.interp(table.column("t").to_numpy(), t_truth, dist)
        for row, (var, states) in enumerate((("R", ("asphalt", "concrete", "cobblestone")),
                                             ("W", ("dry", "wet", "snow")))):
            ax = axes[row, j]
            probs = [table.column(f"p_{var}_{st}").to_numpy() for st in states]
            ax.stackplot(s, probs, labels=states, colors=[COLOURS[st] for st in states], alpha=0.85)
            truth_states = truth.column(var).to_pylist()
            ax.scatter(dist, np.full(len(dist), -0.1), c=[COLOURS[x] for x in truth_states], s=3, marker="s",
                       linewidths=0)
            ax.text(dist[0], -0.19, "truth", fontsize=7, va="bottom")
            ax.set_ylim(-0.2, 1.0)
            ax.set_ylabel(f"P({var})" if j == 0 else "")
            ax.legend(loc="upper right", fontsize=6)
        ax = axes[2, j]
        ax.fill_between(s, table.column("mu_lo90").to_numpy(), table.column("mu_hi90").to_numpy(),
                        color="tab:green", alpha=0.35, label="90 % interval")
        ax.plot(s, table.column("mu_mean").to_numpy(), color="tab:green", lw=0.8, label="mean")
        ax.plot(dist, truth.column("mu_max").to_numpy(), "k", lw=0.8, label="true mu_max")
        ax.set_ylim(0, 1.25)
        ax.set_xlabel("distance [m]")
        ax.set_ylabel("mu_max" if j == 0 else "")
        ax.legend(loc="lower right", fontsize=6)
        axes[0, j].set_title(labels.get(method, method))
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    _save(fig, path, 110)
    plt.close(fig)


def plot_evaluation(ev: Evaluation, drive: str, path: Path) -> None:
    """``roadbn evaluate --plot``: one drive's truth against its posteriors over time (as scored, on the
    truth's grid), and the reliability diagram of pavement and weather pooled over every drive."""
    import numpy as np

    from .evaluation import ECE_BINS, STATES, calibration_bins

    plt = _pyplot()
    s = ev.scored[drive]
    panels = [v for v in ("R", "W") if v in s.true and v in s.post]
    has_mu = "mu" in s.true and "lo" in s.post
    fig, axes = plt.subplots(len(panels) + has_mu + 1, 1, figsize=(10, 2.4 * (len(panels) + has_mu + 1)),
                             squeeze=False)
    axes = axes[:, 0]
    for ax, var in zip(axes, panels):
        states = STATES[var]
        ax.stackplot(s.t, s.post[var].T, labels=states, colors=[COLOURS[x] for x in states], alpha=0.85)
        known = s.true[var] >= 0
        ax.plot(s.t[known], -0.08 - 0.04 * s.true[var][known], "k.", ms=1)
        ax.set_ylim(-0.2, 1.0)
        ax.set_ylabel(f"P({var}); truth below")
        ax.legend(loc="upper right", fontsize=7)
    if has_mu:
        ax = axes[len(panels)]
        ax.fill_between(s.t, s.post["lo"], s.post["hi"], color="tab:green", alpha=0.35, label="90 % interval")
        ax.plot(s.t, s.true["mu"], "k", lw=0.8, label="true mu_max")
        ax.set_ylim(0, 1.25)
        ax.set_ylabel("mu_max")
        ax.legend(loc="lower right", fontsize=7)
    if panels or has_mu:
        axes[len(panels) + has_mu - 1].set_xlabel("t [s]")
    ax = axes[-1]
    edges = np.linspace(0, 1, ECE_BINS + 1)
    ax.plot([0, 1], [0, 1], color="0.6", lw=0.8, ls="--")
    for var in panels:
        conf, right = [], []
        for part in ev.scored.values():
            keep = part.pavement_mask() if var == "R" else part.true[var] >= 0
            post = part.post[var][keep]
            conf.append(post.max(axis=1))
            right.append(post.argmax(axis=1) == part.true[var][keep])
        conf, right = np.concatenate(conf), np.concatenate(right)
        n, conf_sum, right_sum = calibration_bins(conf, right)
        used = n > 0
        ax.plot(conf_sum[used] / n[used], right_sum[used] / n[used], "o-", ms=3, label=f"{var} (pooled)")
    ax.set_xticks(edges[::2])
    ax.set_xlabel("arg-max probability")
    ax.set_ylabel("fraction right")
    ax.set_xlim(0, 1)
    ax.set_ylim(0, 1.02)
    ax.legend(loc="upper left", fontsize=7)
    axes[0].set_title(f"drive {drive!r}" if drive else "the drive", fontsize=9)
    fig.tight_layout()
    _save(fig, path, 110)
    plt.close(fig)
