"""Reader of KIMORE's raw recordings (Kinect v2 SDK, Capecci et al. 2019).

One recording is three CSV files in one folder with the same suffix (``<stamp>``), no
header, lines ending in a comma, often after a run of empty lines; line k (counting
non-empty lines) of each file is frame k:

* ``JointPosition<stamp>.csv``: 25 joints in JointType order, each ``x, y, z, state``
  (camera space, m; the SDK's TrackingState 0/1/2);
* ``JointOrientation<stamp>.csv``: 25 quaternions in (w, x, y, z) order (established
  from the data: the rotated y axis then lies along the bone from the parent joint;
  leaf joints are all zero, kept as unknown);
* ``TimeStamp<stamp>.csv``: the sensor time in 100-ns ticks.

The JointPosition file is what the format detection sees (100 numbers per line, a
state in every fourth); the other two are taken beside it by their prefixes (other
files in the folder, such as a Windows ``.lnk``, are ignored). The orientation file
is optional; the time stamps are not. ``time_s = (ticks - first_ticks) * 1e-7``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.skeleton import JOINT_NAMES, N_JOINTS, Body, Frame
from ._common import check_joints, check_times, comma_rows, file_error, leads_with_number, read_text, to_float_matrix
from .recording import FORMAT_KIMORE, Recording

POSITION_PREFIX = "JointPosition"
ORIENTATION_PREFIX = "JointOrientation"
TIME_PREFIX = "TimeStamp"
#: Values per JointPosition line: 25 x (x, y, z, state); per JointOrientation line: 25 x (w, x, y, z).
N_VALUES = 4 * N_JOINTS
#: Seconds per sensor tick.
TICK_S = 1e-7

POSITION_COLUMNS = tuple(f"{name}_{c}" for name in JOINT_NAMES for c in ("x", "y", "z", "state"))
ORIENTATION_COLUMNS = tuple(f"{name}_q{c}" for name in JOINT_NAMES for c in ("w", "x", "y", "z"))


def _fields(line: str) -> list[str]:
    fields = line.split(",")
    if len(fields) > 1 and not fields[-1].strip():
        fields.pop()  # trailing comma
    return fields


def looks_like(first_line: str) -> bool:
    """Whether a first non-empty line looks like a KIMORE JointPosition line: 100 values (25
    joints x 4; the SDK dump has the ticks first, 101), the first a number (a bad value further
    on is then reported by this reader, naming its joint)."""
    fields = _fields(first_line)
    return len(fields) == N_VALUES and leads_with_number(fields)


def suffix_of(path: Path) -> str | None:
    """The ``<stamp>`` of a ``JointPosition<stamp>.csv`` file name, or None for another name."""
    name = path.name
    if name.startswith(POSITION_PREFIX) and name.lower().endswith(".csv"):
        return name[len(POSITION_PREFIX) : -len(".csv")]
    return None


def position_files(folder: Path) -> list[Path]:
    """The JointPosition files of a KIMORE raw folder (one per recording), sorted by name:
    one per ``<stamp>`` that any of the three prefixes names, so a recording missing its
    JointPosition file is listed (and its reading fails with "no such file")."""
    stamps = set()
    for p in folder.iterdir():
        for prefix in (POSITION_PREFIX, ORIENTATION_PREFIX, TIME_PREFIX):
            if p.is_file() and p.name.startswith(prefix) and p.name.lower().endswith(".csv"):
                stamps.add(p.name[len(prefix) : -len(".csv")])
    return sorted(folder / f"{POSITION_PREFIX}{s}.csv" for s in stamps)


def position_file_of(folder: Path) -> Path:
    """The one recording's JointPosition file in ``folder``.

    Raises
    ------
    UserError
        The folder holds none, or several recordings (the user must name one).
    """
    found = position_files(folder)
    if not found:
        raise file_error(folder, f"folder with no recording ({POSITION_PREFIX}*.csv)")
    if len(found) > 1:
        raise file_error(
            folder,
            f"folder with {len(found)} KIMORE recordings ("
            + ", ".join(p.name for p in found)
            + f"): name one {POSITION_PREFIX} file",
        )
    return found[0]


def _partner(path: Path, prefix: str) -> Path:
    return path.with_name(prefix + path.name[len(POSITION_PREFIX) :])


def check_position_file(path: Path) -> None:
    """A missing ``JointPosition<stamp>.csv`` whose partners are there (a folder listing names such a
    recording, :func:`position_files`): one line that says so rather than a bare "no such file"."""
    if suffix_of(path) is None or path.exists():
        return
    partners = [p.name for p in (_partner(path, TIME_PREFIX), _partner(path, ORIENTATION_PREFIX)) if p.is_file()]
    if partners:
        raise file_error(
            path,
            f"no such file or folder: the KIMORE recording's {' and '.join(partners)} "
            f"{'is' if len(partners) == 1 else 'are'} there without its joint positions",
        )


def _check_count(path: Path, numbers: list[int], n_frames: int, position_path: Path) -> None:
    if len(numbers) != n_frames:
        line = numbers[min(len(numbers), n_frames) - 1] if len(numbers) > n_frames else None
        raise file_error(path, f"{len(numbers)} frames, but {position_path.name} has {n_frames}", line)


def parse(path: Path | str, text: str) -> Recording:
    """Parse a KIMORE recording from its JointPosition file's text (and its two partners).

    Parameters
    ----------
    path : path-like
        The JointPosition file (its partners are looked up beside it by prefix).
    text : str
        The JointPosition file's content.

    Returns
    -------
    Recording
        One body (tracking id 0) per frame, times in seconds from the first frame,
        orientations as (w, x, y, z) where the orientation file gives them.

    Raises
    ------
    UserError
        A name that is not ``JointPosition<stamp>.csv``, a missing TimeStamp file, wrong
        value or frame counts, non-numeric values, states outside 0-2, time going
        backwards; one line naming the file and line.
    """
    path = Path(path)
    if suffix_of(path) is None:
        raise file_error(
            path, f"a KIMORE recording is named {POSITION_PREFIX}<stamp>.csv, with {TIME_PREFIX}<stamp>.csv beside it"
        )
    rows, numbers = comma_rows(
        path, text, N_VALUES, f"x, y, z, state for each of {N_JOINTS} joints", trailing_comma=True
    )
    values = to_float_matrix(path, rows, numbers, POSITION_COLUMNS)
    lines = np.asarray(numbers)
    joints = values.reshape(-1, N_JOINTS, 4)
    positions_m = np.ascontiguousarray(joints[:, :, :3])
    states = check_joints(path, lines, positions_m, joints[:, :, 3])
    n = len(rows)

    time_path = _partner(path, TIME_PREFIX)
    if not time_path.is_file():
        raise file_error(path, f"no {time_path.name} beside it (the frame times)")
    t_rows, t_numbers = comma_rows(time_path, read_text(time_path), 1, "the time in 100-ns ticks", trailing_comma=True)
    _check_count(time_path, t_numbers, n, path)
    ticks = to_float_matrix(time_path, t_rows, t_numbers, ("ticks",))[:, 0]
    with np.errstate(invalid="ignore"):
        times_s = (ticks - ticks[0]) * TICK_S
    check_times(time_path, np.asarray(t_numbers), times_s)

    quats = np.full((n, N_JOINTS, 4), np.nan)
    orient_path = _partner(path, ORIENTATION_PREFIX)
    if orient_path.is_file():
        o_rows, o_numbers = comma_rows(
            orient_path,
            read_text(orient_path),
            N_VALUES,
            f"w, x, y, z for each of {N_JOINTS} joints",
            trailing_comma=True,
        )
        _check_count(orient_path, o_numbers, n, path)
        q = to_float_matrix(orient_path, o_rows, o_numbers, ORIENTATION_COLUMNS).reshape(n, N_JOINTS, 4)
        norm = np.linalg.norm(q, axis=2)
        known = np.isfinite(norm) & (norm > 0.5)  # all-zero: a leaf joint, no orientation
        quats[known] = q[known] / norm[known][:, None]

    frames = [
        Frame(time_s=float(t), bodies=[Body(0, positions_m[i], states[i], quats[i])]) for i, t in enumerate(times_s)
    ]
    return Recording(path=path, format=FORMAT_KIMORE, frames=frames)
