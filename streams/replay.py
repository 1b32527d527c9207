"""Replay of logged drives: an event log (Parquet or Arrow IPC) in, an estimate table out.

The log is read in record batches and the estimates are written in batches,
so memory stays flat however long the log is. Each drive (the optional
``drive`` column) has its own :class:`~streams.filter.RoadFilter`; rows come
out in input order, one per input event (or, with ``every``, one per point
of a regular time grid per drive). A reading the filter cannot use (NaN, out
of range, beyond the reorder window) gets its row with status
``rejected: ...``. A file that is not Parquet or Arrow, a missing or
mistyped column, or an unknown sensor name stops the replay with a
:class:`LogError` naming the column or the row; the output file is then not
left behind.
"""
from __future__ import annotations

import math
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.ipc as ipc
import pyarrow.parquet as pq

from .files import temp_beside
from .filter import SENSORS, Posterior, Posteriors, RoadFilter, apply_event

STATES = {"R": ("asphalt", "concrete", "cobblestone"), "W": ("dry", "wet", "snow"),
          "T": ("1", "2", "3", "4"), "P": ("yes", "no")}
PROB_COLUMNS = ([f"p_R_{s}" for s in STATES["R"]] + [f"p_W_{s}" for s in STATES["W"]]
                + [f"p_T_{s}" for s in STATES["T"]] + [f"p_P_{s}" for s in STATES["P"]]
                + [f"p_mu_{i}" for i in range(1, 9)])
ESTIMATE_SCHEMA = pa.schema(
    [("drive", pa.string()), ("t", pa.float64()), ("sensor", pa.string()), ("status", pa.string())]
    + [(c, pa.float64()) for c in PROB_COLUMNS]
    + [("mu_mean", pa.float64()), ("mu_lo90", pa.float64()), ("mu_hi90", pa.float64()),
       ("log_evidence", pa.float64())])
#: Rows per batch read from a log, and per row group written to the estimate table.
IN_BATCH = 16384
OUT_ROWS = 16384


class LogError(ValueError):
    """An event log that cannot be replayed: the message names the column or row."""


# -- reading -------------------------------------------------------------------
def _open(path: Path):
    """(schema, number of rows or None, iterator of record batches)."""
    if not path.is_file():
        raise LogError(f"{path}: no such file")
    with path.open("rb") as fh:
        head = fh.read(8)
    try:
        if head[:4] == b"PAR1":
            pf = pq.ParquetFile(path)
            return pf.schema_arrow, pf.metadata.num_rows, _row_groups(pf)
        if head[:6] == b"ARROW1":
            reader = ipc.open_file(path)
            return reader.schema, None, (reader.get_batch(i) for i in range(reader.num_record_batches))
        reader = ipc.open_stream(path)
        return reader.schema, None, iter(reader)
    except (pa.ArrowInvalid, OSError) as err:
        raise LogError(f"{path}: not a Parquet or Arrow IPC file ({err})") from None


def _row_groups(pf: pq.ParquetFile):
    """The batches of a Parquet file, one row group read at a time (``iter_batches`` keeps growing
    native buffers over millions of rows; this stays flat)."""
    for i in range(pf.num_row_groups):
        yield from pf.read_row_group(i, use_threads=False).to_batches(max_chunksize=IN_BATCH)


def _check_schema(schema: pa.Schema, path: Path):
    def kind(name):
        return schema.field(name).type if name in schema.names else None

    for name in ("t", "sensor", "value"):
        if name not in schema.names:
            raise LogError(f"{path}: column '{name}' is missing (the log needs t, sensor, value; "
                           "drive and scores are optional)")
    t = kind("t")
    if not (pa.types.is_floating(t) or pa.types.is_integer(t) or pa.types.is_timestamp(t)):
        raise LogError(f"{path}: column 't' has type {t}; it must be float64 seconds or a timestamp")
    s = kind("sensor")
    if not (pa.types.is_string(s) or pa.types.is_large_string(s)
            or (pa.types.is_dictionary(s) and pa.types.is_string(s.value_type))):
        raise LogError(f"{path}: column 'sensor' has type {s}; it must be string or dictionary<string>")
    v = kind("value")
    if not (pa.types.is_floating(v) or pa.types.is_integer(v) or pa.types.is_null(v)):
        raise LogError(f"{path}: column 'value' has type {v}; it must be float64 (nullable)")
    sc = kind("scores")
    if sc is not None and not ((pa.types.is_list(sc) or pa.types.is_large_list(sc)
                                or pa.types.is_fixed_size_list(sc))
                               and (pa.types.is_floating(sc.value_type) or pa.types.is_null(sc.value_type))):
        raise LogError(f"{path}: column 'scores' has type {sc}; it must be list<float> (nullable)")
    d = kind("drive")
    if d is not None and not (pa.types.is_string(d) or pa.types.is_large_string(d)
                              or (pa.types.is_dictionary(d) and pa.types.is_string(d.value_type))):
        raise LogError(f"{path}: column 'drive' has type {d}; it must be string")


def _seconds(col: pa.Array) -> np.ndarray:
    if pa.types.is_timestamp(col.type):
        unit = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}[col.type.unit]
        return col.cast(pa.int64()).to_numpy(zero_copy_only=False).astype(np.float64) * unit
    return col.cast(pa.float64()).to_numpy(zero_copy_only=False)


def read_events(path) -> Iterator[tuple[int, list, np.ndarray, list, np.ndarray, list]]:
    """Batches of (first row number, drives, times, sensors, values, scores) from an event log."""
    path = Path(path)
    schema, _, batches = _open(path)
    _check_schema(schema, path)
    row = 0
    for batch in batches:
        n = batch.num_rows
        t_col = batch.column(batch.schema.get_field_index("t"))
        if t_col.null_count:
            bad = row + int(np.flatnonzero(t_col.is_null().to_numpy(zero_copy_only=False))[0])
            raise LogError(f"{path}: row {bad}: column 't' is empty")
        times = _seconds(t_col)
        sensors = batch.column(batch.schema.get_field_index("sensor")).cast(pa.string()).to_pylist()
        values = batch.column(batch.schema.get_field_index("value")).cast(pa.float64()) \
            .to_numpy(zero_copy_only=False)
        scores = (batch.column(batch.schema.get_field_index("scores")).to_pylist()
                  if "scores" in batch.schema.names else [None] * n)
        drives = (batch.column(batch.schema.get_field_index("drive")).cast(pa.string()).to_pylist()
                  if "drive" in batch.schema.names else [""] * n)
        for i, s in enumerate(sensors):
            if s not in SENSORS:
                raise LogError(f"{path}: row {row + i}: unknown sensor {s!r} in column 'sensor'; "
                               f"sensors are {', '.join(SENSORS)}")
        yield row, drives, times, sensors, values, scores
        row += n


# -- the estimate rows --------------------------------------------------------
def row_of(drive: str, sensor: str, post: Posterior) -> tuple:
    lo, hi = post.mu_interval(0.9)
    return (drive, post.t, sensor, post.status, *post.R, *post.W, *post.T, *post.P, *post.mu,
            post.mu_mean, lo, hi, post.log_evidence)


class _Writer:
    """Estimate rows, batched, to a temporary file renamed into place on success."""

    def __init__(self, out: Path):
        self.out = out
        suffix = out.suffix.lower()
        if suffix not in (".parquet", ".arrow", ".feather"):
            raise LogError(f"{out}: the output must end in .parquet or .arrow")
        if not out.parent.exists():
            raise LogError(f"{out}: the folder {out.parent} does not exist")
        self.tmp = temp_beside(out)
        self.writer = (pq.ParquetWriter(self.tmp, ESTIMATE_SCHEMA) if suffix == ".parquet"
                       else ipc.new_file(self.tmp, ESTIMATE_SCHEMA))
        self.rows: list = []      # single rows (the time grid), not yet a batch
        self.batches: list = []   # record batches not yet written
        self.pending = 0
        self.count = 0

    def add(self, row):
        self.rows.append(row)
        if len(self.rows) >= OUT_ROWS:
            self._batch_rows()

    def add_many(self, drive: str, sensors: list, posts: Posteriors):
        """The estimate rows of many events of one drive."""
        lo, hi = posts.mu_interval(0.9)
        n = len(posts)
        cols = [pa.array([drive] * n, pa.string()), pa.array(posts.t), pa.array(sensors, pa.string()),
                pa.array(posts.status, pa.string())]
        for block in (posts.R, posts.W, posts.T, posts.P, posts.mu):
            cols += [pa.array(block[:, j]) for j in range(block.shape[1])]
        cols += [pa.array(posts.mu_mean), pa.array(lo), pa.array(hi), pa.array(posts.log_evidence)]
        self._queue(pa.record_batch(cols, schema=ESTIMATE_SCHEMA))

    def _batch_rows(self):
        if self.rows:
            cols = list(zip(*self.rows))
            self.rows = []
            self._queue(pa.record_batch([pa.array(c, type=f.type) for c, f in zip(cols, ESTIMATE_SCHEMA)],
                                        schema=ESTIMATE_SCHEMA))

    def _queue(self, batch):
        self.batches.append(batch)
        self.pending += batch.num_rows
        if self.pending >= OUT_ROWS:
            self.flush()

    def flush(self):
        self._batch_rows()
        if self.batches:
            self.writer.write_table(pa.Table.from_batches(self.batches, schema=ESTIMATE_SCHEMA))
            self.count += self.pending
            self.batches, self.pending = [], 0

    def close(self, ok: bool):
        try:
            if ok:
                self.flush()
            self.writer.close()
        finally:
            if ok:
                self.tmp.replace(self.out)
            else:
                self.tmp.unlink(missing_ok=True)


class _Progress:
    """A progress line on a terminal (stderr), at most every half second."""

    def __init__(self, total: int | None, enabled: bool):
        self.total = total
        self.enabled = enabled and sys.stderr.isatty()
        self.last = 0.0

    def show(self, done: int, final: bool = False):
        if not self.enabled:
            return
        now = time.monotonic()
        if not final and now - self.last < 0.5:
            return
        self.last = now
        frac = f" {100 * done / self.total:5.1f} %" if self.total else ""
        sys.stderr.write(f"\rreplay: {done:,} events{frac}")
        if final:
            sys.stderr.write("\n")
        sys.stderr.flush()


def _runs(drives: list):
    """(drive, start, end) of each run of consecutive rows of one drive."""
    start = 0
    for i in range(1, len(drives) + 1):
        if i == len(drives) or drives[i] != drives[start]:
            yield drives[start] or "", start, i
            start = i


def replay(log, out, every: float | None = None, make_filter=RoadFilter, progress: bool = True) -> int:
    """Replay ``log`` into the estimate table ``out``; returns the number of rows written."""
    log, out = Path(log), Path(out)
    if every is not None and not every > 0:
        raise LogError(f"--every must be > 0 seconds, got {every!r}")
    _, total, _ = _open(log)
    writer = _Writer(out)
    bar = _Progress(total, progress)
    filters: dict[str, RoadFilter] = {}
    grid: dict[str, float] = {}
    ok = False
    try:
        done = 0
        for _, drives, times, sensors, values, scores in read_events(log):
            if every is None:
                for drive, lo, hi in _runs(drives):
                    f = filters.get(drive)
                    if f is None:
                        f = filters[drive] = make_filter()
                    writer.add_many(drive, sensors[lo:hi], f.update_many(
                        times[lo:hi], sensors[lo:hi], values[lo:hi].tolist(), scores[lo:hi]))
                done += len(times)
                bar.show(done)
                continue
            for drive, t, sensor, value, sc in zip(drives, times.tolist(), sensors, values.tolist(), scores):
                drive = drive or ""
                f = filters.get(drive)
                if f is None:
                    f = filters[drive] = make_filter()
                g = grid.setdefault(drive, t)
                while g <= t and math.isfinite(t):
                    if g >= f.latest:
                        writer.add(row_of(drive, "grid", f.predict(g)))
                    g += every
                grid[drive] = g
                apply_event(f, t, sensor, value, sc)
            done += len(times)
            bar.show(done)
        bar.show(done, final=True)
        ok = True
    finally:
        writer.close(ok)
    return writer.count
