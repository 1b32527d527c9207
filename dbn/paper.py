"""The paper's network, built from its data file ``data/paper_network.json``.

The data file holds every table as printed (in percent) with its provenance,
and the errata readings that make each printed row a distribution (the README
lists them). The camera's confusion matrix is not printed in the paper; the
file ``data/camera_illustrative.json`` is an illustrative stand-in, and a
user's own matrix can be loaded with :func:`load_confusion_matrix`.
"""
from __future__ import annotations

import csv
import io
import itertools
import json
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .network import CPT, BayesNet, Variable, check_table, row_label

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

DATA = Path(__file__).parent / "data"
PAPER_FILE = DATA / "paper_network.json"
ILLUSTRATIVE_CAMERA = DATA / "camera_illustrative.json"

#: Camera classes, in S_C order: (pavement, weather) of each class; snow has no pavement.
CAMERA_CLASSES = ("AD", "AW", "CD", "CW", "CbD", "CbW", "S")
_CAMERA_OF = {("asphalt", "dry"): 0, ("asphalt", "wet"): 1, ("concrete", "dry"): 2,
              ("concrete", "wet"): 3, ("cobblestone", "dry"): 4, ("cobblestone", "wet"): 5}
UNITS = {"probability": 1.0, "percent": 100.0}


def camera_row(pavement: str, weather: str) -> int:
    """Row of the confusion matrix for a true (pavement, weather): snow is one row for every pavement."""
    return 6 if weather == "snow" else _CAMERA_OF[pavement, weather]


def load_confusion_matrix(path: str | Path, units: str | None = None) -> np.ndarray:
    """Read a 7x7 camera confusion matrix (rows: true class, columns: predicted).

    JSON: ``{"units": ..., "classes": [...], "matrix": [[...], ...]}``. CSV: seven
    rows of seven numbers, optionally with a header row of class names and a
    first column of class names. ``units`` is ``"probability"`` (rows sum to 1),
    ``"percent"`` (rows sum to 100) or ``"counts"`` (rows are normalised); it
    defaults to the JSON file's ``units`` or, for CSV, to ``"probability"``.
    Class names, where given, must be in S_C order (AD, AW, CD, CW, CbD, CbW, S).
    """
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"confusion matrix file {path} is a folder; give a JSON or CSV file")
    if not path.is_file():
        raise ValueError(f"confusion matrix file {path} does not exist")
    classes = None
    try:
        text = path.read_text(encoding="utf-8-sig")  # a spreadsheet's export may start with a byte-order mark
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not a text file (JSON or CSV, UTF-8)") from None
    if path.suffix.lower() == ".json":
        try:
            doc = json.loads(text)
            matrix = doc["matrix"]
        except (json.JSONDecodeError, KeyError, TypeError) as err:
            raise ValueError(f"{path}: not a confusion-matrix JSON file with a 'matrix' entry ({err})") from None
        classes = doc.get("classes")
        units = units or doc.get("units", "probability")
    else:
        rows = [r for r in csv.reader(io.StringIO(text, newline="")) if any(c.strip() for c in r)]
        if rows and not any(_is_number(c) for c in rows[0]):
            classes, rows = [c.strip() for c in rows[0] if c.strip()], rows[1:]
        if rows and all(r and not _is_number(r[0]) for r in rows):
            rows = [r[1:] for r in rows]
        try:
            matrix = [[float(c) for c in r] for r in rows]
        except ValueError as err:
            raise ValueError(f"{path}: a matrix entry is not a number ({err})") from None
        units = units or "probability"
    if classes is not None and tuple(classes) != CAMERA_CLASSES:
        raise ValueError(f"{path}: classes {list(classes)} must be {list(CAMERA_CLASSES)}, in that order")
    return camera_matrix(matrix, units=units, name=str(path))


def camera_matrix(matrix: ArrayLike, units: str = "probability",
                  name: str = "camera confusion matrix") -> np.ndarray:
    """Validate a 7x7 confusion matrix and return it as probabilities."""
    try:
        arr = np.array(matrix, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: the matrix is not a 7x7 array of numbers") from None
    if arr.shape != (7, 7):
        raise ValueError(f"{name}: the matrix must be 7x7 (classes {', '.join(CAMERA_CLASSES)}), got shape {arr.shape}")
    if units == "counts":
        if not np.all(np.isfinite(arr)) or np.any(arr < 0):
            raise ValueError(f"{name}: counts must be finite and non-negative")
        sums = arr.sum(axis=1)
        if np.any(sums <= 0):
            raise ValueError(f"{name}: row {CAMERA_CLASSES[int(np.argmin(sums))]} has no counts")
        arr = arr / sums[:, None]
    elif isinstance(units, str) and units in UNITS:
        arr = from_percent(arr) if units == "percent" else arr / UNITS[units]
    else:
        raise ValueError(f"{name}: units must be 'probability', 'percent' or 'counts', got {units!r}")
    true = Variable("true class", CAMERA_CLASSES)
    predicted = Variable("S_C", CAMERA_CLASSES)
    return check_table(name, predicted, [true], arr)


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _table_from_rows(name: str, spec: dict, variable: Variable, parents: list[Variable]) -> np.ndarray:
    """Apply a table's errata readings to its printed rows and return probabilities."""
    shape = tuple(p.card for p in parents) + (variable.card,)
    if spec.get("uniform"):
        return np.full(shape, 1.0 / variable.card)
    rows = dict(spec["rows"])
    wanted = {row_label(parents, c): c for c in itertools.product(*(range(p.card) for p in parents))}
    for label in rows:
        if label not in wanted:
            raise ValueError(f"table {name}: row {label!r} is not a configuration of its parents")
    table = np.empty(shape)
    for label, config in wanted.items():
        if label not in rows:
            raise ValueError(f"table {name}: row {label!r} is missing")
        row = np.array(rows[label], dtype=np.float64)
        if row.shape != (variable.card,):
            raise ValueError(f"table {name}, row {label}: needs {variable.card} entries, got {row.shape[0]}")
        table[config] = row
    for fix in spec.get("errata", []):
        config = wanted[fix["row"]]
        for state, value in fix.get("set", {}).items():
            table[config + (variable.index(state),)] = value
        if fix.get("normalise"):
            table[config] = table[config] / table[config].sum() * 100.0
    return from_percent(table)


def from_percent(arr: np.ndarray) -> np.ndarray:
    """Percentages as the probabilities they stand for: 0.9 % is 0.009 (the float nearest it), not
    0.9 / 100 = 0.009000000000000001, so that a table written back reads as it was given."""
    return np.array([float(f"{x:.15g}") for x in (arr / 100.0).ravel()]).reshape(arr.shape)


def load_network(path: str | Path = PAPER_FILE, camera: str | Path | ArrayLike | None = None) -> BayesNet:
    """Build a network from a data file in the format of ``paper_network.json``.

    ``camera`` replaces the camera confusion matrix: a path (see
    :func:`load_confusion_matrix`) or a 7x7 array of probabilities.
    """
    path = Path(path)
    doc = json.loads(path.read_text())
    variables = {n: Variable(n, v["states"]) for n, v in doc["variables"].items()}
    specs = doc["cpts"]
    cpts = []
    for name, spec in specs.items():
        if "same_as" in spec:
            spec = {**specs[spec["same_as"]], "source": spec.get("source", "")}
        var = variables[name]
        parents = [variables[p] for p in spec["parents"]]
        if "confusion_matrix" in spec:
            if camera is None:
                matrix = load_confusion_matrix(path.parent / spec["confusion_matrix"])
            elif isinstance(camera, (str, Path)):
                matrix = load_confusion_matrix(camera)
            else:
                matrix = camera_matrix(camera)
            table = np.array([[matrix[camera_row(r, w)] for w in parents[1].states]
                              for r in parents[0].states])
        else:
            table = _table_from_rows(name, spec, var, parents)
        cpts.append(CPT(var, tuple(parents), table, source=spec.get("source", "")))
    return BayesNet(cpts)


def paper_network(camera: str | Path | ArrayLike | None = None) -> BayesNet:
    """The paper's static network.

    Without ``camera`` it uses the shipped illustrative confusion matrix, which
    is not the paper's (the paper prints its matrix only as a figure).
    """
    return load_network(PAPER_FILE, camera=camera)
