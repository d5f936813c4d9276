"""Short text and HTML summaries of result objects: one mechanism for every result class.

A summary lists rows ``name = value  note`` whose names are the attribute (or keyword)
names a user can read back or pass in; numbers have 4 significant digits and matrices are
written out only when small.
"""

from __future__ import annotations

import html
from collections.abc import Sequence
from typing import Any

import numpy as np

#: Matrices with more entries than this are summarised by their shape.
MAX_ENTRIES = 12

Row = tuple[str, str, str]


def num(x: Any, digits: int = 4) -> str:
    """A number with ``digits`` significant digits (``None`` as ``None``)."""
    if x is None:
        return "None"
    if isinstance(x, (bool, np.bool_)):
        return str(bool(x))
    return f"{float(x):.{digits}g}"


def nums(values: Sequence[Any], digits: int = 4) -> str:
    return ", ".join(num(v, digits) for v in values)


def matrix(M: Any) -> str:
    """A small matrix in brackets with 4 significant digits, a large one as its shape."""
    M = np.asarray(M, dtype=float)
    if M.size > MAX_ENTRIES:
        return f"<{' x '.join(str(d) for d in M.shape)} array>"
    if M.ndim == 0:
        return num(M)
    if M.ndim == 1:
        return "[" + ", ".join(num(v + 0.0) for v in M) + "]"
    return "[" + ", ".join(matrix(row) for row in M) + "]"


def text(title: str, rows: Sequence[Row]) -> str:
    width = max((len(name) for name, _, _ in rows), default=0)
    lines = [title]
    for name, value, note in rows:
        line = f"  {name:<{width}} = {value}"
        lines.append(f"{line}   ({note})" if note else line)
    return "\n".join(lines)


def html_table(title: str, rows: Sequence[Row]) -> str:
    body = "".join(
        f"<tr><td><code>{html.escape(name)}</code></td><td>{html.escape(value)}</td>"
        f"<td>{html.escape(note)}</td></tr>" for name, value, note in rows)
    return (f"<div><p><b>{html.escape(title)}</b></p>"
            f"<table>{body}</table></div>")


class Summary:
    """Text and HTML views of a result from its ``_title()`` and ``_rows()``."""

    def _title(self) -> str:
        raise NotImplementedError

    def _rows(self) -> list[Row]:
        raise NotImplementedError

    def __repr__(self) -> str:
        return text(self._title(), self._rows())

    def _repr_html_(self) -> str:
        return html_table(self._title(), self._rows())
