"""The manifest of a folder run of ``kinect-ukf filter``: what was done to each recording, and when to skip it.

One JSON file in the output folder (:data:`MANIFEST_NAME`), replaced atomically (:mod:`.atomic`) as
files finish, so an interrupted run still leaves a whole manifest of what it had done. It holds the
run (settings, start, end, counts) and one entry per recording of the input folder::

    {"input": "a.csv", "output": "a_filtered.csv", "status": "done", "settings_key": "...",
     "input_size": 123, "input_mtime_ns": ..., "output_size": 456, "output_mtime_ns": ...,
     "frames": 154, "rows": 154, "duration_s": 5.1, "wall_s": 0.8, "profile": "US",
     "attempts": 1, "worker": "host:pid", "finished": "2026-12-15T17:00:00Z", "error": null}

``status`` is ``done`` (filtered by this run), ``skipped`` (complete from an earlier run, its
figures carried over), ``failed`` (``error`` says why) or ``pending`` (not finished when the run
stopped).

An output is **complete**, and skipped by the next run, when its entry says ``done`` or ``skipped``
with the same ``settings_key`` (a hash of the profile, the limits, the options and the package
version), the input still has the recorded size and modification time, and the output file still
has the size and modification time recorded when it was written. Outputs are only ever created by
an atomic rename, so an output that exists is whole; the stamps tie it to this input and these
settings without reading it again. Anything else (no manifest, an edited input or output, other
settings, a failed or pending entry) is filtered again.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
from collections.abc import Iterator
from pathlib import Path

from ..core.errors import UserError
from .atomic import atomic_open
from .json_safe import json_safe
from .paths import describe_os_error

MANIFEST_NAME = "kinect-ukf-manifest.json"
FORMAT = "kinect-ukf filter manifest 1"
#: Entry statuses of an output that a later run may skip (given matching stamps).
COMPLETE = ("done", "skipped")


def file_stamp(path: Path | str) -> tuple[int, int]:
    """``(size in bytes, modification time in ns)`` of a recording; for a folder (a ROS 2 bag), the
    total size of its files and the latest modification time among them and the folder."""
    st = os.stat(path)
    if not os.path.isdir(path):
        return st.st_size, st.st_mtime_ns
    size, mtime = 0, st.st_mtime_ns
    for root, _, names in os.walk(path):
        for name in names:
            s = os.stat(os.path.join(root, name))
            size, mtime = size + s.st_size, max(mtime, s.st_mtime_ns)
    return size, mtime


def read_manifest(path: Path | str) -> dict[str, dict]:
    """The entries of an earlier run's manifest by input name; empty if there is none.

    Raises
    ------
    UserError
        The file exists but is not a manifest of this command (one line; ``--force`` ignores it).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        return {}
    except OSError as exc:
        raise UserError(f"{path}: cannot read the manifest: {describe_os_error(exc)}") from None
    try:
        doc = json.loads(text)
        if doc.get("format") != FORMAT:
            raise ValueError
        return {str(e["input"]): e for e in doc["files"] if isinstance(e, dict)}
    except (ValueError, TypeError, KeyError, AttributeError):
        raise UserError(
            f"{path}: not a manifest of kinect-ukf filter ({FORMAT}); "
            "move it away, or run with --force to start a new one"
        ) from None


def write_manifest(path: Path | str, run: dict, files: list[dict]) -> None:
    """Replace the manifest with ``run`` (settings and counts) and ``files`` (one entry per recording),
    whole or not at all."""
    head = json.dumps({"format": FORMAT, "run": json_safe(run)}, indent=1, allow_nan=False)
    with atomic_open(path) as out:  # one line per file: readable, and quick to write for 50,000 files
        out.write(head[:-2] + ',\n "files": [\n')
        out.write(",\n".join(json.dumps(json_safe(e), allow_nan=False) for e in files))
        out.write("\n ]\n}\n")


def is_complete(entry: dict | None, settings_key: str, input_stamp: tuple[int, int], output: Path) -> bool:
    """Whether ``entry`` (from :func:`read_manifest`) shows ``output`` complete for this input and these
    settings (the definition is the module's)."""
    if not entry or entry.get("status") not in COMPLETE or entry.get("settings_key") != settings_key:
        return False
    if (entry.get("input_size"), entry.get("input_mtime_ns")) != tuple(input_stamp):
        return False
    try:
        out_stamp = file_stamp(output)
    except OSError:
        return False
    return (entry.get("output_size"), entry.get("output_mtime_ns")) == out_stamp


def _temporary_of(name: str, wanted: set[str]) -> bool:
    """Whether ``name`` is a temporary of one of the ``wanted`` outputs: ``.<name>.<random>.tmp``
    (:func:`.atomic.atomic_open`), a cluster task's staged ``.<name>.<run>.tmp``
    (``cli.batch.staged_output``), or the atomic writer's temporary of that staged file,
    ``..<name>.<run>.tmp.<random>.tmp``."""
    if not (name.startswith(".") and name.endswith(".tmp")):
        return False
    stem = name.lstrip(".")[:-4]
    for _ in range(3):  # "<name>.<random>", "<name>.<run>", "<name>.<run>.tmp.<random>"
        stem = stem.rpartition(".")[0]
        if stem in wanted:
            return True
    return False


def remove_temporaries(folder: Path | str, names: list[str]) -> int:
    """Remove what a killed writer left for these output names in ``folder`` (see
    :func:`_temporary_of`); the number removed."""
    wanted = set(names)
    removed = 0
    with contextlib.suppress(OSError):
        for entry in os.scandir(folder):
            if _temporary_of(entry.name, wanted):
                with contextlib.suppress(FileNotFoundError):
                    os.unlink(entry.path)
                    removed += 1
    return removed


@contextlib.contextmanager
def folder_lock(folder: Path | str) -> Iterator[None]:
    """Hold an exclusive lock on the output folder for one run (``.kinect-ukf-manifest.json.lock``,
    ``flock``: released by the kernel when the process dies, so never stale).

    Raises
    ------
    UserError
        Another run holds it.
    """
    import fcntl

    path = Path(folder) / f".{MANIFEST_NAME}.lock"
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise UserError(f"{path}: cannot create the lock file: {describe_os_error(exc)}") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise UserError(f"{folder}: another kinect-ukf filter run is writing to this folder") from None
            raise UserError(f"{path}: cannot lock: {describe_os_error(exc)}") from None
        yield
    finally:
        os.close(fd)
