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
carry no counts.

The model's rates (by default, with a reference, :func:`dbn.road.fitted_rates`:
the segment length, the precipitation dwell, the road weather's time
constant and length, the acoustic latency, the camera mode's dwell times;
without one none, as the hidden state leaves them weakly determined and
they drifted far enough from the truth to cost accuracy) and the outlier
probability of each channel whose readings are all likelihood vectors are
fitted in the same iterations by conditional maximisation of the
log-likelihood plus a log-normal prior (:data:`dbn.road.RATE_PRIOR_FACTOR`):
after the tables' M-step, each scalar in turn is moved along a parabola in
its logarithm (:func:`dbn.fit.maximise_log`, about three forward passes over
the drives). Every step raises the log-posterior, so EM stays monotone.

With ``jobs`` > 1 the drives are shared among that many processes, which
hold them for the whole fit, or among Ray tasks (``engine="ray"``) with
each drive in the cluster's object store; the sums are the same as with
one process.

With a reference (``truth``: a truth table as ``roadbn evaluate`` reads it,
columns ``drive``, ``t``, ``R``, ``W``), its labels enter as exact evidence
on R and W at their times (:data:`LABEL_SPACING`), and EM sums over what they do not cover (the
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
from dbn.fit import Counts, expected_counts, log_likelihood, maximise_log, with_labels
from dbn.road import (MAY_BE_ZERO, PRIOR_STRENGTH, fit_sensor_tables, fitted_rates, paper_slice, rate_log_prior,
                      sensor_log_prior)

from .config import Config, _cached, load_config, to_toml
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
    searched: list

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
                "fitted_parameters": {k: _value(self.config, k) for k in self.searched},
                "not_fitted": NOT_FITTED,
                "identifiability": IDENTIFIABILITY}


NOT_FITTED = (
    "without a reference, every rate unless --rates names it (the hidden state leaves them weakly determined); "
    "with one, the rates that drives of minutes hardly inform unless --rates names them (the air-temperature "
    "class's dwell, the pavement temperature's time constant), the outlier probabilities of channels whose tables are "
    "fitted (a floor under a fitted table is again a table: not identifiable apart from it), the "
    "decorrelation times and lengths (they scale the readings' weight, not a probability of the data)")
IDENTIFIABILITY = (
    "Without a reference, a table entry is only as well determined as the other sensors and the road's "
    "persistence make the hidden state: the acoustic sensors cannot tell asphalt from concrete (Table 6 has "
    "one row for both), so camera confusions between those two pavements rest on the camera and the "
    "road's persistence alone; rows of states the drives never visit (snow in summer) keep the starting "
    "table. The fit never relabels states: the prior anchors their meaning. Of the rates, the segment "
    "length is well determined with or without a reference (24 km of labelled driving puts it within "
    "20 %); the weather's length and the acoustic latency rest on a few dozen changes there, and the "
    "rates' prior holds them part of the way toward their start (within 40 % and 50 %); the weather's "
    "time constant and length only apart when the speed varies (h = dt / tau + ds / length); the camera "
    "mode's dwell times weakly (they trade against the degraded matrix). The "
    "precipitation node is the model's only way for the road weather's target to change within seconds: "
    "on drives whose wetness changes by place rather than by rain spells the fit shortens its dwell to "
    "tens of seconds, and it then stands for wet stretches, not for rain.")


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


#: A reference's labels enter once in every this many seconds, and on both sides of every change: a
#: reference at 100 Hz would otherwise triple the events, for labels that the road's persistence makes
#: redundant (the road would have to change and change back within the spacing).
LABEL_SPACING = 0.1


def _thinned(t: np.ndarray, labels: np.ndarray, spacing: float = LABEL_SPACING) -> np.ndarray:
    """Which of the time-ordered labels to keep: the first in each ``spacing`` of time, and the last before
    and the first after each change."""
    keep = np.zeros(t.size, bool)
    keep[np.unique(np.floor(t / spacing), return_index=True)[1]] = True
    change = labels[1:] != labels[:-1]
    keep[1:] |= change
    keep[:-1] |= change
    return keep


def _label_events(truth, path, steps: dict, model: dbn.DynamicNetwork, time_unit: str | None) -> dict:
    """The reference's labels merged into each drive's steps, at their times (thinned: :data:`LABEL_SPACING`)
    and the odometer there."""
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
    labelled = 0
    for drive, (t, s, c, v, soft, rows) in steps.items():
        mine = np.flatnonzero(d_true == drive)
        ok = t.size > 0
        if ok:
            mine = mine[(t_true[mine] >= t[0]) & (t_true[mine] <= t[-1])]
        if not ok or not mine.size:
            out[drive] = (t, s, c, v, soft, rows)
            continue
        mine = mine[np.argsort(t_true[mine], kind="stable")]
        tt = t_true[mine]
        ss = np.interp(tt, t, s)
        parts = [(t, s, c, v, rows)]
        for var, idx in states.items():
            have = np.flatnonzero(idx[mine] >= 0)
            have = have[_thinned(tt[have], idx[mine][have])]
            parts.append((tt[have], ss[have], np.full(have.size, index[f"label_{var}"]), idx[mine][have],
                          np.full(have.size, -1)))
            labelled += have.size
        cat = [np.concatenate(x) for x in zip(*parts)]
        order = np.argsort(cat[0], kind="stable")  # a label after the steps of its instant
        t2, s2, c2, v2, r2 = (x[order] for x in cat)
        s2 = np.maximum.accumulate(s2)  # the odometer never goes back through a label
        out[drive] = (t2, s2, c2, v2, soft, r2)
    if not labelled:  # a fit "with a reference" that no label enters would be the unsupervised one
        ids = sorted({str(d) for d in d_true.tolist()})[:3]
        raise LogError(f"{path}: no label (R or W) of the reference falls within a drive of the logs (the "
                       f"reference's drives: {', '.join(ids)}; the logs': {', '.join(list(steps)[:3])}); give the "
                       "reference the logs' drive ids and times")
    return out


class _Drives:
    """The recorded drives and the engine that works on them, as ``roadbn replay``'s: with ``jobs`` > 1
    local processes, each holding every drive from its start; with ``engine="ray"``, Ray tasks on the
    cluster at ``address`` (or on a local one of ``jobs`` workers started and stopped here), each drive put
    in the object store once. A call sends only the configuration. Results come back in the drives'
    order, so their sums are the same on every engine."""

    def __init__(self, steps: dict, supervised: bool, jobs: int, engine: str = "local", address: str | None = None):
        self.steps, self.supervised = steps, supervised
        self.pool = self.ray = None
        if engine == "ray":
            from .fleet import start_ray

            self.ray, self.started = start_ray(address, jobs)
            self.task = self.ray.remote(_on_ray)
            self.refs = [self.ray.put(events) for events in steps.values()]
        elif engine != "local":
            raise LogError(f"--engine must be 'local' or 'ray', got {engine!r}")
        elif jobs > 1 and len(steps) > 1:
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            self.pool = ProcessPoolExecutor(min(jobs, len(steps)), mp_context=multiprocessing.get_context("spawn"),
                                            initializer=_hold, initargs=(steps,))

    def map(self, work, cfg: Config) -> list:
        if self.ray is not None:
            shared = self.ray.put(cfg)
            return self.ray.get([self.task.remote(work, shared, self.supervised, ref) for ref in self.refs])
        if self.pool is None:
            return [work(cfg, self.supervised, events) for events in self.steps.values()]
        return list(self.pool.map(_on_held, [work] * len(self.steps), [cfg] * len(self.steps),
                                  [self.supervised] * len(self.steps), list(self.steps)))

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(cancel_futures=True)
        if self.ray is not None and self.started:
            self.ray.shutdown()


_HELD: dict = {}
_LABELLED_MODELS: dict = {}


def _hold(steps: dict) -> None:
    _HELD.clear()
    _HELD.update(steps)


def _on_held(work, cfg: Config, supervised: bool, drive):
    return work(cfg, supervised, _HELD[drive])


def _on_ray(work, cfg: Config, supervised: bool, events: tuple):
    return work(cfg, supervised, events)


def _model(cfg: Config, supervised: bool) -> dbn.DynamicNetwork:
    """The configuration's road model, with the reference's label channels when ``supervised``."""
    if not supervised:
        return cfg.road_model()
    return _cached(_LABELLED_MODELS, cfg.digest(), lambda: with_labels(cfg.road_model(), LABELLED))


def _e_step(cfg: Config, supervised: bool, events: tuple) -> Counts:
    return expected_counts(_model(cfg, supervised), *events)


def _log_likelihood(cfg: Config, supervised: bool, events: tuple) -> float:
    return log_likelihood(_model(cfg, supervised), *events)


def _searched(cfg: Config, rates: Sequence[str] | None, steps: dict, supervised: bool) -> list:
    """The scalars that the fit maximises the likelihood over: the rates (default :func:`dbn.road.fitted_rates`
    with a reference, none without),
    and the outlier probability of every channel whose readings all come as likelihood vectors (a channel
    with state readings has its table fitted, and a floor under a fitted table is again a table: its
    probability is not identifiable apart from the table, so it stays)."""
    names = (fitted_rates(**cfg.switches) if supervised else ()) if rates is None else tuple(rates)
    rates_known = sorted(k for k in cfg.parameters if k not in MAY_BE_ZERO)
    unknown = [r for r in names if r not in rates_known]
    if unknown:
        raise LogError(f"--rates: {unknown} are not rates of the model; they are {rates_known}")
    index = cfg.road_model().compiled.channel_index
    soft_only = []
    for name, c in index.items():
        hard = soft = False
        for _, _, ch, v, _, _ in steps.values():
            mine = ch == c
            hard = hard or bool(np.any(v[mine] >= 0))
            soft = soft or bool(np.any(v[mine] < 0))
        if soft and not hard and cfg.outlier.get(name, 0.0) > 0:
            soft_only.append(OUTLIER + name)
    return list(names) + soft_only


OUTLIER = "outlier."
#: A searched scalar stays within this factor of its start; an outlier probability at most this.
RATE_RANGE, MAX_OUTLIER = 100.0, 0.5
#: The search starts with steps of a factor of 2 and stops a scalar's once its step is below 2 %.
FIRST_STEP, LAST_STEP = math.log(2.0), math.log(1.02)


def _value(cfg: Config, key: str) -> float:
    return cfg.outlier[key[len(OUTLIER):]] if key.startswith(OUTLIER) else cfg.parameters[key]


def _with(cfg: Config, key: str, value: float) -> Config:
    if key.startswith(OUTLIER):
        return dataclasses.replace(cfg, outlier={**cfg.outlier, key[len(OUTLIER):]: value}, source="fitted")
    return dataclasses.replace(cfg, parameters={**cfg.parameters, key: value}, source="fitted")


def fit(logs: Sequence[str | Path], buses: Sequence[str | Path | None] | None = None,
        truths: Sequence[str | Path] | None = None, config=None, iterations: int = 20,
        strength: float = PRIOR_STRENGTH, time_unit: str | None = None, bus_time_unit: str | None = None,
        tol: float = FIT_TOL, progress=None, rates: Sequence[str] | None = None, jobs: int = 1,
        engine: str = "local", address: str | None = None) -> FitResult:
    """Fit the sensor tables of ``config`` (the start; default the defaults), and with a reference its rates,
    to the drives of ``logs`` (with their bus tables ``buses``, one per log or None), supervised when
    ``truths`` are given.
    The rest as for :func:`fit_recorded`. Raises :class:`LogError`."""
    _check_settings(iterations, strength, jobs)  # before the drives' replay, not after it
    buses = list(buses) if buses else [None] * len(logs)
    if len(buses) != len(logs):
        raise LogError(f"give one bus table per log or none: {len(logs)} logs, {len(buses)} bus tables")
    cfg = load_config(config)
    steps = record_drives(logs, buses, cfg, time_unit, bus_time_unit)
    if not steps:
        raise LogError("the logs hold no drive: nothing to fit")
    if truths:
        from pyarrow import concat_tables

        tables = [read_table(p) for p in truths]
        try:
            truth = concat_tables(tables, promote_options="default")
        except Exception as err:  # pyarrow's message names the columns that differ
            raise LogError(f"the reference tables cannot be joined: {err}") from None
        where = truths[0] if len(truths) == 1 else "the reference tables"
        steps = _label_events(truth, where, steps, _model(cfg, True), time_unit)
    return fit_recorded(steps, cfg, bool(truths), iterations, strength, tol, progress, rates, jobs, engine, address)


def fit_recorded(steps: dict, config: Config, supervised: bool, iterations: int = 20,
                 strength: float = PRIOR_STRENGTH, tol: float = FIT_TOL, progress=None,
                 rates: Sequence[str] | None = None, jobs: int = 1, engine: str = "local",
                 address: str | None = None) -> FitResult:
    """EM on recorded drives: ``steps`` maps a drive to its events ``(times, odometer, channels, values,
    soft, soft_rows)`` as ``ForwardFilter.run`` takes them for the road model of ``config`` (with the label
    channels of ``dbn.fit.with_labels(model, ("R", "W"))`` when ``supervised``). ``rates``: the model
    parameters to fit (default: :func:`dbn.road.fitted_rates` when ``supervised``, else none; ``()`` for
    none). ``jobs``: processes that
    share the drives; ``engine="ray"``: Ray tasks instead, on the cluster at ``address`` or a local one of
    ``jobs`` workers (the extra ``roadbn[ray]``). ``progress(iteration, log-likelihood)`` is called after
    each E-step. EM stops after ``iterations`` or once an iteration raises the log-posterior by less than
    ``tol`` of its size."""
    _check_settings(iterations, strength, jobs)
    searched = _searched(config, rates, steps, supervised)
    start = current = config
    centre = _model(start, supervised)
    start_values = {k: _value(start, k) for k in searched}

    def prior(c: Config) -> float:
        return (sensor_log_prior(_model(c, supervised), centre, strength)
                + rate_log_prior({k: _value(c, k) for k in searched}, start_values))

    step = dict.fromkeys(searched, FIRST_STEP)
    history, posterior, counts = [], [], None
    drives = _Drives(steps, supervised, jobs, engine, address)
    try:
        for _ in range(iterations):
            counts = Counts()
            for c in drives.map(_e_step, current):
                counts += c
            history.append(counts.log_likelihood)
            posterior.append(counts.log_likelihood + prior(current))
            if progress is not None:
                progress(len(history), counts.log_likelihood)
            fitted, behind = fit_sensor_tables(_model(current, supervised), counts, strength, centre)
            current = dataclasses.replace(
                current, camera_matrix=fitted["camera"], degraded_matrix=fitted.get("degraded_camera",
                                                                                     current.degraded_matrix),
                tables={**current.tables, **fitted["tables"]}, source="fitted")
            current = _search(drives, current, step, start_values)
            if len(posterior) > 1 and posterior[-1] - posterior[-2] < tol * abs(posterior[-1]):
                break
    finally:
        drives.close()
    return FitResult(current, history, posterior, behind, _moved(start, current, searched), len(steps),
                     counts.readings, supervised, searched)


def _check_settings(iterations, strength, jobs) -> None:
    if not (isinstance(iterations, int) and iterations >= 1):
        raise LogError(f"--iterations must be at least 1, got {iterations!r}")
    if not (isinstance(strength, (int, float)) and 0 < strength < math.inf):
        raise LogError(f"--prior-strength must be a positive number of pseudo-readings, got {strength!r}")
    if not (isinstance(jobs, int) and jobs >= 1):
        raise LogError(f"--jobs must be at least 1, got {jobs!r}")


def _search(drives: _Drives, cfg: Config, step: dict, start: dict) -> Config:
    """Each searched scalar in turn moved to where the log-likelihood plus its prior is higher
    (:func:`dbn.fit.maximise_log`), the others held; ``step`` (per scalar) is updated in place."""
    todo = [k for k, d in step.items() if d >= LAST_STEP]
    if not todo:
        return cfg

    def objective(c: Config) -> float:
        return sum(drives.map(_log_likelihood, c)) + rate_log_prior({k: _value(c, k) for k in start}, start)

    value = objective(cfg)
    for key in todo:
        lo, hi = start[key] / RATE_RANGE, start[key] * RATE_RANGE
        if key.startswith(OUTLIER):
            hi = min(hi, MAX_OUTLIER)
        x, value, step[key] = maximise_log(lambda v: objective(_with(cfg, key, v)), _value(cfg, key), value,
                                           step[key], lo, hi)
        cfg = _with(cfg, key, x)
    return cfg


def _moved(start: Config, end: Config, searched: Sequence[str] = (), top: int = 12) -> list:
    """The table entries that moved most from ``start`` to ``end`` (table, row, column, from, to), after
    the searched scalars (name, from, to), largest relative move first."""
    pairs = [("camera.matrix", start.camera_matrix, end.camera_matrix),
             ("camera.degraded_matrix", start.degraded_matrix, end.degraded_matrix)]
    base = paper_slice(tables=start.tables)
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
    scalars = sorted(searched, key=lambda k: -abs(math.log(_value(end, k) / _value(start, k))))
    return ([{"parameter": k, "from": round(_value(start, k), 6), "to": round(_value(end, k), 6)} for k in scalars]
            + [{"table": n, "row": i, "column": j, "from": round(x, 6), "to": round(y, 6)}
               for _, n, i, j, x, y in moves[:top]])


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
