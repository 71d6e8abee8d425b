"""The project's skeleton CSV: reader and writer (exact round trip).

Header row, then one row per body per frame::

    time,body,spine_base_x,spine_base_y,spine_base_z,spine_base_state,...,thumb_right_state

* ``time``: seconds (float), non-decreasing. Rows of one frame share the time.
* ``body`` (optional): the tracking id (integer), when the file holds several people.
  An empty ``body`` field marks a frame in which nobody was seen (its joint fields are
  ignored). Without the column, every row is one frame with one body (id 0).
* For each of the 25 joints, in ``JOINT_NAMES`` order: ``<name>_x, <name>_y, <name>_z``
  (camera space, m; empty or ``nan`` where unknown, allowed only with state 0) and
  ``<name>_state`` (0/1/2).
* Optional, after those: ``<name>_qw, <name>_qx, <name>_qy, <name>_qz`` orientation
  quaternions for every joint (written when the recording has orientations).

Columns are matched by name, so their order does not matter to the reader.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from ..core.skeleton import JOINT_NAMES, N_JOINTS, Body, Frame
from ._common import (
    NO_ORIENTATION,
    _fast_floats,
    blocks,
    check_joints,
    check_times,
    file_error,
    numbered_lines,
    short,
    to_float_matrix,
)
from .atomic import atomic_open
from .recording import FORMAT_PROJECT_CSV, Recording

POSITION_COLUMNS = tuple(f"{n}_{c}" for n in JOINT_NAMES for c in ("x", "y", "z"))
STATE_COLUMNS = tuple(f"{n}_state" for n in JOINT_NAMES)
JOINT_COLUMNS = tuple(f"{n}_{c}" for n in JOINT_NAMES for c in ("x", "y", "z", "state"))
ORIENTATION_COLUMNS = tuple(f"{n}_{c}" for n in JOINT_NAMES for c in ("qw", "qx", "qy", "qz"))


def header(with_body: bool = True, with_orientations: bool = False) -> list[str]:
    """The column names the writer uses.

    Parameters
    ----------
    with_body : bool
        Include the ``body`` (tracking id) column.
    with_orientations : bool
        Include the 100 orientation columns.
    """
    cols = ["time"] + (["body"] if with_body else []) + list(JOINT_COLUMNS)
    return cols + (list(ORIENTATION_COLUMNS) if with_orientations else [])


def looks_like(first_line: str) -> bool:
    """Whether a first line is this format's header (its first column is ``time``)."""
    return first_line.split(",")[0].strip().lower() == "time"


def _columns(path: Path, header_line: str, number: int) -> tuple[dict[str, int], bool, bool]:
    names = [c.strip() for c in header_line.split(",")]
    if names and names[-1] == "" and len(names) > 1:
        names.pop()  # trailing comma
    index: dict[str, int] = {}
    for j, name in enumerate(names):
        if name in index:
            raise file_error(path, f"column {name!r} appears twice in the header", number)
        index[name] = j
    has_body = "body" in index
    has_orient = any(c in index for c in ORIENTATION_COLUMNS)
    required = ["time"] + list(JOINT_COLUMNS) + (list(ORIENTATION_COLUMNS) if has_orient else [])
    missing = [c for c in required if c not in index]
    if missing:
        more = f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""
        raise file_error(path, f"header lacks column {missing[0]!r}{more}", number)
    known = set(required) | {"body"}
    unknown = [c for c in names if c not in known]
    if unknown:
        raise file_error(path, f"unknown column {short(unknown[0])} in the header", number)
    return index, has_body, has_orient


def parse(path: Path | str, text: str) -> Recording:
    """Parse the text of a project CSV (the whole file's content); see :func:`parse_lines`."""
    return parse_lines(path, numbered_lines(text))


#: An empty (or blank) field of a comma-joined text, which means NaN in a position column.
_EMPTY_FIELD = re.compile(r"(?<![^,])[ \t]*(?![^,])")


def _empty_as_nan(text: str) -> tuple[str, int]:
    """``_EMPTY_FIELD.subn("nan", text)``: every empty (or blank) field of ``text`` as ``nan``, and
    their count. The pattern can only match at ``,,``, at a comma at either end, at a space or a
    tab, or in an empty text; without any of them (a whole file, in most recordings) the text is
    returned as it is, after a few substring searches instead of the regex's pass (which took as
    long as numpy's parse of the text)."""
    if text and ",," not in text and text[0] != "," and text[-1] != "," and " " not in text and "\t" not in text:
        return text, 0
    return _EMPTY_FIELD.subn("nan", text)


def parse_lines(path: Path | str, numbered: Iterable[tuple[int, str]]) -> Recording:
    """Parse a project CSV from its numbered non-blank lines, streamed block by block.

    Memory beyond the frames themselves stays one block of lines (``BLOCK_LINES``), whatever
    the file's length or its longest field.

    Parameters
    ----------
    path : path-like
        The file's name, for the recording and for messages.
    numbered : iterable of (int, str)
        Its non-blank lines and their 1-based numbers (:func:`~._common.iter_lines`).

    Returns
    -------
    Recording
        Frames grouped from rows that share a time (when there is a ``body`` column),
        else one frame per row with one body of tracking id 0.

    Raises
    ------
    UserError
        Bad header, wrong column count, non-numeric values, bad states, NaN with a state
        not 0, time going backwards, a tracking id twice in one frame, or no data rows;
        the message names the file and line.
    """
    path = Path(path)
    it = iter(numbered)
    first = next(it, None)
    if first is None:
        raise file_error(path, "empty file")
    header_number, header_line = first
    index, has_body, has_orient = _columns(path, header_line, header_number)
    n_cols = len(index)
    layout = _Layout(index, has_body, has_orient)
    frames: list[Frame] = []
    last_time: list[float] = []
    n_rows = 0
    for block in blocks(it):
        n_rows += len(block)
        texts, numbers, ids = [], [], []
        for number, line in block:
            n = line.count(",") + 1
            if n > 1 and n != n_cols and not line[line.rindex(",") + 1 :].strip():
                line = line[: line.rindex(",")]  # trailing comma
                n -= 1
            if n != n_cols:
                raise file_error(path, f"wrong column count: {n} values, expected {n_cols} as in the header", number)
            texts.append(line)
            numbers.append(number)
            if has_body:
                ids.append(_tracking_id(path, line.split(",", layout.body + 1)[layout.body].strip(), number))
        times_s, positions_m, states, orientations = _block_values(path, layout, texts, numbers, ids, last_time)
        last_time[:] = [float(times_s[-1])]
        _append_frames(path, frames, has_body, times_s, ids, positions_m, states, orientations, numbers)
    if not n_rows:
        raise file_error(path, "no data rows after the header", header_number)
    return Recording(path=path, format=FORMAT_PROJECT_CSV, frames=frames)


class _Layout:
    """Where each group of columns sits in a row, from the header."""

    def __init__(self, index: dict[str, int], has_body: bool, has_orient: bool):
        self.n_cols = len(index)
        self.time = index["time"]
        self.body = index.get("body", -1)
        self.positions = np.array([index[c] for c in POSITION_COLUMNS])
        self.states = np.array([index[c] for c in STATE_COLUMNS])
        self.orientations = np.array([index[c] for c in ORIENTATION_COLUMNS]) if has_orient else None
        self.has_body = has_body


def _tracking_id(path: Path, token: str, number: int) -> int | None:
    """The ``body`` field: a tracking id, or None (empty: nobody in view in that frame)."""
    if token == "":
        return None
    try:
        return int(token)
    except ValueError:
        raise file_error(path, f"column 'body': tracking id {short(token)} is not an integer", number) from None


def _block_values(path: Path, layout: _Layout, texts: list[str], numbers: list[int], ids: list, last_time: list):
    """Times, positions, states and orientations of one block of rows, checked."""
    n = len(texts)
    nobody = np.array([i is None for i in ids], dtype=bool) if layout.has_body else np.zeros(n, dtype=bool)
    lines = np.asarray(numbers, dtype=np.int64)
    text, n_empty = _empty_as_nan(",".join(texts))
    values = _fast_floats(text, ",", n * layout.n_cols)
    if values is not None:
        values = values.reshape(n, layout.n_cols)
        if n_empty and (np.isnan(values[:, layout.time]).any() or np.isnan(values[~nobody][:, layout.states]).any()):
            values = None  # perhaps an empty time or state: the slow path names it
    if values is None:
        return _block_values_slow(path, layout, texts, numbers, nobody, last_time)
    times_s = values[:, layout.time]
    _check_times(path, lines, times_s, last_time)
    positions_m = values[:, layout.positions].reshape(n, N_JOINTS, 3)
    states_f = values[:, layout.states]
    positions_m[nobody] = np.nan
    states_f[nobody] = 0.0
    states = check_joints(path, lines, positions_m, states_f)
    orientations = None
    if layout.orientations is not None:
        orientations = values[:, layout.orientations].reshape(n, N_JOINTS, 4)
        orientations[nobody] = np.nan
    return times_s, positions_m, states, orientations


def _block_values_slow(
    path: Path, layout: _Layout, texts: list[str], numbers: list[int], nobody: np.ndarray, last_time: list
):
    """The same as :func:`_block_values` one field at a time, to name the field that is wrong."""
    rows = [[f.strip() for f in t.split(",")] for t in texts]
    lines = np.asarray(numbers, dtype=np.int64)

    def numeric(columns: np.ndarray, names, empty_is_nan: bool) -> np.ndarray:
        sub = [
            [
                "nan" if nb and empty_is_nan else "0" if nb else ("nan" if empty_is_nan and row[c] == "" else row[c])
                for c in columns
            ]
            for row, nb in zip(rows, nobody)
        ]
        return to_float_matrix(path, sub, numbers, list(names), text=None)

    times_s = numeric(np.array([layout.time]), ["time"], False)[:, 0]
    _check_times(path, lines, times_s, last_time)
    positions_m = numeric(layout.positions, POSITION_COLUMNS, True).reshape(-1, N_JOINTS, 3)
    states = check_joints(path, lines, positions_m, numeric(layout.states, STATE_COLUMNS, False))
    orientations = None
    if layout.orientations is not None:
        orientations = numeric(layout.orientations, ORIENTATION_COLUMNS, True).reshape(-1, N_JOINTS, 4)
    return times_s, positions_m, states, orientations


def _check_times(path: Path, lines: np.ndarray, times_s: np.ndarray, last_time: list) -> None:
    """:func:`check_times` on a block, continuing from the previous block's last time."""
    if last_time:
        check_times(path, np.concatenate([[lines[0]], lines]), np.concatenate([last_time, times_s]))
    else:
        check_times(path, lines, times_s)


def _append_frames(
    path: Path,
    frames: list[Frame],
    has_body: bool,
    times_s: np.ndarray,
    ids: list,
    positions_m: np.ndarray,
    states: np.ndarray,
    orientations: np.ndarray | None,
    numbers: list[int],
) -> None:
    for i, t in enumerate(times_s.tolist()):
        if not has_body or not frames or t != frames[-1].time_s:
            frames.append(Frame(time_s=t, bodies=[]))
        tracking_id = ids[i] if has_body else 0
        if tracking_id is None:
            continue
        frame = frames[-1]
        if any(b.tracking_id == tracking_id for b in frame.bodies):
            raise file_error(path, f"tracking id {tracking_id} appears twice at time {t!r} s", numbers[i])
        frame.bodies.append(
            Body(tracking_id, positions_m[i], states[i], NO_ORIENTATION if orientations is None else orientations[i])
        )


def _fmt(values: np.ndarray) -> list[str]:
    """Shortest exact text of each float (``repr``), ``nan`` for NaN."""
    return [repr(v) for v in values.tolist()]


def write_recording_csv(
    path: Path | str, frames: list[Frame] | Recording, with_orientations: bool | None = None
) -> Path:
    """Write frames as a project CSV, whole or not at all.

    Reading the file back with :func:`parse` gives the same frames (times, tracking
    ids, positions, states and orientations bit for bit). Frames without bodies are
    written as one row with an empty ``body`` field.

    Parameters
    ----------
    path : path-like
        Output file (replaced atomically).
    frames : list of Frame or Recording
        What to write; times must be non-decreasing.
    with_orientations : bool, optional
        Write the orientation columns. Default: when any body has a finite orientation.

    Returns
    -------
    Path
        ``path``.
    """
    if isinstance(frames, Recording):
        frames = frames.frames
    path = Path(path)
    bodies = [b for f in frames for b in f.bodies]
    if with_orientations is None:
        with_orientations = any(np.isfinite(b.orientations_wxyz).any() for b in bodies)
    with_body = any(len(f.bodies) != 1 or f.bodies[0].tracking_id != 0 for f in frames)
    cols = header(with_body, with_orientations)
    empty_joints = ",".join(["nan", "nan", "nan", "0"] * N_JOINTS)
    empty_orient = ",".join(["nan"] * (4 * N_JOINTS))
    with atomic_open(path) as out:
        out.write(",".join(cols) + "\n")
        for frame in frames:
            t = repr(float(frame.time_s))
            if not frame.bodies:
                parts = [t, ""] + [empty_joints] + ([empty_orient] if with_orientations else [])
                out.write(",".join(parts) + "\n")
                continue
            for body in frame.bodies:
                joint = np.empty((N_JOINTS, 4), dtype=object)
                joint[:, :3] = np.array(_fmt(body.positions_m.ravel()), dtype=object).reshape(N_JOINTS, 3)
                joint[:, 3] = [str(int(s)) for s in body.states]
                parts = [t] + ([str(int(body.tracking_id))] if with_body else []) + joint.ravel().tolist()
                if with_orientations:
                    parts += _fmt(body.orientations_wxyz.ravel())
                out.write(",".join(parts) + "\n")
    return path
