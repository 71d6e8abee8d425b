"""Filtering a whole recording: both chains (one of them in a spawned process), then the merge;
optionally each chain smoothed (RTS, ``smoother.py``) before the merge.

This is what ``kinect-ukf filter`` runs; the ROS graph runs the same ChainFilter and
merge_step frame by frame, so the two give the same numbers.
"""

from __future__ import annotations

import contextlib
import dataclasses
import multiprocessing as mp
import signal
import threading
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .chains import CHAIN_NAMES
from .profiles import Profile, get_profile

if TYPE_CHECKING:
    from .smoother import MomentLog
    from .step_result import StepResult

# The chain filter, the merge and the smoother (and with them numba and its compiled kernels, ~1 s
# of a process's start) are imported where they are used, not with this module: a caller starts a
# ChainWorker first, so that the worker process imports them while the caller does the same.


@dataclass
class RecordingResult:
    """Merged output of a recording.

    Attributes
    ----------
    columns : tuple of str
        ``merge.output_columns()``.
    table : ndarray, shape (n_frames, n_columns)
        One row per filtered frame.
    lower, upper : list of StepResult
    profile : str
    smoothed : bool
        The estimates are the RTS smoother's (``filter_recording(smooth=True)``), not the filter's.
    """

    columns: tuple[str, ...]
    table: np.ndarray
    lower: list[StepResult]
    upper: list[StepResult]
    profile: str
    smoothed: bool = False

    def column(self, name: str) -> np.ndarray:
        return self.table[:, self.columns.index(name)]


def _worker(chain: str, job_in, out) -> None:
    """Spawned process: take one chain's job from the pipe ``job_in``, filter it, send progress and
    the results back through the pipe ``out``.

    The arrays come through a pipe, not as the process's arguments, so starting it writes only a
    few kB and returns at once (see :func:`children_ignore_sigint`). Pipes rather than queues: a
    queue's locks are named semaphores that the resource tracker reports as leaked (a stray stderr
    line) when an interrupted run ends before they are finalised.
    """
    try:
        from .chain_filter import filter_chain  # while the parent imports it too, before the job comes

        profile, times, positions, states, engine, options = job_in.recv()
        job_in.close()
        progress = _delta(lambda d: out.send(("progress", chain, d)))
        results = filter_chain(chain, profile, times, positions, states, engine=engine, progress=progress, **options)
        out.send(("done", chain, pack_results(results)))
    except BaseException:  # report any failure to the parent instead of dying silently
        with contextlib.suppress(OSError):
            out.send(("error", chain, traceback.format_exc()))


def pack_results(results: list[StepResult]) -> dict:
    """One chain's results as a few arrays, for the pipe from the worker (:func:`unpack_results`
    gives them back): a field whose values are all arrays (not 0-d) of one shape and dtype is one
    stacked array; any other field is the list of its values.

    Why: pickling thousands of ``StepResult`` objects (seven small arrays each) costs about three
    times as much CPU as the stacked arrays, on both sides of the pipe (docs/speed.md).
    """
    from .step_result import StepResult

    packed: dict = {"n": len(results), "fields": {}}
    for f in dataclasses.fields(StepResult):
        values = [getattr(r, f.name) for r in results]
        if values and all(type(v) is np.ndarray for v in values):
            first = values[0]
            if first.ndim and all(v.shape == first.shape and v.dtype == first.dtype for v in values):
                packed["fields"][f.name] = ("array", np.stack(values))
                continue
        packed["fields"][f.name] = ("list", values)
    return packed


def unpack_results(packed: dict) -> list[StepResult]:
    """The results :func:`pack_results` packed, field for field equal and of the same types (a
    stacked field's arrays are rows of one array)."""
    from .step_result import StepResult

    n = packed["n"]
    columns = {}
    for name, (how, values) in packed["fields"].items():
        columns[name] = list(values) if how == "array" else values
    names = list(columns)
    return [StepResult(**{name: columns[name][i] for name in names}) for i in range(n)]


def _send_job(conn, job) -> None:
    """Send ``job`` through ``conn`` (in a thread: the send blocks until the worker reads it) and close
    it; a worker that died first leaves a broken pipe, which the parent reports from the worker's side."""
    with contextlib.suppress(OSError):
        conn.send(job)
    with contextlib.suppress(OSError):
        conn.close()


#: The chain filtered in the spawned process when the two run at once: the lower one, whose step is
#: the shorter, so that it makes up for the process's later start and the transfer of its results,
#: and both chains end about together (measured sooner than the other way round: docs/speed.md).
WORKER_CHAIN = "lower"


class ChainWorker:
    """The spawned process of one chain (:data:`WORKER_CHAIN`), started before its job is known.

    Starting it costs the process a Python start and the package's import with numba's compiled
    kernels (about a second): started before this process imports the same (the chain
    filter is imported only when a recording is filtered), the two imports run at once on two
    cores. :func:`filter_recording` takes it (``worker=``) and stops it; :meth:`close` stops one
    that was never used (a bad input found after it started) and does nothing after that.
    """

    def __init__(self) -> None:
        ctx = mp.get_context("spawn")
        job_in, self.job_out = ctx.Pipe(duplex=False)
        self.out_in, out_out = ctx.Pipe(duplex=False)
        self.proc = ctx.Process(target=_worker, args=(WORKER_CHAIN, job_in, out_out), daemon=True)
        try:
            with children_ignore_sigint():
                self.proc.start()
        except BaseException:
            self.close()
            raise
        finally:
            # The parent keeps only its own ends: the worker's exit then closes the result pipe (EOF).
            job_in.close()
            out_out.close()

    def close(self, wait: bool = False) -> None:
        """Stop the process and close the pipes: with ``wait``, give it 5 s to end on its own first
        (it has sent its results), else stop it now (SIGTERM). Nothing happens a second time."""
        proc = self.proc
        if proc.pid is not None:
            if wait:
                proc.join(timeout=5)
            if proc.is_alive():
                proc.terminate()
                proc.join(timeout=5)
        for conn in (self.job_out, self.out_in):
            with contextlib.suppress(OSError):
                conn.close()


def filter_recording(
    times_s: np.ndarray,
    positions_m: np.ndarray,
    states: np.ndarray,
    exercise: dict | Profile,
    parallel: bool = True,
    progress: Callable[[int], None] | None = None,
    engine: str = "structured",
    gating: bool = True,
    limits: dict | None = None,
    smooth: bool = False,
    moment_log: Callable[[int], MomentLog] | None = None,
    worker: ChainWorker | None = None,
) -> RecordingResult:
    """Filter one person's recording with both chains and merge them.

    Parameters
    ----------
    times_s : ndarray, shape (N,)
        Frame times (s), increasing.
    positions_m : ndarray, shape (N, 25, 3)
    states : ndarray, shape (N, 25)
        The followed body per frame (absent: states 0).
    exercise : dict or Profile
        The profile (``kinect_ukf_ros.config.load_profile`` reads one by name).
    parallel : bool
        Run the two chains at once: the lower one (:data:`WORKER_CHAIN`) in a spawned process, the
        upper one here.
    progress : callable, optional
        Called with the number of chain-frames just completed (the total is 2 N).
    engine, gating, limits
        As :class:`~kinect_ukf_ros.core.chain_filter.ChainFilter`. The nodes run the structured
        engine with gating and config/limits.yaml's ranges (``kinect_ukf_ros.config.load_limits()``).
    smooth : bool
        Offline: each chain's forward pass followed by the RTS smoother (``core/smoother.py``,
        in the chain's own process), then the merge as for the filter.
    moment_log : callable, optional
        Where each chain keeps its forward moments for the smoother (``filter_chain``; default in
        memory). Picklable: the worker's process makes its own log with it.
    worker : ChainWorker, optional
        With ``parallel``, the worker chain's process, started earlier (one is started here
        otherwise); taken over: it is stopped when this returns or raises (without ``parallel``, at once).
    """
    options = {"gating": gating, "limits": limits, "smooth": bool(smooth), "moment_log": moment_log}
    profile = get_profile(exercise)
    times_s = np.asarray(times_s, dtype=float)
    positions_m = np.asarray(positions_m, dtype=float)
    states = np.asarray(states)
    results: dict[str, list[StepResult]] = {}
    if worker is not None and not parallel:
        worker.close()
        worker = None
    if parallel:
        # One chain in a spawned process, the other one here meanwhile: one interpreter start and
        # one import of the package fewer than a process per chain.
        if worker is None:
            worker = ChainWorker()  # before the import below: the worker imports meanwhile
        from .chain_filter import filter_chain

        proc, job_out, out_in = worker.proc, worker.job_out, worker.out_in
        (here,) = (c for c in CHAIN_NAMES if c != WORKER_CHAIN)

        def handle(kind, chain, payload):
            if kind == "progress" and progress is not None:
                progress(payload)
            elif kind == "done":
                results[chain] = unpack_results(payload)
            elif kind == "error":
                raise RuntimeError(f"{chain} chain failed:\n{payload}")

        def receive(timeout_s: float) -> None:
            """Handle the worker's next message if one comes within ``timeout_s``; a worker gone without
            its results is an error (the parent holds no copy of the worker's end, so its exit is EOF here)."""
            try:
                if out_in.poll(timeout_s):
                    handle(*out_in.recv())
                return
            except EOFError:
                pass
            proc.join(timeout=5)
            raise RuntimeError(f"a chain filter process died (exit code {proc.exitcode})") from None

        def drain():  # the worker's messages so far, without waiting
            while WORKER_CHAIN not in results and out_in.poll():
                receive(0.0)

        def lower_progress(d):
            if progress is not None:
                progress(d)
            drain()

        finished = False
        try:
            job = (profile.to_dict() | {"name": profile.name}, times_s, positions_m, states, engine, options)
            threading.Thread(target=_send_job, args=(job_out, job), name="chain-job", daemon=True).start()
            results[here] = filter_chain(
                here,
                profile,
                times_s,
                positions_m,
                states,
                engine=engine,
                progress=_delta(lower_progress),
                **options,
            )
            while WORKER_CHAIN not in results:
                receive(1.0)
            finished = True
        finally:  # Ctrl-C included: the worker ignores SIGINT, so it is stopped here unless it is done
            worker.close(wait=finished)
    else:
        from .chain_filter import filter_chain

        for c in CHAIN_NAMES:
            results[c] = filter_chain(
                c,
                profile,
                times_s,
                positions_m,
                states,
                engine=engine,
                progress=(None if progress is None else _delta(progress)),
                **options,
            )
    result = assemble(results["lower"], results["upper"], profile.name)
    result.smoothed = bool(smooth)
    return result


@contextlib.contextmanager
def children_ignore_sigint() -> Iterator[None]:
    """Ignore SIGINT while worker processes start, so that they inherit it ignored.

    Ctrl-C goes to the whole foreground process group; a spawned worker caught by it while it
    imported and unpickled its arguments died with a traceback of its own (an UnpicklingError),
    and one caught in the parent between fork and bookkeeping was left running. Python keeps an
    inherited SIG_IGN, so workers started inside this block never see Ctrl-C (the parent stops
    them). The block lasts the fork and exec of the workers (their arguments are sent after it,
    through a pipe); a Ctrl-C within those milliseconds is lost. Outside the main thread (where
    Python cannot change signal handlers) it does nothing.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def _delta(progress: Callable[[int], None]) -> Callable[[int], None]:
    """Turn a callback of cumulative counts into one of increments."""
    last = [0]

    def f(n: int) -> None:
        progress(n - last[0])
        last[0] = n

    return f


def assemble(lower: list[StepResult], upper: list[StepResult], profile: str) -> RecordingResult:
    """Pair the two chains' results frame by frame (by time) and merge them.

    The table is that of :func:`assemble_rows` (each frame's ``merge_step(...).row()``: the lower
    chain's frames in order, then the upper chain's frames the lower one lacks, sorted by time,
    stably), computed a group of frames at a time by :func:`~.merge.merge_rows`, bit for bit the same.
    """
    from .merge import merge_rows, output_columns

    by_time = {r.time_s: r for r in upper}
    paired = [by_time.get(lo.time_s) for lo in lower]
    both = [i for i, up in enumerate(paired) if up is not None]
    alone = [i for i, up in enumerate(paired) if up is None]
    lower_times = {r.time_s for r in lower}
    upper_only = [up for up in upper if up.time_s not in lower_times]
    cols = output_columns()
    table = np.empty((len(lower) + len(upper_only), len(cols)))
    if both:
        table[both] = merge_rows([lower[i] for i in both], [paired[i] for i in both])
    if alone:
        table[alone] = merge_rows([lower[i] for i in alone], None)
    if upper_only:
        table[len(lower) :] = merge_rows(None, upper_only)
    if len(table):
        table = table[np.argsort(table[:, 0], kind="stable")]
    return RecordingResult(cols, table, lower, upper, profile)


def assemble_rows(lower: list[StepResult], upper: list[StepResult]) -> np.ndarray:
    """:func:`assemble`'s table the straightforward way, one ``merge_step`` per frame (the
    reference its tests compare with; the ROS merger node merges so, a frame at a time)."""
    from .merge import merge_step, output_columns

    by_time = {r.time_s: r for r in upper}
    rows = []
    for lo in lower:
        rows.append(merge_step(lo, by_time.get(lo.time_s)).row())
    lower_times = {r.time_s for r in lower}
    for up in upper:
        if up.time_s not in lower_times:
            rows.append(merge_step(None, up).row())
    table = np.array(rows).reshape(-1, len(output_columns()))
    if len(table):
        table = table[np.argsort(table[:, 0], kind="stable")]
    return table
