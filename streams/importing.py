"""``roadbn import``: measurement files in, an event log (and a bus table) out.

Formats, by the file's suffix: MDF4 (``.mf4``, ``.mdf``; asammdf) with
decoded channels or with raw CAN bus logging (``CAN_DataFrame`` groups, as
CANedge, CANape and others write them), CAN logs in BLF (``.blf``) and ASC
(``.asc``) (python-can), raw CAN frames decoded through a DBC file (cantools),
and CSV (``.csv``). asammdf, python-can and cantools are the ``import`` extra.

The map (TOML) names, for each roadbn sensor (``[sensors.NAME]``) and each bus
column (``[bus.NAME]``), where its samples come from and how they convert;
:data:`EXAMPLE_MAP` (``roadbn import --example-map``) is a complete,
commented map. A ``channel`` is an MDF or CSV channel name, or, in a raw CAN
log, ``"Message.Signal"`` of the DBC. Every value is ``raw * scale + offset``
in the map's ``unit``, then converted to roadbn's unit (:data:`UNITS`).

Time: every sample keeps its own timestamp, in seconds since the start of
the recording (the MDF header's start time, the BLF header's, the ASC
trigger block's; a CSV's time column as it is). Several files of one drive
(a split recording) are placed by their start times and imported together;
where they overlap, the samples of a file that starts later, up to the last
one of the files before it, are left out (and counted in the notes). The
events come out in time order. The bus table has one row per sample of its
clock column (``[bus] clock``, by default the bus column with the most
samples); every other column holds its latest sample at or before that time
(as a control unit's task reads the bus), and is null where that sample is
older than ``[bus] max_hold`` seconds, so that replay rejects the row.

Errors, all found before anything is written (:class:`ImportFileError`): an
unknown map key, a unit that is not of the right kind, a channel or signal
the files lack (named with the map key), a frame that the DBC cannot decode,
a damaged line of a CSV or ASC file (named by its number).
A sample whose value is out of range is written as it is and replay rejects
it with its reason; a camera value that is none of the map's ``classes`` is
written as null (replay rejects it) and counted in the summary.
"""
from __future__ import annotations

import difflib
import gc
import math
import re
import sys
import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa

from .bus import SIGNALS
from .filter import SENSORS
from .plots import MissingExtra

if TYPE_CHECKING:
    from .config import Config

#: The extra that holds this module's dependencies.
EXTRA = "pip install 'roadbn[import]'"
FORMATS = {".mf4": "mdf", ".mdf": "mdf", ".blf": "blf", ".asc": "asc", ".csv": "csv"}
#: The kind of quantity of each roadbn sensor's value and each bus column.
SENSOR_KINDS = {"camera": "fraction", "rcs_left": "level", "rcs_right": "level", "air_temperature": "temperature",
                "friction_observer": "friction", "speed": "speed"}
BUS_COLUMNS = SIGNALS + ("steering_wheel", "speed")
BUS_KINDS = {"steering": "angle", "steering_wheel": "angle", "yaw_rate": "angular_rate", "ax": "acceleration",
             "ay": "acceleration", "speed": "speed",
             **{c: "torque" for c in SIGNALS if c.startswith("torque")},
             **{c: "angular_rate" for c in SIGNALS if c.startswith("omega")}}
#: Units of each kind: (factor, shift), roadbn's value = source value * factor + shift; the first is roadbn's.
UNITS = {
    "speed": {"m/s": (1.0, 0.0), "km/h": (1 / 3.6, 0.0), "kph": (1 / 3.6, 0.0), "mph": (0.44704, 0.0),
              "kn": (1852 / 3600, 0.0)},
    "angle": {"rad": (1.0, 0.0), "deg": (math.pi / 180, 0.0), "°": (math.pi / 180, 0.0)},
    "angular_rate": {"rad/s": (1.0, 0.0), "deg/s": (math.pi / 180, 0.0), "°/s": (math.pi / 180, 0.0),
                     "rpm": (2 * math.pi / 60, 0.0)},
    "acceleration": {"m/s^2": (1.0, 0.0), "m/s2": (1.0, 0.0), "m/s²": (1.0, 0.0), "g": (9.80665, 0.0)},
    "torque": {"N m": (1.0, 0.0), "Nm": (1.0, 0.0), "kN m": (1000.0, 0.0), "kNm": (1000.0, 0.0)},
    "temperature": {"degC": (1.0, 0.0), "°C": (1.0, 0.0), "C": (1.0, 0.0), "K": (1.0, -273.15),
                    "degF": (5 / 9, -160 / 9), "°F": (5 / 9, -160 / 9)},
    "fraction": {"1": (1.0, 0.0), "%": (0.01, 0.0)},
    "level": {"1": (1.0, 0.0)},
    "friction": {"1": (1.0, 0.0)},
}
KIND_NAMES = {"speed": "a speed", "angle": "an angle", "angular_rate": "an angular rate",
              "acceleration": "an acceleration", "torque": "a torque", "temperature": "a temperature",
              "fraction": "a score (1 or %)", "level": "a raw level (unit 1)", "friction": "a friction coefficient"}
ENTRY_KEYS = {"channel", "unit", "scale", "offset", "can_channel"}
EXTRA_KEYS = {"camera": {"classes", "scores"}, "rcs_left": {"levels"}, "rcs_right": {"levels"},
              "steering": {"ratio"}}
TOP_KEYS = {"dbc", "sensors", "bus", "csv"}
#: Seconds a held bus value may be old by default (ten samples of a 100 Hz message).
MAX_HOLD = 0.1


class ImportFileError(ValueError):
    """A map, measurement file or DBC that cannot be imported: the message names the map key, the channel
    or the file, and what to do."""


def _need(module: str):
    """The module, or :class:`~streams.plots.MissingExtra` saying which extra to install."""
    try:
        return __import__(module)
    except ImportError:
        package = {"can": "python-can"}.get(module, module)
        raise MissingExtra(f"reading this file needs {package}: {EXTRA}") from None


# --- the map ------------------------------------------------------------------------------------------

@dataclass
class Entry:
    """How one sensor's or bus column's samples are read: ``key`` is the map's name for it
    (``sensors.camera``, ``bus.omega_fl``)."""

    key: str
    name: str
    channel: str | None
    kind: str
    factor: float
    shift: float
    scale: float = 1.0
    offset: float = 0.0
    classes: list | None = None
    scores: list | None = None
    levels: list | None = None
    ratio: float | None = None
    can_channel: int | None = None

    def convert(self, raw: np.ndarray) -> np.ndarray:
        with np.errstate(over="ignore", invalid="ignore"):
            x = (raw.astype(np.float64) * self.scale + self.offset) * self.factor + self.shift
            return x / self.ratio if self.ratio else x


@dataclass
class ImportMap:
    path: Path | None
    sensors: list[Entry]
    bus: list[Entry]
    dbc: list[Path] = field(default_factory=list)
    csv_time: str = "t"
    csv_time_unit: str = "s"
    csv_delimiter: str = ","
    clock: str | None = None
    max_hold: float = MAX_HOLD


def _fail(where, message):
    raise ImportFileError(f"{where}: {message}")


def _number(value, where: str, positive: bool = False, nonzero: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        _fail(where, f"{value!r} must be a finite number")
    if positive and value <= 0:
        _fail(where, f"{value!r} must be above 0")
    if nonzero and value == 0:
        _fail(where, "0 would make every sample the offset; give the raw value's factor")
    return float(value)


def _string(value, where: str) -> str:
    if not isinstance(value, str) or not value.strip():
        _fail(where, f"{value!r} must be a non-empty string")
    return value


def _unit(kind: str, unit, where: str) -> tuple[float, float]:
    units = UNITS[kind]
    if unit is None:
        return 1.0, 0.0
    unit = _string(unit, where)
    folded = {u.lower().replace(" ", ""): v for u, v in units.items()}
    got = folded.get(unit.lower().replace(" ", ""))
    if got is None:
        other = [k for k, us in UNITS.items() if unit.lower().replace(" ", "") in
                 {u.lower().replace(" ", "") for u in us}]
        what = f"'{unit}' is {KIND_NAMES[other[0]]}, not {KIND_NAMES[kind]}" if other else f"'{unit}' is not known"
        _fail(where, f"{what}; use one of {', '.join(units)}")
    return got


def _entry(section: str, name: str, spec, where: str) -> Entry:
    key = f"{section}.{name}"
    at = f"{where}: [{key}]"
    if not isinstance(spec, dict):
        _fail(at, "must be a table (channel = ..., unit = ...)")
    allowed = ENTRY_KEYS | EXTRA_KEYS.get(name, set())
    for k in spec:
        if k not in allowed:
            _fail(at, f"unknown key '{k}'; allowed: {', '.join(sorted(allowed))}")
    kind = (SENSOR_KINDS if section == "sensors" else BUS_KINDS)[name]
    factor, shift = _unit(kind, spec.get("unit"), f"{at} unit")
    channel = spec.get("channel")
    if channel is not None:
        channel = _string(channel, f"{at} channel")
    entry = Entry(key, name, channel, kind, factor, shift,
                  _number(spec.get("scale", 1.0), f"{at} scale", nonzero=True),
                  _number(spec.get("offset", 0.0), f"{at} offset"))
    if "ratio" in spec:
        entry.ratio = _number(spec["ratio"], f"{at} ratio", positive=True)
    if "can_channel" in spec:
        bus = spec["can_channel"]
        if isinstance(bus, bool) or not isinstance(bus, int) or bus < 1:
            _fail(f"{at} can_channel", f"{bus!r} must be the CAN channel's number, counted from 1 (CAN1 is 1)")
        entry.can_channel = bus
    if "classes" in spec:
        classes = spec["classes"]
        if (not isinstance(classes, list) or len(classes) != 7 or len(set(map(str, classes))) != 7
                or not all(isinstance(c, (int, float, str)) and not isinstance(c, bool)
                           and (isinstance(c, str) or math.isfinite(c)) for c in classes)):
            _fail(f"{at} classes", f"{classes!r} must be 7 different raw values (numbers or labels), the camera's "
                                   "codes of AD AW CD CW CbD CbW S in this order")
        entry.classes = classes
    if "scores" in spec:
        scores = spec["scores"]
        if not isinstance(scores, list) or len(scores) != 7 or not all(isinstance(s, str) and s for s in scores):
            _fail(f"{at} scores", f"{scores!r} must be the 7 channels of the class scores, AD AW CD CW CbD CbW S")
        entry.scores = scores
    if "levels" in spec:
        levels = spec["levels"]
        if (not isinstance(levels, list) or len(levels) != 3 or len(set(map(str, levels))) != 3
                or not all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in levels)):
            _fail(f"{at} levels", f"{levels!r} must be 3 different raw values: the sensor's codes of dry, damp, wet")
        entry.levels = levels
    if channel is None and entry.scores is None:
        _fail(at, "names no channel; give channel = \"...\"" + (" (or scores = [...])" if name == "camera" else ""))
    if name == "camera" and entry.classes is None and channel is not None:
        entry.classes = list(range(7))
    return entry


def load_map(source: str | Path | dict) -> ImportMap:
    """An :class:`ImportMap` from a TOML file (a path) or an already parsed mapping."""
    if isinstance(source, dict):
        doc, path, where = source, None, "map"
    else:
        path = Path(source)
        where = str(path)
        try:
            doc = tomllib.loads(path.read_text())
        except FileNotFoundError:
            raise ImportFileError(f"{path}: no such map file") from None
        except (OSError, UnicodeDecodeError) as err:
            raise ImportFileError(f"{path}: cannot be read ({err})") from None
        except tomllib.TOMLDecodeError as err:
            raise ImportFileError(f"{path}: not valid TOML ({err})") from None
    for k in doc:
        if k not in TOP_KEYS:
            _fail(where, f"unknown key or table '{k}'; allowed: {', '.join(sorted(TOP_KEYS))}")
    folder = path.parent if path else Path.cwd()
    dbc = doc.get("dbc", [])
    dbc = [dbc] if isinstance(dbc, str) else dbc
    if not isinstance(dbc, list) or not all(isinstance(d, str) and d for d in dbc):
        _fail(f"{where}: dbc", f"{dbc!r} must be a DBC file's path (or a list of paths), relative to the map")
    out = ImportMap(path, [], [], [folder / d for d in dbc])
    sensors = doc.get("sensors", {})
    if not isinstance(sensors, dict):
        _fail(f"{where}: sensors", "must be a table of [sensors.NAME] tables")
    for name, spec in sensors.items():
        if name not in SENSORS:
            _fail(f"{where}: [sensors.{name}]", f"unknown sensor; roadbn's sensors are {', '.join(SENSORS)}")
        out.sensors.append(_entry("sensors", name, spec, where))
    if not isinstance(doc.get("bus", {}), dict):
        _fail(f"{where}: bus", "must be a table of [bus.COLUMN] tables")
    bus = dict(doc.get("bus", {}))
    if "clock" in bus:
        out.clock = _string(bus.pop("clock"), f"{where}: [bus] clock")
    if "max_hold" in bus:
        out.max_hold = _number(bus.pop("max_hold"), f"{where}: [bus] max_hold", positive=True)
    for name, spec in bus.items():
        if name not in BUS_COLUMNS:
            _fail(f"{where}: [bus.{name}]", f"unknown bus column; the columns are {', '.join(BUS_COLUMNS)} "
                                            "(and the keys clock, max_hold)")
        out.bus.append(_entry("bus", name, spec, where))
    names = [e.name for e in out.bus]
    if "steering" in names and "steering_wheel" in names:
        _fail(f"{where}: [bus]", "give steering (with ratio for a steering-wheel angle) or steering_wheel, not both")
    if out.bus:
        have = set(names) | ({"steering"} if "steering_wheel" in names else set())
        missing = [c for c in SIGNALS if c not in have]
        if missing:
            _fail(f"{where}: [bus]", f"names no channel for {', '.join(missing)}; a bus table needs "
                                     f"{', '.join(SIGNALS)} (steering or steering_wheel), speed is optional")
        if out.clock is not None and out.clock not in names:
            _fail(f"{where}: [bus] clock", f"'{out.clock}' is not one of the map's bus columns ({', '.join(names)})")
    csv = doc.get("csv", {})
    if not isinstance(csv, dict):
        _fail(f"{where}: csv", "must be a table")
    for k, v in csv.items():
        if k == "time":
            out.csv_time = _string(v, f"{where}: [csv] time")
        elif k == "time_unit":
            if v not in ("s", "ms", "us", "ns"):
                _fail(f"{where}: [csv] time_unit", f"{v!r} must be one of s, ms, us, ns")
            out.csv_time_unit = v
        elif k == "delimiter":
            if not isinstance(v, str) or len(v) != 1:
                _fail(f"{where}: [csv] delimiter", f"{v!r} must be one character")
            out.csv_delimiter = v
        else:
            _fail(f"{where}: [csv]", f"unknown key '{k}'; allowed: time, time_unit, delimiter")
    if not out.sensors and not out.bus:
        _fail(where, "names no sensor and no bus column; see roadbn import --example-map")
    return out


# --- the files ----------------------------------------------------------------------------------------

class _Missing(Exception):
    """A channel that a file does not hold (the caller names the map key)."""


@dataclass
class Frames:
    """Raw CAN frames: times [s since the file's start], 29-bit or 11-bit ids, the extended-id flag,
    data bytes (n, width), each frame's data length and its CAN channel."""

    t: np.ndarray
    ids: np.ndarray
    ext: np.ndarray
    data: np.ndarray
    length: np.ndarray
    bus: np.ndarray  # the CAN channel, counted from 1 as loggers name them (CAN1, CAN2); 0 where unknown


class _CanDecoder:
    """The signals of ``"Message.Signal"`` channels, decoded from raw frames through DBC files."""

    def __init__(self, dbc_paths: list[Path]):
        cantools = _need("cantools")
        self.messages = {}
        for path in dbc_paths:
            try:
                db = cantools.database.load_file(str(path), database_format="dbc")
            except FileNotFoundError:
                raise ImportFileError(f"{path}: no such DBC file (the map's dbc)") from None
            except Exception as err:  # cantools raises its own parse errors
                first = (str(err).splitlines() or [type(err).__name__])[0]
                raise ImportFileError(f"{path}: not a DBC file cantools can read ({first})") from None
            for m in db.messages:
                self.messages.setdefault(m.name, m)
        self.error = cantools.database.errors.DecodeError
        self._cache = {}

    def knows(self, channel: str) -> bool:
        return "." in channel and channel.split(".", 1)[0] in self.messages

    def signal(self, frames: Frames, channel: str, where: str, bus: int | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
        name, sig = channel.split(".", 1)
        msg = self.messages[name]
        if sig not in {s.name for s in msg.signals}:
            raise _Missing(f"the DBC's message {name} has no signal {sig} (it has "
                           f"{', '.join(s.name for s in msg.signals)})")
        if (where, name, bus) not in self._cache:
            mine = (frames.ids == msg.frame_id) & (frames.ext == msg.is_extended_frame)
            if bus is not None:
                mine &= frames.bus == bus
            pick = np.flatnonzero(mine)
            if len(pick) == 0:
                raise _Missing(f"no frame of the DBC's message {name} (id 0x{msg.frame_id:X}"
                               f"{', extended' if msg.is_extended_frame else ''}"
                               f"{f', CAN channel {bus}' if bus is not None else ''}) in the log")
            buses = sorted(set(frames.bus[pick].tolist()) - {0})
            if bus is None and len(buses) > 1:
                raise _Missing(f"frames of id 0x{msg.frame_id:X} ({name}) come from CAN channels "
                               f"{', '.join(map(str, buses))}; say which one carries {name} with can_channel = N")
            values = {s.name: np.full(len(pick), math.nan) for s in msg.signals}
            present = {s.name: np.zeros(len(pick), bool) for s in msg.signals}  # multiplexed signals come and go
            for j, i in enumerate(pick.tolist()):
                try:
                    decoded = msg.decode(bytes(frames.data[i, :frames.length[i]]), decode_choices=False)
                except self.error as err:
                    raise ImportFileError(f"frame {i} at {frames.t[i]:.6f} s (id 0x{msg.frame_id:X}, "
                                          f"{int(frames.length[i])} data bytes): the DBC's message {name} cannot "
                                          f"decode it ({err})") from None
                for k, v in decoded.items():
                    values[k][j] = v
                    present[k][j] = True
            self._cache[(where, name, bus)] = (frames.t[pick], values, present)
        t, values, present = self._cache[(where, name, bus)]
        return t[present[sig]], values[sig][present[sig]]


class _Source:
    """A measurement file: ``start`` is its recording's start [s since the epoch], or None (a CSV);
    ``channel`` gives a channel's (times since ``start``, values)."""

    fmt = ""
    start: float | None = None
    frames: Frames | None = None

    def __init__(self, path: Path):
        self.path = path

    def names(self) -> list[str]:
        return []

    def decoded(self, name: str) -> tuple[np.ndarray, np.ndarray] | None:
        """(t, values) of a decoded channel, or None when the file has none of that name."""
        return None

    def channel(self, name: str, can: _CanDecoder | None, bus: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        if can is not None and self.frames is not None and can.knows(name):
            return can.signal(self.frames, name, str(self.path), bus)
        got = self.decoded(name)
        if got is not None:
            return got
        if self.frames is not None and can is None and "." in name:
            raise _Missing(f"{self.path} is a raw CAN log; the map needs dbc = \"FILE.dbc\" to decode {name}")
        if self.frames is not None and can is not None and "." in name:
            raise _Missing(f"the DBC has no message {name.split('.', 1)[0]}")
        close = difflib.get_close_matches(name, self.names(), n=3)
        raise _Missing(f"no channel {name!r} in {self.path}" + (f" (close: {', '.join(close)})" if close else ""))

    def close(self) -> None:
        pass


class _Csv(_Source):
    fmt = "csv"

    def __init__(self, path: Path, imap: ImportMap):
        super().__init__(path)
        import pyarrow.csv as pcsv

        try:  # an empty cell is no sample, in a column of text too
            self.table = pcsv.read_csv(path, parse_options=pcsv.ParseOptions(delimiter=imap.csv_delimiter),
                                       convert_options=pcsv.ConvertOptions(strings_can_be_null=True))
        except (pa.ArrowException, OSError) as err:
            raise ImportFileError(f"{path}: not a CSV file pyarrow can read ({str(err).splitlines()[0]})") from None
        names = self.table.column_names
        for j, name in enumerate(names):
            if name in names[:j]:
                raise ImportFileError(f"{path}: the header names column {name!r} twice (columns "
                                      f"{names.index(name) + 1} and {j + 1}); give every column its own name")
        if imap.csv_time not in self.table.column_names:
            raise ImportFileError(f"{path}: no time column {imap.csv_time!r} (the map's [csv] time; the columns are "
                                  f"{', '.join(self.table.column_names[:12])})")
        col = self.table.column(imap.csv_time)
        if not (pa.types.is_integer(col.type) or pa.types.is_floating(col.type)):
            for row, cell in enumerate(col.to_pylist()):
                try:
                    float(cell)
                except (TypeError, ValueError):
                    raise ImportFileError(f"{path}: line {row + 2}: the time column {imap.csv_time!r} holds "
                                          f"{cell!r}, not a number of {imap.csv_time_unit}") from None
            raise ImportFileError(f"{path}: time column {imap.csv_time!r} has type {col.type}; it must be numbers "
                                  f"in {imap.csv_time_unit} (the map's [csv] time_unit)")
        from .replay import _seconds

        self.t = _seconds(col.combine_chunks(), imap.csv_time_unit)
        bad = np.flatnonzero(~np.isfinite(self.t))
        if len(bad):
            raise ImportFileError(f"{path}: line {int(bad[0]) + 2}: the time column {imap.csv_time!r} is empty or "
                                  "not a number")

    def names(self) -> list[str]:
        return self.table.column_names

    def decoded(self, name: str) -> tuple[np.ndarray, np.ndarray] | None:
        if name not in self.table.column_names:
            return None
        col = self.table.column(name).combine_chunks()
        has = ~col.is_null().to_numpy(zero_copy_only=False)  # an empty cell: no sample of this channel then
        if pa.types.is_binary(col.type) or pa.types.is_large_binary(col.type):  # a cell that is not UTF-8
            for row, cell in enumerate(col.to_pylist()):
                try:
                    (cell or b"").decode("utf-8")
                except UnicodeDecodeError:
                    raise ImportFileError(f"{self.path}: line {row + 2}: column {name!r} holds {cell!r}, which is "
                                          "not UTF-8 text; save the file as UTF-8") from None
        if pa.types.is_string(col.type) or pa.types.is_large_string(col.type):
            return self.t[has], np.array(col.to_pylist(), dtype=object)[has]
        if pa.types.is_null(col.type):
            return self.t[has], np.empty(0)
        return self.t[has], col.cast(pa.float64()).to_numpy(zero_copy_only=False)[has]


def _mdf_frames(mdf) -> Frames | None:
    """Every CAN data frame of an MDF4 file's bus logging groups (``CAN_DataFrame``), in time order."""
    parts = []
    for gi, grp in enumerate(mdf.groups):
        names = {ch.name for ch in grp.channels}
        if not {"CAN_DataFrame.ID", "CAN_DataFrame.DataBytes"} <= names or grp.channel_group.cycles_nr == 0:
            continue
        sig = mdf.get("CAN_DataFrame", gi)
        rec = sig.samples
        field_names = rec.dtype.names or ()

        def col(f):
            return rec[f"CAN_DataFrame.{f}"] if f"CAN_DataFrame.{f}" in field_names else None

        raw_id = col("ID").astype(np.uint64)
        ext = (raw_id & 0x80000000) != 0
        if col("IDE") is not None:
            ext |= col("IDE").astype(bool)
        data = np.asarray(col("DataBytes"))
        if data.dtype == object:  # bytes objects of variable length
            width = max((len(b) for b in data), default=0)
            data = np.array([np.frombuffer(bytes(b).ljust(width, b"\0"), np.uint8) for b in data]).reshape(-1, width)
        data = data.astype(np.uint8).reshape(len(raw_id), -1)
        length = col("DataLength") if col("DataLength") is not None else col("DLC")
        length = (np.full(len(raw_id), data.shape[1]) if length is None
                  else np.minimum(length.astype(np.int64), data.shape[1]))
        bus = col("BusChannel")
        bus = np.zeros(len(raw_id), np.int64) if bus is None else bus.astype(np.int64)
        parts.append(Frames(np.asarray(sig.timestamps, np.float64), (raw_id & 0x1FFFFFFF).astype(np.uint32), ext,
                            data, length, bus))
    if not parts:
        return None
    width = max(p.data.shape[1] for p in parts)
    data = np.concatenate([np.pad(p.data, ((0, 0), (0, width - p.data.shape[1]))) for p in parts])
    t = np.concatenate([p.t for p in parts])
    order = np.argsort(t, kind="stable")
    return Frames(t[order], np.concatenate([p.ids for p in parts])[order],
                  np.concatenate([p.ext for p in parts])[order], data[order],
                  np.concatenate([p.length for p in parts])[order], np.concatenate([p.bus for p in parts])[order])


class _Mdf(_Source):
    fmt = "mdf"

    def __init__(self, path: Path):
        super().__init__(path)
        asammdf = _need("asammdf")
        failed = None
        hook, sys.unraisablehook = sys.unraisablehook, lambda _: None  # a half-read file's clean-up complains
        try:
            try:
                self.mdf = asammdf.MDF(str(path))
            except Exception as err:  # asammdf raises many kinds for a damaged or foreign file
                failed = (str(err).splitlines() or [type(err).__name__])[0]
            gc.collect()
        finally:
            sys.unraisablehook = hook
        if failed is not None:
            raise ImportFileError(f"{path}: not an MDF file asammdf can read ({failed})")
        self.start = self.mdf.header.abs_time / 1e9 if getattr(self.mdf.header, "abs_time", None) else None
        self.frames = _mdf_frames(self.mdf)

    def names(self) -> list[str]:
        return [n for n in self.mdf.channels_db if not n.startswith("CAN_DataFrame")]

    def decoded(self, name: str) -> tuple[np.ndarray, np.ndarray] | None:
        where = self.mdf.channels_db.get(name)
        if not where:
            return None
        if len(where) > 1:
            groups = sorted({g for g, _ in where})
            if len(groups) > 1:
                raise ImportFileError(f"{self.path}: channel {name!r} is in several channel groups ({groups}); "
                                      "rename it in the recording or export the one you mean")
        sig = self.mdf.get(name, group=where[0][0], index=where[0][1])
        samples = np.asarray(sig.samples)
        if samples.dtype.kind in "SUO":
            samples = np.array([s.decode() if isinstance(s, bytes) else str(s) for s in samples], dtype=object)
        return np.asarray(sig.timestamps, np.float64), samples

    def close(self) -> None:
        self.mdf.close()


class _CanLog(_Source):
    """A BLF or ASC CAN log, read with python-can."""

    def __init__(self, path: Path, fmt: str):
        super().__init__(path)
        self.fmt = fmt
        can = _need("can")
        try:
            if fmt == "blf":
                reader = can.BLFReader(str(path))
                msgs = list(reader)
                start = reader.start_timestamp or (msgs[0].timestamp if msgs else 0.0)
            else:
                msgs = _asc_messages(path, can)
                start = _asc_start(path, can)
        except ImportFileError:
            raise
        except Exception as err:  # python-can raises many kinds for a damaged file
            raise ImportFileError(f"{path}: not a {fmt.upper()} file python-can can read "
                                  f"({str(err).splitlines()[0] if str(err) else type(err).__name__})") from None
        msgs = [m for m in msgs if not (m.is_error_frame or m.is_remote_frame)]
        n = len(msgs)
        width = max((len(m.data) for m in msgs), default=8)
        data = np.zeros((n, width), np.uint8)
        for i, m in enumerate(msgs):
            data[i, :len(m.data)] = np.frombuffer(bytes(m.data), np.uint8)
        t = np.array([m.timestamp for m in msgs], np.float64)
        if fmt == "blf":
            t = t - start
        self.start = start
        # python-can counts channels from 0; loggers (and MDF's BusChannel) from 1
        self.frames = Frames(t, np.array([m.arbitration_id for m in msgs], np.uint32),
                             np.array([m.is_extended_id for m in msgs], bool), data,
                             np.array([len(m.data) for m in msgs], np.int64),
                             np.array([m.channel + 1 if isinstance(m.channel, int) else 0 for m in msgs], np.int64))


#: An ASC line in the shape of the CAN frames python-can reads: a time (possibly damaged), then a channel, an
#: identifier and a direction (classic CAN), or CANFD, a channel and a direction. J1939 transport-protocol and
#: statistics lines, which python-can skips on purpose, have other shapes.
_ASC_FRAME = re.compile(r"\s*\S+\s+(\d+\s+[0-9A-Fa-f]+x?\s+(Rx|Tx)\b|CANFD\s+\d+\s+(Rx|Tx)\b)")


class _Lines:
    """A text file's lines, counted as a reader takes them: which line python-can is at, and the first line
    shaped like a frame since the last frame it returned (``waiting``, 0 for none)."""

    def __init__(self, fh):
        self.fh = fh
        self.number = 0      # of the line handed out last
        self.waiting = 0

    def __iter__(self):
        return self

    def __next__(self) -> str:
        line = next(self.fh)
        self.number += 1
        if not self.waiting and _ASC_FRAME.match(line):
            self.waiting = self.number
        return line

    def close(self) -> None:
        self.fh.close()


def _asc_messages(path: Path, can) -> list:
    """The frames of an ASC file, read with python-can; ``ImportFileError`` naming the line of a frame that
    python-can cannot read, skips, or reads with fewer data bytes than its length says."""
    lines = _Lines(open(path, errors="replace"))
    msgs = []

    def skipped(number):
        return ImportFileError(f"{path}: line {number}: a CAN frame that python-can skips: the line is damaged, "
                               "or, for the file's first frame, the header lacks its closing 'internal events "
                               "logged' line; repair the file")

    try:
        for msg in can.ASCReader(lines, relative_timestamp=True):
            # a line shaped like a frame before this one's was skipped
            if lines.waiting and lines.waiting != lines.number:
                raise skipped(lines.waiting)
            lines.waiting = 0
            # classic CAN: a length code of 9..15 means 8 bytes; CAN FD's length is the data's
            length = msg.dlc if msg.is_fd else min(msg.dlc, 8)
            if not (msg.is_error_frame or msg.is_remote_frame) and len(msg.data) != length:
                raise ImportFileError(f"{path}: line {lines.number}: a CAN frame of length {length} with "
                                      f"{len(msg.data)} data bytes; repair or remove the line")
            msgs.append(msg)
    except ImportFileError:
        raise
    except (ValueError, IndexError) as err:
        raise ImportFileError(f"{path}: line {lines.number}: not a CAN frame python-can can read "
                              f"({str(err).splitlines()[0] if str(err) else type(err).__name__}); repair or "
                              f"remove the line") from None
    finally:
        lines.close()
    if lines.waiting:
        raise skipped(lines.waiting)
    return msgs


def _asc_start(path: Path, can) -> float | None:
    """The ASC file's trigger block start [s since the epoch, local time as python-can reads it], or None."""
    with open(path, errors="replace") as fh:
        for _, line in zip(range(50), fh):
            m = re.match(r"\s*begin\s+triggerblock\s+\w+\s+(?P<when>.+)", line, re.IGNORECASE)
            if m:
                try:
                    return can.ASCReader._datetime_to_timestamp(m.group("when").strip())
                except ValueError:
                    return None
    return None


def open_source(path: str | Path, imap: ImportMap) -> _Source:
    path = Path(path)
    fmt = FORMATS.get(path.suffix.lower())
    if fmt is None:
        raise ImportFileError(f"{path}: unknown kind of file; roadbn import reads {', '.join(FORMATS)} files")
    if not path.is_file():
        raise ImportFileError(f"{path}: no such file")
    if fmt == "csv":
        return _Csv(path, imap)
    if fmt == "mdf":
        return _Mdf(path)
    return _CanLog(path, fmt)


# --- samples into events and bus rows ----------------------------------------------------------------

@dataclass
class Imported:
    """The event log and the bus table of one drive, with a summary of what was read."""

    drive: str
    events: pa.Table
    bus: pa.Table | None
    counts: dict
    notes: list[str]
    start: float | None


def _samples(sources: list[_Source], offsets: list[float], channel: str, key: str, can,
             bus: int | None = None, notes: list[str] | None = None) -> tuple:
    """(times, values) of ``channel`` (on CAN channel ``bus``, if given) over every file, placed by the
    files' start times, in time order. Where files overlap, a later-starting file's samples at or
    before the last sample of the files before it are left out (a logger that records a buffer again;
    two copies of one stretch would count its evidence twice), and counted in ``notes``. A sample
    without a finite time is an error naming the file."""
    parts = []
    for src, off in zip(sources, offsets):
        try:
            t, v = src.channel(channel, can, bus)
        except (_Missing, ImportFileError) as err:
            raise ImportFileError(f"map key {key}: channel {channel!r}: {err}") from None
        t, v = np.asarray(t, np.float64) + off, np.asarray(v)
        if not np.all(np.isfinite(t)):
            raise ImportFileError(f"map key {key}: channel {channel!r}: {int((~np.isfinite(t)).sum()):,} samples "
                                  f"of {src.path} have no finite time")
        parts.append((float(t.min()) if len(t) else math.inf, src, t, v))
    ts, vs = [], []
    end = -math.inf
    for _, src, t, v in sorted(parts, key=lambda part: part[0]):   # stable: files of one start keep their order
        later = t > end
        if not later.all():
            if notes is not None:
                notes.append(f"{key}: {int((~later).sum()):,} samples of {src.path.name} at or before the last "
                             f"one of the file before it ({end:.3f} s) are left out: the files overlap")
            t, v = t[later], v[later]
        if len(t):
            end = max(end, float(t.max()))
        ts.append(t)
        vs.append(v)
    t = np.concatenate(ts)
    v = np.concatenate(vs)
    order = np.argsort(t, kind="stable")
    return t[order], v[order]


def _numeric(values: np.ndarray, key: str, channel: str) -> np.ndarray:
    if values.dtype == object or values.dtype.kind in "SU":
        raise ImportFileError(f"map key {key}: channel {channel!r} holds text, not numbers")
    return values.astype(np.float64)


def _camera(entry: Entry, sources, offsets, can, notes) -> tuple:
    t = value = scores = None
    if entry.channel is not None:
        t, raw = _samples(sources, offsets, entry.channel, entry.key, can, entry.can_channel, notes)
    if entry.channel is not None and entry.scores is None:  # with scores, the class channel only times the frames
        codes = {str(c) if isinstance(c, str) else float(c): i for i, c in enumerate(entry.classes)}
        text = raw.dtype == object or raw.dtype.kind in "SU"

        def code(x) -> float:  # a label, or a number (also as text: one text cell makes a CSV column text)
            if not text:
                return codes.get(float(x), math.nan)
            label = str(x).strip()
            if label in codes:
                return codes[label]
            try:
                return codes.get(float(label), math.nan)
            except ValueError:
                return math.nan

        value = np.array([code(x) for x in raw.tolist()])
        unknown = np.isnan(value)
        if unknown.any():
            seen = sorted({str(x) for x in raw[unknown].tolist()})[:5]
            notes.append(f"{entry.key}: {int(unknown.sum()):,} samples with a value that is none of the map's "
                         f"classes ({', '.join(seen)}): written as null, replay rejects them")
    if entry.scores is not None:
        cols = []
        for j, ch in enumerate(entry.scores):
            ts, v = _samples(sources, offsets, ch, f"{entry.key}.scores[{j}]", can, entry.can_channel,
                             notes if t is None else None)   # overlaps noted once, for the frames' first channel
            if t is None:
                t = ts
            elif len(ts) != len(t) or not np.array_equal(ts, t):
                raise ImportFileError(f"map key {entry.key}.scores[{j}]: channel {ch!r} has other timestamps than "
                                      f"{entry.channel or entry.scores[0]!r}; the 7 scores and the class must be "
                                      "sampled together (one message or channel group)")
            cols.append(entry.convert(_numeric(v, entry.key, ch)))
        scores = np.stack(cols, axis=1)
        total = scores.sum(axis=1, keepdims=True)
        with np.errstate(invalid="ignore", divide="ignore"):
            scores = np.where(total > 0, scores / total, scores)  # quantised on the bus, they rarely sum to 1
    return t, value if value is not None else np.full(len(t), math.nan), scores


def _rcs(entry: Entry, raw: np.ndarray, thresholds, notes: list) -> np.ndarray:
    if entry.levels is None:
        return entry.convert(raw)
    # each coded class as a raw level inside its band of the configured thresholds
    level_of = {float(c): lv for c, lv in zip(entry.levels, (0.0, float(thresholds[0]), float(thresholds[1])))}
    out = np.array([level_of.get(float(x), math.nan) for x in raw.tolist()])
    unknown = np.isnan(out)
    if unknown.any():
        seen = sorted({f"{x:g}" for x in raw[unknown].tolist()})[:5]
        notes.append(f"{entry.key}: {int(unknown.sum()):,} samples with a value that is none of the map's levels "
                     f"({', '.join(seen)}): written as null, replay rejects them")
    return out


def _bus_table(imap: ImportMap, columns: dict, drive: str, notes: list) -> pa.Table:
    names = list(columns)
    clock = imap.clock or max(names, key=lambda c: (len(columns[c][0]), -names.index(c)))
    tc = columns[clock][0]
    keep = np.ones(len(tc), bool)
    out = {}
    for name, (t, v) in columns.items():
        if len(t) == 0:
            raise ImportFileError(f"map key bus.{name}: no samples")
        k = np.searchsorted(t, tc, side="right") - 1
        keep &= k >= 0
        held = v[np.maximum(k, 0)]
        stale = (k < 0) | (tc - t[np.maximum(k, 0)] > imap.max_hold)
        held = np.where(stale, math.nan, held)
        if (stale & (k >= 0)).any():
            notes.append(f"bus.{name}: {int((stale & (k >= 0)).sum()):,} bus rows where its latest sample is older "
                         f"than {imap.max_hold:g} s: written as null, replay rejects them")
        out[name] = held
    if not keep.all():
        notes.append(f"bus: {int((~keep).sum()):,} samples of the clock {clock} before every bus column had a "
                     "sample are left out")
    cols = {"drive": pa.array([drive] * int(keep.sum()), pa.string()), "t": pa.array(tc[keep], pa.float64())}
    order = [c for c in BUS_COLUMNS if c in out]
    for c in order:
        cols[c] = pa.array(out[c][keep], pa.float64(), mask=np.isnan(out[c][keep]))
    return pa.table(cols)


def import_files(paths: Iterable[str | Path], imap: ImportMap, drive: str | None = None, bus: bool = True,
                 config: str | Path | Mapping[str, object] | Config | None = None, progress: bool = False) -> Imported:
    """Read the measurement files ``paths`` (one drive, maybe split over several files) through ``imap``;
    ``progress`` shows a bar over the map's entries on a terminal."""
    from .config import load_config
    from .files import progress_bar, repeated

    paths = [Path(p) for p in paths]
    if not paths:
        raise ImportFileError("no measurement file given")
    twice = repeated(paths)   # a file given twice would give every sample twice
    if twice is not None:
        raise ImportFileError(f"{paths[twice[0]]}: given twice (also as {paths[twice[1]]}); give each file of the "
                              "drive once")
    config = load_config(config)
    drive_id = drive or paths[0].stem
    sources = []
    bar = progress_bar(len(imap.sensors) + (len(imap.bus) if bus else 0), "channels", progress, "import")
    try:
        for p in paths:
            sources.append(open_source(p, imap))
        fmts = {s.fmt for s in sources}
        if len(fmts) > 1:
            raise ImportFileError(f"the files of one drive must be of one kind; got {', '.join(sorted(fmts))}")
        starts = [s.start for s in sources]
        if len(sources) > 1 and any(s is None for s in starts):
            if sources[0].fmt != "csv":
                raise ImportFileError(f"{paths[starts.index(None)]}: no recording start time; split files are "
                                      "placed by their start times")
            starts = [0.0] * len(sources)  # CSV: the time columns share one clock
        order = sorted(range(len(sources)), key=lambda i: starts[i] or 0.0)
        sources = [sources[i] for i in order]
        starts = [starts[i] for i in order]
        t0 = starts[0]
        offsets = [0.0 if t0 is None else s - t0 for s in starts]
        needs_can = any(s.frames is not None for s in sources)
        can = _CanDecoder(imap.dbc) if needs_can and imap.dbc else None
        notes, counts = [], {}
        parts = []
        for entry in imap.sensors:
            bar.update()
            if entry.name == "camera":
                t, value, scores = _camera(entry, sources, offsets, can, notes)
            else:
                t, raw = _samples(sources, offsets, entry.channel, entry.key, can, entry.can_channel, notes)
                raw = _numeric(raw, entry.key, entry.channel)
                value = (_rcs(entry, raw, config.rcs_thresholds, notes) if entry.name.startswith("rcs")
                         else entry.convert(raw))
                scores = None
            counts[entry.name] = len(t)
            parts.append((t, entry.name, value, scores))
        bus_table = None
        if bus and imap.bus:
            columns = {}
            for entry in imap.bus:
                bar.update()
                t, raw = _samples(sources, offsets, entry.channel, entry.key, can, entry.can_channel, notes)
                columns[entry.name] = (t, entry.convert(_numeric(raw, entry.key, entry.channel)))
            bus_table = _bus_table(imap, columns, drive_id, notes)
            counts["bus rows"] = bus_table.num_rows
    finally:
        bar.close()
        for s in sources:
            s.close()
    return Imported(drive_id, _event_table(parts, drive_id, t0), bus_table, counts, notes, t0)


def _event_table(parts: list, drive: str, start: float | None) -> pa.Table:
    """The event log, in time order; its schema metadata holds the recording's start (``roadbn.start``,
    seconds since the epoch) when the files have one, so that ``t`` can be put back on the wall clock."""
    if not parts:
        t = np.empty(0)
        sensors, values, scores = [], np.empty(0), []
    else:
        t = np.concatenate([p[0] for p in parts])
        sensors = [name for p in parts for name in [p[1]] * len(p[0])]
        values = np.concatenate([p[2] for p in parts])
        scores = [row for p in parts for row in (p[3].tolist() if p[3] is not None else [None] * len(p[0]))]
    order = np.argsort(t, kind="stable")
    meta = {"roadbn.start": repr(start)} if start is not None else None
    return pa.table({
        "drive": pa.array([drive] * len(t), pa.string()),
        "t": pa.array(t[order], pa.float64()),
        "sensor": pa.array([sensors[i] for i in order.tolist()], pa.string()).dictionary_encode(),
        "value": pa.array(values[order], pa.float64(), mask=np.isnan(values[order])),
        "scores": pa.array([scores[i] for i in order.tolist()], pa.list_(pa.float32())),
    }, metadata=meta)


EXAMPLE_MAP = '''\
# roadbn import map: where each roadbn sensor and each bus column comes from in a measurement file,
# and how its values convert. Every value is  raw * scale + offset  in the given unit, then converted
# to roadbn's unit. A channel is an MDF or CSV channel name, or in a raw CAN log (MDF4 bus logging,
# BLF, ASC) "Message.Signal" of the DBC. Leave out the sensors your car does not have.

dbc = "vehicle.dbc"            # raw CAN logs only: the DBC file(s), relative to this map (a path or a list)

[csv]                          # CSV files only
time = "t"                     # the time column
time_unit = "s"                # its unit: s, ms, us, ns
delimiter = ","

[sensors.camera]               # the road-surface classifier
channel = "RoadCam.SurfaceClass"
classes = [0, 1, 2, 3, 4, 5, 6]  # the raw value of each class, in the order AD AW CD CW CbD CbW S
# scores = ["RoadCam.ScoreAD", "RoadCam.ScoreAW", "RoadCam.ScoreCD", "RoadCam.ScoreCW",
#           "RoadCam.ScoreCbD", "RoadCam.ScoreCbW", "RoadCam.ScoreS"]  # the 7 class scores, if logged
# unit = "%"                   # the scores' unit: 1 or %

[sensors.rcs_left]             # the acoustic wetness sensor behind the left front wheel
channel = "RCS_Left.WetLevel"  # its raw level, 0..65535
# levels = [0, 1, 2]           # instead: the sensor's codes of dry, damp, wet

[sensors.rcs_right]
channel = "RCS_Right.WetLevel"

[sensors.air_temperature]
channel = "Climate.OutsideTemp"
unit = "degC"                  # degC, K or degF
scale = 0.5
offset = -40.0

[sensors.speed]                # the vehicle speed
channel = "ESP.VehSpeed"
unit = "km/h"                  # m/s, km/h, mph or kn
# can_channel = 1              # a raw CAN log of several buses: the one that carries this message (CAN1 is 1)

# [sensors.friction_observer]  # a friction estimate of the car's own (roadbn runs its observer on the bus)
# channel = "Chassis.MuEstimate"

[bus]                          # the friction observer's inputs (roadbn import --bus BUS.parquet)
clock = "omega_fl"             # the bus table gets a row at each sample of this column (default: most samples)
max_hold = 0.1                 # s: a held value older than this is null and replay rejects the row

[bus.steering]                 # the angle at the front wheels, positive to the left
channel = "Steering.SteerWheelAngle"
unit = "deg"                   # rad or deg
ratio = 15.6                   # the channel is the steering-wheel angle: divided by this ratio
                               # (or give [bus.steering_wheel] and vehicle.steering_ratio in the car's config)

[bus.torque_fl]                # wheel torques: drive positive, brake negative
channel = "Torques.WheelTorqueFL"
unit = "N m"                   # N m or kN m
[bus.torque_fr]
channel = "Torques.WheelTorqueFR"
unit = "N m"
[bus.torque_rl]
channel = "Torques.WheelTorqueRL"
unit = "N m"
[bus.torque_rr]
channel = "Torques.WheelTorqueRR"
unit = "N m"

[bus.omega_fl]                 # wheel speeds
channel = "WheelSpeeds.OmegaFL"
unit = "rad/s"                 # rad/s, deg/s or rpm
[bus.omega_fr]
channel = "WheelSpeeds.OmegaFR"
unit = "rad/s"
[bus.omega_rl]
channel = "WheelSpeeds.OmegaRL"
unit = "rad/s"
[bus.omega_rr]
channel = "WheelSpeeds.OmegaRR"
unit = "rad/s"

[bus.yaw_rate]                 # positive to the left
channel = "Inertial.YawRate"
unit = "deg/s"
[bus.ax]                       # accelerations, ISO 8855: x forward, y left
channel = "Inertial.AccelX"
unit = "m/s^2"                 # m/s^2 or g
[bus.ay]
channel = "Inertial.AccelY"
unit = "m/s^2"
scale = -1.0                   # this sensor counts y to the right

# [bus.speed]                  # speed over ground (GNSS), optional
# channel = "GNSS.Speed"
# unit = "km/h"
'''
