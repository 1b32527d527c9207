"""``roadbn fit``: the model's sensor tables fitted to a user's own drives, with or without a reference.

Each drive is replayed once as ``roadbn replay`` replays it (the same
readers, reorder window, camera look-ahead and friction observer on its bus
table) and the filter's steps are recorded; expectation-maximisation then
runs on those steps (``dbn.fit``): the E-step is the smoother over each
drive, the M-step the maximum a posteriori table under a Dirichlet prior of
``strength`` pseudo-readings per row, centred on the starting configuration's
table (the paper's and the illustrative camera's by default). Drives add
their expected counts, so the fit weighs every reading alike.

Fitted: the nominal camera confusion matrix, the degraded one (with the
camera-mode node), the acoustic sensors' Table 6 (``[tables.S_RCS1]`` and
``[tables.S_RCS2]``) and the friction observer's Table 5 (``[tables.S_FO]``).
Readings given as likelihood vectors (camera scores, the air temperature)
carry no counts. The model's rates (segment length, dwell times, latencies)
are not fitted yet.

With a reference (``truth``: a truth table as ``roadbn evaluate`` reads it,
columns ``drive``, ``t``, ``R``, ``W``), its labels enter as exact evidence
on R and W at their times, and EM sums over what they do not cover (the
camera mode, the acoustic latency, mu_max). Without one, what the sensors
confuse symmetrically cannot be told apart from the data alone: the prior
(the starting tables) keeps the states' meaning, and the fit never relabels
them, but such entries move little (the report lists the rows by the data
behind them).
"""
from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

import dbn
from dbn.fit import Counts, expected_counts, with_labels
from dbn.road import PRIOR_STRENGTH, fit_sensor_tables, sensor_log_prior

from .config import Config, load_config, to_toml
from .replay import LogError, _check_schema, _estimates, _open, _settings, read_table

#: EM stops when an iteration raises the log-likelihood by less than this share of its size.
FIT_TOL = 1e-5
LABELLED = ("R", "W")


@dataclasses.dataclass
class FitResult:
    """A fit: the fitted configuration, the log-likelihood and the log-posterior (log-likelihood plus the
    prior's log density) before each M-step, the effective readings
    behind each table row in the last E-step (each reading weighted by its tempering power, the weight
    the filter gives it), and the entries that moved most from the start."""

    config: Config
    log_likelihood: list
    log_posterior: list
    behind: dict
    moved: list
    drives: int
    readings: int
    supervised: bool

    def report(self) -> dict:
        return {"supervised": self.supervised, "drives": self.drives, "readings": self.readings,
                "iterations": len(self.log_likelihood), "log_likelihood": self.log_likelihood,
                "log_posterior": self.log_posterior,
                "effective_readings_behind_each_row": {k: [round(float(x), 3) for x in v]
                                                       for k, v in self.behind.items()},
                "moved_most": self.moved,
                "fitted": ["camera.matrix"] + (["camera.degraded_matrix"] if "degraded_camera" in self.behind
                                               else []) + [f"tables.{k}" for k in ("S_RCS1", "S_RCS2", "S_FO")
                                                           if k in self.behind],
                "not_fitted": "the model's rates (segment length, dwell times, latencies, outlier probabilities)",
                "identifiability": IDENTIFIABILITY}


IDENTIFIABILITY = (
    "Without a reference, a table entry is only as well determined as the other sensors and the road's "
    "persistence make the hidden state: the acoustic sensors cannot tell asphalt from concrete (Table 6 has "
    "one row for both), so camera confusions between those two pavements are held mostly by the prior; "
    "rows of states the drives never visit (snow in summer) keep the starting table. The fit never "
    "relabels states: the prior anchors their meaning.")


def record_drives(logs: Sequence[str | Path], buses: Sequence[str | Path | None], cfg: Config,
                  time_unit: str | None = None, bus_time_unit: str | None = None) -> dict:
    """Every drive of every log replayed once, as ``roadbn replay`` would: drive -> the filter's recorded
    steps (``RoadFilter.recorded_steps``)."""
    _, schema = _settings(cfg, False, None)
    steps = {}
    for log, bus in zip(logs, buses):
        log = Path(log)
        schema_in, _, _ = _open(log)
        _check_schema(schema_in, log, time_unit)
        filters = []

        def started(drive, f):
            if drive in steps or any(d == drive for d, _ in filters):
                raise LogError(f"{log}: drive {drive!r} appears in more than one log; give each drive one log")
            f.record()
            filters.append((drive, f))

        for _ in _estimates(log, None if bus is None else Path(bus), cfg, schema, None, None, 60.0, time_unit,
                            bus_time_unit, started=started):
            pass
        for drive, f in filters:
            steps[drive] = f.recorded_steps()
    return steps


def _label_events(truth, path, steps: dict, model: dbn.DynamicNetwork, time_unit: str | None) -> dict:
    """The reference's labels merged into each drive's steps, at their times and the odometer there."""
    from .evaluation import EvaluationError, _drives, _seconds, _states

    try:
        t_true = _seconds(truth, path, time_unit)
        d_true = _drives(truth, path)
        states = {v: _states(truth, path, v) for v in LABELLED if v in truth.column_names}
    except EvaluationError as err:
        raise LogError(str(err)) from None
    if not states:
        raise LogError(f"{path}: the reference has neither R nor W: nothing to fit with")
    if "drive" not in truth.column_names:
        if len(steps) > 1:
            raise LogError(f"{path}: the reference has no column 'drive' but the logs hold {len(steps)} "
                           "drives; give each reference row its drive")
        d_true = np.full(truth.num_rows, next(iter(steps)), dtype=object)
    index = model.compiled.channel_index
    out = {}
    for drive, (t, s, c, v, soft, rows) in steps.items():
        mine = np.flatnonzero(d_true == drive)
        ok = t.size > 0
        if ok:
            mine = mine[(t_true[mine] >= t[0]) & (t_true[mine] <= t[-1])]
        if not ok or not mine.size:
            out[drive] = (t, s, c, v, soft, rows)
            continue
        tt = t_true[mine]
        ss = np.interp(tt, t, s)
        parts = [(t, s, c, v, rows)]
        for var, idx in states.items():
            have = idx[mine] >= 0
            parts.append((tt[have], ss[have], np.full(int(have.sum()), index[f"label_{var}"]), idx[mine][have],
                          np.full(int(have.sum()), -1)))
        cat = [np.concatenate(x) for x in zip(*parts)]
        order = np.argsort(cat[0], kind="stable")  # a label after the steps of its instant
        t2, s2, c2, v2, r2 = (x[order] for x in cat)
        s2 = np.maximum.accumulate(s2)  # the odometer never goes back through a label
        out[drive] = (t2, s2, c2, v2, soft, r2)
    return out


def fit(logs: Sequence[str | Path], buses: Sequence[str | Path | None] | None = None,
        truths: Sequence[str | Path] | None = None, config=None, iterations: int = 20,
        strength: float = PRIOR_STRENGTH, time_unit: str | None = None, bus_time_unit: str | None = None,
        tol: float = FIT_TOL, progress=None) -> FitResult:
    """Fit the sensor tables of ``config`` (the start; default the defaults) to the drives of ``logs``
    (with their bus tables ``buses``, one per log or None), supervised when ``truths`` are given.
    ``progress(iteration, log-likelihood)`` is called after each E-step. Raises :class:`LogError`."""
    if not (isinstance(iterations, int) and iterations >= 1):
        raise LogError(f"--iterations must be at least 1, got {iterations!r}")
    if not (isinstance(strength, (int, float)) and 0 < strength < math.inf):
        raise LogError(f"--prior-strength must be a positive number of pseudo-readings, got {strength!r}")
    buses = list(buses) if buses else [None] * len(logs)
    if len(buses) != len(logs):
        raise LogError(f"give one bus table per log or none: {len(logs)} logs, {len(buses)} bus tables")
    cfg = load_config(config)
    steps = record_drives(logs, buses, cfg, time_unit, bus_time_unit)
    if not steps:
        raise LogError("the logs hold no drive: nothing to fit")
    supervised = bool(truths)

    def model_of(c: Config) -> dbn.DynamicNetwork:
        m = c.road_model()
        return with_labels(m, LABELLED) if supervised else m

    if supervised:
        from pyarrow import concat_tables

        tables = [read_table(p) for p in truths]
        try:
            truth = concat_tables(tables, promote_options="default")
        except Exception as err:  # pyarrow's message names the columns that differ
            raise LogError(f"the reference tables cannot be joined: {err}") from None
        where = truths[0] if len(truths) == 1 else "the reference tables"
        steps = _label_events(truth, where, steps, model_of(cfg), time_unit)
    start, current = cfg, cfg
    centre = model_of(start)
    history, posterior, counts = [], [], None
    for _ in range(iterations):
        model = model_of(current)
        counts = Counts()
        for t, s, c, v, soft, rows in steps.values():
            counts += expected_counts(model, t, s, c, v, soft, rows)
        history.append(counts.log_likelihood)
        posterior.append(counts.log_likelihood + sensor_log_prior(model, centre, strength))
        if progress is not None:
            progress(len(history), counts.log_likelihood)
        fitted, behind = fit_sensor_tables(model, counts, strength, centre)
        current = dataclasses.replace(
            current, camera_matrix=fitted["camera"], degraded_matrix=fitted.get("degraded_camera",
                                                                                 current.degraded_matrix),
            tables={**current.tables, **fitted["tables"]}, source="fitted")
        if len(posterior) > 1 and posterior[-1] - posterior[-2] < tol * abs(posterior[-1]):
            break
    return FitResult(current, history, posterior, behind, _moved(start, current), len(steps), counts.readings,
                     supervised)


def _moved(start: Config, end: Config, top: int = 12) -> list:
    """The entries that moved most from ``start`` to ``end``: (table, row, column, from, to)."""
    pairs = [("camera.matrix", start.camera_matrix, end.camera_matrix),
             ("camera.degraded_matrix", start.degraded_matrix, end.degraded_matrix)]
    base = dbn.road_model(rcs_lag=False, camera_mode=False, tables=start.tables).slice
    for name in ("S_RCS1", "S_RCS2", "S_FO"):
        if name in end.tables:
            before = start.tables.get(name, base.cpts[name].table)
            pairs.append((f"tables.{name}", before.reshape(-1, before.shape[-1]),
                          end.tables[name].reshape(-1, before.shape[-1])))
    moves = []
    for name, a, b in pairs:
        for (i, j), d in np.ndenumerate(np.abs(b - a)):
            moves.append((float(d), name, int(i), int(j), float(a[i, j]), float(b[i, j])))
    moves.sort(reverse=True)
    return [{"table": n, "row": i, "column": j, "from": round(x, 6), "to": round(y, 6)}
            for _, n, i, j, x, y in moves[:top]]


def write_fit(result: FitResult, out: str | Path) -> tuple[Path, Path]:
    """The fitted configuration as a TOML file at ``out`` and its report beside it (``.report.json``)."""
    from .files import atomic_file

    out = Path(out)
    header = (f"roadbn configuration fitted by roadbn fit to {result.drives} drive(s), {result.readings:,} "
              f"readings, {'with' if result.supervised else 'without'} a reference, in "
              f"{len(result.log_likelihood)} iterations; the report beside it says what moved and how much "
              "data stands behind each table row.")
    report = out.with_suffix(".report.json")
    with atomic_file(report) as tmp:
        tmp.write_text(json.dumps(result.report(), indent=2, allow_nan=False) + "\n")
    with atomic_file(out) as tmp:
        tmp.write_text(to_toml(result.config, header))
    return out, report
