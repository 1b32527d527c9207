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
from collections.abc import Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path

import multiprocessing
import numpy as np
import pyarrow as pa
import pyarrow.ipc as ipc
import pyarrow.parquet as pq

from .bus import check_bus_schema
from .files import OutputError, _alive, progress_bar
from .replay import LogError, Replayer, _check_schema, drive_column, lean_process, parquet_options, unmatched_bus

log = logging.getLogger(__name__)
FORMATS = {".parquet": "parquet", ".arrow": "ipc", ".feather": "ipc", ".ipc": "ipc"}
PART = "part-0.parquet"


@dataclass(frozen=True)
class Piece:
    """A Parquet row group (``row_group``) or a whole Arrow IPC file (``row_group`` None) of an input, of
    ``rows`` rows; ``drive`` is the drive of every row where the piece has no drive column."""

    path: str
    fmt: str
    row_group: int | None
    drive: str | None = None
    rows: int = 0


@dataclass
class Unit:
    """Drives that share pieces, with those pieces in input order."""

    drives: list = field(default_factory=list)
    pieces: list = field(default_factory=list)


def expand(inputs: Iterable[str | Path]) -> list[Path]:
    """Every data file of ``inputs`` (files, folders, globs) in order, each once, as absolute paths."""
    out, seen = [], set()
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
            elif p.is_file():
                if p.suffix.lower() not in FORMATS:
                    raise LogError(f"{p}: not a Parquet or Arrow file (by its name: {', '.join(FORMATS)})")
                files = [p]
            else:
                raise LogError(f"{p}: no such file or folder")
            for f in files:
                f = f.resolve()
                if f not in seen:  # a file named twice (a folder and a glob) is read once
                    seen.add(f)
                    out.append(f)
    return out


def _drive_key(path: Path) -> str | None:
    """The drive of a file in a hive partition folder ``drive=ID`` (the innermost), or None."""
    for part in reversed(path.parts[:-1]):
        if part.startswith("drive="):
            return urllib.parse.unquote(part[len("drive="):])
    return None


def _drive_column(table: pa.Table, where: str) -> pa.ChunkedArray:
    return drive_column(table.column("drive"), where)


def pieces(inputs: Iterable[str | Path], check=None) -> list[tuple[Piece, list]]:
    """Every piece of the inputs with the drives it holds (in order of first appearance). A file without
    a drive column or a ``drive=`` folder is one drive named after the file; two such files of one name
    are refused (their rows would be taken for one drive). ``check(schema, path)`` checks each file's
    columns before any is replayed."""
    out, named = [], {}
    for path in expand(inputs):
        fmt = FORMATS[path.suffix.lower()]
        try:
            if fmt == "parquet":
                pf = pq.ParquetFile(path)
                schema = pf.schema_arrow
                groups = range(pf.num_row_groups)
            else:
                whole = _read_ipc(path)
                schema = whole.schema
                groups = [None]
            names = schema.names
            if check is not None:
                check(schema, path)
            for g in groups:
                if "drive" in names:
                    table = pf.read_row_group(g, columns=["drive"]) if g is not None else whole.select(["drive"])
                    drives = list(dict.fromkeys(_drive_column(table, f"{path}" + (
                        f" (row group {g})" if g is not None else "")).to_pylist()))
                    out.append((Piece(str(path), fmt, g, None, len(table)), drives))
                else:
                    drive = _drive_key(path)
                    if drive is None:
                        drive = path.stem
                        other = named.setdefault(drive, path)
                        if other != path:
                            raise LogError(f"{path}: has no drive column and no drive= folder, and neither has "
                                           f"{other}: both would be drive {drive!r}; give them drive ids")
                    rows = pf.metadata.row_group(g).num_rows if g is not None else whole.num_rows
                    out.append((Piece(str(path), fmt, g, drive, rows), [drive]))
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


def _read_ipc(path: Path) -> pa.Table:
    """An Arrow IPC file or stream, whole (its batches are not addressable one by one as row groups are)."""
    with path.open("rb") as fh:
        head = fh.read(6)
    reader = ipc.open_file(path) if head == b"ARROW1" else ipc.open_stream(path)
    return reader.read_all()


def read_piece(piece: Piece) -> pa.Table:
    """A piece's rows, with its drive as a string column ``drive``."""
    if piece.fmt == "parquet":
        table = pq.ParquetFile(piece.path).read_row_group(piece.row_group)
    else:
        table = _read_ipc(Path(piece.path))
    if piece.drive is not None:
        if "drive" in table.column_names:
            table = table.drop_columns(["drive"])
        table = table.append_column("drive", pa.array([piece.drive] * table.num_rows, pa.string()))
    else:
        table = table.set_column(table.column_names.index("drive"), "drive", _drive_column(table, piece.path))
    return table


def _by_drive(pieces: list) -> dict:
    """The rows of ``pieces`` (in order) by drive, each drive's rows in input order; ``LogError`` names
    two files whose columns cannot be joined."""
    read = [(p, t) for p in pieces if (t := read_piece(p)).num_rows]
    if not read:
        return {}
    try:
        table = pa.concat_tables([t for _, t in read], promote_options="permissive")
    except (pa.ArrowInvalid, pa.ArrowTypeError) as err:
        raise _unjoinable([(p.path, t.schema) for p, t in read], err) from None
    ids = table.column("drive").to_numpy(zero_copy_only=False)
    names, codes = np.unique(ids, return_inverse=True)
    order = np.argsort(codes, kind="stable")
    bounds = np.searchsorted(codes[order], np.arange(len(names) + 1))
    return {str(names[k]): table.take(order[bounds[k]:bounds[k + 1]]) for k in range(len(names))}


def _unjoinable(files: list[tuple[str, pa.Schema]], err: Exception) -> LogError:
    """The error for files of one unit (a drive, or drives that share row groups) whose columns cannot be
    joined: the first column whose type differs from the first file's, else ``err``."""
    (first, one), *rest = files
    for path, other in rest:
        for f in other:
            if f.name != "drive" and f.name in one.names and one.field(f.name).type != f.type:
                return LogError(f"{path}: column '{f.name}' has type {f.type}, but {first} has "
                                f"{one.field(f.name).type}; the files of one drive, or of drives that share row "
                                "groups, need the same column types")
    return LogError(f"{first}: its rows cannot be joined with those of the other files of its drives "
                    f"({str(err).splitlines()[0]})")


def _check_joins(units: list[Unit], schemas: dict) -> None:
    """Refuse, before any drive is replayed, a unit whose files' columns cannot be joined (the drive column
    aside: each file's is read as text)."""
    for u in units:
        paths = list(dict.fromkeys(p.path for p in u.pieces))
        if len(paths) < 2:
            continue
        files = [(path, schemas[path].remove(schemas[path].get_field_index("drive"))
                  if "drive" in schemas[path].names else schemas[path]) for path in paths]
        try:
            pa.unify_schemas([schema for _, schema in files], promote_options="permissive")
        except (pa.ArrowInvalid, pa.ArrowTypeError) as err:
            raise _unjoinable(files, err) from None


def drive_folder(out: Path, drive: str) -> Path:
    return out / f"drive={urllib.parse.quote(drive, safe='')}"


#: The most digits of a process id (Linux's largest pid_max, 4,194,304).
PID_DIGITS = 7


def _check_names(out: Path, drives: list) -> None:
    """``LogError`` naming a drive whose folder (and its temporary name) the file system cannot hold."""
    at = out
    while not at.exists() and at != at.parent:
        at = at.parent
    try:
        limit = os.pathconf(at, "PC_NAME_MAX")
    except (OSError, ValueError):
        limit = 255
    for d in drives:
        size = len(f".{drive_folder(out, d).name}.old.{PID_DIGITS * '9'}.tmp".encode())  # write_drive's longest
        if size > limit:
            raise LogError(f"drive {d[:40]!r}{'...' if len(d) > 40 else ''}: its folder's name, percent-encoded, "
                           f"would be {size} bytes, more than the {limit} a file name may have here; give it a "
                           "shorter drive id")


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
            old = out / f".{final.name}.old.{os.getpid()}.tmp"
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


def _digest(settings: dict) -> tuple:
    return tuple((k, v.digest() if hasattr(v, "digest") else v) for k, v in sorted(settings.items()))


def _init_worker(settings: dict) -> None:
    """A worker's Replayer, built once (the model is then cached in the process)."""
    _WORKER["replayer"] = Replayer(**settings)
    _WORKER["settings"], _WORKER["digest"] = settings, _digest(settings)


def _init_pool_worker(settings: dict) -> None:
    """:func:`_init_worker` in a process of the local pool, which is the replay's own: kept lean
    (``streams.replay.lean_process``), which a Ray worker or the caller's process is not."""
    lean_process()
    _init_worker(settings)


def _ready() -> None:
    """A task that is done once a worker has started (its initializer has run)."""


def _start_pool(jobs: int, settings: dict) -> ProcessPoolExecutor:
    """``jobs`` worker processes, started now (each with its Replayer), so that they start while the
    inputs are planned."""
    pool = ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn"), initializer=_init_pool_worker,
                               initargs=(settings,))
    for _ in range(jobs):  # one task per worker: with none idle yet, each submit starts one
        pool.submit(_ready)
    return pool


def run_unit(unit: Unit, bus_pieces: list, out: str) -> list:
    """Replay a unit's drives and write each (in a worker: its Replayer from :func:`_init_worker`); returns
    (drive, rows, events) per drive."""
    replayer = _WORKER["replayer"]
    events = _by_drive(unit.pieces)
    buses = _by_drive(bus_pieces)
    done = []
    for drive in unit.drives:
        if drive not in events:
            continue
        est = replayer(events[drive], bus=buses.get(drive))
        write_drive(Path(out), drive, est)
        done.append((drive, est.num_rows, events[drive].num_rows))
    return done


def _resumable(out: Path, done: set, schema: pa.Schema, inputs: set) -> set:
    """The drives of ``done`` to skip on resuming into ``out``: a drive of the ``inputs`` whose file is no
    Parquet file roadbn can read is replayed again, one of the others left as it is, either with a warning
    naming it; a folder computed with other settings is refused."""
    want = schema.remove(schema.get_field_index("drive"))
    keep = set()
    for drive in sorted(done):
        path = drive_folder(out, drive) / PART
        try:
            have = pq.read_schema(path)
        except (pa.ArrowException, OSError) as err:
            log.warning("%s: not a Parquet file roadbn can read (%s): drive %r %s", path,
                        str(err).splitlines()[0] if str(err) else type(err).__name__, drive,
                        "is replayed again" if drive in inputs else "is not in the inputs and is left as it is")
            continue
        meta = have.metadata or {}
        if not have.equals(want) or any(meta.get(k) != schema.metadata[k]
                                        for k in (b"roadbn.config", b"roadbn.smooth", b"roadbn.rows")):
            raise LogError(f"{out}: its drives were computed with another configuration, other columns, "
                           f"other smoothing or other rows (--every, --max-gap) ({path.parent.name}); resume with "
                           "the same settings, or replay into another folder")
        keep.add(drive)
    return keep


def replay_dataset(inputs: Sequence[str | Path], out: str | Path, jobs: int | None = None, resume: bool = False,
                   bus: str | Path | Sequence[str | Path] | None = None, progress: bool = True,
                   engine: str = "local", address: str | None = None, **settings: object) -> dict:
    """Replay every drive of ``inputs`` into the dataset folder ``out`` in ``jobs`` processes (default: every
    core), or on a Ray cluster (``engine="ray"``: the cluster at ``address``, or a local one of ``jobs``
    workers); ``settings`` as :class:`~streams.replay.Replayer`'s. Returns counts: drives, skipped, rows,
    events."""
    from .config import ConfigError, load_config

    if engine not in ("local", "ray"):
        raise LogError(f"--engine must be local or ray, got {engine!r}")
    if address is not None and engine != "ray":
        raise LogError("--address is the Ray cluster's: give it with --engine ray")
    if jobs is not None and jobs < 1:
        raise LogError(f"--jobs must be at least 1, got {jobs}")
    items = list(inputs)
    files = expand(items)  # before the output's checks: an input that names nothing is the error
    out = Path(out).resolve()
    if out.exists() and not out.is_dir():
        raise LogError(f"{out}: is a file; several inputs or a folder of them replay into a folder")
    if out.suffix and not out.exists():
        raise LogError(f"{out}: ends like a file; several inputs or a folder of them replay into a folder "
                       "(give -o a name without a suffix)")
    try:  # the workers get the configuration itself, not a path they might not see
        settings["config"] = load_config(settings.get("config"))
    except ConfigError as err:
        raise LogError(str(err)) from None
    schema = Replayer(**settings).schema  # the settings are checked before anything is read or written
    for item in items:
        folder = Path(item).resolve()
        if folder.is_dir() and out.is_relative_to(folder):
            raise LogError(f"{out}: the output folder is inside the input folder {folder} (the next run would read "
                           "the estimates as events); give an output folder outside the inputs")
    wanted = jobs or os.cpu_count() or 1
    pool = _start_pool(wanted, settings) if engine == "local" and wanted > 1 else None
    try:
        counts = _replay_planned(files, out, wanted, resume, bus, progress, engine, address, settings, schema, pool)
    except BaseException:  # a bad input is reported at once, not after the workers have started
        if pool is not None:
            pool.shutdown(wait=False, cancel_futures=True)
        raise
    if pool is not None:
        pool.shutdown()
    return counts


def _replay_planned(inputs, out: Path, wanted: int, resume: bool, bus, progress: bool, engine: str, address,
                    settings: dict, schema: pa.Schema, pool: ProcessPoolExecutor | None) -> dict:
    """:func:`replay_dataset` once the settings are checked (and the local workers, ``pool``, starting)."""
    from .files import OutputPathError

    schemas = {}

    def check(schema, path):
        _check_schema(schema, path, settings.get("time_unit"))
        schemas[str(path)] = schema

    found = pieces(inputs, check)
    for piece, _ in found:
        if Path(piece.path).is_relative_to(out):
            raise LogError(f"{piece.path}: is inside the output folder {out}; give an output folder outside the inputs")
    units = plan(found)
    _check_joins(units, schemas)
    _check_names(out, [d for u in units for d in u.drives])
    bus_found = _bus_pieces(bus, units) if bus is not None else []
    try:
        out.mkdir(parents=True, exist_ok=True)
        remove_stale(out)
        done = done_drives(out) if resume else set()
    except OSError as err:
        raise OutputPathError(f"{out}: cannot be used as the output folder ({err.strerror or err})") from None
    done = _resumable(out, done, schema, {d for u in units for d in u.drives})
    todo = []
    for u in units:
        left = [d for d in u.drives if d not in done]
        if left:
            todo.append(Unit(left, u.pieces))
    jobs = max(1, min(wanted, len(todo) or 1))
    counts = {"drives": 0, "skipped": sum(len(u.drives) for u in units) - sum(len(u.drives) for u in todo),
              "rows": 0, "events": 0}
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
            _on_ray(todo, bus_for, str(out), settings, jobs, address, tally)
        elif pool is None:
            _init_worker(settings)
            for u in todo:
                tally(run_unit(u, bus_for(u), str(out)))
        else:
            futures = [pool.submit(run_unit, u, bus_for(u), str(out)) for u in todo]
            try:
                for f in as_completed(futures):
                    tally(f.result())
            except BaseException:
                for f in futures:
                    f.cancel()
                raise
    if not counts["drives"] and not counts["skipped"]:
        log.warning("the inputs hold no events: no drive was written")
    log.info("%s drives replayed into %s, %s already there", f"{counts['drives']:,}", out, f"{counts['skipped']:,}")
    return counts


def _bus_pieces(bus, units: list) -> list:
    """The bus dataset's pieces with their drives; a bus table without drive ids serves a fleet of one
    drive (as in the replay of one file), and drives with bus samples but no events are named."""
    found = pieces(bus if isinstance(bus, (list, tuple)) else [bus],
                   lambda schema, path: check_bus_schema(schema, path, LogError))
    drives = [d for u in units for d in u.drives]
    out = []
    for piece, ds_ in found:
        if piece.drive is not None and _drive_key(Path(piece.path)) is None and piece.drive not in drives:
            if len(drives) != 1:
                raise LogError(f"{piece.path}: the bus table has no drive column, and the events hold "
                               f"{len(drives)} drives; give the bus rows their drive ids")
            piece = Piece(piece.path, piece.fmt, piece.row_group, drives[0], piece.rows)
            ds_ = [drives[0]]
        out.append((piece, ds_))
    having = {d for _, ds_ in out for d in ds_}
    unmatched_bus(having - set(drives), bool(having & set(drives)), bus, "the events")
    return out


def _ray_unit(unit: Unit, bus_pieces: list, out: str, settings: dict) -> list:
    """:func:`run_unit` in a Ray worker, its Replayer built once per worker process."""
    if _WORKER.get("settings") is not settings and _WORKER.get("digest") != _digest(settings):
        _init_worker(settings)
    return run_unit(unit, bus_pieces, out)


def start_ray(address, jobs: int):
    """Ray, connected: to the cluster already running in this process, to the one at ``address``, or to
    a local one of ``jobs`` workers started here. Returns (the ray module, whether this call started it:
    the caller then shuts it down)."""
    try:
        import ray
    except ImportError:
        from .plots import MissingExtra

        raise MissingExtra("--engine ray needs Ray: pip install 'roadbn[ray]'") from None
    started = not ray.is_initialized()
    if started:
        ray.init(address=address, num_cpus=None if address else jobs, include_dashboard=False,
                 log_to_driver=False, logging_level="ERROR")
    return ray, started


def _on_ray(todo: list, bus_for, out: str, settings: dict, jobs: int, address, tally) -> None:
    """The units as Ray tasks: on the cluster at ``address`` (its workers must see the inputs and ``out``,
    a shared folder), or on a local cluster of ``jobs`` workers started (and stopped) here. A failed task
    cancels the rest and raises its own error."""
    ray, started = start_ray(address, jobs)
    try:
        task = ray.remote(_ray_unit)
        shared = ray.put(settings)
        pending = [task.remote(u, bus_for(u), out, shared) for u in todo]
        try:
            while pending:
                ready, pending = ray.wait(pending, num_returns=1)
                tally(ray.get(ready[0]))
        except ray.exceptions.RayTaskError as err:
            for ref in pending:
                ray.cancel(ref)
            cause = getattr(err, "cause", None)
            if isinstance(cause, Exception):
                raise cause from None
            raise LogError(str(err).strip().splitlines()[-1]) from None
    finally:
        if started:
            ray.shutdown()
