"""Reading and writing skeleton recordings and filtered tables.

Formats (detected from the content, not the file name):

* the project CSV (:mod:`.project_csv`): header row starting with ``time``;
* NTU RGB+D ``.skeleton`` files (:mod:`.ntu`): a first line holding only a frame count;
* the Kinect SDK 2.0 dump of Microsoft's KinectReader (:mod:`.kinect_sdk`): lines of
  ticks and 25 x (x, y, z, state), comma separated;
* ROS 2 bags (:mod:`.rosbag`, MCAP or sqlite3): a folder with a rosbag2 ``metadata.yaml``, or
  a file starting with MCAP's magic bytes; one MarkerArray topic of skeletons.
* KIMORE's raw recordings (:mod:`.kimore`): lines of 25 x (x, y, z, state), the times in a
  TimeStamp file beside them (a KIMORE raw folder may be given for its one recording);
* UI-PRMD's Kinect episodes (:mod:`.uiprmd`): lines of 22 x 3 numbers (offsets or angles of
  a BVH-like skeleton), the other file of the pair found by name.

Gzipped files are read as their content.

Every mistake in a file raises :class:`~kinect_ukf_ros.core.errors.UserError` with one
line ``<file>: line <n>: <problem>``.
"""

from __future__ import annotations

import itertools
from pathlib import Path

from ..core.errors import UserError
from . import kimore, kinect_sdk, ntu, project_csv, rosbag, uiprmd
from ._common import _gunzipped, file_error, iter_lines, read_text, short, split_lines
from .project_csv import write_recording_csv
from .recording import (
    FORMAT_KIMORE,
    FORMAT_KINECT_SDK,
    FORMAT_NTU,
    FORMAT_PROJECT_CSV,
    FORMAT_ROS2_BAG,
    FORMAT_UIPRMD,
    FORMATS,
    Recording,
)
from .table_csv import SMOOTHED_COMMENT, is_smoothed, read_filtered_csv, read_table_csv, write_table_csv

#: File name endings that :func:`list_recordings` takes as recordings in a folder.
RECORDING_SUFFIXES = (".csv", ".skeleton", ".txt")
#: Ending of the filter command's outputs, which a folder listing skips.
FILTERED_SUFFIX = "_filtered.csv"

_PARSERS = {
    FORMAT_PROJECT_CSV: project_csv.parse,
    FORMAT_NTU: ntu.parse,
    FORMAT_KINECT_SDK: kinect_sdk.parse,
    FORMAT_KIMORE: kimore.parse,
    FORMAT_UIPRMD: uiprmd.parse,
}
#: The same parsers fed numbered lines as they are read (bounded memory; see ``_common.raw_lines``).
_LINE_PARSERS = {
    FORMAT_PROJECT_CSV: project_csv.parse_lines,
    FORMAT_NTU: ntu.parse_lines,
    FORMAT_KINECT_SDK: kinect_sdk.parse_lines,
}


def detect_format(path: Path | str, text: str, first_number: int = 1) -> str:
    """Tell the format of a recording from its first non-blank line.

    Parameters
    ----------
    path : path-like
        File name, for messages.
    text : str
        The file's content (or just its first non-blank line).
    first_number : int
        The line number of the first line of ``text``.

    Returns
    -------
    str
        One of :data:`FORMATS`.

    Raises
    ------
    UserError
        Empty file, or a first line that fits no format.
    """
    for number, line in enumerate(split_lines(text), start=first_number):
        if not line.strip():
            continue
        if project_csv.looks_like(line):
            return FORMAT_PROJECT_CSV
        if ntu.looks_like(line):
            return FORMAT_NTU
        if kimore.looks_like(line):
            return FORMAT_KIMORE
        if uiprmd.looks_like(line):
            return FORMAT_UIPRMD
        if kinect_sdk.looks_like(line):
            return FORMAT_KINECT_SDK
        raise file_error(
            path,
            f"unknown format: {short(line.strip())} is neither a project CSV header (starting "
            "with 'time'), an NTU .skeleton frame count, a Kinect SDK dump line "
            "(ticks, then x, y, z, state per joint), a KIMORE JointPosition line nor a UI-PRMD Kinect line",
            number,
        )
    raise file_error(path, "empty file")


def read_recording(path: Path | str, topic: str | None = None, convention: str | None = None) -> Recording:
    """Read a skeleton recording in any supported format (detected from its content).

    Parameters
    ----------
    path : path-like
        The file (or a ROS 2 bag's folder, or a KIMORE raw folder holding one recording). It is
        only read, never written.
    topic, convention : str, optional
        ROS 2 bags only: the MarkerArray topic and its marker convention
        (:func:`.rosbag.read_bag`); refused for the text formats.

    Returns
    -------
    Recording
        Its frames; ``Recording.main_participant()`` gives the arrays the filter takes.

    Raises
    ------
    UserError
        Missing or unreadable file, empty file, unknown format, or any content error
        (one line naming the file, the line and the problem).
    """
    path = Path(path)
    if rosbag.bag_path(path) is not None:
        return rosbag.read_bag(path, topic=topic, convention=convention)
    for option, value in (("--topic", topic), ("--marker-convention", convention)):
        if value is not None:
            raise file_error(path, f"{option} is for ROS 2 bags, and this is not one")
    if path.is_dir() and kimore.position_files(path):
        path = kimore.position_file_of(path)
    kimore.check_position_file(path)
    text = _gunzipped(path)
    if text is not None:
        return _PARSERS[detect_format(path, text)](path, text)
    lines = iter_lines(path)
    first = next(lines)  # iter_lines raises "empty file" rather than end
    fmt = detect_format(path, first[1], first[0])
    if fmt not in _LINE_PARSERS:  # KIMORE, UI-PRMD: whole-file readers (their files are small)
        return _PARSERS[fmt](path, read_text(path))
    return _LINE_PARSERS[fmt](path, itertools.chain([first], lines))


def list_recordings(folder: Path | str, recursive: bool = False) -> list[Path]:
    """The recordings in a folder (``recursive``: and in its sub-folders, as :func:`find_recordings`
    finds them), sorted by name.

    Files ending in :data:`RECORDING_SUFFIXES` (any case) and ROS 2 bags (bag folders,
    ``.mcap`` files) are taken, except hidden ones and earlier outputs of the filter command
    (``*_filtered.csv``); a KIMORE raw folder gives its JointPosition files (their TimeStamp
    and JointOrientation partners are not recordings).

    Parameters
    ----------
    folder : path-like

    Returns
    -------
    list of Path

    Raises
    ------
    UserError
        The folder does not exist or holds no recordings.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise file_error(folder, "no such folder")
    if recursive:
        found = [p for p in find_recordings([folder]) if p != folder]
        if not found:
            raise file_error(folder, "folder with no recordings in it or in its sub-folders")
        return found
    found = _recordings_in(folder)
    if not found:
        try:  # the sub-folders --recursive would take (hidden ones and bags' insides skipped)
            below = sorted({p.parent for p in find_recordings([folder])})
        except UserError:
            below = []
        hint = (
            f"; {len(below)} of its sub-folders {'holds' if len(below) == 1 else 'hold'} some (e.g. {below[0]}): "
            "add --recursive to take them"
            if below
            else ""
        )
        raise file_error(
            folder,
            "folder with no recordings (no " + ", ".join("*" + s for s in RECORDING_SUFFIXES) + " files)" + hint,
        )
    return found


__all__ = [
    "FORMATS",
    "FORMAT_KIMORE",
    "FORMAT_KINECT_SDK",
    "FORMAT_NTU",
    "FORMAT_PROJECT_CSV",
    "FORMAT_ROS2_BAG",
    "FORMAT_UIPRMD",
    "Recording",
    "UserError",
    "find_recordings",
    "detect_format",
    "list_recordings",
    "read_filtered_csv",
    "read_recording",
    "read_table_csv",
    "write_recording_csv",
    "write_table_csv",
    "is_smoothed",
    "SMOOTHED_COMMENT",
    "FILTERED_SUFFIX",
    "RECORDING_SUFFIXES",
]


def _recordings_in(folder: Path) -> list[Path]:
    """One folder's recordings: its KIMORE JointPosition files if it has any (their
    partners are not recordings), else :func:`list_recordings`' choice."""
    kimore_files = kimore.position_files(folder)
    if kimore_files:
        return kimore_files
    return sorted(
        p
        for p in folder.iterdir()
        if not p.name.startswith(".")
        and (
            (p.is_file() and p.suffix.lower() in RECORDING_SUFFIXES and not p.name.lower().endswith(FILTERED_SUFFIX))
            or rosbag.is_bag(p)
        )
    )


def find_recordings(paths) -> list[Path]:
    """The recordings under files and folders, folders searched recursively.

    A file or a ROS 2 bag is taken as it is; in a folder (and its sub-folders, hidden ones and
    bags' insides skipped) a KIMORE raw folder gives one recording per JointPosition file, any
    other folder its ROS 2 bags and its files ending in :data:`RECORDING_SUFFIXES` (not
    ``*_filtered.csv``).

    Parameters
    ----------
    paths : iterable of path-like

    Returns
    -------
    list of Path
        In the order given, each folder's in sorted order, without repeats.

    Raises
    ------
    UserError
        A path that does not exist, or no recording found at all.
    """
    found: list[Path] = []
    for given in map(Path, paths):
        if given.is_file() or rosbag.is_bag(given):
            found.append(given)
        elif given.is_dir():
            bags = [d for d in given.rglob("*") if d.is_dir() and rosbag.is_bag(d)]
            for folder in sorted([given] + [d for d in given.rglob("*") if d.is_dir()]):
                if any(part.startswith(".") for part in folder.relative_to(given).parts) or any(
                    b == folder or b in folder.parents for b in bags
                ):
                    continue
                found += _recordings_in(folder)
        else:
            raise file_error(given, "no such file or folder")
    found = list(dict.fromkeys(found))
    if not found:
        raise UserError("no recordings found in " + ", ".join(map(str, paths)))
    return found
