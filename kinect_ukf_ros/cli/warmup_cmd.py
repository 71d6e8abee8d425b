"""``kinect-ukf warmup``: compile the numba kernels ahead of time and say where they are cached.

Once after an install or an upgrade (of the package or of numba), run as the user, and with the
``NUMBA_CACHE_DIR`` if any, that the filters will run with: numba keeps its cache beside the
sources where that folder is writable by the running user, else in that user's cache folder
(``~/.cache/numba``), or in ``NUMBA_CACHE_DIR`` where it is set and writable (docs/deployment.md).
"""

from __future__ import annotations

import sys
import time


def register(sub) -> None:
    p = sub.add_parser(
        "warmup",
        help="compile the numba kernels (the `fast` extra) ahead of time, once after an install or upgrade",
        description="Load the filter's compiled kernels as a filter process does at its start: compile "
        "them where numba's cache lacks them (about 30 s of CPU), and say where numba keeps them. "
        "Exit 0 when they are ready or numba is not installed (nothing to compile), 1 when numba is "
        "installed but cannot serve them (the filters then run the numpy path).",
    )
    p.set_defaults(func=run)


def run(args) -> int:
    from ..core.compiled import load_kernels

    t0 = time.monotonic()
    kernels = load_kernels()
    seconds = time.monotonic() - t0
    if kernels.problem:
        print(f"kinect-ukf: error: numba cannot serve the compiled kernels: {kernels.problem}", file=sys.stderr)
        return 1
    if kernels.structured is None:
        print("numba is not installed (the `fast` extra): the numpy path has nothing to compile")
    elif kernels.compiled:
        print(f"compiled {kernels.compiled} kernels in {seconds:.1f} s; cached in {kernels.cache_dir}")
    else:
        print(f"the kernels were already compiled: loaded from {kernels.cache_dir} in {seconds:.1f} s")
    return 0
