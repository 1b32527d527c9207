"""The statuses of estimate rows: what the filter did with each event, as a code and its detail.

A row's status is one of :data:`STATUSES` (the estimate table's ``status``) with
a detail (``detail``: the reason, or what else happened; none for most rows).
``Posterior.status`` writes both as one text, ``"<status>: <detail>"``:

- ``ok``: applied; with a detail where something happened beside it (a
  friction observer that started afresh);
- ``deferred by the look-ahead to odometer <s> m``: a camera frame kept until
  the odometer reaches the road it shows;
- ``applied at once: no speed known for the look-ahead``;
- ``reordered: <status>``: a late event put back in its place (``reordered: ok``
  without a detail);
- ``rejected: <why>``: refused, with the belief before it.

:class:`Statuses` keeps many rows' statuses as arrays, the texts made only when read.
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import numpy as np

#: The rows' statuses in the order of their codes (the estimate table's ``status``); the detail says more.
STATUSES = ("ok", "deferred", "applied_at_once", "reordered", "rejected")
OK, DEFERRED, AT_ONCE, REORDERED, REJECTED = range(len(STATUSES))
#: The text that precedes a status's detail in ``Posterior.status`` (a row "ok" with a detail is its detail).
PREFIX = {DEFERRED: "deferred by the look-ahead to ", AT_ONCE: "applied at once: ", REORDERED: "reordered: ",
          REJECTED: "rejected: "}
#: The detail of a frame applied at once.
NO_SPEED = "no speed known for the look-ahead"


def _split(text: str) -> tuple[int, str | None]:
    """A status text as (code, detail); :func:`split_status`."""
    if text == "ok":
        return OK, None
    for code in (REJECTED, DEFERRED, AT_ONCE):
        if text.startswith(PREFIX[code]):
            return code, text[len(PREFIX[code]):]
    if text.startswith("reordered: "):
        inner = text[len("reordered: "):]
        return REORDERED, None if inner == "ok" else inner
    return OK, text  # what happened beside an ordinary row (a friction observer that started afresh)


def split_status(text: str) -> tuple[str, str | None]:
    """A filter's status text (``Posterior.status``) as the estimate table's (status, detail)."""
    code, detail = _split(text)
    return STATUSES[code], detail


def _joined(code: int, detail: str | None) -> str:
    """The status text of a code and its detail (the inverse of :func:`split_status`)."""
    if detail is None:
        return "reordered: ok" if code == REORDERED else "ok"
    return PREFIX[code] + detail if code != OK else detail


def odometer_detail(due: float) -> str:
    """A deferred frame's detail: the odometer at which it falls due."""
    return f"odometer {due:.2f} m"


class Statuses(Sequence):
    """The statuses of many rows, kept as the estimate table keeps them: ``code`` (int8, :data:`STATUSES`
    order) and ``detail`` (object: the text after the code, None for none). A deferred frame's detail
    (:func:`odometer_detail`) is kept as its odometer, ``due`` (NaN on every other row), and written only
    when it is read, so that a batch of rows takes no Python step per row. Row ``i`` reads as its status
    text (``Posterior.status``); an array or slice of rows reads as their ``Statuses``."""

    __slots__ = ("code", "detail", "due")

    def __init__(self, code: np.ndarray, detail: np.ndarray, due: np.ndarray):
        self.code, self.detail, self.due = code, detail, due

    @classmethod
    def ok(cls, n: int) -> "Statuses":
        return cls(np.zeros(n, np.int8), np.full(n, None, object), np.full(n, math.nan))

    @classmethod
    def of(cls, texts: "Iterable[str] | Statuses") -> "Statuses":
        """Status texts (or :class:`Statuses`, returned as they are) as :class:`Statuses`."""
        if isinstance(texts, Statuses):
            return texts
        texts = list(texts)
        out = cls.ok(len(texts))
        for i, text in enumerate(texts):
            if text != "ok":
                out[i] = text
        return out

    @classmethod
    def concat(cls, parts: "Sequence[Statuses]") -> "Statuses":
        return cls(*(np.concatenate([getattr(p, a) for p in parts]) for a in cls.__slots__))

    def __len__(self) -> int:
        return self.code.shape[0]

    def __getitem__(self, i):
        if isinstance(i, (int, np.integer)):
            code, detail = int(self.code[i]), self.detail[i]
            if detail is None and code == DEFERRED:
                detail = odometer_detail(float(self.due[i]))
            return _joined(code, detail)
        return Statuses(self.code[i], self.detail[i], self.due[i])

    def __setitem__(self, i: int, text: str) -> None:
        """Row ``i``'s status from its text."""
        self.code[i], self.detail[i] = _split(text)
        self.due[i] = math.nan

    def put(self, at, other: "Statuses") -> None:
        """Rows ``at`` (an index array or slice) <- the rows of ``other``."""
        self.code[at], self.detail[at], self.due[at] = other.code, other.detail, other.due

    def reordered(self, rows) -> None:
        """Rows ``rows`` came late and were put back in their place: status ``reordered``, their former
        status text the detail (none where it was ``ok``)."""
        for i in np.asarray(rows, np.int64).tolist():
            inner = self[i]
            self.code[i], self.detail[i], self.due[i] = REORDERED, None if inner == "ok" else inner, math.nan

    def __eq__(self, other) -> bool:
        if not isinstance(other, Sequence) or isinstance(other, str):
            return NotImplemented
        return len(self) == len(other) and list(self) == list(other)

    __hash__ = None  # mutable, like a list

    def __repr__(self) -> str:
        shown = [self[i] for i in range(min(len(self), 3))]
        return f"Statuses({len(self)} rows: {shown}{' ...' if len(self) > 3 else ''})"
