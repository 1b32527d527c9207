"""Output files that appear whole or not at all, and the checks made before any input is read.

An output is written to a temporary file beside it, ``.NAME.PID.XXXX.part``,
which is renamed onto the output only once it is complete and flushed; a
failure or an interrupt removes it, and the previous output, if any, is left
as it was. A temporary file left by a process that was killed (SIGKILL, a
power cut) is removed by the next run that writes the same output, once no
process of that PID is alive. Files get the permissions of the user's umask,
like those of any other program.
"""
from __future__ import annotations

import os
import re
import tempfile
from collections.abc import Iterable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    import pyarrow as pa
    from tqdm import tqdm


class OutputError(Exception):
    """An output that cannot be written (a full disk, an I/O error): the message names the path."""


class OutputPathError(OutputError):
    """An output path that cannot be used, found before any input is read."""


class Interrupted(BaseException):
    """A terminating signal, raised where the program is so that every clean-up runs."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


#: The terminating signal that the command line received (set by its handler), if any.
PENDING_SIGNAL: list = []


def raise_if_interrupted() -> None:
    """Raise a terminating signal that was received but whose exception was dropped on the way (one
    raised inside a callback from C, such as numba's compiler, is printed and lost there)."""
    if PENDING_SIGNAL:
        import signal

        signum = PENDING_SIGNAL[0]
        raise KeyboardInterrupt if signum == signal.SIGINT else Interrupted(signum)


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def same_file(a: Path, b: Path) -> bool:
    """Whether two paths name one file: the same path, or links to one file."""
    return a.resolve() == b.resolve() or (a.exists() and b.exists() and os.path.samefile(a, b))


def repeated(paths: Sequence[Path]) -> tuple[int, int] | None:
    """(i, j), j < i, for the first path that names the same file as one before it (:func:`same_file`), or
    None."""
    for i, p in enumerate(paths):
        for j, q in enumerate(paths[:i]):
            if same_file(p, q):
                return i, j
    return None


def check_output(path: str | Path, suffixes: tuple[str, ...], inputs: Iterable[str | Path] = ()) -> Path:
    """``path`` as an output file: its name ends in one of ``suffixes``, it is not a folder nor one of
    ``inputs``, and its folder exists and can be written. Raises :class:`OutputPathError` otherwise."""
    out = Path(path)
    if out.is_dir():
        raise OutputPathError(f"{path}: is a folder; give a file name inside it")
    if out.suffix.lower() not in suffixes:
        raise OutputPathError(f"{path}: the file name must end in {' or '.join(suffixes)}")
    folder = out.parent
    if not folder.exists():
        raise OutputPathError(f"{path}: the folder {folder} does not exist")
    if not folder.is_dir():
        raise OutputPathError(f"{path}: {folder} is not a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise OutputPathError(f"{path}: the folder {folder} cannot be written (permission denied)")
    for source in inputs:
        source = Path(source)
        if same_file(out, source):
            raise OutputPathError(f"{path}: is the input {source}; give another output file")
    return out


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's live process
        return True
    return True


def remove_stale_parts(path: Path) -> None:
    """Remove the temporary files of ``path`` left by processes that no longer run."""
    pattern = re.compile(rf"^\.{re.escape(path.name)}\.(\d+)\.[^.]+\.part$")
    try:
        entries = list(path.parent.iterdir())
    except OSError:
        return
    for entry in entries:
        m = pattern.match(entry.name)
        if m and int(m.group(1)) != os.getpid() and not _alive(int(m.group(1))):
            entry.unlink(missing_ok=True)


def temp_beside(path: Path) -> Path:
    """A new empty temporary file in ``path``'s folder, to be renamed onto ``path`` when complete."""
    remove_stale_parts(path)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.{os.getpid()}.", suffix=".part", dir=path.parent)
    except OSError as err:
        raise OutputPathError(f"{path}: cannot create a file in {path.parent} ({err.strerror or err})") from None
    os.fchmod(fd, 0o666 & ~_umask())
    os.close(fd)
    return Path(tmp)


def commit(tmp: Path, path: Path) -> None:
    """Flush ``tmp`` to the disk and rename it onto ``path``."""
    try:
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        tmp.replace(path)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        raise OutputError(f"{path}: cannot be written ({err.strerror or err})") from None


@contextmanager
def atomic_file(path: Path) -> Iterator[Path]:
    """Yield a temporary path; on success it replaces ``path``, on any failure it is removed and an
    ``OSError`` becomes :class:`OutputError` (``path`` keeps its previous content)."""
    tmp = temp_beside(path)
    try:
        yield tmp
    except OSError as err:
        tmp.unlink(missing_ok=True)
        raise OutputError(f"{path}: cannot be written ({err.strerror or err})") from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    commit(tmp, path)


def write_table(table: pa.Table, tmp: Path, path: Path) -> None:
    """Write an Arrow table to ``tmp``: as Arrow IPC when ``path`` ends in .arrow or .feather, else as Parquet."""
    if Path(path).suffix.lower() in (".arrow", ".feather"):
        import pyarrow.ipc as ipc

        with ipc.new_file(str(tmp), table.schema) as writer:
            writer.write_table(table)
    else:
        import pyarrow.parquet as pq

        pq.write_table(table, tmp)


def write_table_atomic(table: pa.Table, path: Path) -> None:
    """Write an Arrow table (Parquet, or Arrow IPC by the suffix), whole or not at all."""
    with atomic_file(Path(path)) as tmp:
        write_table(table, tmp, path)


def progress_bar(total: float | None = None, unit: str = "events", enabled: bool = True, desc: str = "") -> tqdm:
    """A tqdm progress bar on stderr with rate and time left, shown only on a terminal (and when ``enabled``)."""
    import sys

    from tqdm import tqdm

    return tqdm(total=total, unit=unit, unit_scale=True, desc=desc, file=sys.stderr, leave=False,
                disable=not (enabled and sys.stderr.isatty()), mininterval=0.5, dynamic_ncols=True)

