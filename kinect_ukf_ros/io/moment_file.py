"""The smoother's moment blocks in a temporary file: a recording of any length smooths in the
memory of a few blocks (``core.smoother.MomentLog`` with a :class:`FileBlocks` store).

The file is anonymous (``tempfile.TemporaryFile``: on Linux it never has a name, elsewhere it
is unlinked as soon as it is made), so nothing is left on disk however the process ends (an
exception, Ctrl-C, a kill); closing it (``MomentLog.close``) gives the space back at once.
"""

from __future__ import annotations

import tempfile

import numpy as np

from ..core.smoother import BLOCK_FRAMES, MomentLog


class FileBlocks:
    """A ``core.smoother.BlockStore`` that appends each block's arrays, raw, to an anonymous
    temporary file in ``folder`` (default: ``tempfile.gettempdir()``, i.e. ``TMPDIR``) and reads
    block ``i`` back with the bits it was given. Discarded blocks are cut off the file's end."""

    def __init__(self, folder: str | None = None) -> None:
        self._file = tempfile.TemporaryFile(prefix="kinect-ukf-moments-", dir=folder)
        self._index: list[tuple[int, tuple[tuple[np.dtype, tuple[int, ...]], ...]]] = []  # offset, arrays
        self._end = 0

    def put(self, block: tuple[np.ndarray, ...]) -> None:
        arrays = [np.ascontiguousarray(a) for a in block]
        self._file.seek(self._end)
        for a in arrays:
            self._file.write(memoryview(a).cast("B"))
        self._index.append((self._end, tuple((a.dtype, a.shape) for a in arrays)))
        self._end += sum(a.nbytes for a in arrays)

    def get(self, i: int) -> tuple[np.ndarray, ...]:
        offset, specs = self._index[i]
        self._file.seek(offset)
        out = []
        for dtype, shape in specs:
            a = np.empty(shape, dtype=dtype)
            view = memoryview(a).cast("B")
            if self._file.readinto(view) != len(view):
                raise OSError(f"moment file: block {i} is short")
            out.append(a)
        return tuple(out)

    def discard_from(self, i: int) -> None:
        if 0 <= i < len(self._index):
            self._end = self._index[i][0]
            del self._index[i:]
            self._file.truncate(self._end)

    def close(self) -> None:
        self._index.clear()
        self._file.close()

    @property
    def file_bytes(self) -> int:
        """Bytes the file holds now."""
        return self._end


def file_moment_log(n: int, chunk: int = BLOCK_FRAMES, folder: str | None = None) -> MomentLog:
    """A ``MomentLog`` of state dimension ``n`` whose full blocks go to a :class:`FileBlocks` file
    (the ``moment_log`` that ``filter_recording`` takes; picklable, so the upper chain's process
    makes its own)."""
    return MomentLog(n, chunk=chunk, store=FileBlocks(folder))
