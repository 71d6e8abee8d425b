"""Writing a file whole or not at all: a temporary file in the same folder, then ``os.replace``."""
from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import IO, Iterator

from ..core.errors import UserError


@contextlib.contextmanager
def atomic_open(path: Path | str, newline: str = "\n") -> Iterator[IO[str]]:
    """Open ``path`` for writing text so that readers see the old file or the new one, whole.

    The text goes to a hidden temporary file in the same folder (same file system, so
    the final ``os.replace`` is atomic). If the ``with`` block raises, the temporary
    file is removed and ``path`` is left as it was.

    Parameters
    ----------
    path : path-like
        Destination. Its folder must exist.
    newline : str
        Line ending written for ``"\\n"``.

    Yields
    ------
    file object
        A text file open for writing.

    Raises
    ------
    UserError
        The folder does not exist or cannot be written.
    """
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    try:
        fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
    except FileNotFoundError:
        raise UserError(f"{path}: cannot write: folder {folder} does not exist") from None
    except OSError as exc:
        raise UserError(f"{path}: cannot write: {exc.strerror or exc}") from None
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline=newline) as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.chmod(tmp_name, 0o644 & ~_umask())
        os.replace(tmp_name, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp_name)
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask
