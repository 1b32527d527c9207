"""``roadbn demo``: the paper's experiment, reproduced on the simulated test-track drive
(or, with ``--scenario``, on another scenario).

It simulates the test-track drive (sensor events and the vehicle's bus
signals), replays it with the camera alone, the paper's static network, the
dynamic filter and the dynamic network's smoother over the whole drive
(offline), the friction observer running on the bus signals inside each
replay, and prints the paper's Table 7 for all four (accuracy and average Hellinger distance for pavement and
weather) with, for mu_max, the average Wasserstein distance to the true class
and the coverage and mean width of the 90 % credible interval, all computed
by ``roadbn evaluate`` on the truth's 100 Hz grid (``streams.evaluation``).
It writes the event log, the bus table, the truth, the four estimate tables
and a picture of the drive, each named after the scenario and the seed
(``test-track-0.parquet``, ``test-track-0-truth.parquet``,
``test-track-0-estimates-dynamic.parquet``, ``test-track-0.png``, ...). The pavement accuracy leaves out the samples of
true snow (the paper leaves out those the camera reads as snow: a figure of
one sensor, where ``evaluate`` scores what the estimate says).
"""
from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

import pyarrow.parquet as pq

from .baseline import CameraOnly, StaticBaseline
from .config import Config, load_config
from .evaluation import evaluate
from .files import progress_bar, write_table_atomic
from .filter import RoadFilter
from .replay import replay
from .scenarios import simulate_drive

if TYPE_CHECKING:
    import pyarrow as pa

#: method: (its filter, replay's ``smooth``)
METHODS = {"camera": (CameraOnly, None), "static": (StaticBaseline, None), "dynamic": (RoadFilter, None),
           "smoothed": (RoadFilter, "drive")}
LABELS = {"camera": "Camera alone", "static": "Static BN (paper)", "dynamic": "Dynamic BN (roadbn)",
          "smoothed": "Dynamic BN, smoothed"}


def score(truth: str | Path | pa.Table, estimates: dict[str, pa.Table]) -> dict:
    """The figures of :func:`streams.evaluation.evaluate` for each method's estimate table."""
    return {method: evaluate(table, truth).pooled for method, table in estimates.items()}


def format_table(metrics: dict) -> str:
    head = (f"{'method':22}{'Acc(R)':>9}{'Acc(W)':>9}{'H(R)':>8}{'H(W)':>8}"
            f"{'W1(mu)':>9}{'cov90':>8}{'width90':>9}")
    lines = [head]
    for method, m in metrics.items():
        lines.append(f"{LABELS[method]:22}{100 * m['acc_R']:8.2f}%{100 * m['acc_W']:8.2f}%"
                     f"{m['hellinger_R']:8.3f}{m['hellinger_W']:8.3f}{m['wasserstein_mu']:9.3f}"
                     f"{100 * m['coverage_mu90']:7.1f}%{m['width_mu90']:9.3f}")
    return "\n".join(lines)


def run_demo(out_dir: str | Path, seed: int = 0, plot: bool = True, progress: bool = False,
             scenario: str = "test-track", config: str | Path | Mapping[str, object] | Config | None = None) -> dict:
    """Simulate ``scenario`` with the car of ``config`` (its event log without observer events,
    and its bus table), replay it four ways with the friction observer running on the bus table
    inside each replay, and score them; returns the metrics and the files written."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cfg = load_config(config)
    bar = progress_bar(2 + len(METHODS) + plot, "steps", progress, "demo")
    bar.set_postfix_str("simulating")
    sim = simulate_drive(scenario, seed=seed, config=cfg, observer_events=False)
    bar.update()
    truth = sim.truth
    name = f"{scenario}-{seed}"
    log_path, truth_path, bus_path = (out / f"{name}{part}.parquet" for part in ("", "-truth", "-bus"))
    written = []
    for table, path in ((sim.log, log_path), (truth, truth_path), (sim.bus, bus_path)):
        write_table_atomic(table, path)
        written.append(path)
    estimates = {}
    for method, (factory, smooth) in METHODS.items():
        path = out / f"{name}-estimates-{method}.parquet"
        bar.set_postfix_str(f"replaying ({LABELS[method]})")
        replay(log_path, path, make_filter=lambda: factory(config=cfg), progress=False, bus=bus_path, config=cfg,
               smooth=smooth)
        estimates[method] = pq.read_table(path)
        written.append(path)
        bar.update()
    bar.set_postfix_str("scoring")
    metrics = score(truth, estimates)
    bar.update()
    if plot:
        from .plots import plot_drive

        plot_drive(truth, estimates, out / f"{name}.png", labels=LABELS,
                   title=f"roadbn demo: the {scenario} drive, seed {seed}")
        written.append(out / f"{name}.png")
        bar.update()
    bar.close()
    return {"metrics": metrics, "files": [str(p) for p in written]}

