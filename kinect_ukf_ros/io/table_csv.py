"""The filtered output: a plain numeric CSV with a header (``time`` first), one row per frame."""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from ._common import file_error, read_text, split_lines, to_float_matrix
from .atomic import atomic_open


def write_table_csv(path: Path | str, columns: Sequence[str], table: np.ndarray) -> Path:
    """Write a numeric table as CSV, whole or not at all (temporary file, then ``os.replace``).

    Values are written as the shortest text that reads back to the same float (``repr``),
    so :func:`read_table_csv` returns ``table`` bit for bit.

    Parameters
    ----------
    path : path-like
        Output file; its folder must exist. An existing file is replaced only once the
        new one is complete.
    columns : sequence of str, length ncols
        Column names (the header row).
    table : ndarray, shape (N, ncols)
        Values, one row per frame.

    Returns
    -------
    Path
        ``path``.
    """
    table = np.asarray(table, dtype=float)
    if table.ndim != 2 or table.shape[1] != len(columns):
        raise ValueError(f"table shape {table.shape} does not match {len(columns)} columns")
    with atomic_open(path) as out:
        out.write(",".join(columns) + "\n")
        for row in table.tolist():
            out.write(",".join(map(repr, row)) + "\n")
    return Path(path)


def read_table_csv(path: Path | str) -> tuple[list[str], np.ndarray]:
    """Read a table written by :func:`write_table_csv` (e.g. an already-filtered file).

    Parameters
    ----------
    path : path-like
        The CSV file.

    Returns
    -------
    columns : list of str, length ncols
    table : ndarray, shape (N, ncols)

    Raises
    ------
    UserError
        Empty file, header without ``time`` first, wrong column count, non-numeric value.
    """
    path = Path(path)
    numbered = [(n, ln) for n, ln in enumerate(split_lines(read_text(path)), start=1) if ln.strip()]
    head_number, head = numbered[0]
    columns = [c.strip() for c in head.split(",")]
    if columns[0] != "time":
        raise file_error(path, "not a filtered CSV: the header's first column is not 'time'", head_number)
    rows, numbers = [], []
    for number, line in numbered[1:]:
        fields = line.split(",")
        if len(fields) != len(columns):
            raise file_error(path, f"wrong column count: {len(fields)} values, expected {len(columns)}", number)
        rows.append(fields)
        numbers.append(number)
    if not rows:
        raise file_error(path, "no data rows after the header", head_number)
    return columns, to_float_matrix(path, rows, numbers, columns)
