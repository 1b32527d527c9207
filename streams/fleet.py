"""Fleet replay: event-log datasets in, a Parquet dataset partitioned by drive out, on every core.

Inputs are files, folders (Parquet or Arrow IPC datasets, hive-partitioned or
not) and globs, read through ``pyarrow.dataset``. A row's drive is its
``drive`` column (strings or integers, taken as text), else its ``drive=``
partition key, else the name of its file (a file of one drive).

The plan: one pass over the ``drive`` column finds the drives of every piece
of the input (a Parquet row group, or a whole Arrow IPC file); drives that
share a piece are read and replayed together (a unit), so that every piece is
read once whatever the order of the rows: a log sorted by drive is read a
drive at a time, a log whose drives are interleaved row by row is held in
memory once. Units run in ``jobs`` processes; each builds its model once.

The output folder holds ``drive=ID/part-0.parquet`` per drive (``ID``
percent-encoded, as hive partitioning reads it; the files leave the drive
column to the folder name). A drive is written into a hidden temporary
folder and renamed into place when complete, so a drive is there whole or not
at all; ``resume`` skips the drives already there, so a rerun after a crash
redoes only the missing ones. A drive's rows equal those of
:func:`streams.replay.replay_table` on that drive alone, whatever ``jobs``.
"""
from __future__ import annotations

import glob
import logging
import os
import shutil
import urllib.parse
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import multiprocessing
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.dataset as ds
import pyarrow.parquet as pq

from .files import OutputError, _alive, progress_bar
from .replay import LogError, Replayer, parquet_options

log = logging.getLogger(__name__)
FORMATS = {".parquet": "parquet", ".arrow": "ipc", ".feather": "ipc", ".ipc": "ipc"}
PART = "part-0.parquet"


@dataclass(frozen=True)
class Piece:
    """A Parquet row group (``row_group``) or a whole Arrow IPC file (``row_group`` None) of an input;
    ``drive`` is the drive of every row where the piece has no drive column."""

    path: str
    fmt: str
    row_group: int | None
    drive: str | None = None
    partition: tuple = ()
    rows: int = 0


@dataclass
class Unit:
    """Drives that share pieces, with those pieces in input order."""

    drives: list = field(default_factory=list)
    pieces: list = field(default_factory=list)


def expand(inputs) -> list[tuple[Path, Path | None]]:
    """Every data file of ``inputs`` (files, folders, globs) in order, with the folder it was found under
    (for its partition keys), or None."""
    out = []
    for item in inputs:
        item = str(item)
        matches = sorted(glob.glob(item, recursive=True)) if glob.has_magic(item) else [item]
        if not matches:
            raise LogError(f"{item}: no file matches")
        for m in matches:
            p = Path(m)
            if p.is_dir():
                files = sorted(f for f in p.rglob("*") if f.is_file() and f.suffix.lower() in FORMATS
                               and not any(part.startswith((".", "_")) for part in f.relative_to(p).parts))
                if not files:
                    raise LogError(f"{p}: a folder without Parquet or Arrow files")
                out += [(f, p) for f in files]
            elif p.is_file():
                if p.suffix.lower() not in FORMATS:
                    raise LogError(f"{p}: not a Parquet or Arrow file (by its name: {', '.join(FORMATS)})")
                out.append((p, None))
            else:
                raise LogError(f"{p}: no such file or folder")
    return out


def _partition_keys(path: Path, base: Path | None) -> dict:
    if base is None:
        return {}
    keys = {}
    for part in path.relative_to(base).parts[:-1]:
        if "=" in part:
            k, v = part.split("=", 1)
            keys[k] = urllib.parse.unquote(v)
    return keys


def _drive_column(table: pa.Table, where: str) -> pa.ChunkedArray:
    col = table.column("drive")
    kind = col.type.value_type if pa.types.is_dictionary(col.type) else col.type
    if not (pa.types.is_string(kind) or pa.types.is_large_string(kind) or pa.types.is_integer(kind)):
        raise LogError(f"{where}: column 'drive' has type {col.type}; it must be string or integer")
    if col.null_count:
        bad = int(np.flatnonzero(col.is_null().to_numpy(zero_copy_only=False))[0])
        raise LogError(f"{where}: row {bad}: column 'drive' is empty; give every row a drive id")
    return col.cast(pa.string())


def pieces(inputs) -> list[tuple[Piece, list]]:
    """Every piece of the inputs with the drives it holds (in order of first appearance)."""
    out = []
    for path, base in expand(inputs):
        fmt = FORMATS[path.suffix.lower()]
        keys = _partition_keys(path, base)
        try:
            if fmt == "parquet":
                pf = pq.ParquetFile(path)
                names = pf.schema_arrow.names
                groups = range(pf.num_row_groups)
            else:
                names = ds.dataset(path, format="ipc").schema.names
                groups = [None]
            for g in groups:
                if "drive" in names:
                    table = (pf.read_row_group(g, columns=["drive"]) if g is not None
                             else ds.dataset(path, format="ipc").to_table(columns=["drive"]))
                    drives = list(dict.fromkeys(_drive_column(table, f"{path}" + (
                        f" (row group {g})" if g is not None else "")).to_pylist()))
                    out.append((Piece(str(path), fmt, g, None, tuple(keys.items()), len(table)), drives))
                else:
                    drive = keys.get("drive", path.stem)
                    rows = pf.metadata.row_group(g).num_rows if g is not None else ds.dataset(
                        path, format="ipc").count_rows()
                    out.append((Piece(str(path), fmt, g, drive, tuple(keys.items()), rows), [drive]))
        except (pa.ArrowException, OSError) as err:
            raise LogError(f"{path}: not a Parquet or Arrow IPC file, or damaged ({str(err).splitlines()[0]})") \
                from None
    return out


def plan(found: list[tuple[Piece, list]]) -> list[Unit]:
    """Units: drives joined when they share a piece, in order of their first piece."""
    parent: dict = {}

    def root(d):
        while parent[d] != d:
            parent[d] = parent[parent[d]]
            d = parent[d]
        return d

    for _, drives in found:
        for d in drives:
            parent.setdefault(d, d)
        for d in drives[1:]:
            a, b = root(drives[0]), root(d)
            if a != b:
                parent[b] = a
    units: dict = {}
    for piece, drives in found:
        if not drives:
            continue
        u = units.setdefault(root(drives[0]), Unit())
        u.pieces.append(piece)
        for d in drives:
            if d not in u.drives:
                u.drives.append(d)
    return list(units.values())


def read_piece(piece: Piece) -> pa.Table:
    """A piece's rows, with its drive as a string column ``drive``."""
    if piece.fmt == "parquet":
        table = pq.ParquetFile(piece.path).read_row_group(piece.row_group)
    else:
        table = ds.dataset(piece.path, format="ipc").to_table()
    if piece.drive is not None:
        if "drive" in table.column_names:
            table = table.drop_columns(["drive"])
        table = table.append_column("drive", pa.array([piece.drive] * table.num_rows, pa.string()))
    else:
        table = table.set_column(table.column_names.index("drive"), "drive", _drive_column(table, piece.path))
    return table


def _rows_of(pieces_: list, drive: str) -> pa.Table | None:
    tables = [t.filter(pc.equal(t.column("drive"), drive)) for t in pieces_]
    tables = [t for t in tables if t.num_rows]
    if not tables:
        return None
    return pa.concat_tables(tables, promote_options="permissive")


def drive_folder(out: Path, drive: str) -> Path:
    return out / f"drive={urllib.parse.quote(drive, safe='')}"


def done_drives(out: Path) -> set:
    """The drives whose folder is complete in ``out``."""
    if not out.is_dir():
        return set()
    return {urllib.parse.unquote(p.name[len("drive="):]) for p in out.iterdir()
            if p.is_dir() and p.name.startswith("drive=") and (p / PART).is_file()}


def remove_stale(out: Path) -> None:
    """Temporary folders of drives left by processes that no longer run."""
    for p in out.iterdir() if out.is_dir() else ():
        if p.name.startswith(".drive=") and p.name.endswith(".tmp"):
            try:
                pid = int(p.name.rsplit(".", 2)[-2])
            except ValueError:
                continue
            if pid != os.getpid() and not _alive(pid):
                shutil.rmtree(p, ignore_errors=True)


def write_drive(out: Path, drive: str, table: pa.Table) -> None:
    """One drive's rows (without the drive column) as ``out/drive=ID/part-0.parquet``, whole or not at all."""
    final = drive_folder(out, drive)
    tmp = out / f".{final.name}.{os.getpid()}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        tmp.mkdir()
        body = table.drop_columns(["drive"])
        pq.write_table(body, tmp / PART, **parquet_options(body.schema))
        with open(tmp / PART, "rb") as fh:
            os.fsync(fh.fileno())
        if final.exists():  # a rerun without resume: the new rows replace the old
            old = out / f".{final.name}.{os.getpid()}.old.tmp"
            final.rename(old)
            tmp.rename(final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            tmp.rename(final)
    except OSError as err:
        shutil.rmtree(tmp, ignore_errors=True)
        raise OutputError(f"{final}: cannot be written ({err.strerror or err})") from None
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


_WORKER: dict = {}


def _init_worker(settings: dict) -> None:
    _WORKER["replayer"] = Replayer(**settings)


def run_unit(unit: Unit, bus_pieces: list, out: str, skip: frozenset, settings: dict | None = None) -> list:
    """Replay a unit's drives (except ``skip``) and write each; returns (drive, rows, events) per drive."""
    replayer = _WORKER.get("replayer") if settings is None else Replayer(**settings)
    tables = [read_piece(p) for p in unit.pieces]
    buses = [read_piece(p) for p in bus_pieces]
    done = []
    for drive in unit.drives:
        if drive in skip:
            continue
        events = _rows_of(tables, drive)
        if events is None:
            continue
        bus = _rows_of(buses, drive) if buses else None
        est = replayer(events, bus=bus)
        write_drive(Path(out), drive, est)
        done.append((drive, est.num_rows, events.num_rows))
    return done


def replay_dataset(inputs, out, jobs: int | None = None, resume: bool = False, bus=None, progress: bool = True,
                   engine: str = "local", address: str | None = None, **settings) -> dict:
    """Replay every drive of ``inputs`` into the dataset folder ``out`` in ``jobs`` processes (default: every
    core), or on a Ray cluster (``engine="ray"``: the cluster at ``address``, or a local one of ``jobs``
    workers); ``settings`` as :class:`~streams.replay.Replayer`'s. Returns counts: drives, skipped, rows,
    events."""
    if engine not in ("local", "ray"):
        raise LogError(f"--engine must be local or ray, got {engine!r}")
    if address is not None and engine != "ray":
        raise LogError("--address is the Ray cluster's: give it with --engine ray")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise LogError(f"{out}: is a file; a dataset of many drives goes into a folder")
    if out.suffix and not out.exists():
        raise LogError(f"{out}: ends like a file; several inputs or a folder of them replay into a folder "
                       "(give -o a name without a suffix)")
    Replayer(**settings)  # the settings are checked before anything is read or written
    units = plan(pieces(inputs))
    bus_found = pieces(bus if isinstance(bus, (list, tuple)) else [bus]) if bus is not None else []
    out.mkdir(parents=True, exist_ok=True)
    remove_stale(out)
    skip = frozenset(done_drives(out)) if resume else frozenset()
    todo = [u for u in units if any(d not in skip for d in u.drives)]
    jobs = max(1, min(jobs or os.cpu_count() or 1, len(todo) or 1))
    counts = {"drives": 0, "skipped": sum(len(u.drives) for u in units) - sum(
        sum(d not in skip for d in u.drives) for u in todo), "rows": 0, "events": 0}
    n_drives = sum(len(u.drives) for u in todo)
    bar = progress_bar(sum(p.rows for u in todo for p in u.pieces), "events", progress, "replay")

    def bus_for(unit):
        drives = set(unit.drives)
        return [p for p, ds_ in bus_found if drives.intersection(ds_)]

    def tally(result):
        for _, rows, events in result:
            counts["drives"] += 1
            counts["rows"] += rows
            counts["events"] += events
        bar.set_postfix_str(f"{counts['drives']:,}/{n_drives:,} drives", refresh=False)
        bar.update(sum(events for _, _, events in result))

    with bar:
        if engine == "ray":
            _on_ray(todo, bus_for, str(out), skip, settings, jobs, address, tally)
        elif jobs == 1:
            for u in todo:
                tally(run_unit(u, bus_for(u), str(out), skip, settings))
        else:
            ctx = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(jobs, mp_context=ctx, initializer=_init_worker, initargs=(settings,)) as pool:
                futures = [pool.submit(run_unit, u, bus_for(u), str(out), skip) for u in todo]
                try:
                    for f in futures:
                        tally(f.result())
                except BaseException:
                    for f in futures:
                        f.cancel()
                    raise
    log.info("%s drives replayed into %s, %s already there", f"{counts['drives']:,}", out, f"{counts['skipped']:,}")
    return counts


def _ray_unit(unit: Unit, bus_pieces: list, out: str, skip: frozenset, settings: dict) -> list:
    """:func:`run_unit` in a Ray worker, its Replayer built once per worker process."""
    if _WORKER.get("settings") != settings:
        _init_worker(settings)
        _WORKER["settings"] = settings
    return run_unit(unit, bus_pieces, out, skip)


def _on_ray(todo: list, bus_for, out: str, skip: frozenset, settings: dict, jobs: int, address, tally) -> None:
    """The units as Ray tasks: on the cluster at ``address`` (its workers must see ``out``, a shared
    folder), or on a local cluster of ``jobs`` workers started (and stopped) here."""
    try:
        import ray
    except ImportError:
        from .plots import MissingExtra

        raise MissingExtra("--engine ray needs Ray: pip install 'roadbn[ray]'") from None
    started = not ray.is_initialized()
    if started:
        ray.init(address=address, num_cpus=None if address else jobs, include_dashboard=False,
                 log_to_driver=False, logging_level="ERROR")
    try:
        task = ray.remote(_ray_unit)
        pending = [task.remote(u, bus_for(u), out, skip, settings) for u in todo]
        while pending:
            ready, pending = ray.wait(pending, num_returns=1)
            tally(ray.get(ready[0]))
    finally:
        if started:
            ray.shutdown()
