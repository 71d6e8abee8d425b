"""What a user sees of the compiled kernels' load (numba, the ``fast`` extra), and Ctrl-C during it.

Where numba is installed, a process loads the filter's kernels when it first imports the core
(``core/compiled.py``): about 1 s from numba's cache, or, the first time after an install or an
upgrade, about 30 s of CPU compiling them, in silence. :func:`install` (``kinect-ukf`` and the ROS
nodes call it before they import the core) adds an observer of that load which

* prints one line on stderr when a kernel starts compiling (the cache is cold or stale), and one
  when the load is over (how long it took, how many kernels, where numba cached them);
* prints one line where numba is installed but cannot serve the kernels (the numpy path runs);
* holds SIGINT while the kernels load. numba's JIT calls back into Python through ctypes
  (llvmlite's object-cache hooks, each time LLVM emits code: numba's runtime at every start, every
  kernel compiled); a KeyboardInterrupt raised inside such a callback is printed as "Exception
  ignored on calling ctypes callback function" and dropped, so Ctrl-C did nothing during a warm
  load, and during a cold one the compile went on and failed later with numba's
  ``RuntimeError: no compiled object yet for <Library ...>`` (the object code the dropped callback
  should have kept). Held, the interrupt is raised outside numba's callbacks: before the next
  kernel compiles, or when the load ends (the kernels compiled until then stay cached).

Only in the main thread, and only where SIGINT has Python's default handler (a process that set
its own, or ignores SIGINT, keeps it).
"""

from __future__ import annotations

import signal
import sys
import threading
import time
from pathlib import Path

from .core import compiled

#: How a user gets the compile done ahead of time.
WARMUP_COMMAND = "kinect-ukf warmup"


class CompileNotice:
    """A :class:`~kinect_ukf_ros.core.compiled.LoadObserver` that reports on ``stream``
    (default: sys.stderr at the time) as ``prog`` (default: the running program's name)."""

    def __init__(self, prog: str | None = None, stream=None):
        self._prog, self._stream = prog, stream
        self._held = None  # the SIGINT handler replaced during the load
        self._t0 = 0.0
        self.pending = False  # a SIGINT arrived while held
        self.announced = False

    @property
    def prog(self) -> str:
        return self._prog or Path(sys.argv[0]).stem or "kinect_ukf_ros"

    def _say(self, text: str) -> None:
        print(f"{self.prog}: {text}", file=self._stream or sys.stderr, flush=True)

    def _hold(self, signum, frame) -> None:
        self.pending = True

    def _release(self) -> None:
        """Give SIGINT its handler back; raise KeyboardInterrupt if one arrived meanwhile."""
        if self._held is not None:
            signal.signal(signal.SIGINT, self._held)
            self._held = None
        if self.pending:
            self.pending = False
            raise KeyboardInterrupt

    def load_started(self) -> None:
        self._t0 = time.monotonic()
        if threading.current_thread() is threading.main_thread():
            if signal.getsignal(signal.SIGINT) is signal.default_int_handler:
                self._held = signal.signal(signal.SIGINT, self._hold)

    def compile_started(self, kernel: str) -> None:
        if self.pending:
            self._release()
        if not self.announced:
            self.announced = True
            self._say(
                "compiling the filter's numba kernels, once for this install and numba "
                f"(about 30 s of CPU; `{WARMUP_COMMAND}` does it ahead of time) ..."
            )

    def load_finished(self, kernels: compiled.Kernels) -> None:
        try:
            if kernels.compiled and kernels.structured is not None:
                self._say(
                    f"compiled {kernels.compiled} numba kernels in {time.monotonic() - self._t0:.1f} s, "
                    f"cached in {kernels.cache_dir}"
                )
            if kernels.problem:
                self._say(
                    f"numba is installed but cannot serve the compiled kernels ({kernels.problem}); "
                    "the numpy path runs (slower, the same filter to rounding)"
                )
        finally:
            self._release()


_installed: CompileNotice | None = None


def install(prog: str | None = None) -> CompileNotice:
    """Observe the kernels' load with a :class:`CompileNotice` (once per process: a second call
    returns the first one). Call it before the core is imported: a load already done is not
    reported."""
    global _installed
    if _installed is None:
        _installed = CompileNotice(prog)
        compiled.OBSERVERS.append(_installed)
    return _installed
