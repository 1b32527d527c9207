"""``roadbn demo``: the paper's experiment, reproduced on the simulated test-track drive
(or, with ``--scenario``, on another scenario).

It simulates the test-track drive (sensor events and the vehicle's bus
signals), replays it with the camera alone, the paper's static network and
the dynamic filter, the friction observer running on the bus signals inside
each replay, and prints the paper's Table 7
for all three (accuracy and average Hellinger distance for pavement and
weather) with, for mu_max, the average Wasserstein distance to the true class
and the coverage and mean width of the 90 % credible interval. It writes the
event log, the truth, the three estimate tables and a picture of the drive.
As in the paper, samples where the camera reads snow (no pavement) are left
out of the pavement accuracy, for every method.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from dbn.domain import hellinger_to_truth
from sensors.readings import PAVEMENTS, WEATHERS

from .baseline import CameraOnly, StaticBaseline
from .config import load_config
from .files import write_table_atomic
from .filter import RoadFilter
from .replay import replay
from .scenarios import simulate_drive

METHODS = {"camera": CameraOnly, "static": StaticBaseline, "dynamic": RoadFilter}
LABELS = {"camera": "Camera alone", "static": "Static BN (paper)", "dynamic": "Dynamic BN (roadbn)"}


def _stack(table, names, prefix):
    return np.stack([table.column(f"{prefix}{n}").to_numpy() for n in names], axis=1)


def _hellinger(p, truth):
    """H(onehot(truth), p) per row (paper eq. 10)."""
    return hellinger_to_truth(p[np.arange(len(truth)), truth])


def evaluate(truth, estimates: dict) -> dict:
    """Table 7 and the mu_max metrics for each method's estimate table (one row per event)."""
    t_truth = truth.column("t").to_numpy()
    out = {}
    cam = estimates["camera"]
    k = np.clip(np.searchsorted(t_truth, cam.column("t").to_numpy()), 0, len(t_truth) - 1)
    r_true = np.array([PAVEMENTS.index(x) for x in truth.column("R").to_pylist()])[k]
    w_true = np.array([WEATHERS.index(x) for x in truth.column("W").to_pylist()])[k]
    mu_true = truth.column("mu_max").to_numpy()[k]
    mu_class = np.clip((mu_true / 0.15).astype(int), 0, 7)
    camera_r = _stack(cam, PAVEMENTS, "p_R_")
    no_pavement = np.isclose(camera_r.max(axis=1), 1.0 / 3)  # the camera read snow (or saw nothing yet)
    for method, table in estimates.items():
        pr = _stack(table, PAVEMENTS, "p_R_")
        pw = _stack(table, WEATHERS, "p_W_")
        pm = _stack(table, range(1, 9), "p_mu_")
        keep = ~no_pavement
        lo, hi = table.column("mu_lo90").to_numpy(), table.column("mu_hi90").to_numpy()
        out[method] = {
            "acc_R": float(np.mean(pr[keep].argmax(axis=1) == r_true[keep])),
            "acc_W": float(np.mean(pw.argmax(axis=1) == w_true)),
            "hellinger_R": float(np.mean(_hellinger(pr, r_true))),
            "hellinger_W": float(np.mean(_hellinger(pw, w_true))),
            # W1 to the one-hot true class, in class units: sum_j q_j |j - class|
            "wasserstein_mu": float(np.mean((pm * np.abs(np.arange(8)[None, :] - mu_class[:, None])).sum(1))),
            "coverage_mu90": float(np.mean((mu_true >= lo) & (mu_true <= hi))),
            "width_mu90": float(np.mean(hi - lo)),
            "samples": int(len(table)), "pavement_samples": int(keep.sum()),
        }
    return out


def format_table(metrics: dict) -> str:
    head = (f"{'method':22}{'Acc(R)':>9}{'Acc(W)':>9}{'H(R)':>8}{'H(W)':>8}"
            f"{'W1(mu)':>9}{'cov90':>8}{'width90':>9}")
    lines = [head]
    for method, m in metrics.items():
        lines.append(f"{LABELS[method]:22}{100 * m['acc_R']:8.2f}%{100 * m['acc_W']:8.2f}%"
                     f"{m['hellinger_R']:8.3f}{m['hellinger_W']:8.3f}{m['wasserstein_mu']:9.3f}"
                     f"{100 * m['coverage_mu90']:7.1f}%{m['width_mu90']:9.3f}")
    return "\n".join(lines)


def run_demo(out_dir, seed: int = 0, plot: bool = True, progress: bool = False,
             scenario: str = "test-track", config=None) -> dict:
    """Simulate ``scenario`` with the car of ``config`` (its event log without observer events,
    and its bus table), replay it three ways with the friction observer running on the bus table
    inside each replay, and score them; returns the metrics and the files written."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cfg = load_config(config)
    sim = simulate_drive(scenario, seed=seed, config=cfg, observer_events=False)
    truth = sim.truth
    log_path, truth_path = out / f"{scenario}.parquet", out / f"{scenario}-truth.parquet"
    bus_path = out / f"{scenario}-bus.parquet"
    for table, path in ((sim.log, log_path), (truth, truth_path), (sim.bus, bus_path)):
        write_table_atomic(table, path)
    estimates = {}
    for method, factory in METHODS.items():
        path = out / f"estimates-{method}.parquet"
        replay(log_path, path, make_filter=lambda: factory(config=cfg), progress=progress, bus=bus_path,
               config=cfg)
        estimates[method] = pq.read_table(path)
    metrics = evaluate(truth, estimates)
    if plot:
        from .plots import plot_drive

        plot_drive(truth, estimates, out / f"{scenario}.png", labels=LABELS)
    return {"metrics": metrics, "files": sorted(str(p) for p in out.iterdir() if p.is_file())}

