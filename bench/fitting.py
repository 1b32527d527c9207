"""`roadbn fit` on drives of a camera unlike the illustrative one: the accuracy of replaying held-out
drives with the defaults, the fitted configuration (with and without a reference) and the true one,
and the time of the fit and of one EM iteration per hour of driving.
"""
from __future__ import annotations

import dataclasses
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from dbn.road import fitted_rates
from streams import replay_table
from streams.config import Config, load_config
from streams.evaluation import evaluate
from streams.fit import fit, write_fit
from streams.scenarios import simulate_drive

#: (scenario, seed) of the drives fitted on and of the held-out ones (no figure was tuned on them).
TRAIN = (("test-track", 71), ("rain", 72), ("test-track", 73))
HELD_OUT = (("test-track", 74), ("rain", 75))
#: (label, with the reference, the rates fitted: None for the default ones (those of ``fitted_rates``
#: with a reference, none without), () for none).
FITS = (("fitted with a reference", True, None), ("fitted without a reference", False, None),
        ("fitted with a reference, tables only", True, ()),
        ("fitted without a reference, with the rates", False, fitted_rates()))
#: The fits use both cores of the benchmark machine.
JOBS = 2


def other_camera() -> np.ndarray:
    """The illustrative matrix with a quarter of every row redrawn (seeded): more confusion, everywhere."""
    m = Config().camera_matrix
    m = 0.75 * m + 0.25 * np.random.default_rng(7).dirichlet(np.full(7, 0.7), size=7)
    return m / m.sum(axis=1, keepdims=True)


def run(quick: bool) -> dict:
    if quick:
        return {"skipped": "not in a quick run: python -m bench --suite fitting"}
    iterations = 6
    true_cfg = dataclasses.replace(Config(), camera_matrix=other_camera())
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        logs, truths, duration = [], [], 0.0
        for name, seed in TRAIN:
            sim = simulate_drive(name, seed=seed, config=true_cfg, observer_events=True)
            log, truth = sim.log, sim.truth
            duration += float(pa.compute.max(log.column("t")).as_py())
            pq.write_table(log, tmp / f"{name}-{seed}.parquet")
            pq.write_table(truth, tmp / f"{name}-{seed}-truth.parquet")
            logs.append(tmp / f"{name}-{seed}.parquet")
            truths.append(tmp / f"{name}-{seed}-truth.parquet")
        configs = {"defaults": Config(), "true camera matrix": true_cfg}
        fits = {}
        for k, (label, ref, rates) in enumerate(FITS):
            t0 = time.perf_counter()
            result = fit(logs, truths=truths if ref else None, iterations=iterations, rates=rates, jobs=JOBS)
            seconds_fit = time.perf_counter() - t0
            path, _ = write_fit(result, tmp / f"fit{k}.toml")
            configs[label] = load_config(path)
            fits[label] = {"seconds": seconds_fit, "iterations": len(result.log_likelihood),
                           "seconds_per_iteration_per_hour": seconds_fit / len(result.log_likelihood)
                           / (duration / 3600.0),
                           "fitted_parameters": result.report()["fitted_parameters"],
                           **_camera_errors(result, true_cfg)}
        held = [simulate_drive(name, seed=seed, config=true_cfg, observer_events=True) for name, seed in HELD_OUT]
        log = pa.concat_tables([h.log for h in held])
        truth = pa.concat_tables([h.truth for h in held])
        scores = {}
        for label, cfg in configs.items():
            r = evaluate(replay_table(log, config=cfg), truth).rows()[-1][1]
            scores[label] = {k: r[k] for k in ("acc_R", "acc_W", "ece_W", "hellinger_W")}
    return {"train": [list(x) for x in TRAIN], "held_out": [list(x) for x in HELD_OUT],
            "train_seconds": duration, "fits": fits, "scores": scores}


#: Camera rows with at least this many effective readings behind them count as seen.
SEEN = 100.0


def _camera_errors(result, true_cfg: Config) -> dict:
    """The mean absolute error of the fitted and of the default camera matrix over the rows the drives saw."""
    seen = result.behind["camera"] >= SEEN
    truth = true_cfg.camera_matrix[seen]
    return {"rows_seen": int(seen.sum()),
            "camera_error_seen": float(np.abs(result.config.camera_matrix[seen] - truth).mean()),
            "defaults_error_seen": float(np.abs(Config().camera_matrix[seen] - truth).mean())}


def render(doc: dict) -> list[str]:
    if "skipped" in doc:
        return ["## Fitting to another camera (`roadbn fit`)", "", doc["skipped"], ""]
    train = ", ".join(f"{n} {s}" for n, s in doc["train"])
    held = ", ".join(f"{n} {s}" for n, s in doc["held_out"])
    lines = ["## Fitting to another camera (`roadbn fit`)", "",
             f"Drives simulated with a camera matrix unlike the illustrative one (a quarter of every row "
             f"redrawn): fitted on {train} ({doc['train_seconds']:.0f} s of driving), scored on the "
             f"held-out {held}, pooled.", "",
             "| configuration | Acc(R) | Acc(W) | ECE(W) | H(W) |", "|---|---:|---:|---:|---:|"]
    for label, s in doc["scores"].items():
        lines.append(f"| {label} | {s['acc_R']:.1%} | {s['acc_W']:.1%} | {s['ece_W']:.3f} | "
                     f"{s['hellinger_W']:.3f} |")
    lines += ["", f"The fit's time includes its one replay of the drives; the camera errors are the mean absolute "
              f"error of the nominal matrix's entries over the rows with at least {SEEN:.0f} effective readings "
              "behind them (the fitted one, and the illustrative one that the fit started from).", "",
              "| fit | iterations | seconds | seconds per iteration per hour of driving | rows seen | "
              "camera error, fitted | camera error, start |", "|---|---:|---:|---:|---:|---:|---:|"]
    for label, f in doc["fits"].items():
        lines.append(f"| {label} | {f['iterations']} | {f['seconds']:.1f} | "
                     f"{f['seconds_per_iteration_per_hour']:.1f} | {f['rows_seen']} | "
                     f"{f['camera_error_seen']:.4f} | {f['defaults_error_seen']:.4f} |")
    lines += ["", f"The fits ran on {JOBS} processes. The rates they fitted, and the air temperature's outlier "
              "probability (its readings are likelihood vectors, so no table absorbs it; - where not fitted). "
              "The simulator's roads are not the model's: these are the rates that explain its drives best:", "",
              "| fit | " + " | ".join(RATE_COLUMNS) + " |", "|---|" + "---:|" * len(RATE_COLUMNS)]
    for label, f in doc["fits"].items():
        fitted = f["fitted_parameters"]
        lines.append(f"| {label} | " + " | ".join(f"{fitted[k]:.4g}" if k in fitted else "-"
                                                  for k in RATE_COLUMNS) + " |")
    lines.append("")
    return lines


RATE_COLUMNS = ("segment_length", "precipitation_dwell", "weather_tau", "weather_length", "rcs_tau",
                "camera_nominal_dwell", "camera_degraded_dwell", "outlier.air_temperature")
