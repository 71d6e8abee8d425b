"""Shared helpers of the readers: reading text safely, one-line errors, fast numeric parsing.

Every problem with a user's file becomes a :class:`~kinect_ukf_ros.core.errors.UserError`
whose message is one line: ``<file>: line <n>: <problem>``.
"""
from __future__ import annotations

import warnings
from pathlib import Path
from typing import Sequence

import numpy as np

from ..core.errors import UserError
from ..core.skeleton import JOINT_NAMES, N_JOINTS

#: Largest plausible coordinate magnitude (m). The Kinect v2 sees 0.5-8 m; anything far
#: beyond is a garbled file, and would only poison the filter.
MAX_ABS_COORD_M = 100.0

#: Files larger than this are refused (a 2-minute recording is a few MB).
MAX_FILE_BYTES = 1 << 30


def one_line(text: str) -> str:
    """Collapse ``text`` to a single line (error messages must stay one line)."""
    return " ".join(str(text).split())


def file_error(path: Path | str, problem: str, line: int | None = None) -> UserError:
    """Build the one-line :class:`UserError` ``<file>: [line <n>: ]<problem>``."""
    where = f"{path}: line {line}: " if line is not None else f"{path}: "
    return UserError(one_line(where + problem))


def short(token: str, limit: int = 30) -> str:
    """``repr`` of a token, cut to ``limit`` characters, for quoting it in a message."""
    token = str(token)
    token = token if len(token) <= limit else token[:limit] + "..."
    return repr(token)


def read_text(path: Path | str) -> str:
    """Read a recording as text, refusing missing, unreadable, binary and empty files.

    Parameters
    ----------
    path : path-like
        The file to read. It is only opened for reading.

    Returns
    -------
    str
        The decoded text (UTF-8, a leading byte-order mark removed).

    Raises
    ------
    UserError
        Missing file, a folder, unreadable, too large, binary, not UTF-8, or empty.
    """
    path = Path(path)
    try:
        if path.is_dir():
            raise file_error(path, "is a folder, not a recording file")
        size = path.stat().st_size
    except FileNotFoundError:
        raise file_error(path, "no such file") from None
    except OSError as exc:
        raise file_error(path, f"cannot read: {exc.strerror or exc}") from None
    if size > MAX_FILE_BYTES:
        raise file_error(path, f"file too large ({size} bytes) for a recording")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise file_error(path, f"cannot read: {exc.strerror or exc}") from None
    if b"\x00" in data:
        raise file_error(path, "unknown format: binary data (NUL bytes), not a text recording")
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = data[: exc.start].count(b"\n") + 1
        raise file_error(path, "unknown format: not UTF-8 text", line) from None
    if not text.strip():
        raise file_error(path, "empty file")
    return text


def split_lines(text: str) -> list[str]:
    """Split on ``\\n`` only (so line numbers match editors), dropping ``\\r`` at line ends."""
    lines = text.split("\n")
    return [ln[:-1] if ln.endswith("\r") else ln for ln in lines]


def _fast_floats(text: str, sep: str, count: int) -> np.ndarray | None:
    """All of ``text`` as floats in one C pass, or None if any of it is not a number."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # older numpy warns (and stops) instead of raising
            values = np.fromstring(text, sep=sep)
    except (ValueError, DeprecationWarning):
        return None
    return values if values.size == count else None


def to_float_matrix(
    path: Path | str,
    tokens: Sequence[Sequence[str]],
    line_numbers: Sequence[int],
    column_names: Sequence[str] | None = None,
    text: str | None = None,
    sep: str = ",",
) -> np.ndarray:
    """Convert rows of equal-length string tokens to floats in one numpy call.

    Parameters
    ----------
    path : path-like
        File name, for messages.
    tokens : sequence of sequences of str, shape (n_rows, n_cols)
        The fields, already checked to have ``n_cols`` each.
    line_numbers : sequence of int, shape (n_rows,)
        The 1-based line number of each row.
    column_names : sequence of str, optional
        Column names, to say which value is wrong.
    text : str, optional
        The same values as one string joined by ``sep`` (for the fast path); by default
        built from ``tokens`` when they are lists.
    sep : str
        Separator of ``text``.

    Returns
    -------
    ndarray of float, shape (n_rows, n_cols)

    Raises
    ------
    UserError
        At the first field that is not a number, naming its line and column.
    """
    if len(tokens) == 0:
        return np.zeros((0, len(column_names or ())))
    n_rows, n_cols = len(tokens), len(tokens[0])
    if text is None and isinstance(tokens, list):
        text = sep.join(sep.join(row) for row in tokens)
    if text is not None and n_cols:
        fast = _fast_floats(text, sep, n_rows * n_cols)
        if fast is not None:
            return fast.reshape(n_rows, n_cols)
    try:
        return np.array(tokens, dtype=np.str_).astype(float)
    except (ValueError, OverflowError):
        pass
    # Slow path, only to locate the culprit.
    for row, line in zip(tokens, line_numbers):
        for j, tok in enumerate(row):
            try:
                float(tok)
            except (ValueError, OverflowError):
                what = f"column {column_names[j]!r}" if column_names else f"value {j + 1}"
                raise file_error(path, f"{what}: not a number: {short(tok)}", line) from None
    raise file_error(path, "values are not numbers", line_numbers[0])  # pragma: no cover


def check_joints(
    path: Path | str,
    line_numbers: np.ndarray,
    positions_m: np.ndarray,
    states_f: np.ndarray,
) -> np.ndarray:
    """Validate joint positions and tracking states, vectorised.

    Parameters
    ----------
    path : path-like
        File name, for messages.
    line_numbers : ndarray of int, shape (n_bodies, 25) or (n_bodies,)
        Line number of each joint (or of each body row).
    positions_m : ndarray, shape (n_bodies, 25, 3)
        Joint positions (m); NaN allowed only where the state is 0.
    states_f : ndarray of float, shape (n_bodies, 25)
        Tracking states as parsed (must be exactly 0, 1 or 2).

    Returns
    -------
    ndarray of int8, shape (n_bodies, 25)
        The states as integers.

    Raises
    ------
    UserError
        At the first joint with a state outside 0-2, a NaN/inf position while its state
        is not 0, or a coordinate beyond :data:`MAX_ABS_COORD_M`.
    """
    line_numbers = np.asarray(line_numbers)
    if line_numbers.ndim == 1:
        line_numbers = np.repeat(line_numbers[:, None], N_JOINTS, axis=1)

    def first(mask: np.ndarray) -> tuple[int, int]:
        b, j = np.unravel_index(int(np.argmax(mask)), mask.shape)
        return int(b), int(j)

    bad_state = ~np.isin(states_f, (0.0, 1.0, 2.0))
    if bad_state.any():
        b, j = first(bad_state)
        raise file_error(
            path,
            f"joint {JOINT_NAMES[j]}: tracking state {states_f[b, j]:g} is outside 0-2",
            int(line_numbers[b, j]),
        )
    states = states_f.astype(np.int8)
    finite = np.isfinite(positions_m).all(axis=2)
    bad_nan = ~finite & (states != 0)
    if bad_nan.any():
        b, j = first(bad_nan)
        raise file_error(
            path,
            f"joint {JOINT_NAMES[j]}: position is NaN or infinite but its tracking state is "
            f"{states[b, j]} (only state 0 may lack a position)",
            int(line_numbers[b, j]),
        )
    with np.errstate(invalid="ignore"):
        too_far = finite & (np.abs(positions_m) > MAX_ABS_COORD_M).any(axis=2)
    if too_far.any():
        b, j = first(too_far)
        raise file_error(
            path,
            f"joint {JOINT_NAMES[j]}: coordinate beyond {MAX_ABS_COORD_M:g} m "
            f"({np.abs(positions_m[b, j]).max():g} m) is not a Kinect position",
            int(line_numbers[b, j]),
        )
    return states


def check_times(path: Path | str, line_numbers: np.ndarray, times_s: np.ndarray) -> None:
    """Raise at the first non-finite time or the first time that goes backwards.

    Parameters
    ----------
    path : path-like
        File name, for messages.
    line_numbers : ndarray of int, shape (n,)
    times_s : ndarray of float, shape (n,)
    """
    bad = ~np.isfinite(times_s)
    if bad.any():
        i = int(np.argmax(bad))
        raise file_error(path, f"time {float(times_s[i])!r} is not a finite number", int(line_numbers[i]))
    back = np.diff(times_s) < 0
    if back.any():
        i = int(np.argmax(back)) + 1
        raise file_error(
            path,
            f"time goes backwards ({times_s[i]:.9g} s after {times_s[i - 1]:.9g} s)",
            int(line_numbers[i]),
        )

