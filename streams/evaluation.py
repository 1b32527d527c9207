"""``roadbn evaluate``: an estimate table scored against a reference (truth) table.

The truth table (Parquet or Arrow IPC) is the user's reference: a road
condition reference sensor, labels, or a simulated drive's truth.

| column | type | meaning |
|---|---|---|
| drive | string or integer, optional | the drive of the estimate table it scores; needed when the estimates hold several drives |
| t | float seconds, timestamp, or integers with a time unit | the reference sample's time, on the estimates' clock |
| R | string, optional | the true pavement: asphalt, concrete or cobblestone (null: unknown here) |
| W | string, optional | the true road weather: dry, wet or snow (null: unknown here) |
| mu_max | float, optional | the true maximum friction potential (null or NaN: unknown here) |

A figure whose column is missing is not computed (the output says so); a
null on a row leaves that row out of the figures of that column.

Every truth sample is scored with the latest estimate row of its drive at or
before its ``t`` (the belief the estimator held at that time), so that a
figure weights time evenly, whatever the sensors' rates; samples before the
drive's first estimate are not scored and are counted as ``unscored``.

The figures, per drive and pooled over all drives (pooled: every scored
sample of every drive, and every change of every drive):

- ``acc_R``, ``acc_W``: the fraction of samples whose arg-max is the truth
  (the paper's Table 7); ``acc_R`` leaves out samples of true snow, where no
  sensor sees the pavement (``pavement_samples`` counts the rest).
- ``hellinger_R``, ``hellinger_W``: the mean Hellinger distance of the
  posterior to the one-hot truth, over all samples (paper eq. 10).
- ``wasserstein_mu``: the mean Wasserstein distance of the mu_max posterior
  to the true mu_max's class, in class units (paper eq. 8); ``coverage_mu90``
  and ``width_mu90``: how often the 90 % credible interval holds the true
  mu_max, and its mean width; ``coverage_mu90_fo``, ``width_mu90_fo`` the
  same over the samples within 100 m (``FO_RANGE``) after a friction-observer
  estimate that the filter used (an estimate row of sensor
  ``friction_observer`` with status ``ok``, ``applied_at_once`` or
  ``reordered``), ``table4_width_mu90_fo`` the width of the paper's Table 4
  given the true pavement and weather at those samples (what the model knows
  without the observer) and ``narrowing_mu90_fo`` = 1 - width / Table 4's
  width. They need the truth's ``distance`` (m) and the estimates' ``sensor``
  and ``status`` columns.
- ``ece_R``, ``ece_W``: the expected calibration error of the arg-max's
  probability (10 equal bins on [0, 1]; ``ece_R`` over the pavement samples);
  ``confident_wrong_R``, ``confident_wrong_W``: the fraction of samples whose
  arg-max is wrong with a probability above 0.9.
- ``changes_W``, ``detected_W``, ``delay_W_median``, ``delay_W_max`` (and the
  same for R): the changes of the truth's value, how many were detected, and
  the time from the first truth sample of the new value until the arg-max is
  right and stays right for ``hold`` seconds (1 s) without the truth changing
  again; a change the estimate does not confirm before the next change or the
  drive's end is not detected. Pavement changes are counted on the samples
  without snow.
"""
from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa

from dbn import paper_network
from dbn.domain import hellinger_to_truth, wasserstein_to_truth
from sensors.readings import MU_EDGES, PAVEMENTS, WEATHERS

from .filter import mu_intervals
from .replay import TIME_UNITS, _seconds as seconds, drive_column, read_table

STATES = {"R": PAVEMENTS, "W": WEATHERS}
#: Seconds the arg-max must stay right for a change to count as detected.
HOLD = 1.0
#: Bins of the expected calibration error, and the probability above which a wrong arg-max is confident.
ECE_BINS = 10
CONFIDENT = 0.9
#: The largest true mu_max taken: beyond a tire's (a truth in percent, or in another unit, is refused).
MAX_TRUE_MU = 2.0
#: Seconds after a drive's last estimate beyond which its truth samples get a note (their estimate is stale).
STALE = 10.0
#: The figures in the order of the CSV columns; ``None`` where a figure cannot be computed.
FIGURES = ("samples", "unscored", "pavement_samples",
           "acc_R", "acc_W", "hellinger_R", "hellinger_W",
           "wasserstein_mu", "coverage_mu90", "width_mu90",
           "coverage_mu90_fo", "width_mu90_fo", "table4_width_mu90_fo", "narrowing_mu90_fo",
           "ece_R", "ece_W", "confident_wrong_R", "confident_wrong_W",
           "changes_R", "detected_R", "delay_R_median", "delay_R_max",
           "changes_W", "detected_W", "delay_W_median", "delay_W_max")
POOLED = "(pooled)"
#: Metres after a friction-observer estimate over which the ``*_fo`` figures are taken.
FO_RANGE = 100.0
#: Statuses of an estimate row whose reading the filter used.
USED = ("ok", "applied_at_once", "reordered")


class EvaluationError(ValueError):
    """An estimate or truth table that cannot be scored: the message names the file and the column or row."""


@dataclass
class Scored:
    """One drive's truth samples with the estimate each is scored with: times, true indices (-1 where
    unknown), true mu_max (NaN where unknown), and the estimate's posteriors (None where the estimate
    table lacks them)."""

    t: np.ndarray
    true: dict                      # "R", "W" -> int array (-1 unknown), "mu" -> float array (NaN unknown)
    post: dict                      # "R", "W", "mu" -> (n, k) array, "lo", "hi" -> (n,) arrays
    unscored: int = 0
    since_fo: np.ndarray | None = None  # metres since the last used observer estimate (inf: none yet)

    def pavement_mask(self) -> np.ndarray:
        """Samples where the true pavement is known and not under snow."""
        keep = self.true["R"] >= 0
        if "W" in self.true:
            keep &= self.true["W"] != WEATHERS.index("snow")
        return keep


@dataclass
class Evaluation:
    """The figures per drive and pooled, with notes on what could not be computed and why."""

    drives: dict[str, dict]
    pooled: dict
    notes: list[str] = field(default_factory=list)
    scored: dict[str, Scored] = field(default_factory=dict, repr=False)
    hold: float = HOLD

    def rows(self) -> list[tuple[str, dict]]:
        return list(self.drives.items()) + ([(POOLED, self.pooled)] if len(self.drives) > 1 else [])

    def to_json(self) -> str:
        return json.dumps({"drives": self.drives, "pooled": self.pooled, "notes": self.notes}, indent=2,
                          allow_nan=False)

    def to_csv(self) -> str:
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(("drive",) + FIGURES)
        for name, fig in self.rows():
            writer.writerow((name,) + tuple("" if fig[k] is None else fig[k] for k in FIGURES))
        return buf.getvalue()

    def to_text(self) -> str:
        return format_text(self)


# --- the metrics, on arrays -------------------------------------------------------------------------

def hellinger(post: np.ndarray, true: np.ndarray) -> np.ndarray:
    """H(onehot(true), post) per sample (paper eq. 10)."""
    return hellinger_to_truth(post[np.arange(len(true)), true])


def wasserstein(post: np.ndarray, true_class: np.ndarray) -> np.ndarray:
    """W1(onehot(true_class), post) per sample, in class units (paper eq. 8)."""
    return wasserstein_to_truth(post, axis=1)[np.arange(len(true_class)), true_class]


def mu_class(mu: np.ndarray) -> np.ndarray:
    """The class mu1..mu8 (as 0..7) of each mu_max: width 0.15, above 1.2 in the last."""
    return np.searchsorted(np.asarray(MU_EDGES[1:-1]), mu, side="right")


def calibration_bins(confidence: np.ndarray, correct: np.ndarray, bins: int = ECE_BINS) -> tuple:
    """Per bin of ``bins`` equal bins of the confidence on [0, 1]: (samples, sum of the confidences, samples
    right), the reliability diagram's counts."""
    b = np.minimum((confidence * bins).astype(np.int64), bins - 1)
    return (np.bincount(b, minlength=bins), np.bincount(b, weights=confidence, minlength=bins),
            np.bincount(b, weights=correct.astype(float), minlength=bins))


def expected_calibration_error(confidence: np.ndarray, correct: np.ndarray, bins: int = ECE_BINS) -> float:
    """sum_b n_b / n |accuracy_b - mean confidence_b| over ``bins`` equal bins of the confidence on [0, 1]."""
    _, conf_sum, right = calibration_bins(confidence, correct, bins)
    return float(np.abs(right - conf_sum).sum() / max(len(confidence), 1))


def detection_delays(t: np.ndarray, true: np.ndarray, predicted: np.ndarray, hold: float = HOLD) -> np.ndarray:
    """For each change of ``true`` along ``t`` (samples in time order), the time from the change's first
    sample until ``predicted`` equals the truth and stays equal for ``hold`` seconds within the
    same stretch of truth; NaN where that never happens before the next change or the end."""
    if len(t) == 0:
        return np.empty(0)
    starts = np.flatnonzero(true[1:] != true[:-1]) + 1
    ends = np.append(starts[1:], len(t))
    out = np.full(len(starts), math.nan)
    for i, (a, e) in enumerate(zip(starts, ends)):
        ts, right = t[a:e], predicted[a:e] == true[a:e]
        wrong_t = np.where(right, math.inf, ts)
        next_wrong = np.minimum.accumulate(wrong_t[::-1])[::-1]  # the first wrong time at or after each sample
        ok = right & (next_wrong > ts + hold) & (ts[-1] >= ts + hold)
        if ok.any():
            out[i] = ts[np.argmax(ok)] - ts[0]
    return out


def _mean(x) -> float | None:
    return float(np.mean(x)) if len(x) else None


def figures(parts: list[Scored], hold: float = HOLD) -> dict:
    """Every figure over the samples of ``parts`` (one drive, or all for the pooled figures)."""
    fig = dict.fromkeys(FIGURES)
    fig["samples"] = int(sum(len(p.t) for p in parts))
    fig["unscored"] = int(sum(p.unscored for p in parts))
    if not parts:
        return fig
    for var in ("R", "W"):
        if var not in parts[0].true or var not in parts[0].post:
            continue
        true, post, keep, delays = [], [], [], []
        for p in parts:
            known = p.true[var] >= 0
            sub = p.pavement_mask() if var == "R" else known
            true.append(p.true[var][known])
            post.append(p.post[var][known])
            keep.append(sub[known])
            delays.append(detection_delays(p.t[sub], p.true[var][sub], p.post[var][sub].argmax(axis=1), hold))
        true, post, keep, delays = (np.concatenate(x) for x in (true, post, keep, delays))
        right = post.argmax(axis=1) == true
        conf = post.max(axis=1)
        fig[f"acc_{var}"] = _mean(right[keep])
        fig[f"hellinger_{var}"] = _mean(hellinger(post, true))
        fig[f"ece_{var}"] = expected_calibration_error(conf[keep], right[keep]) if keep.any() else None
        fig[f"confident_wrong_{var}"] = _mean((~right & (conf > CONFIDENT))[keep])
        found = delays[~np.isnan(delays)]
        fig[f"changes_{var}"], fig[f"detected_{var}"] = int(len(delays)), int(len(found))
        fig[f"delay_{var}_median"] = float(np.median(found)) if len(found) else None
        fig[f"delay_{var}_max"] = float(found.max()) if len(found) else None
        if var == "R":
            fig["pavement_samples"] = int(keep.sum())
    if "mu" in parts[0].true:
        known = [np.isfinite(p.true["mu"]) for p in parts]
        mu = np.concatenate([p.true["mu"][k] for p, k in zip(parts, known)])
        if "mu" in parts[0].post:
            post = np.concatenate([p.post["mu"][k] for p, k in zip(parts, known)])
            fig["wasserstein_mu"] = _mean(wasserstein(post, mu_class(mu)))
        if "lo" in parts[0].post and "hi" in parts[0].post:
            lo = np.concatenate([p.post["lo"][k] for p, k in zip(parts, known)])
            hi = np.concatenate([p.post["hi"][k] for p, k in zip(parts, known)])
            fig["coverage_mu90"] = _mean((mu >= lo) & (mu <= hi))
            fig["width_mu90"] = _mean(hi - lo)
            if all(p.since_fo is not None and "R" in p.true and "W" in p.true for p in parts):
                near = np.concatenate([(p.since_fo <= FO_RANGE)[k] for p, k in zip(parts, known)])
                rw = [np.stack([p.true["R"][k], p.true["W"][k]], 1) for p, k in zip(parts, known)]
                rw = np.concatenate(rw)
                near &= (rw >= 0).all(axis=1)
                if near.any():
                    table4 = TABLE4_WIDTH[rw[near, 0], rw[near, 1]]
                    fig["coverage_mu90_fo"] = _mean(((mu >= lo) & (mu <= hi))[near])
                    fig["width_mu90_fo"] = _mean((hi - lo)[near])
                    fig["table4_width_mu90_fo"] = _mean(table4)
                    fig["narrowing_mu90_fo"] = 1.0 - fig["width_mu90_fo"] / fig["table4_width_mu90_fo"]
    return fig


def _table4_width() -> np.ndarray:
    """The width of the 90 % interval of the paper's Table 4 row, per (R, W)."""
    rows = paper_network().cpts["mu_max"].table
    lo, hi = mu_intervals(rows.reshape(-1, rows.shape[-1]), 0.9)
    return (hi - lo).reshape(rows.shape[:2])


TABLE4_WIDTH = _table4_width()


def _observer_times(est: pa.Table, t_est: np.ndarray) -> np.ndarray:
    """Per estimate row, its time if it is a friction-observer estimate that the filter used, else NaN."""
    sensor = np.array(est.column("sensor").cast(pa.string()).to_pylist(), dtype=object)
    status = np.array(est.column("status").cast(pa.string()).to_pylist(), dtype=object)
    return np.where((sensor == "friction_observer") & np.isin(status, USED), t_est, np.nan)


def _since_observer(fo_times: np.ndarray, t_true: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Metres driven from the last of the observer estimates at ``fo_times`` (NaN: not one) to each truth
    sample (times ``t_true``, odometer ``dist``); inf before the first."""
    fo = np.sort(fo_times[~np.isnan(fo_times)])
    k = np.searchsorted(fo, t_true, side="right") - 1
    out = np.full(len(t_true), np.inf)
    seen = k >= 0
    out[seen] = dist[seen] - np.interp(fo[k[seen]], t_true, dist)
    return out


# --- tables in ----------------------------------------------------------------------------------------

def _seconds(table: pa.Table, path, time_unit: str | None) -> np.ndarray:
    kind = table.schema.field("t").type
    if pa.types.is_integer(kind) and time_unit is None:
        raise EvaluationError(f"{path}: column 't' holds integers ({kind}); say their unit with --time-unit "
                              f"({', '.join(TIME_UNITS)})")
    if not (pa.types.is_integer(kind) or pa.types.is_floating(kind) or pa.types.is_timestamp(kind)):
        raise EvaluationError(f"{path}: column 't' has type {kind}; it must be float seconds, a timestamp or "
                              "integers with --time-unit")
    t = seconds(table.column("t").combine_chunks(), time_unit if pa.types.is_integer(kind) else None)
    bad = np.flatnonzero(~np.isfinite(t))
    if len(bad):
        raise EvaluationError(f"{path}: row {int(bad[0])}: column 't' is empty or not finite")
    return t


def _drives(table: pa.Table, path) -> np.ndarray:
    if "drive" not in table.column_names:
        return np.full(table.num_rows, "", dtype=object)
    return np.array(drive_column(table.column("drive"), path, EvaluationError).to_pylist(), dtype=object)


def _states(table: pa.Table, path, var: str) -> np.ndarray:
    col = table.column(var)
    kind = col.type.value_type if pa.types.is_dictionary(col.type) else col.type
    if not (pa.types.is_string(kind) or pa.types.is_large_string(kind) or pa.types.is_null(kind)):
        raise EvaluationError(f"{path}: column '{var}' has type {col.type}; it must be string "
                              f"({', '.join(STATES[var])})")
    names = {s: i for i, s in enumerate(STATES[var])}
    out = np.empty(table.num_rows, dtype=np.int64)
    for row, x in enumerate(col.to_pylist()):
        if x is None:
            out[row] = -1
            continue
        i = names.get(x.strip().lower())
        if i is None:
            raise EvaluationError(f"{path}: row {row}: column '{var}' is {x!r}; it must be one of "
                                  f"{', '.join(STATES[var])} (or null where unknown)")
        out[row] = i
    return out


def _distance(table: pa.Table, path) -> np.ndarray:
    col = table.column("distance")
    if not (pa.types.is_floating(col.type) or pa.types.is_integer(col.type)):
        raise EvaluationError(f"{path}: column 'distance' has type {col.type}; it must be float metres")
    d = col.cast(pa.float64()).to_numpy(zero_copy_only=False)
    bad = np.flatnonzero(~np.isfinite(d))
    if len(bad):
        raise EvaluationError(f"{path}: row {int(bad[0])}: column 'distance' is empty or not finite")
    return d


def _truth_mu(table: pa.Table, path) -> np.ndarray:
    col = table.column("mu_max")
    if not (pa.types.is_floating(col.type) or pa.types.is_integer(col.type) or pa.types.is_null(col.type)):
        raise EvaluationError(f"{path}: column 'mu_max' has type {col.type}; it must be float")
    mu = col.cast(pa.float64()).to_numpy(zero_copy_only=False)
    bad = np.flatnonzero(np.isinf(mu) | (mu < 0) | (mu > MAX_TRUE_MU))
    if len(bad):
        raise EvaluationError(f"{path}: row {int(bad[0])}: column 'mu_max' is {float(mu[bad[0]]):g}; it must be a "
                              f"friction coefficient within 0..{MAX_TRUE_MU:g} (not percent; null where unknown)")
    return mu


def _estimate_posteriors(table: pa.Table) -> tuple[dict, list[str]]:
    post, missing = {}, []
    groups = {"R": [f"p_R_{s}" for s in PAVEMENTS], "W": [f"p_W_{s}" for s in WEATHERS],
              "mu": [f"p_mu_{i}" for i in range(1, 9)], "lo": ["mu_lo90"], "hi": ["mu_hi90"]}
    for key, cols in groups.items():
        if all(c in table.column_names for c in cols):
            stack = np.stack([table.column(c).cast(pa.float64()).to_numpy(zero_copy_only=False) for c in cols], 1)
            post[key] = stack if key in ("R", "W", "mu") else stack[:, 0]
        else:
            missing.append(key)
    return post, missing


def _read_estimates(path: Path) -> pa.Table:
    """An estimate table file, or a dataset folder partitioned by drive (``roadbn replay ... -o FOLDER``)."""
    if not path.is_dir():
        return read_table(path)
    import pyarrow.dataset as ds

    try:
        return ds.dataset(path, format="parquet", partitioning=ds.partitioning(
            pa.schema([("drive", pa.string())]), flavor="hive")).to_table()
    except (pa.ArrowException, OSError) as err:
        raise EvaluationError(f"{path}: not a dataset of estimate tables ({str(err).splitlines()[0]})") from None


def evaluate(estimates: str | Path | pa.Table, truth: str | Path | pa.Table, time_unit: str | None = None,
             hold: float = HOLD) -> Evaluation:
    """Score ``estimates`` (an estimate table: a path or a ``pyarrow.Table``) against ``truth`` (a truth
    table: a path or a table); ``time_unit`` is the unit of integer times in the truth's ``t``."""
    est_path, truth_path = ("estimates" if isinstance(estimates, pa.Table) else estimates,
                            "truth" if isinstance(truth, pa.Table) else truth)
    est = estimates if isinstance(estimates, pa.Table) else _read_estimates(Path(estimates))
    ref = truth if isinstance(truth, pa.Table) else read_table(truth)
    for path, table in ((est_path, est), (truth_path, ref)):
        if "t" not in table.column_names:
            raise EvaluationError(f"{path}: column 't' is missing")
    notes = []
    vars_ = [v for v in ("R", "W", "mu_max") if v in ref.column_names]
    if not vars_:
        raise EvaluationError(f"{truth_path}: the truth has none of the columns R, W, mu_max: nothing to score")
    for v in ("R", "W", "mu_max"):
        if v not in ref.column_names:
            notes.append(f"the truth has no column {v}: its figures are not computed")
    true_all = {v: _states(ref, truth_path, v) for v in ("R", "W") if v in vars_}
    if "mu_max" in vars_:
        true_all["mu"] = _truth_mu(ref, truth_path)
    t_true, t_est = _seconds(ref, truth_path, time_unit), _seconds(est, est_path, None)
    dist_all = _distance(ref, truth_path) if "distance" in ref.column_names else None
    fo_all = (_observer_times(est, t_est) if dist_all is not None and {"sensor", "status"} <= set(est.column_names)
              else None)
    d_true, d_est = _drives(ref, truth_path), _drives(est, est_path)
    post_all, missing = _estimate_posteriors(est)
    if not post_all:
        raise EvaluationError(f"{est_path}: no posterior columns (p_R_*, p_W_*, p_mu_*): not an estimate table; "
                              "give the output of roadbn replay")
    belief = np.ones(est.num_rows, bool)
    for key in ("R", "W", "mu"):
        if key in post_all:
            belief &= np.isfinite(post_all[key]).all(axis=1)
    for key in missing:
        notes.append(f"the estimates have no {'mu_max interval' if key in ('lo', 'hi') else key} posterior "
                     "columns: their figures are not computed")
    est_drives = list(dict.fromkeys(d_est))
    if "drive" not in ref.column_names:
        if len(est_drives) > 1:
            raise EvaluationError(f"{truth_path}: the truth has no column 'drive' but the estimates hold "
                                  f"{len(est_drives)} drives; give each truth row its drive")
        d_true = np.full(ref.num_rows, est_drives[0] if est_drives else "", dtype=object)
    scored = {}
    for drive in dict.fromkeys(d_true):
        rows = np.flatnonzero(d_true == drive)
        rows = rows[np.argsort(t_true[rows], kind="stable")]
        er = np.flatnonzero(d_est == drive)
        if len(er) == 0:
            notes.append(f"drive {drive!r}: no estimates; its {len(rows):,} truth samples are not scored")
            continue
        er = er[np.argsort(t_est[er], kind="stable")]
        er = er[belief[er]]  # a row without a belief (NaN probabilities) scores nothing
        k = np.searchsorted(t_est[er], t_true[rows], side="right") - 1
        ok = k >= 0
        if not ok.all():
            notes.append(f"drive {drive!r}: {int((~ok).sum()):,} truth samples before the first estimate are "
                         "not scored")
        late = int(np.count_nonzero(t_true[rows] > t_est[er[-1]] + STALE)) if len(er) else 0
        if late:
            notes.append(f"drive {drive!r}: {late:,} truth samples more than {STALE:g} s after the last estimate "
                         "are scored against it")
        pick = er[k[ok]]
        since = None
        if fo_all is not None:
            since = _since_observer(fo_all[d_est == drive], t_true[rows], dist_all[rows])[ok]
        scored[drive] = Scored(t_true[rows[ok]], {v: a[rows[ok]] for v, a in true_all.items()},
                               {key: a[pick] for key, a in post_all.items()}, unscored=int((~ok).sum()),
                               since_fo=since)
    for drive in est_drives:
        if drive not in scored and drive not in set(d_true):
            notes.append(f"drive {drive!r}: estimates without truth, not scored")
    if not scored:
        raise EvaluationError(f"{truth_path}: no drive of the truth has estimates in {est_path} "
                              f"(truth drives {sorted(set(d_true))[:5]}, estimate drives {est_drives[:5]})")
    per_drive = {d: figures([s], hold) for d, s in scored.items()}
    return Evaluation(per_drive, figures(list(scored.values()), hold), notes, scored, hold)


# --- output ---------------------------------------------------------------------------------------------

def _cell(x, pct=False, digits=3) -> str:
    if x is None:
        return "-"
    return f"{100 * x:.2f}%" if pct else f"{x:.{digits}f}"


def format_text(ev: Evaluation) -> str:
    rows = ev.rows()
    width = max(12, *(len(n) + 2 for n, _ in rows))
    blocks = [
        ("Table 7 (pavement leaving out true snow)",
         [("Acc(R)", "acc_R", True), ("Acc(W)", "acc_W", True), ("H(R)", "hellinger_R", False),
          ("H(W)", "hellinger_W", False)]),
        ("mu_max", [("W1(mu)", "wasserstein_mu", False), ("cov90", "coverage_mu90", True),
                    ("width90", "width_mu90", False), ("cov90 FO", "coverage_mu90_fo", True),
                    ("width90 FO", "width_mu90_fo", False), ("narrower", "narrowing_mu90_fo", True)]),
        ("calibration", [("ECE(R)", "ece_R", False), ("ECE(W)", "ece_W", False),
                         ("wrong>0.9 R", "confident_wrong_R", True), ("wrong>0.9 W", "confident_wrong_W", True)]),
    ]
    out = []
    for title, cols in blocks:
        out.append(title)
        out.append(f"{'drive':{width}}" + "".join(f"{h:>13}" for h, _, _ in cols))
        for name, fig in rows:
            out.append(f"{name:{width}}" + "".join(f"{_cell(fig[k], pct):>13}" for _, k, pct in cols))
        out.append("")
    out.append(f"detection (arg-max right for {ev.hold:g} s after a change of the truth)")
    out.append(f"{'drive':{width}}" + "".join(f"{h:>13}" for h in ("W changes", "W median s", "W max s",
                                                                    "R changes", "R median s", "R max s")))
    for name, fig in rows:
        cells = []
        for v in ("W", "R"):
            n = fig[f"changes_{v}"]
            cells += ["-" if n is None else f"{fig[f'detected_{v}']}/{n}",
                      _cell(fig[f"delay_{v}_median"], digits=2), _cell(fig[f"delay_{v}_max"], digits=2)]
        out.append(f"{name:{width}}" + "".join(f"{c:>13}" for c in cells))
    out.append("")
    out.append("samples: " + ", ".join(f"{name} {fig['samples']:,}" for name, fig in rows))
    out.extend(f"note: {n}" for n in ev.notes)
    return "\n".join(out) + "\n"
