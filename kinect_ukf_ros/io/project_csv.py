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

from pathlib import Path
from typing import Iterable

import numpy as np

from ..core.skeleton import JOINT_NAMES, N_JOINTS, Body, Frame
from ._common import check_joints, check_times, file_error, short, split_lines, to_float_matrix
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
    """Parse the text of a project CSV.

    Parameters
    ----------
    path : path-like
        The file's name, for the recording and for messages.
    text : str
        The file's content.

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
    numbered = [(n, ln) for n, ln in enumerate(split_lines(text), start=1) if ln.strip()]
    if not numbered:
        raise file_error(path, "empty file")
    header_number, header_line = numbered[0]
    index, has_body, has_orient = _columns(path, header_line, header_number)
    n_cols = len(index)
    rows: list[list[str]] = []
    line_numbers: list[int] = []
    for number, line in numbered[1:]:
        fields = line.split(",")
        if len(fields) > 1 and not fields[-1].strip() and len(fields) != n_cols:
            fields.pop()  # trailing comma
        if len(fields) != n_cols:
            raise file_error(path, f"wrong column count: {len(fields)} values, expected {n_cols} "
                                   "as in the header", number)
        rows.append(fields)
        line_numbers.append(number)
    if not rows:
        raise file_error(path, "no data rows after the header", header_number)
    lines = np.asarray(line_numbers, dtype=np.int64)
    cells = np.array(rows, dtype=np.str_)
    cells = np.char.strip(cells)

    # Tracking ids; an empty id marks a frame with nobody in view.
    if has_body:
        body_cells = cells[:, index["body"]]
        empty_body = body_cells == ""
        ids: list[int | None] = []
        for tok, number in zip(body_cells.tolist(), line_numbers):
            if tok == "":
                ids.append(None)
                continue
            try:
                ids.append(int(tok))
            except ValueError:
                raise file_error(path, f"column 'body': tracking id {short(tok)} is not an integer",
                                 number) from None
    else:
        empty_body = np.zeros(len(rows), dtype=bool)
        ids = [0] * len(rows)

    def numeric(names: Iterable[str], empty_is_nan: bool) -> np.ndarray:
        names = list(names)
        sub = cells[:, [index[c] for c in names]]
        if empty_is_nan:
            sub = np.where(sub == "", "nan", sub)
        # Joint fields of a nobody-in-view row are ignored.
        sub = np.where(empty_body[:, None], "0" if not empty_is_nan else "nan", sub)
        return to_float_matrix(path, sub, line_numbers, names)

    times_s = to_float_matrix(path, cells[:, [index["time"]]], line_numbers, ["time"])[:, 0]
    check_times(path, lines, times_s)
    positions_m = numeric(POSITION_COLUMNS, True).reshape(-1, N_JOINTS, 3)
    states = check_joints(path, lines, positions_m, numeric(STATE_COLUMNS, False))
    if has_orient:
        orientations = numeric(ORIENTATION_COLUMNS, True).reshape(-1, N_JOINTS, 4)
    else:
        orientations = np.full((len(rows), N_JOINTS, 4), np.nan)

    frames: list[Frame] = []
    for i, t in enumerate(times_s.tolist()):
        if not has_body or not frames or t != frames[-1].time_s:
            frames.append(Frame(time_s=t, bodies=[]))
        tracking_id = ids[i]
        if tracking_id is None:
            continue
        frame = frames[-1]
        if any(b.tracking_id == tracking_id for b in frame.bodies):
            raise file_error(path, f"tracking id {tracking_id} appears twice at time {t!r} s",
                             line_numbers[i])
        frame.bodies.append(Body(tracking_id, positions_m[i], states[i], orientations[i]))
    return Recording(path=path, format=FORMAT_PROJECT_CSV, frames=frames)


def _fmt(values: np.ndarray) -> list[str]:
    """Shortest exact text of each float (``repr``), ``nan`` for NaN."""
    return [repr(v) for v in values.tolist()]


def write_recording_csv(path: Path | str, frames: list[Frame] | Recording,
                        with_orientations: bool | None = None) -> Path:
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
