"""Reading a perception log from CSV text with a strict grammar and file-and-line errors.

A number cell is a plain decimal: an optional sign, ASCII digits with an optional
fraction, an optional exponent (``-1.5``, ``.5``, ``2e-3``).  Python's ``float`` accepts
more (``1_0``, non-ASCII digits, ``nan``, ``inf``, surrounding Unicode spaces); none of
those is read as a number here.  ``nan`` and ``inf`` are refused with their own message,
and so is a decimal that overflows.  A mode cell is a label of ``mode_names`` or, without
them, ASCII digits.  The file must be UTF-8 (a byte-order mark is allowed).
"""

from __future__ import annotations

import csv
import io
import os
import re
from collections.abc import Sequence

import numpy as np

from .log import PerceptionLog, check_names

__all__ = ["load_log"]

_NUMBER = re.compile(r"[+-]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")
_NONFINITE = re.compile(r"[+-]?(?:nan|inf|infinity)", re.IGNORECASE)
_INDEX = re.compile(r"[0-9]+")
_BLANK = " \t"


def _columns(value: object, name: str) -> tuple[str, ...]:
    if isinstance(value, str) or not isinstance(value, Sequence):
        raise ValueError(f"{name} must be a sequence of column names, got {value!r}")
    if not all(isinstance(c, str) and c for c in value):
        raise ValueError(f"{name} must hold non-empty strings, got {value!r}")
    return tuple(value)


def _read_table(path: str | os.PathLike, where: str, delimiter: str):
    """Header, rows and the file line on which each row starts."""
    with open(path, "rb") as handle:
        data = handle.read()
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data[:exc.start].count(b"\n") + 1
        raise ValueError(
            f"{where}, line {line}: the file is not UTF-8 text (byte {data[exc.start]:#04x}); "
            "save it as UTF-8"
        ) from None
    reader = csv.reader(io.StringIO(text, newline=""), delimiter=delimiter, strict=True)
    rows, lines = [], []
    try:
        header = next(reader, None)
        last = reader.line_num
        for row in reader:
            rows.append(row)
            lines.append(last + 1)
            last = reader.line_num
    except csv.Error as exc:
        raise ValueError(f"{where}, line {reader.line_num}: malformed CSV: {exc}") from None
    if header is None:
        raise ValueError(f"{where}: the file is empty; expected a header row")
    return [h.strip(_BLANK) for h in header], rows, lines


def _check_header(header: list[str], wanted: list[str], where: str) -> None:
    if len(set(header)) != len(header):
        dup = sorted({h for h in header if header.count(h) > 1})
        raise ValueError(f"{where}: duplicated column name(s) {dup} in the header")
    missing = [c for c in wanted if c not in header]
    if missing:
        raise ValueError(
            f"{where}: missing column(s) {', '.join(repr(c) for c in missing)}; the header "
            f"has {', '.join(repr(c) for c in header)}"
        )


def parse_number(text: str, place: str) -> float:
    """The value of one number cell under the strict grammar (module docstring)."""
    if _NUMBER.fullmatch(text):
        value = float(text)
        if np.isfinite(value):
            return value
        raise ValueError(f"{place}: {text!r} overflows a float")
    if _NONFINITE.fullmatch(text):
        raise ValueError(
            f"{place}: {text} is not allowed (NaN or infinite); drop or repair the row")
    raise ValueError(f"{place}: {text!r} is not a number")


class _Cells:
    """Cell access with the file, line and column in every error."""

    def __init__(self, where: str, header: list[str], rows: list[list[str]],
                 lines: list[int]) -> None:
        self.where, self.rows, self.lines = where, rows, lines
        self.index = {c: k for k, c in enumerate(header)}
        for row, line in zip(rows, lines, strict=True):
            if len(row) != len(header):
                raise ValueError(
                    f"{where}, line {line}: expected {len(header)} fields like the header, "
                    f"got {len(row)}"
                )

    def text(self, k: int, column: str) -> tuple[str, str]:
        place = f"{self.where}, line {self.lines[k]}, column {column!r}"
        text = self.rows[k][self.index[column]].strip(_BLANK)
        if not text:
            raise ValueError(f"{place}: empty cell")
        return text, place

    def numbers(self, column: str) -> np.ndarray:
        j = self.index[column]
        texts = [row[j].strip(_BLANK) for row in self.rows]
        match = _NUMBER.fullmatch
        for k, text in enumerate(texts):
            if match(text) is None:
                parse_number(*self.text(k, column))  # raises with the reason
        values = np.array(texts, dtype=float)  # every text is a plain decimal here
        bad = np.flatnonzero(~np.isfinite(values))
        if bad.size:
            parse_number(*self.text(int(bad[0]), column))
        return values

    def modes(self, column: str, labels: tuple[str, ...] | None) -> np.ndarray:
        out = np.empty(len(self.rows), dtype=np.int64)
        for k in range(len(self.rows)):
            text, place = self.text(k, column)
            if labels is not None:
                if text not in labels:
                    raise ValueError(
                        f"{place}: unknown mode label {text!r}; expected one of "
                        f"{', '.join(repr(s) for s in labels)}"
                    )
                out[k] = labels.index(text)
            elif not _INDEX.fullmatch(text):
                raise ValueError(
                    f"{place}: mode label {text!r} is not a non-negative integer; pass "
                    "mode_names= to use text labels"
                )
            elif int(text) >= len(self.rows):  # checked before it can overflow or allocate
                raise ValueError(
                    f"{place}: mode {text} is beyond what a log of {len(self.rows)} rows can "
                    f"show (modes 0 .. {len(self.rows) - 1}); pass mode_names= to declare "
                    "the modes"
                )
            else:
                out[k] = int(text)
        return out


def load_log(
    path: str | os.PathLike,
    *,
    time: str = "time",
    mode: str = "mode",
    measurement: Sequence[str] = (),
    truth: Sequence[str] = (),
    mode_names: Sequence[str] | None = None,
    delimiter: str = ",",
) -> PerceptionLog:
    """Read a perception log from a CSV file with a header row.

    Parameters
    ----------
    path : str or path-like
        The CSV file (UTF-8, a byte-order mark allowed), one row per sample (or per mode
        change for an event log).
    time, mode : str
        Names of the time column (seconds) and of the mode column.
    measurement, truth : sequence of str
        Names of the measured-output columns and of the ground-truth state columns, in
        order (empty: not read).
    mode_names : sequence of str, optional
        The mode labels used in the mode column, in mode order (for instance
        ``["misdetected", "detected"]`` or ``["0", "1"]``).  Without it the column must
        hold non-negative integers below the number of rows.
    delimiter : str
        Field separator, one character.

    Returns
    -------
    PerceptionLog

    Raises
    ------
    ValueError
        If the file is not UTF-8 or not well-formed CSV, a column is missing, a cell is
        empty, not a plain decimal number (the grammar of the module docstring), NaN or
        infinite, a mode label is unknown, or times are not strictly increasing; the
        message names the file, the line (where the row starts, quoted line breaks
        counted) and the column.

    Examples
    --------
    >>> import os, tempfile, mjls
    >>> path = os.path.join(tempfile.mkdtemp(), "log.csv")
    >>> _ = open(path, "w").write("time,flag,d\\n0,lost,1.5\\n0.1,seen,1.4\\n0.2,seen,1.2\\n")
    >>> log = mjls.load_log(path, mode="flag", measurement=["d"],
    ...                     mode_names=["lost", "seen"])
    >>> log.mode.tolist(), log.measurement.shape
    ([0, 1, 1], (1, 3))
    >>> mjls.load_log(path, mode="flag", mode_names=["lost", "found"])
    Traceback (most recent call last):
    ...
    ValueError: ...log.csv, line 3, column 'flag': unknown mode label 'seen'; expected ...
    """
    where = os.fspath(path)
    labels = None if mode_names is None else check_names(mode_names, None, "mode_names", "")
    if not isinstance(delimiter, str) or len(delimiter) != 1 or delimiter in '"\r\n':
        raise ValueError(f"delimiter must be one character other than a quote or a line "
                         f"break, got {delimiter!r}")
    for value, name in ((time, "time"), (mode, "mode")):
        if not isinstance(value, str) or not value:
            raise ValueError(f"{name} must be a column name (a non-empty string), got {value!r}")
    measurement, truth = _columns(measurement, "measurement"), _columns(truth, "truth")
    header, rows, lines = _read_table(path, where, delimiter)
    _check_header(header, [time, mode, *measurement, *truth], where)
    if len(rows) < 2:
        raise ValueError(f"{where}: a log needs at least 2 data rows, got {len(rows)}")
    cells = _Cells(where, header, rows, lines)
    t = cells.numbers(time)
    modes = cells.modes(mode, labels)

    def block(columns: tuple[str, ...]) -> np.ndarray | None:
        return np.array([cells.numbers(c) for c in columns]) if columns else None

    y, x = block(measurement), block(truth)
    try:
        return PerceptionLog(
            t, modes, y, x, mode_names=labels, measurement_names=measurement or None,
            truth_names=truth or None, _lines=tuple(lines),
        )
    except ValueError as exc:
        raise ValueError(f"{where}: {exc}") from None
