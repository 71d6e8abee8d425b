"""Reader of the Kinect SDK 2.0 body dump (Microsoft LabanotationSuite KinectReader).

One line per body frame, comma separated::

    <ticks>,<x0>,<y0>,<z0>,<state0>,...,<x24>,<y24>,<z24>,<state24>[,]

``ticks`` is the sensor's relative time in 100-ns units; positions are camera space
(m); states are 0/1/2. One body per frame (tracking id 0). Times are made relative to
the first frame: ``time_s = (ticks - first_ticks) * 1e-7``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core.skeleton import JOINT_NAMES, N_JOINTS, Body, Frame
from ._common import check_joints, check_times, file_error, split_lines, to_float_matrix
from .recording import FORMAT_KINECT_SDK, Recording

#: Values per line: ticks + 25 x (x, y, z, state).
N_VALUES = 1 + 4 * N_JOINTS
#: Seconds per sensor tick.
TICK_S = 1e-7

COLUMN_NAMES = ("ticks",) + tuple(
    f"{name}_{c}" for name in JOINT_NAMES for c in ("x", "y", "z", "state")
)


def looks_like(first_line: str) -> bool:
    """Whether a first line looks like a KinectReader dump (numbers separated by commas)."""
    fields = first_line.split(",")
    if len(fields) < 2:
        return False
    try:
        float(fields[0])
    except ValueError:
        return False
    return True


def parse(path: Path | str, text: str) -> Recording:
    """Parse the text of a KinectReader dump.

    Parameters
    ----------
    path : path-like
        The file's name, for the recording and for messages.
    text : str
        The file's content.

    Returns
    -------
    Recording
        One frame per line, one body (tracking id 0) per frame, times in seconds from
        the first frame.

    Raises
    ------
    UserError
        Wrong value count, non-numeric value, state outside 0-2, NaN with a state not 0,
        or time going backwards; the message names the file and line.
    """
    path = Path(path)
    rows: list[list[str]] = []
    line_numbers: list[int] = []
    for number, line in enumerate(split_lines(text), start=1):
        if not line.strip():
            continue
        fields = line.split(",")
        if len(fields) > 1 and not fields[-1].strip():
            fields.pop()  # trailing comma
        if len(fields) != N_VALUES:
            raise file_error(
                path,
                f"wrong column count: {len(fields)} values, expected {N_VALUES} "
                f"(ticks, then x, y, z, state for each of {N_JOINTS} joints)",
                number,
            )
        rows.append(fields)
        line_numbers.append(number)
    if not rows:
        raise file_error(path, "empty file")
    values = to_float_matrix(path, rows, line_numbers, COLUMN_NAMES)
    lines = np.asarray(line_numbers)
    ticks = values[:, 0]
    with np.errstate(invalid="ignore"):
        times_s = (ticks - ticks[0]) * TICK_S
    check_times(path, lines, times_s)
    joints = values[:, 1:].reshape(-1, N_JOINTS, 4)
    positions_m = np.ascontiguousarray(joints[:, :, :3])
    states = check_joints(path, lines, positions_m, joints[:, :, 3])
    frames = [
        Frame(time_s=float(t), bodies=[Body(0, positions_m[i], states[i])])
        for i, t in enumerate(times_s)
    ]
    return Recording(path=path, format=FORMAT_KINECT_SDK, frames=frames)
