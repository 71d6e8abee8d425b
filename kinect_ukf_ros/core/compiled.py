"""The compiled kernels (numba, the optional ``fast`` extra), loaded once for the whole core.

The core modules that run compiled arithmetic take it from :func:`load_kernels` when they are
imported: ``Kernels.kinematics`` (``_kinematics_numba.py``) and ``Kernels.structured``
(``_structured_numba.py``), both or neither. Where numba is installed, importing the two modules
compiles the kernels (``cache=True``: the first time for given sources and numba, about 30 s of
CPU, written to numba's cache) or loads them from that cache (about 1 s). Where it is not, or
where it cannot serve them (a numba that fails to import, no writable cache folder for it), both
are None and every caller runs its numpy path: the same filter to rounding
(``test/test_core_structured_numba.py``).

Nothing here prints, times or reads the environment. A shell that tells its user about the load
(a cold compile is a long silence) or guards it adds a :class:`LoadObserver` to :data:`OBSERVERS`
before the first load (``kinect_ukf_ros/compile_notice.py``).
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any, Protocol


@dataclass(frozen=True)
class Kernels:
    """The outcome of the load."""

    #: ``_kinematics_numba`` and ``_structured_numba``, or None (the numpy path).
    kinematics: Any = None
    structured: Any = None
    #: Why numba, installed, does not serve the kernels (one line); None where it does or is not installed.
    problem: str | None = None
    #: How many kernels numba compiled during the load (0: all came from its cache).
    compiled: int = 0
    #: numba's cache folder for the kernels (None without them).
    cache_dir: str | None = None

    @property
    def backend(self) -> str:
        """``"numba"`` or ``"numpy"``."""
        return "numpy" if self.structured is None else "numba"


class LoadObserver(Protocol):
    """Told about the load, in the thread that loads, where numba is importable."""

    def load_started(self) -> None:
        """The kernel modules are about to be imported."""

    def compile_started(self, kernel: str) -> None:
        """``kernel`` is not in numba's cache (or its entry is stale) and compiles now; once per
        kernel compiled from Python (not for the functions it calls). May raise
        KeyboardInterrupt: the load stops there (the kernels compiled before stay cached)."""

    def load_finished(self, kernels: Kernels) -> None:
        """The load is over (also when it raised: then ``kernels`` is empty); may raise
        KeyboardInterrupt."""


#: Observers of the (first) load, in order.
OBSERVERS: list[LoadObserver] = []

_loaded: Kernels | None = None


def load_kernels() -> Kernels:
    """The kernels, loaded at the first call (compiled where numba's cache lacks them)."""
    global _loaded
    if _loaded is None:
        _loaded = _load()
    return _loaded


def _numba_absent(exc: ImportError) -> bool:
    return isinstance(exc, ModuleNotFoundError) and (exc.name or "").split(".")[0] in ("numba", "llvmlite")


@contextmanager
def forwarding(observers, event):
    """While inside, numba's compile events (``numba.core.event``, passed as ``event``) go to
    ``observers.compile_started``: the outermost ones only (a kernel's callees compile inside its
    event), cache loads not at all (numba raises no compile event for them). Yields a counter
    whose ``compiled`` is the number of kernels compiled so far."""

    class Forward(event.Listener):
        def __init__(self):
            self.depth, self.compiled = 0, 0

        def on_start(self, ev):
            self.depth += 1
            if self.depth == 1:
                self.compiled += 1
                name = getattr(getattr(ev.data.get("dispatcher"), "py_func", None), "__name__", "?")
                for o in observers:
                    o.compile_started(name)

        def on_end(self, ev):
            self.depth -= 1

    forward = Forward()
    with event.install_listener("numba:compile", forward):
        yield forward


def _load() -> Kernels:
    try:
        from numba.core import event
    except ImportError as exc:
        return Kernels(problem=None if _numba_absent(exc) else f"numba does not import: {exc}")

    observers = tuple(OBSERVERS)
    result = Kernels()
    for o in observers:
        o.load_started()
    try:
        with forwarding(observers, event) as forward:
            try:
                from . import _kinematics_numba, _structured_numba
            except (ImportError, OSError) as exc:
                result = Kernels(problem=f"{type(exc).__name__}: {exc}", compiled=forward.compiled)
            except RuntimeError as exc:
                if "cannot cache" not in str(exc):  # numba with no writable cache folder; anything else is a bug
                    raise
                result = Kernels(problem=str(exc), compiled=forward.compiled)
            else:
                stats = getattr(_structured_numba.predict, "stats", None)
                result = Kernels(
                    _kinematics_numba,
                    _structured_numba,
                    compiled=forward.compiled,
                    cache_dir=getattr(stats, "cache_path", None),
                )
    finally:
        for o in observers:
            o.load_finished(result)
    return result
