"""Replay of logged drives: an event log (Parquet or Arrow IPC) in, an estimate table out.

The log is read in record batches and the estimates are written in batches,
so memory stays flat however long a drive is. Drives (the optional ``drive``
column) are replayed one after another, each with its own
:class:`~streams.filter.RoadFilter` on one shared model; the rows of a drive
come out together, in the drive's input order, one per input event (or, with
``every``, one per point of a regular time grid). A log whose drives are
interleaved row by row is grouped by drive first (the whole log is then held
in memory once).

Time order: every row holds the belief at its own time ``t`` given the log's
evidence up to ``t``, as if the log had been sorted by time. An event up to
the filter's reorder window late is put in its place (status ``reordered:
...``); an event older than the window before the latest event before it in
the log is rejected, as the streaming filter would reject it. For a log in
time order the rows equal those of ``RoadFilter.update`` fed event by event.

Errors: a file that is not Parquet or Arrow, cannot be read, or has a missing
or mistyped column, an unknown sensor name, or an empty ``drive`` stops the
replay with a :class:`LogError` naming the file and the column or row, before
anything is written; a reading the filter cannot use (NaN, out of range,
beyond the reorder window) gets its own row with status ``rejected: ...``.
The output appears whole or not at all (:mod:`streams.files`).
"""
from __future__ import annotations

import logging
import math
from collections.abc import Callable, Collection, Iterable, Iterator, Mapping, Sequence
from numbers import Real
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.ipc as ipc
import pyarrow.parquet as pq

from dbn.dynamic import MIN_LAG

from .bus import OBSERVER_RESET, SILENT
from .files import OutputError, check_output, commit, progress_bar, raise_if_interrupted, temp_beside
from .filter import SENSORS, RoadFilter, mu_intervals, mu_means
from .statuses import DEFERRED, STATUSES, Statuses

_log = logging.getLogger(__name__)

if TYPE_CHECKING:
    from .baseline import CameraOnly, StaticBaseline
    from .config import Config


class _NotInstalled:
    """An import finder that reports the modules ``names`` (and their submodules) as not installed."""

    def __init__(self, names: tuple[str, ...]):
        self.names = names

    def find_spec(self, name, path=None, target=None):
        if any(name == n or name.startswith(n + ".") for n in self.names):
            raise ModuleNotFoundError(f"{name} is left out while the replay process starts", name=name)
        return None


def lean_process() -> None:
    """Keeps two libraries that a replay does not need out of a process that is the replay's own: the
    ``roadbn replay`` program (with the local engine) and its pool's workers; not a Python program that
    calls roadbn, nor Ray's driver and workers, whose other work may need them.

    pyarrow imports pandas when it first converts data, to look for pandas types (30 MB of memory and
    0.16 s), and numba's first kernel imports scipy.linalg to offer BLAS to compiled code (16 MB and
    0.2 s). Each library asks once and keeps the answer for the process's life: pyarrow then treats
    no object as a pandas one, and numba's ``np.convolve`` and ``np.correlate`` take their loops
    without BLAS; roadbn uses neither. The modules are reported as not installed only while the two
    ask, so later imports of them work (the friction observer's kernels, with a bus table, import
    scipy.linalg for LAPACK). Does nothing for a library that has already asked."""
    import importlib
    import sys

    finder = _NotInstalled(("pandas", "scipy.linalg"))
    sys.meta_path.insert(0, finder)
    try:
        pa.scalar(None)  # pyarrow's question
        importlib.import_module("numba.np.arraymath")  # numba's (numba.np.linalg.ensure_blas)
    finally:
        sys.meta_path.remove(finder)


STATES = {"R": ("asphalt", "concrete", "cobblestone"), "W": ("dry", "wet", "snow"),
          "T": ("1", "2", "3", "4"), "P": ("yes", "no")}
PROB_COLUMNS = ([f"p_R_{s}" for s in STATES["R"]] + [f"p_W_{s}" for s in STATES["W"]]
                + [f"p_T_{s}" for s in STATES["T"]] + [f"p_P_{s}" for s in STATES["P"]]
                + [f"p_mu_{i}" for i in range(1, 9)])
MU_COLUMNS = ("mu_mean", "mu_lo90", "mu_hi90")
#: The estimate table's posterior columns (``--columns`` keeps some of them), and their groups.
VALUE_COLUMNS = (*PROB_COLUMNS, *MU_COLUMNS, "log_evidence")
COLUMN_GROUPS = {"R": PROB_COLUMNS[0:3], "W": PROB_COLUMNS[3:6], "T": PROB_COLUMNS[6:10], "P": PROB_COLUMNS[10:12],
                 "mu": PROB_COLUMNS[12:20], "mu_stats": MU_COLUMNS}
#: The rows' statuses are dictionary-encoded (:data:`STATUSES` order); ``detail`` says more.
STATUS_TYPE = pa.dictionary(pa.int8(), pa.string())
#: The estimate table's version, in its schema metadata with the roadbn version and the configuration's digest.
SCHEMA_VERSION = "2"


def estimate_schema(float32: bool = False, columns: Collection[str] | None = None) -> pa.Schema:
    """The estimate table's schema: ``drive``, ``t``, ``sensor``, ``status``, ``detail`` and the posterior
    columns ``columns`` (default all, :data:`VALUE_COLUMNS` order); ``float32`` stores the probabilities and
    mu_max's mean and interval as float32 (``log_evidence`` stays float64)."""
    keep = VALUE_COLUMNS if columns is None else columns
    real = pa.float32() if float32 else pa.float64()
    return pa.schema([("drive", pa.string()), ("t", pa.float64()), ("sensor", pa.string()), ("status", STATUS_TYPE),
                      ("detail", pa.string())]
                     + [(c, pa.float64() if c == "log_evidence" else real) for c in VALUE_COLUMNS if c in keep])


def parse_columns(spec: str | Iterable[str]) -> tuple[str, ...]:
    """``--columns``: names of posterior columns or groups (R, W, T, P, mu, mu_stats), comma-separated or a
    list; the columns in table order. Raises :class:`LogError` naming an unknown one."""
    items = spec.split(",") if isinstance(spec, str) else list(spec)
    for x in items:
        if not isinstance(x, str):
            raise LogError(f"--columns: {x!r} is not a column name; give names of posterior columns or groups")
    names = [x.strip() for x in items if x.strip()]
    if not names:
        raise LogError("--columns names no column; give posterior columns or groups "
                       f"({', '.join(COLUMN_GROUPS)})")
    keep = set()
    for name in names:
        if name in COLUMN_GROUPS:
            keep.update(COLUMN_GROUPS[name])
        elif name in VALUE_COLUMNS:
            keep.add(name)
        else:
            raise LogError(f"--columns: unknown column {name!r}; give posterior columns "
                           f"({', '.join(VALUE_COLUMNS[:3])}, ..., log_evidence) or groups ({', '.join(COLUMN_GROUPS)})")
    return tuple(c for c in VALUE_COLUMNS if c in keep)


def _detail_column(status: Statuses) -> pa.Array:
    """The ``detail`` column of rows' statuses, in bulk: the deferred frames' odometers written by
    :func:`_hundredths`, the other details (few: reasons and notes) as they are."""
    n = len(status)
    has = np.not_equal(status.detail, None)
    deferred = (status.code == DEFERRED) & ~has
    if not has.any() and not deferred.any():
        return pa.nulls(n, pa.string())
    texts = pa.array(status.detail[has].tolist(), pa.string())
    if deferred.any():
        odometers = pc.binary_join_element_wise("odometer ", _hundredths(status.due[deferred]), " m", "")
        texts = pa.concat_arrays([texts, odometers])
    at = np.full(n, -1, np.int64)  # each row's entry of texts (-1: no detail)
    at[has] = np.arange(int(np.count_nonzero(has)))
    at[deferred] = np.count_nonzero(has) + np.arange(int(np.count_nonzero(deferred)))
    return texts.take(pa.array(at, mask=at < 0))


def _hundredths(x: np.ndarray) -> pa.Array:
    """``f"{v:.2f}"`` of each v in ``x``, in bulk: as Python writes it (the binary value rounded to the
    nearest hundredth, an exact tie to even). Rounding x * 100 gives that wherever x * 100 is further
    than its rounding error from a half; the few that are not, and values beyond 2^40, are written
    one at a time."""
    a = np.abs(x)
    y = a * 100.0
    with np.errstate(invalid="ignore"):
        odd = ~(a < 2.0 ** 40) | (np.abs(y - np.floor(y) - 0.5) <= np.spacing(y))
    c = np.rint(np.where(odd, 0.0, y)).astype(np.int64)
    sign = pa.array(np.where(np.signbit(x), "-", ""))
    fraction = pc.utf8_lpad(pc.cast(pa.array(c % 100), pa.string()), 2, "0")
    out = pc.binary_join_element_wise(sign, pc.cast(pa.array(c // 100), pa.string()), ".", fraction, "")
    if odd.any():
        out = pc.replace_with_mask(out, pa.array(odd), pa.array([f"{v:.2f}" for v in x[odd].tolist()], pa.string()))
    return out


ESTIMATE_SCHEMA = estimate_schema()
OUTPUT_SUFFIXES = (".parquet", ".arrow", ".feather")
#: Rows per batch read from a log, and per row group written to the estimate table.
IN_BATCH = 16384
OUT_ROWS = 16384
#: The finest time grid (``every``), and the default longest pause that still gets grid rows.
MIN_EVERY = 1e-3
MAX_GAP = 60.0
#: Most grid points per call of the filter (memory stays bounded whatever the pauses).
GRID_PIECE = 1 << 20
#: The most events of one drive held back for late ones; past it the oldest are replayed and
#: an event older than them is rejected (only a log whose clock stands still gets there).
HOLDBACK_ROWS = 262144
#: Integer (or scaled) times: seconds per unit.
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}


class LogError(ValueError):
    """An event log that cannot be replayed: the message names the file and the column or row."""


# -- reading -------------------------------------------------------------------
def _open(path, columns: list | None = None):
    """(schema, number of rows or None, iterator of record batches of ``columns``, default all) of a file or
    a :class:`_Table`."""
    if isinstance(path, _Table):
        table = path.table.select([c for c in columns if c in path.table.column_names]) if columns else path.table
        return path.table.schema, table.num_rows, iter(table.to_batches(max_chunksize=IN_BATCH))
    if path.is_dir():
        raise LogError(f"{path}: is a folder, not an event log file")
    if not path.is_file():
        raise LogError(f"{path}: no such file")
    try:
        with path.open("rb") as fh:
            head = fh.read(8)
        if head[:4] == b"PAR1":
            pf = pq.ParquetFile(path)
            return pf.schema_arrow, pf.metadata.num_rows, _row_groups(pf, columns)
        if head[:6] == b"ARROW1":
            reader = ipc.open_file(path)
            batches = (reader.get_batch(i) for i in range(reader.num_record_batches))
        else:
            reader = ipc.open_stream(path)
            batches = iter(reader)
        return reader.schema, None, (b.select(columns) for b in batches) if columns else batches
    except (pa.ArrowException, OSError) as err:
        raise LogError(f"{path}: not a Parquet or Arrow IPC file, or its footer is damaged "
                       f"({_first_line(err)})") from None


def _first_line(err: BaseException) -> str:
    text = str(err).strip().splitlines()
    return text[0] if text else type(err).__name__


def _row_groups(pf: pq.ParquetFile, columns: list | None):
    """The batches of a Parquet file, one row group read at a time (``iter_batches`` keeps growing
    native buffers over millions of rows; this stays flat)."""
    for i in range(pf.num_row_groups):
        yield from pf.read_row_group(i, columns=columns, use_threads=False).to_batches(max_chunksize=IN_BATCH)


def _batches(path: Path, batches) -> Iterator[tuple[int, pa.RecordBatch]]:
    """(first row number, batch), turning a damaged page or a cut stream into a :class:`LogError`."""
    row = 0
    while True:
        try:
            batch = next(batches)
        except StopIteration:
            return
        except (pa.ArrowException, OSError) as err:
            raise LogError(f"{path}: the rows from {row} on cannot be read; the file is damaged "
                           f"({_first_line(err)})") from None
        yield row, batch
        row += batch.num_rows


def read_table(path: str | Path) -> pa.Table:
    """A whole Parquet or Arrow IPC file as a table; :class:`LogError` naming the file when it cannot be read."""
    path = Path(path)
    schema, _, raw = _open(path)
    return pa.Table.from_batches([b for _, b in _batches(path, raw)], schema=schema)


def _is_string(kind) -> bool:
    return (pa.types.is_string(kind) or pa.types.is_large_string(kind)
            or (pa.types.is_dictionary(kind) and pa.types.is_string(kind.value_type)))


def _check_schema(schema: pa.Schema, path: Path, time_unit: str | None):
    def kind(name):
        return schema.field(name).type if name in schema.names else None

    for name in ("t", "sensor", "value"):
        if name not in schema.names:
            raise LogError(f"{path}: column '{name}' is missing (the log needs t, sensor, value; "
                           "drive and scores are optional)")
    t = kind("t")
    if pa.types.is_timestamp(t):
        if time_unit is not None:
            raise LogError(f"{path}: column 't' is a timestamp ({t.unit}); --time-unit is for numeric times")
    elif pa.types.is_integer(t):
        if time_unit is None:
            raise LogError(f"{path}: column 't' holds integers ({t}); say their unit with --time-unit "
                           f"({', '.join(TIME_UNITS)}), or store float64 seconds or a timestamp")
    elif not pa.types.is_floating(t):
        raise LogError(f"{path}: column 't' has type {t}; it must be float64 seconds, a timestamp, "
                       "or integers with --time-unit")
    if not _is_string(kind("sensor")):
        raise LogError(f"{path}: column 'sensor' has type {kind('sensor')}; it must be string or "
                       "dictionary<string>")
    v = kind("value")
    if not (pa.types.is_floating(v) or pa.types.is_integer(v) or pa.types.is_null(v)):
        raise LogError(f"{path}: column 'value' has type {v}; it must be float64 (nullable)")
    sc = kind("scores")
    if sc is not None and not ((pa.types.is_list(sc) or pa.types.is_large_list(sc)
                                or pa.types.is_fixed_size_list(sc))
                               and (pa.types.is_floating(sc.value_type) or pa.types.is_integer(sc.value_type)
                                    or pa.types.is_null(sc.value_type))):
        raise LogError(f"{path}: column 'scores' has type {sc}; it must be list<float> (nullable)")
    d = kind("drive")
    if d is not None and pa.types.is_dictionary(d):
        d = d.value_type
    if d is not None and not (_is_string(d) or pa.types.is_integer(d)):
        raise LogError(f"{path}: column 'drive' has type {d}; it must be string or integer")


def _seconds(col: pa.Array, time_unit: str | None) -> np.ndarray:
    """Times as float64 seconds (null as NaN); integers in ``time_unit``, split so that no precision
    is lost before the conversion to float."""
    if pa.types.is_timestamp(col.type):
        per = {"s": 1, "ms": 10 ** 3, "us": 10 ** 6, "ns": 10 ** 9}[col.type.unit]
        ints = col.cast(pa.int64())
    elif pa.types.is_integer(col.type):
        per = round(1.0 / TIME_UNITS[time_unit])
        ints = col.cast(pa.int64())
    else:
        return col.cast(pa.float64()).to_numpy(zero_copy_only=False) * TIME_UNITS[time_unit or "s"]
    x = ints.fill_null(0).to_numpy(zero_copy_only=False)
    whole, frac = np.divmod(x, per)
    out = whole.astype(np.float64) + frac.astype(np.float64) / per
    if ints.null_count:
        out[ints.is_null().to_numpy(zero_copy_only=False)] = math.nan
    return out


def _column(batch: pa.RecordBatch, name: str) -> pa.Array | None:
    i = batch.schema.get_field_index(name)
    return batch.column(i) if i >= 0 else None


def drive_column(col: pa.ChunkedArray | pa.Array, where: str | Path,
                 error: type[Exception] | None = None) -> pa.ChunkedArray:
    """A ``drive`` column (string, dictionary or integer ids) as strings; ``error`` (default
    :class:`LogError`) names ``where`` and the first empty row, or the wrong type."""
    error = error or LogError
    kind = col.type.value_type if pa.types.is_dictionary(col.type) else col.type
    if not (pa.types.is_string(kind) or pa.types.is_large_string(kind) or pa.types.is_integer(kind)):
        raise error(f"{where}: column 'drive' has type {col.type}; it must be string or integer")
    ids = col.cast(pa.string())
    bad = _empty_id(ids)
    if bad is not None:
        raise error(f"{where}: row {bad}: column 'drive' is empty; give every row a drive id")
    return ids


def _empty_id(ids: pa.ChunkedArray | pa.Array) -> int | None:
    """The first row of ids that is null, or None (the empty string is the id of a log without ids, as
    the estimate table writes it)."""
    if not ids.null_count:
        return None
    return int(np.flatnonzero(ids.is_null().to_numpy(zero_copy_only=False))[0])


def _drive_ids(path: Path, batch: pa.RecordBatch, row: int, as_list: bool = True) -> list | pa.Array:
    """A batch's drive ids as strings (a list, or ``as_list=False`` the Arrow array of a batch that has them)."""
    col = _column(batch, "drive")
    if col is None:
        return [""] * batch.num_rows
    ids = col.cast(pa.string())
    bad = _empty_id(ids)
    if bad is not None:
        raise LogError(f"{path}: row {row + bad}: column 'drive' is empty; give every row a drive id "
                       "(or leave the column out for a log of one drive)")
    return ids.to_pylist() if as_list else ids


def read_events(path: str | Path | pa.Table | _Table, time_unit: str | None = None,
                batches: Iterable[tuple[int, pa.RecordBatch, np.ndarray | None]] | None = None) -> Iterator[tuple]:
    """Batches of (first row number, drives, times, sensors, values, scores) from an event log: sensors as
    their indices in ``SENSORS`` (int8), scores None where the batch holds none.

    ``batches`` replaces the file's own, for a log grouped by drive: ``(row, record batch, the
    input row number of each of its rows)``, so that an error names the row of the file.
    """
    path = _source(path, "events")
    if batches is None:
        schema, _, raw = _open(path)
        _check_schema(schema, path, time_unit)
        batches = ((row, batch, None) for row, batch in _batches(path, raw))
    for row, batch, rows in batches:
        n = batch.num_rows
        times = _seconds(_column(batch, "t"), time_unit)
        names = _column(batch, "sensor").cast(pa.string())
        known = pc.fill_null(pc.is_in(names, value_set=_SENSOR_NAMES), False)
        if not pc.all(known).as_py():
            i = int(np.flatnonzero(~known.to_numpy(zero_copy_only=False))[0])
            raise LogError(f"{path}: row {row + i if rows is None else rows[i]}: unknown sensor "
                           f"{names[i].as_py()!r} in column 'sensor'; sensors are {', '.join(SENSORS)}")
        sensors = pc.index_in(names, value_set=_SENSOR_NAMES).to_numpy().astype(np.int8)
        values = _column(batch, "value").cast(pa.float64()).to_numpy(zero_copy_only=False)
        scores_col = _column(batch, "scores")
        scores = scores_col.to_pylist() if scores_col is not None and scores_col.null_count < n else None
        drives = _drive_ids(path, batch, row)
        yield row, drives, times, sensors, values, scores


def _grouped_batches(path: Path):
    """The log's batches with each drive's rows together, or None when they already are.

    The first pass reads only the ``drive`` column; only a log whose drives are interleaved is
    then read whole, and reordered by drive (a stable sort: each drive keeps its input order).
    """
    schema, _, raw = _open(path, columns=["drive"])
    if "drive" not in schema.names:
        return None
    codes: dict = {}
    parts = []
    finished: set = set()
    current = None
    interleaved = False
    for row, batch in _batches(path, raw):
        ids = _drive_ids(path, batch, row, as_list=False).dictionary_encode()
        known = np.array([codes.setdefault(d, len(codes)) for d in ids.dictionary.to_pylist()], np.int64)
        part = known[ids.indices.to_numpy(zero_copy_only=False)] if len(ids) else np.empty(0, np.int64)
        parts.append(part)
        if len(part) == 0:
            continue
        starts = np.concatenate([[0], np.flatnonzero(np.diff(part)) + 1])
        for code in part[starts]:
            if code == current:
                continue
            if code in finished:
                interleaved = True
            if current is not None:
                finished.add(current)
            current = code
    if not interleaved:
        return None
    order = np.argsort(np.concatenate(parts), kind="stable")
    _, _, raw = _open(path)
    table = pa.Table.from_batches([b for _, b in _batches(path, raw)], schema=schema).take(order)
    batches = table.to_batches(max_chunksize=IN_BATCH)
    starts = np.cumsum([0] + [b.num_rows for b in batches])
    return ((int(i), b, order[i:i + b.num_rows]) for i, b in zip(starts.tolist(), batches))


# -- one drive: events in, rows out -----------------------------------------------
class _DriveReplay:
    """One drive's events in arrival order in, its estimate rows out, each event at its place in time.

    Events wait (are held back) until no later event can still come before them: an event more
    than the reorder window older than the latest valid event is rejected, so once the latest is
    ``M``, everything placed before ``M - window`` is final. Final events are run in time order
    (ties in arrival order) through the filter, which then never has to rewind; their rows are
    written in arrival order. A refused reading, or one beyond the window, is placed at the latest
    valid time before it and carries the belief there.
    """

    def __init__(self, drive: str, f, every: float | None, max_gap: float, schema: pa.Schema = ESTIMATE_SCHEMA,
                 smooth: str | float | None = None):
        self.drive = drive
        self.schema = schema
        self.f = f
        # smoothing: every row is kept until the drive ends, then revised (RoadFilter.smoothed)
        self.smooth = smooth
        self.kept: list = []  # (t, sensors, status, num, steps) per piece
        if smooth is not None:
            if not hasattr(f, "record"):
                raise LogError(f"smoothing needs roadbn's dynamic filter, not {type(f).__name__}")
            f.record()
        self.window = float(getattr(f, "reorder_window", 0.0))
        self.every, self.max_gap = every, max_gap
        self.latest = -math.inf   # the latest valid event time so far
        self.floor = -math.inf    # everything placed before it has been run
        self.seq = 0              # arrival number of the next event
        # held back: place, arrival number, reading (or rejection text), came late
        self.h_place = np.empty(0)
        self.h_seq = np.empty(0, np.int64)
        self.h_reading = f.as_readings([])
        self.h_late = np.empty(0, bool)
        # rows run or waiting, in arrival order from arrival number self.emitted
        self.emitted = 0
        self.o_t = np.empty(0)
        self.o_sensor = np.empty(0, np.int8)  # indices in ROW_SENSORS
        self.o_status = Statuses.ok(0)
        self.o_row = np.empty(0, object)   # None: an ordinary row; False: no row; text: the row's status
        self.o_num = np.empty((0, 21))  # 20 probabilities, log-evidence
        self.o_step = np.empty(0, np.int64)  # when smoothing: the filter's recorded step behind the row
        self.o_done = np.empty(0, bool)
        # the time grid
        self.rejected = 0   # events refused (their rows, which a grid does not have, would say why)
        self.g0 = math.nan
        self.last_applied = -math.inf

    def parse(self, times: np.ndarray, sensors: np.ndarray, values: np.ndarray, scores: list):
        """The readings of events (the filter's ``parse_many``)."""
        return self.f.parse_many(times, sensors, values, scores)

    def push(self, times: np.ndarray, sensors: np.ndarray, readings, rows: list | None = None, last: bool = False
             ) -> list[pa.RecordBatch]:
        """Events in arrival order with their readings (:meth:`parse`); ``rows`` per event, None for an
        ordinary row, False for none (a step without evidence that writes nothing), or the text that
        replaces the row's status. ``last``: the drive has no more events, so they all wait for
        :meth:`finish` (one run through the filter for a short drive, not two)."""
        valid = readings.valid
        vt = np.where(valid, times, -math.inf)
        prev = np.maximum.accumulate(np.concatenate([[self.latest], vt]))
        self.latest = float(prev[-1])
        prev = prev[:-1]
        beyond = valid & ((times < prev - self.window) | (times < self.floor))
        for i in np.flatnonzero(beyond).tolist():
            if times[i] < prev[i] - self.window:
                readings.refuse(i, f"rejected: older than the reorder window ({prev[i] - times[i]:.3g} s "
                                   f"before the latest event; the window is {self.window:g} s)")
            else:
                readings.refuse(i, f"rejected: older than events already replayed (more than {HOLDBACK_ROWS:,} "
                                   "events waited for late ones)")
        applied = valid & ~beyond
        self.rejected += len(readings) - int(np.count_nonzero(applied))
        place = np.maximum(np.where(applied, times, prev), self.floor)
        n = len(readings)
        seq = np.arange(self.seq, self.seq + n)
        self.seq += n
        self.h_place = np.concatenate([self.h_place, place])
        self.h_seq = np.concatenate([self.h_seq, seq])
        self.h_reading = self.h_reading.join(readings)
        self.h_late = np.concatenate([self.h_late, applied & (times < prev)])
        if self.every is None:
            self.o_t = np.concatenate([self.o_t, times])
            self.o_sensor = np.concatenate([self.o_sensor, sensors])
            self.o_status = Statuses.concat([self.o_status, Statuses.ok(n)])
            given = np.full(n, None, object)
            if rows is not None:
                given[:] = rows
            self.o_row = np.concatenate([self.o_row, given])
            self.o_num = np.concatenate([self.o_num, np.empty((n, 21))])
            self.o_step = np.concatenate([self.o_step, np.full(n, -1, np.int64)])
            self.o_done = np.concatenate([self.o_done, np.zeros(n, bool)])
        if last:
            return []
        cut = self.latest - self.window
        if len(self.h_place) > HOLDBACK_ROWS:
            cut = max(cut, float(np.nextafter(self.h_place.max(), math.inf)))
        return self._run(cut)

    def finish(self) -> list[pa.RecordBatch]:
        out = self._run(math.inf)
        if self.every is not None and self.rejected:  # a grid row shows no rejection
            _log.warning("drive %r: %d of its events were rejected; the grid rows do not show them: replay "
                         "without --every gives each its row and reason", self.drive, self.rejected)
        if self.smooth is None:
            return out
        smoothed = self.f.smoothed(None if self.smooth == "drive" else self.smooth)
        batches = []
        for t, sensors, status, num, steps in self.kept:
            have = steps >= 0
            num[have, :20] = smoothed[steps[have]]
            batches.append(estimate_batch(self.drive, t, sensors, status, num, self.schema))
        self.kept = []
        return batches

    def _rows(self, t, sensors: list, status: list, num: np.ndarray, steps) -> list[pa.RecordBatch]:
        """Finished rows as a record batch, or kept for smoothing at :meth:`finish`."""
        if self.smooth is None:
            return [estimate_batch(self.drive, t, sensors, status, num, self.schema)]
        self.kept.append((np.asarray(t), sensors, status, num, steps))
        return []

    def _run(self, cut: float) -> list[pa.RecordBatch]:
        """Run every held event placed before ``cut``, in time order; return the rows now complete."""
        final = self.h_place < cut
        if not final.any():
            return []
        idx = np.flatnonzero(final)
        idx = idx[np.lexsort((self.h_seq[idx], self.h_place[idx]))]
        times = self.h_place[idx]
        readings = self.h_reading.take(idx)
        seq, late = self.h_seq[idx], self.h_late[idx]
        keep = np.flatnonzero(~final)
        self.h_reading = self.h_reading.take(keep)
        self.h_place, self.h_seq, self.h_late = self.h_place[keep], self.h_seq[keep], self.h_late[keep]
        previous, self.floor = self.floor, max(self.floor, cut)
        if self.every is not None:
            return self._run_grid(times, readings, previous, cut)
        posts = self.f.run_final(times, readings)
        pos = seq - self.emitted
        self.o_num[pos] = posts.block()
        if posts.step is not None:
            self.o_step[pos] = posts.step
        status = Statuses.of(posts.status)
        status.reordered(np.flatnonzero(late))
        given = self.o_row[pos]
        for k in np.flatnonzero(np.not_equal(given, None)).tolist():
            if isinstance(given[k], str):
                status[k] = given[k]
        self.o_status.put(pos, status)
        self.o_done[pos] = True
        return self._emit()

    def _emit(self) -> list[pa.RecordBatch]:
        """The rows whose earlier arrivals are all complete, as record batches."""
        pending = np.flatnonzero(~self.o_done)
        k = int(pending[0]) if pending.size else len(self.o_done)
        if k == 0:
            return []
        keep = np.flatnonzero(np.not_equal(self.o_row[:k], False))
        batches = self._rows(self.o_t[keep], self.o_sensor[keep], self.o_status[keep],
                             self.o_num[keep], self.o_step[keep]) if keep.size else []
        self.emitted += k
        self.o_t, self.o_num, self.o_step, self.o_done = self.o_t[k:], self.o_num[k:], self.o_step[k:], self.o_done[k:]
        self.o_sensor, self.o_status, self.o_row = self.o_sensor[k:], self.o_status[k:], self.o_row[k:]
        return batches

    def _run_grid(self, times: np.ndarray, readings, since: float, cut: float) -> list[pa.RecordBatch]:
        """The grid points in [since, cut) among the final events: a row every ``every`` seconds from the
        drive's first valid event, while the latest event is at most ``max_gap`` old, up to the drive's
        last event. Points come in pieces of at most ``GRID_PIECE``, so that memory stays bounded."""
        applied = np.unique(times[readings.valid])
        if applied.size and math.isnan(self.g0):
            self.g0 = float(applied[0])
        if math.isnan(self.g0):
            self.f.run_final(times, readings)
            return []
        starts = np.concatenate([[self.last_applied], applied]) if self.last_applied > -math.inf else applied
        if applied.size:
            self.last_applied = float(applied[-1])
        last_end = cut if cut < math.inf else float(np.nextafter(starts[-1], math.inf))
        ends = np.minimum(np.append(starts[1:], last_end), starts + self.max_gap)
        starts = np.maximum(starts, since)
        k_lo, k_hi = _grid_range(self.g0, self.every, starts), _grid_range(self.g0, self.every, ends)
        counts = np.maximum(k_hi - k_lo, 0)
        group = np.cumsum(counts) // GRID_PIECE
        out = []
        done = 0
        for g in np.unique(group).tolist():
            sel = np.flatnonzero(group == g)
            until = starts[sel[-1] + 1] if sel[-1] + 1 < len(starts) else math.inf
            upto = int(np.searchsorted(times, until, side="left"))
            grid = self.g0 + np.concatenate([np.arange(a, b) for a, b in zip(k_lo[sel], k_hi[sel]) if b > a]
                                            or [np.empty(0)]) * self.every
            out += self._grid_rows(times[done:upto], readings.take(slice(done, upto)), grid)
            done = upto
        if done < len(times):
            self.f.run_final(times[done:], readings.take(slice(done, None)))
        return out

    def _grid_rows(self, times: np.ndarray, readings, grid: np.ndarray) -> list[pa.RecordBatch]:
        """Events and grid points in time order through the filter (a point after the events at its
        time); the points' rows."""
        all_t = np.concatenate([times, grid])
        order = np.lexsort((np.arange(len(all_t)) >= len(times), all_t))
        steps = readings.join(readings.predicts(len(grid))).take(order)
        posts = self.f.run_final(all_t[order], steps)
        is_grid = order >= len(times)
        if not is_grid.any():
            return []
        num = posts.block()[is_grid]
        status = Statuses.of(posts.status)[is_grid]
        return self._rows(all_t[order][is_grid], np.full(len(status), _GRID, np.int8), status, num,
                          None if posts.step is None else posts.step[is_grid])


def _grid_range(g0: float, every: float, bound: np.ndarray) -> np.ndarray:
    """Per bound, the smallest k >= 0 with ``g0 + k every >= bound`` (exact in floating point)."""
    k = np.ceil((bound - g0) / every)
    k = np.where(g0 + (k - 1) * every >= bound, k - 1, k)
    k = np.where(g0 + k * every < bound, k + 1, k)
    return np.maximum(k, 0).astype(np.int64)




def estimate_batch(drive: str, t: Sequence[float] | np.ndarray, sensors: Sequence[str] | np.ndarray,
                   status: Statuses | Sequence[str], num: np.ndarray, schema: pa.Schema = ESTIMATE_SCHEMA
                   ) -> pa.RecordBatch:
    """Estimate rows as a record batch of ``schema`` (:func:`estimate_schema`): ``sensors`` holds the rows'
    sensor names or their indices in :data:`ROW_SENSORS` (an integer array), ``status`` the filter's
    statuses (:class:`~streams.statuses.Statuses` or their texts), ``num`` the 20 probabilities and the
    log-evidence."""
    n = len(sensors)
    status = Statuses.of(status)
    names = schema.names[5:]
    by_column = np.ascontiguousarray(num.T)  # one transposing copy: each column then contiguous
    values = dict(zip(PROB_COLUMNS, by_column[:20]))
    if any(c in names for c in MU_COLUMNS):
        mu = num[:, 12:20]
        values["mu_mean"] = mu_means(mu)
        values["mu_lo90"], values["mu_hi90"] = mu_intervals(mu, 0.9)
    values["log_evidence"] = by_column[20]
    cols = [pa.repeat(pa.scalar(drive, pa.string()), n), _numbers(t, np.float64),
            _ROW_SENSOR_NAMES.take(pa.array(sensors)) if isinstance(sensors, np.ndarray) and sensors.dtype.kind in "iu"
            else pa.array(np.asarray(sensors, object), pa.string()),
            pa.DictionaryArray.from_arrays(_numbers(status.code, np.int8), _STATUS_DICTIONARY),
            _detail_column(status)]
    for name, dtype in _value_dtypes(schema):
        cols.append(_numbers(values[name], dtype))
    return pa.record_batch(cols, schema=schema)


_ARROW_NUMBERS = {np.dtype(np.float64): pa.float64(), np.dtype(np.float32): pa.float32(), np.dtype(np.int8): pa.int8()}


def _numbers(x, dtype) -> pa.Array:
    """A number column as an Arrow array over the numpy buffer itself (``pa.array`` takes 7 times as long
    on a short batch's column, and imports pandas)."""
    x = np.ascontiguousarray(x, dtype=dtype)
    return pa.Array.from_buffers(_ARROW_NUMBERS[x.dtype], len(x), [None, pa.py_buffer(x)])


def _strings(values: Sequence[str]) -> pa.Array:
    """Python strings as an Arrow string array, built from its buffers: ``pa.array`` asks pyarrow whether
    pandas is installed, and that imports it (30 MB), which a module's import must not do
    (:func:`lean_process`)."""
    encoded = [v.encode() for v in values]
    offsets = np.cumsum([0] + [len(e) for e in encoded], dtype=np.int32)
    return pa.StringArray.from_buffers(len(encoded), pa.py_buffer(offsets), pa.py_buffer(b"".join(encoded)))


_STATUS_DICTIONARY = _strings(STATUSES)
_SENSOR_NAMES = _strings(SENSORS)
#: An estimate row's sensor: an event's, or a bus sample's without an estimate, or a grid point.
ROW_SENSORS = (*SENSORS, "bus", "grid")
_ROW_SENSOR_NAMES = _strings(ROW_SENSORS)
_GRID = ROW_SENSORS.index("grid")


_DTYPES: dict = {}  # id of a schema -> (the schema, its posterior columns' numpy types)


def _value_dtypes(schema: pa.Schema) -> list:
    """The posterior columns of ``schema`` with their numpy types, worked out once per schema (by identity:
    hashing a schema costs more than the conversion it saves)."""
    known = _DTYPES.get(id(schema))
    if known is None or known[0] is not schema:
        known = _DTYPES[id(schema)] = (schema, [(f.name, f.type.to_pandas_dtype()) for f in list(schema)[5:]])
    return known[1]


# -- writing -------------------------------------------------------------------
def parquet_options(schema: pa.Schema) -> dict:
    """How estimate tables are written to Parquet: zstd, the text columns dictionary-encoded, the time split
    into byte streams (its high bytes change slowly: a third of the plain size), the other numbers plain
    (split, they took twice the space: the rows of events without evidence repeat the belief before
    them, and zstd finds those repeats only in the plain bytes)."""
    numbers = {f.name for f in schema if pa.types.is_floating(f.type)}
    return dict(compression="zstd", use_byte_stream_split=[n for n in ("t",) if n in numbers],
                use_dictionary=[f.name for f in schema if f.name not in numbers])


class _Writer:
    """Estimate batches to a temporary file, renamed onto the output only when complete."""

    def __init__(self, out: Path, schema: pa.Schema):
        self.out, self.schema = out, schema
        self.tmp = temp_beside(out)
        try:
            self.writer = (pq.ParquetWriter(self.tmp, schema, **parquet_options(schema))
                           if out.suffix.lower() == ".parquet" else ipc.new_file(self.tmp, schema))
        except BaseException:
            self.tmp.unlink(missing_ok=True)
            raise
        self.batches: list = []
        self.pending = 0
        self.count = 0

    def write(self, batch: pa.RecordBatch) -> None:
        self.batches.append(batch)
        self.pending += batch.num_rows
        if self.pending >= OUT_ROWS:
            self.flush()

    def flush(self) -> None:
        if self.batches:
            self.writer.write_table(pa.Table.from_batches(self.batches, schema=self.schema))
            self.count += self.pending
            self.batches, self.pending = [], 0

    def close(self, ok: bool) -> None:
        """Finish the file and rename it onto the output (``ok``), or remove it."""
        try:
            if ok:
                self.flush()
            self.writer.close()
        except BaseException as err:
            self.tmp.unlink(missing_ok=True)
            if isinstance(err, OSError) and ok:
                raise OutputError(f"{self.out}: cannot be written ({err.strerror or err})") from None
            raise
        if ok:
            commit(self.tmp, self.out)
        else:
            self.tmp.unlink(missing_ok=True)


def _runs(drives: list):
    """(drive, start, end) of each run of consecutive rows of one drive."""
    ids = np.asarray(drives, object)
    bounds = [0, *(np.flatnonzero(ids[1:] != ids[:-1]) + 1).tolist(), len(ids)]
    for start, end in zip(bounds[:-1], bounds[1:]):
        if end > start:
            yield drives[start], start, end


class _BusRows:
    """The rows that one drive's bus samples add to its events, merged into them by time: a bus row
    goes before the first event later than it (by the running latest time of the events so far,
    so that a late event does not pull bus rows after it, and of the accepted samples so far, so
    that a rejected sample's wild time does not push the samples after it to the drive's end)."""

    def __init__(self, times: np.ndarray, sensors: list, readings: list):
        self.t, self.readings = times, readings
        self.sensors = np.array([ROW_SENSORS.index(s) for s in sensors], np.int8)  # indices in ROW_SENSORS
        rejected = np.array([isinstance(r, str) and r is not OBSERVER_RESET for r in readings], bool)
        self.order_t = np.where(rejected, -math.inf, times)
        self.k = 0
        self.latest = -math.inf

    def merge(self, times: np.ndarray, sensors: np.ndarray, readings, f
              ) -> tuple[np.ndarray, np.ndarray, object, list | None]:
        """The events of a batch (times, sensors, parsed readings) with the bus rows due before them, and
        the ``rows`` list of ``_DriveReplay.push``; the drive's filter ``f`` reads an observer estimate as an
        event. Only valid events count for the running latest time, as in ``push``."""
        valid_t = np.where(readings.valid, times, -math.inf)
        prefix = np.fmax.accumulate(np.concatenate([[self.latest], valid_t]))[1:]
        self.latest = float(prefix[-1]) if len(prefix) else self.latest
        # before the first event later than the row (bus rows keep their order: by their running latest time)
        rest = np.fmax.accumulate(np.concatenate([[-math.inf], self.order_t[self.k:]]))[1:]
        pos = np.searchsorted(prefix, rest, side="right")
        n_bus = int(np.searchsorted(pos, len(times), side="left"))  # rows due within this batch
        return self._merged(times, sensors, readings, pos[:n_bus], f)

    def rest(self, f) -> tuple[np.ndarray, np.ndarray, object, list | None]:
        pos = np.zeros(len(self.t) - self.k, np.int64)
        return self._merged(np.empty(0), np.empty(0, np.int8), f.as_readings([]), pos, f)

    def _merged(self, times, sensors, readings, pos, f):
        n, m = len(times), len(pos)
        if m == 0:
            return times, sensors, readings, None
        k = self.k
        self.k += m
        order = np.argsort(np.concatenate([np.arange(n, dtype=np.float64), pos - 0.5]), kind="stable").tolist()
        bus_readings, bus_rows = [], []
        for t, r in zip(self.t[k:k + m].tolist(), self.readings[k:k + m]):
            if isinstance(r, float):     # an estimate: a friction_observer event
                bus_readings.append(f.parse(t, "friction_observer", r))
                bus_rows.append(None)
            elif r is OBSERVER_RESET or r is SILENT:
                bus_readings.append(HOLD)
                bus_rows.append(OBSERVER_RESET if r is OBSERVER_RESET else False)
            else:                        # the text of a rejected sample
                bus_readings.append(r)
                bus_rows.append(None)
        rows = [None] * n + bus_rows
        return (np.concatenate([times, self.t[k:k + m]])[order],
                np.concatenate([sensors, self.sensors[k:k + m]])[order],
                readings.join(f.as_readings(bus_readings)).take(order), [rows[i] for i in order])


HOLD = ("hold", None, None)  # a bus sample without an estimate: no evidence, no step


def read_bus(path: str | Path | pa.Table | _Table, config: Config, time_unit: str | None = None) -> dict:
    """A bus table (``streams.bus``) by drive: drive id -> :class:`~streams.bus.DriveBus` ('' without
    a drive column). Raises :class:`LogError` naming the file and the column."""
    from .bus import DriveBus, bus_speed, bus_values, check_bus_schema

    path = _source(path, "bus")
    schema, _, raw = _open(path)
    check_bus_schema(schema, path, LogError)
    t_kind = schema.field("t").type
    if pa.types.is_integer(t_kind) and time_unit is None:
        raise LogError(f"{path}: bus column 't' holds integers ({t_kind}); say their unit with --time-unit")
    if not (pa.types.is_floating(t_kind) or pa.types.is_integer(t_kind) or pa.types.is_timestamp(t_kind)):
        raise LogError(f"{path}: bus column 't' has type {t_kind}; it must be float64 seconds or a timestamp")
    if "drive" in schema.names and not (_is_string(schema.field("drive").type)
                                        or pa.types.is_integer(schema.field("drive").type)):
        raise LogError(f"{path}: bus column 'drive' has type {schema.field('drive').type}; it must be string or "
                       "integer")
    batches = [b for _, b in _batches(path, raw)]
    table = pa.Table.from_batches(batches, schema=schema)
    drives = np.array(_drive_ids(path, table.combine_chunks().to_batches()[0], 0) if table.num_rows
                      and "drive" in schema.names else [""] * table.num_rows, dtype=object)
    t = _seconds(table.column("t").combine_chunks(), time_unit) if table.num_rows else np.empty(0)
    values, speed = bus_values(table, config), bus_speed(table)
    out = {}
    for d in dict.fromkeys(drives.tolist()):
        rows = np.flatnonzero(drives == d)
        out[d] = DriveBus(rows, t[rows], values[rows], speed[rows],
                          None if "steering" in schema.names else config.vehicle.steering_ratio)
    return out


class _Table:
    """An event log or bus table in memory, named in messages as a file would be."""

    def __init__(self, table: pa.Table, name: str):
        self.table, self.name = table, name

    def __str__(self):
        return self.name


def _source(x, name: str):
    return _Table(x, name) if isinstance(x, pa.Table) else (x if isinstance(x, _Table) else Path(x))


def _number(x) -> bool:
    """A real number, numpy's included, but not a bool."""
    return isinstance(x, Real) and not isinstance(x, (bool, np.bool_))


def _check_args(every, max_gap, time_unit, bus_time_unit, smooth=None) -> None:
    if not (smooth is None or (isinstance(smooth, str) and smooth == "drive")
            or (_number(smooth) and MIN_LAG <= smooth < math.inf)):
        raise LogError(f"--smooth must be 'drive' or a lag of at least {MIN_LAG:g} seconds, got {smooth!r}")
    if every is not None and not (_number(every) and MIN_EVERY <= every < math.inf):
        raise LogError(f"--every must be at least {MIN_EVERY:g} seconds and finite, got {every!r}")
    if not (_number(max_gap) and 0 < max_gap < math.inf):
        raise LogError(f"--max-gap must be > 0 seconds and finite, got {max_gap!r}")
    for name, unit in (("--time-unit", time_unit), ("--bus-time-unit", bus_time_unit)):
        if unit is not None and unit not in TIME_UNITS:
            raise LogError(f"{name} must be one of {', '.join(TIME_UNITS)}, got {unit!r}")
    if every is not None and max_gap / every > GRID_PIECE:
        raise LogError(f"--max-gap / --every must be at most {GRID_PIECE:,} grid points per pause, "
                       f"got {max_gap:g} / {every:g}")


def _settings(config, float32: bool, columns, smooth=None, every=None, max_gap=MAX_GAP):
    """The resolved configuration and the output schema (with roadbn's version, the configuration's
    digest, the smoothing and the rows (one per event, or a grid) in its metadata)."""
    from . import __version__
    from .config import ConfigError, load_config

    try:
        cfg = load_config(config)
    except ConfigError as err:
        raise LogError(str(err)) from None
    keep = None if columns is None else parse_columns(columns)
    schema = estimate_schema(float32, keep).with_metadata({
        "roadbn.version": __version__, "roadbn.schema": SCHEMA_VERSION, "roadbn.config": cfg.digest(),
        "roadbn.smooth": "none" if smooth is None else "drive" if smooth == "drive" else f"lag {smooth:g} s",
        "roadbn.rows": "events" if every is None else f"every {every:g} s, max gap {max_gap:g} s"})
    return cfg, schema


def _estimates(log, bus, cfg, schema, make_filter, every, max_gap, time_unit, bus_time_unit, shown=None,
               smooth=None, started=None):
    """The estimate batches of the event log ``log`` (a path or :class:`_Table`), drive by drive, with the
    friction observer on the bus table ``bus`` (or None); ``shown(events done)`` follows the progress,
    ``started(drive, its filter)`` is called as each drive begins."""
    from .bus import observe
    from .filter import MAX_TIME

    schema_in, _, _ = _open(log)
    _check_schema(schema_in, log, time_unit)
    buses = read_bus(bus, cfg, bus_time_unit or time_unit) if bus is not None else {}
    if make_filter is None:
        def make_filter():
            return RoadFilter(config=cfg)

    unnamed = "" in buses   # a bus table without drive ids serves a log of one drive

    def bus_rows(d):
        key = d if d in buses else ("" if "" in buses else None)
        if key is None and d == "" and buses:
            if len(buses) > 1:
                raise LogError(f"{log}: the log has no 'drive' column, but the bus table {bus} holds "
                               f"{len(buses)} drives; give the log its drive ids")
            key = next(iter(buses))  # a log without drive ids and a bus table of one drive
        if key is None:
            if unnamed and d != "":
                raise LogError(f"{bus}: the bus table has no 'drive' column, but the log has more than "
                               "one drive; give the bus rows their drive ids")
            return None
        return _BusRows(*observe(buses.pop(key), cfg.friction_observer(), MAX_TIME))

    drive = rows = None
    done = 0
    observed = 0   # drives of the log that the bus table has samples of

    def finish():
        if rows is not None:
            yield from drive.push(*rows.rest(drive.f))
        yield from drive.finish()

    for _, drives, times, sensors, values, scores in read_events(log, time_unit, _grouped_batches(log)):
        for d, lo, hi in _runs(drives):
            if d != (drive.drive if drive else None):
                if drive is not None:
                    yield from finish()
                drive = _DriveReplay(d, make_filter(), every, max_gap, schema, smooth)
                if started is not None:
                    started(d, drive.f)
                rows = bus_rows(d)
                observed += rows is not None
            t, s = times[lo:hi], sensors[lo:hi]
            readings = drive.parse(t, s, values[lo:hi], None if scores is None else scores[lo:hi])
            # a drive's rows are together: one that another follows in the batch has ended
            yield from drive.push(*(rows.merge(t, s, readings, drive.f) if rows is not None
                                    else (t, s, readings)), last=hi < len(times))
        done += len(times)
        raise_if_interrupted()
        if shown is not None:
            shown(done)
    if drive is not None:
        yield from finish()
    unmatched_bus(buses, observed or drive is None, bus, f"the log {log}")


def unmatched_bus(drives, matched: bool, bus, events: str) -> None:
    """Drives with bus samples but no events are not replayed: a warning names them, and where no drive of
    the bus table (``bus``) is one of ``events`` (``matched`` false), it is refused as another drive's."""
    names = sorted(drives)
    if not names:
        return
    if not matched:
        raise LogError(f"{bus}: none of the bus table's drives ({', '.join(names[:3])}) is a drive of {events}; "
                       "give the bus rows the events' drive ids")
    _log.warning("bus samples of %d drive(s) without events are not replayed: %s", len(names), ", ".join(names[:5]))


def replay_table(events: pa.Table, config: str | Path | Mapping[str, object] | Config | None = None,
                 every: float | None = None, bus: pa.Table | None = None,
                 max_gap: float = MAX_GAP, time_unit: str | None = None, bus_time_unit: str | None = None,
                 float32: bool = False, columns: str | Iterable[str] | None = None,
                 make_filter: Callable[[], RoadFilter | StaticBaseline | CameraOnly] | None = None,
                 smooth: str | float | None = None) -> pa.Table:
    """The estimate table of an event log in memory: one drive or many in, their rows out, exactly the rows
    :func:`replay` writes for the same log in a file. No files are touched; every argument but
    ``make_filter`` pickles, and the model is built once per process (cached by the configuration), so
    that any engine (local processes, Ray, Spark's ``applyInArrow``) can call it on a drive or a group of
    drives. Raises :class:`LogError` for a bad log or argument."""
    return Replayer(config, every, max_gap, time_unit, bus_time_unit, float32, columns, smooth)(
        events, bus, make_filter)


class Replayer:
    """:func:`replay_table` with its settings bound, built once per worker and called per table:
    ``Replayer(config="car.toml", float32=True)(events, bus=None)``."""

    def __init__(self, config=None, every: float | None = None, max_gap: float = MAX_GAP,
                 time_unit: str | None = None, bus_time_unit: str | None = None, float32: bool = False,
                 columns=None, smooth: str | float | None = None):
        _check_args(every, max_gap, time_unit, bus_time_unit, smooth)
        self.config, self.schema = _settings(config, float32, columns, smooth, every, max_gap)  # once
        self.every, self.max_gap, self.time_unit, self.bus_time_unit = every, max_gap, time_unit, bus_time_unit
        self.smooth = smooth

    def __call__(self, events: pa.Table, bus: pa.Table | None = None,
                 make_filter: Callable[[], RoadFilter | StaticBaseline | CameraOnly] | None = None) -> pa.Table:
        events, bus = _in_memory(events, "events"), None if bus is None else _in_memory(bus, "bus")
        batches = list(_estimates(_Table(events, "events"), None if bus is None else _Table(bus, "bus"),
                                  self.config, self.schema, make_filter, self.every, self.max_gap, self.time_unit,
                                  self.bus_time_unit, smooth=self.smooth))
        return pa.Table.from_batches(batches, schema=self.schema)


def _in_memory(table, name: str) -> pa.Table:
    """An in-memory table (a RecordBatch becomes one); ``LogError`` for anything else, a path included."""
    if isinstance(table, pa.RecordBatch):
        return pa.Table.from_batches([table])
    if not isinstance(table, pa.Table):
        raise LogError(f"{name} must be a pyarrow.Table or RecordBatch, got {type(table).__name__}"
                       + (" (for files, use streams.replay)" if isinstance(table, (str, Path)) else ""))
    return table


def replay(log: str | Path, out: str | Path, every: float | None = None,
           make_filter: Callable[[], RoadFilter | StaticBaseline | CameraOnly] | None = None, progress: bool = True,
           time_unit: str | None = None, max_gap: float = MAX_GAP, bus: str | Path | None = None,
           config: str | Path | Mapping[str, object] | Config | None = None,
           bus_time_unit: str | None = None, float32: bool = False, columns: str | Iterable[str] | None = None,
           smooth: str | float | None = None) -> int:
    """Replay ``log`` into the estimate table ``out``; returns the number of rows written.

    ``config`` is the car's configuration (``streams.config``: a TOML path, a mapping or a
    Config). ``make_filter()`` makes each drive's filter (default: a :class:`RoadFilter` of
    ``config``, the model and reading models shared by every drive). ``bus`` is a bus table
    (``streams.bus``): the configured car's friction observer runs on each drive's samples,
    one observer per drive, and its estimates enter as ``friction_observer`` rows; rejected
    samples get rows of sensor ``bus``. ``every`` (seconds, at least ``MIN_EVERY``) writes a
    time grid per drive instead of a row per event: from the drive's first valid event to its
    last, skipping pauses of more than ``max_gap`` seconds without events. ``time_unit`` gives
    the unit of numeric times (required for integer ones), ``bus_time_unit`` that of the bus
    table's (default: ``time_unit``). ``float32`` and ``columns`` as in :func:`estimate_schema`.
    ``smooth`` revises every row with the readings after it: ``"drive"`` with the whole drive's
    (offline), a number of seconds with at least that much and under twice that much look-ahead;
    a drive's rows are then written when the drive ends, and ``log_evidence`` stays the filter's.
    Raises :class:`LogError` for a bad log or argument and :class:`~streams.files.OutputError`
    for an output that cannot be written, both before anything is written when they can be
    known then.
    """
    log = Path(log)
    _check_args(every, max_gap, time_unit, bus_time_unit, smooth)
    cfg, schema = _settings(config, float32, columns, smooth, every, max_gap)
    inputs = [log] + ([Path(bus)] if bus is not None else [])
    out = check_output(out, OUTPUT_SUFFIXES, inputs=inputs)
    writer = _Writer(out, schema)  # the output's folder is known to take a file before any input is read
    ok = False
    try:
        _, total, _ = _open(log)
        with progress_bar(total, "events", progress, "replay") as bar:
            def shown(done):
                bar.update(done - bar.n)

            for batch in _estimates(log, bus, cfg, schema, make_filter, every, max_gap, time_unit, bus_time_unit,
                                    shown, smooth):
                writer.write(batch)
        ok = True
    except OSError as err:
        raise OutputError(f"{out}: cannot be written ({err.strerror or err})") from None
    finally:
        writer.close(ok)
    return writer.count
