"""One configuration file per car: everything that a user's car and sensors change.

A TOML file (every table and key optional; a missing key keeps its default):

* ``[vehicle]``: the fields of :class:`sensors.vehicle.VehicleParams` (SI units);
* ``[observer]``: the fields of :class:`sensors.observer.ObserverSettings`;
* ``[bus]``: the plausible range of each bus signal (:class:`sensors.observer.BusLimits`);
  a sample beyond it is refused;
* ``[camera]``: ``matrix`` and ``degraded_matrix``, the confusion matrices of
  the nominal and the degraded camera mode (rows: true class, columns:
  predicted class, in the order AD AW CD CW CbD CbW S), each given inline as 7
  rows of 7 probabilities or as the path of a JSON or CSV matrix file
  (relative to the configuration file);
* ``[rcs]``: ``thresholds = [damp, wet]``, the raw levels (0..65535) at which
  the acoustic sensors' level becomes damp and wet;
* ``[air_temperature]``: ``noise``, the sensor's standard deviation in degC;
* ``[model]``: every parameter of ``dbn.road_model``: the switches
  ``rcs_lag``, ``camera_mode``, ``tempering``, ``persistent_friction``, the time and distance
  constants, and the subtables ``[model.outlier]`` and
  ``[model.decorrelation]`` and ``[model.decorrelation_length]`` (one value per channel);
* ``[tables.NODE]``: replacements of the paper's tables, one key per row (the
  row's parent states joined by "/", e.g. ``"yes/T1"``) holding the row's
  probabilities; nodes R, P, S_T, T, W, mu_max, S_FO, S_RCS1, S_RCS2;
* ``[filter]``: ``reorder_window`` (s), ``look_ahead`` (m) and ``frames_ahead``.

An unknown table or key, a value of the wrong type or outside its range, or a
matrix row that does not sum to 1 (within 1e-6) raises :class:`ConfigError`
naming the file, the key and what is allowed. :func:`default_toml` is the
complete default file, every key with its unit and meaning; read back it gives
the defaults exactly.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

import dbn
from dbn.network import ROW_SUM_TOL, row_label
from dbn.paper import CAMERA_CLASSES, ILLUSTRATIVE_CAMERA, load_confusion_matrix
from dbn.road import (_DOC as ROAD_DOC, CHANNEL_NODES, DEFAULT_DECORRELATION, DEFAULT_DECORRELATION_LENGTH,
                      DEFAULT_OUTLIER, DEFAULTS, MAY_BE_ZERO, REPLACEABLE_TABLES, degraded_camera_matrix)
from sensors import AcousticSensor, AirTemperature, Camera, FrictionClass, Speed
from sensors.settings import BusLimits, ObserverSettings
from sensors.vehicle import VehicleParams

if TYPE_CHECKING:
    from sensors.observer import FrictionObserver

#: Upper bounds of the filter's settings: a longer reorder window keeps unbounded history,
#: a longer look-ahead is no camera's.
MAX_REORDER_WINDOW = 60.0
MAX_LOOK_AHEAD = 1000.0
#: The most camera frames of the road ahead that a row's belief may condition on (``frames_ahead``).
MAX_FRAMES_AHEAD = 1024
#: Largest deviation of a configured matrix or table row from a sum of 1.
CONFIG_ROW_TOL = 1e-6
#: The road model's switches and their defaults (``dbn.road_model``'s).
SWITCHES = {"rcs_lag": True, "camera_mode": True, "tempering": True, "persistent_friction": False}
SECTIONS = ("vehicle", "observer", "bus", "camera", "rcs", "air_temperature", "model", "tables", "filter")


class ConfigError(ValueError):
    """A configuration that cannot be used; the message names the file, the key and what is allowed."""


@dataclass(frozen=True, eq=False)
class Config:
    """A car and its sensors, resolved: every value set, every matrix as probabilities."""

    vehicle: VehicleParams = field(default_factory=VehicleParams)
    observer: ObserverSettings = field(default_factory=ObserverSettings)
    bus: BusLimits = field(default_factory=BusLimits)
    camera_matrix: np.ndarray = field(default_factory=lambda: load_confusion_matrix(ILLUSTRATIVE_CAMERA))
    degraded_matrix: np.ndarray = field(default_factory=degraded_camera_matrix)
    rcs_thresholds: tuple = (1500, 8000)
    air_noise: float = 0.5
    switches: dict = field(default_factory=lambda: dict(SWITCHES))
    parameters: dict = field(default_factory=lambda: dict(DEFAULTS))
    outlier: dict = field(default_factory=lambda: dict(DEFAULT_OUTLIER))
    decorrelation: dict = field(default_factory=lambda: dict(DEFAULT_DECORRELATION))
    decorrelation_length: dict = field(default_factory=lambda: dict(DEFAULT_DECORRELATION_LENGTH))
    tables: dict = field(default_factory=dict)   # node -> CPT array, only the replaced ones
    reorder_window: float = 0.5
    look_ahead: float = 6.3
    frames_ahead: int = 16
    source: str = "defaults"

    def as_dict(self) -> dict:
        """The configuration as the nested tables of its TOML file (every key, matrices inline)."""
        return {
            "vehicle": dataclasses.asdict(self.vehicle),
            "observer": dataclasses.asdict(self.observer),
            "bus": dataclasses.asdict(self.bus),
            "camera": {"matrix": self.camera_matrix.tolist(), "degraded_matrix": self.degraded_matrix.tolist()},
            "rcs": {"thresholds": list(self.rcs_thresholds)},
            "air_temperature": {"noise": self.air_noise},
            "model": {**self.switches, **self.parameters, "outlier": dict(self.outlier),
                      "decorrelation": dict(self.decorrelation),
                      "decorrelation_length": dict(self.decorrelation_length)},
            "tables": {name: _table_rows(name, table) for name, table in self.tables.items()},
            "filter": {"reorder_window": self.reorder_window, "look_ahead": self.look_ahead,
                       "frames_ahead": self.frames_ahead},
        }

    def digest(self) -> str:
        """A hash of every value (not of the file's text or place): equal for equal configurations.
        Worked out once: a configuration is not changed once made (``dataclasses.replace`` makes another)."""
        digest = self.__dict__.get("_digest")
        if digest is None:
            text = json.dumps(self.as_dict(), sort_keys=True, separators=(",", ":"))
            digest = hashlib.sha256(text.encode()).hexdigest()[:16]
            object.__setattr__(self, "_digest", digest)
        return digest

    def road_model(self) -> dbn.DynamicNetwork:
        """The dynamic road model of this configuration, built once per process and shared."""
        return _cached(_MODELS, self.digest(), lambda: dbn.road_model(
            **self.switches, outlier=self.outlier, decorrelation=self.decorrelation,
            decorrelation_length=self.decorrelation_length, camera=self.camera_matrix,
            degraded_camera=self.degraded_matrix, tables=self.tables, **self.parameters))

    def readers(self) -> dict:
        """The reading model of every sensor by sensor name (camera, rcs_left, rcs_right,
        air_temperature, friction_observer, speed), built once per process and shared (they are
        immutable)."""
        return _cached(_READERS, self.digest(), self._build_readers)

    def _build_readers(self) -> dict:
        rcs_table = self.tables.get("S_RCS1")
        left = AcousticSensor("rcs_left", tuple(self.rcs_thresholds), **({} if rcs_table is None else
                                                                         {"table": rcs_table}))
        rcs_table = self.tables.get("S_RCS2")
        right = AcousticSensor("rcs_right", tuple(self.rcs_thresholds), **({} if rcs_table is None else
                                                                           {"table": rcs_table}))
        return {"camera": Camera(self.camera_matrix, self.degraded_matrix), "rcs_left": left, "rcs_right": right,
                "air_temperature": AirTemperature(self.air_noise), "friction_observer": FrictionClass(),
                "speed": Speed()}

    def friction_observer(self) -> FrictionObserver:
        """A fresh friction observer of this car."""
        from sensors.observer import FrictionObserver

        return FrictionObserver(self.vehicle, self.observer, limits=self.bus)


_MODELS: dict = {}
_READERS: dict = {}


def _cached(cache: dict, key: str, build):
    """``cache[key]``, built by ``build()`` when missing; a process keeps the 8 most recent."""
    value = cache.pop(key, None)
    if value is None:
        value = build()
    cache[key] = value
    while len(cache) > 8:
        del cache[next(iter(cache))]
    return value


def _row_configs(name: str) -> dict:
    """A replaceable table's row keys (the parents' states joined by '/'; 'prior' for a root) -> row index."""
    cpt = dbn.paper_network().cpts[name]
    return {row_label(cpt.parents, c) or "prior": c for c in np.ndindex(cpt.table.shape[:-1])}


def _table_rows(name: str, table: np.ndarray) -> dict:
    return {label: table[c].tolist() for label, c in _row_configs(name).items()}


# -- reading -------------------------------------------------------------------------------------

def load_config(source: str | Path | Mapping[str, object] | Config | None = None) -> Config:
    """A :class:`Config` from a TOML file's path, a mapping of its tables, a Config, or None (defaults)."""
    if source is None:
        return Config()
    if isinstance(source, Config):
        return source
    if isinstance(source, Mapping):
        return _from_tables(dict(source), "configuration", None)
    if not isinstance(source, (str, Path)):
        raise ConfigError(f"a configuration is a TOML file's path, a mapping of its tables or a Config, not "
                          f"{type(source).__name__}")
    path = Path(source)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such configuration file") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"{path}: cannot be read ({err})") from None
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{path}: not a valid TOML file ({err})") from None
    return _from_tables(doc, str(path), path.parent)


def _from_tables(doc: dict, where: str, folder: Path | None) -> Config:
    def fail(message):
        raise ConfigError(f"{where}: {message}")

    unknown = sorted(set(doc) - set(SECTIONS))
    if unknown:
        fail(f"unknown table [{unknown[0]}]; the tables are {', '.join(f'[{s}]' for s in SECTIONS)}")
    for name, section in doc.items():
        if not isinstance(section, dict):
            fail(f"{name} must be a table ([{name}]), got {type(section).__name__}")
    kw = {}
    try:
        kw["vehicle"] = _dataclass_section(VehicleParams, doc.get("vehicle", {}), "vehicle")
        kw["observer"] = _dataclass_section(ObserverSettings, doc.get("observer", {}), "observer")
        kw["bus"] = _dataclass_section(BusLimits, doc.get("bus", {}), "bus")
        camera = _keys(doc.get("camera", {}), "camera", ("matrix", "degraded_matrix"))
        if "matrix" in camera:
            kw["camera_matrix"] = _matrix(camera["matrix"], "camera.matrix", folder)
        if "degraded_matrix" in camera:
            kw["degraded_matrix"] = _matrix(camera["degraded_matrix"], "camera.degraded_matrix", folder)
        rcs = _keys(doc.get("rcs", {}), "rcs", ("thresholds",))
        if "thresholds" in rcs:
            kw["rcs_thresholds"] = _thresholds(rcs["thresholds"])
        air = _keys(doc.get("air_temperature", {}), "air_temperature", ("noise",))
        if "noise" in air:
            kw["air_noise"] = _number(air["noise"], "air_temperature.noise", 0.01, 20.0, "degC")
        kw.update(_model_section(doc.get("model", {})))
        kw["tables"] = _tables_section(doc.get("tables", {}))
        filt = _keys(doc.get("filter", {}), "filter", ("reorder_window", "look_ahead", "frames_ahead"))
        if "reorder_window" in filt:
            kw["reorder_window"] = _number(filt["reorder_window"], "filter.reorder_window", 0.0,
                                           MAX_REORDER_WINDOW, "s")
        if "look_ahead" in filt:
            kw["look_ahead"] = _number(filt["look_ahead"], "filter.look_ahead", 0.0, MAX_LOOK_AHEAD, "m")
        if "frames_ahead" in filt:
            n = filt["frames_ahead"]
            if isinstance(n, bool) or not isinstance(n, int) or not 0 <= n <= MAX_FRAMES_AHEAD:
                raise ValueError(f"filter.frames_ahead = {n!r} must be a whole number of frames, 0..{MAX_FRAMES_AHEAD}")
            kw["frames_ahead"] = n
    except ValueError as err:
        fail(str(err))
    return Config(**kw, source=where)


def _keys(section: dict, name: str, allowed) -> dict:
    unknown = sorted(set(section) - set(allowed))
    if unknown:
        raise ValueError(f"unknown key {name}.{unknown[0]}; the keys of [{name}] are {', '.join(allowed)}")
    return section


def _number(value, key: str, lo: float, hi: float, unit: str = "") -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{key} = {value!r} must be a number ({unit or 'no unit'})")
    if not (math.isfinite(value) and lo <= value <= hi):
        raise ValueError(f"{key} = {value!r} must be within {lo:g}..{hi:g} {unit}".rstrip())
    return float(value)


def _dataclass_section(cls, section: dict, name: str):
    allowed = [f.name for f in dataclasses.fields(cls)]
    _keys(section, name, allowed)
    values = {}
    for f in dataclasses.fields(cls):
        if f.name not in section:
            continue
        value = section[f.name]
        if f.type in ("bool", bool):
            if not isinstance(value, bool):
                raise ValueError(f"{name}.{f.name} = {value!r} must be true or false")
        elif f.type in ("int", int):
            if isinstance(value, bool) or not isinstance(value, int):
                raise ValueError(f"{name}.{f.name} = {value!r} must be an integer")
        elif isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"{name}.{f.name} = {value!r} must be a number ({f.metadata.get('unit') or 'no unit'})")
        else:
            value = float(value)
        values[f.name] = value
    return cls(**values)   # each class checks its ranges and names the key


def _rows(value, key: str, shape: tuple) -> np.ndarray:
    """Nested lists of probabilities of ``shape``, each row (last axis) summing to 1 within
    :data:`CONFIG_ROW_TOL`; rows off by more than the networks' own tolerance are normalised."""
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{key} must be nested lists of numbers of shape {shape}") from None
    if arr.shape != shape:
        raise ValueError(f"{key} has shape {arr.shape}, needs {shape}")
    if not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ValueError(f"{key}: every entry must be a finite probability >= 0")
    sums = arr.sum(axis=-1)
    bad = np.argwhere(np.abs(sums - 1.0) > CONFIG_ROW_TOL)
    if bad.size:
        i = tuple(int(x) for x in bad[0])
        raise ValueError(f"{key}: row {i[0] if len(i) == 1 else i} sums to {sums[i]:.9g}, not 1 (within "
                         f"{CONFIG_ROW_TOL:g}); give probabilities")
    off = np.abs(sums - 1.0) > ROW_SUM_TOL
    arr[off] /= sums[off][..., None]
    return arr


def _matrix(value, key: str, folder: Path | None) -> np.ndarray:
    if isinstance(value, str):
        path = Path(value) if folder is None else folder / value
        try:
            return load_confusion_matrix(path)
        except ValueError as err:
            raise ValueError(f"{key} = {value!r}: {err}") from None
    return _rows(value, f"{key} (rows {' '.join(CAMERA_CLASSES)})", (7, 7))


def _thresholds(value) -> tuple:
    if (not isinstance(value, list) or len(value) != 2
            or not all(isinstance(v, int) and not isinstance(v, bool) for v in value)
            or not 0 < value[0] < value[1] <= 65535):
        raise ValueError(f"rcs.thresholds = {value!r} must be two integers [damp, wet] with 0 < damp < wet <= 65535")
    return tuple(value)


def _model_section(section: dict) -> dict:
    allowed = [*SWITCHES, *DEFAULTS, "outlier", "decorrelation", "decorrelation_length"]
    _keys(section, "model", allowed)
    switches = dict(SWITCHES)
    parameters = dict(DEFAULTS)
    for k in SWITCHES:
        if k in section:
            if not isinstance(section[k], bool):
                raise ValueError(f"model.{k} = {section[k]!r} must be true or false")
            switches[k] = section[k]
    for k in DEFAULTS:
        if k in section:
            unit = ROAD_DOC["parameters"][k]["unit"]
            parameters[k] = _number(section[k], f"model.{k}", 0.0 if k in MAY_BE_ZERO else 1e-3, 1e9, unit)
    per_channel = {}
    for name, default, lo, hi, unit in (("outlier", DEFAULT_OUTLIER, 0.0, 0.5, "probability"),
                                        ("decorrelation", DEFAULT_DECORRELATION, 0.0, 1e6, "s"),
                                        ("decorrelation_length", DEFAULT_DECORRELATION_LENGTH, 0.0, 1e6, "m")):
        values = dict(default)
        sub = section.get(name, {})
        if not isinstance(sub, dict):
            raise ValueError(f"model.{name} must be a table ([model.{name}]) with one value per channel")
        _keys(sub, f"model.{name}", list(CHANNEL_NODES))
        for channel, v in sub.items():
            values[channel] = _number(v, f"model.{name}.{channel}", lo, hi, unit)
        per_channel[name] = values
    return {"switches": switches, "parameters": parameters, **per_channel}


def _tables_section(section: dict) -> dict:
    _keys(section, "tables", REPLACEABLE_TABLES)
    tables = {}
    for name, rows in section.items():
        if not isinstance(rows, dict):
            raise ValueError(f"tables.{name} must be a table ([tables.{name}]) with one key per row")
        configs = _row_configs(name)
        labels = list(configs)
        shape = dbn.paper_network().cpts[name].table.shape
        _keys(rows, f"tables.{name}", labels)
        missing = [label for label in labels if label not in rows]
        if missing:
            raise ValueError(f"tables.{name}: row {missing[0]!r} is missing; a table gives every row "
                             f"({', '.join(repr(x) for x in labels)})")
        table = np.empty(shape)
        for label, c in configs.items():
            table[c] = _rows(rows[label], f"tables.{name}.{label}", shape[-1:])
        tables[name] = table
    return tables


# -- writing -------------------------------------------------------------------------------------

def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, (list, tuple)):
        if value and isinstance(value[0], (list, tuple)):
            return "[\n" + "".join(f"    {_toml_value(v)},\n" for v in value) + "]"
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"no TOML form for {type(value).__name__}")


def _key(name: str) -> str:
    return name if name.replace("_", "").isalnum() else json.dumps(name)


def _comment(text: str, width: int = 100) -> list[str]:
    lines, line = [], "#"
    for word in text.split():
        if len(line) + 1 + len(word) > width and line != "#":
            lines.append(line)
            line = "#"
        line += " " + word
    return lines + [line]


def _field_docs(cls) -> dict:
    out = {}
    for f in dataclasses.fields(cls):
        m = f.metadata
        unit = f" [{m['unit']}]" if m.get("unit") else ""
        out[f.name] = f"{m['doc']}{unit}" + ("; {:g}..{:g}".format(*m["range"]) if "range" in m else "")
    return out


def to_toml(config: Config | None = None, header: str | None = None) -> str:
    """The TOML file of ``config`` (default: the defaults), every key with its unit and meaning."""
    config = config or Config()
    d = config.as_dict()
    docs = {"vehicle": _field_docs(VehicleParams), "observer": _field_docs(ObserverSettings),
            "bus": _field_docs(BusLimits),
            "camera": {"matrix": "confusion matrix of the nominal camera: rows true class, columns predicted class, "
                                 f"in the order {' '.join(CAMERA_CLASSES)}; each row holds probabilities summing "
                                 "to 1; or the path of a JSON or CSV matrix file, relative to this file",
                       "degraded_matrix": "confusion matrix of the degraded camera mode (glare, spray, "
                                          "reflections), as matrix"},
            "rcs": {"thresholds": "raw levels (0..65535) at which the acoustic sensors read damp and wet; "
                                  "below the first: dry"},
            "air_temperature": {"noise": "standard deviation of the air-temperature sensor [degC]; 0.01..20"},
            "model": {**{k: f"switch: {t}" for k, t in (
                ("rcs_lag", "the acoustic sensors' latency node W_RCS"),
                ("camera_mode", "the camera-mode node M (nominal or degraded)"),
                ("tempering", "readings tempered by their channel's decorrelation time and length"),
                ("persistent_friction", "the road's friction rank mu_rank persists along the road, so that "
                                        "a friction-observer estimate narrows mu_max over the stretch after "
                                        "it (8 times the state); off: mu_max drawn afresh at every slice"))},
                      **{k: f"[{v['unit']}] {v['why']}" for k, v in ROAD_DOC["parameters"].items()}},
            "filter": {"reorder_window": "how late an event may arrive and still be put in its place [s]; 0..60",
                       "look_ahead": "distance ahead of the vehicle that the camera's frame shows [m]; 0..1000",
                       "frames_ahead": "deferred camera frames (the road ahead, not yet reached) that each row's "
                                       "belief also conditions on, the nearest first; 0: only the evidence "
                                       "applied so far; 0..1024. 16 holds the whole look-ahead down to 6 m/s at "
                                       "15 frames a second; on the tuning seeds (21, 22) 32 gave the same "
                                       "accuracy and 8 within 0.1 point, and each frame costs a pass"}}
    lines = _comment(header or "roadbn configuration: one car and its sensors. Every table and key is "
                     "optional; a missing one keeps the default shown here.")
    for section in SECTIONS:
        if section == "tables":
            continue
        lines += ["", f"[{section}]"]
        for key, value in d[section].items():
            if isinstance(value, dict):
                continue
            lines += _comment(docs[section][key])
            lines.append(f"{_key(key)} = {_toml_value(value)}")
        for key, value in d[section].items():
            if isinstance(value, dict):
                lines += ["", f"[{section}.{key}]"] + _comment(ROAD_DOC[key]["why"])
                lines += [f"{_key(k)} = {_toml_value(v)}" for k, v in value.items()]
    lines += [""] + _comment("[tables.NODE]: replacements of the paper's tables (a fit to a user's drives, say), "
                             f"for the nodes {', '.join(REPLACEABLE_TABLES)}: one key per row, the parents' "
                             "states joined by '/', holding the row's probabilities. The paper's tables apply "
                             "where none is given; for example, Table 5 (the friction observer):")
    lines.append("# [tables.S_FO]")
    lines += [f"# {_key(label)} = {_toml_value(row)}"
              for label, row in _table_rows("S_FO", dbn.paper_network().cpts["S_FO"].table).items()]
    for name, rows in d["tables"].items():
        lines += ["", f"[tables.{name}]"] + [f"{_key(label)} = {_toml_value(row)}" for label, row in rows.items()]
    return "\n".join(lines) + "\n"


def default_toml() -> str:
    """The complete default configuration file (``roadbn config``)."""
    return to_toml(Config())
