"""Filtering a whole recording: both chains (one of them in a spawned process), then the merge;
optionally each chain smoothed (RTS, ``smoother.py``) before the merge.

This is what ``kinect-ukf filter`` runs; the ROS graph runs the same ChainFilter and
merge_step frame by frame, so the two give the same numbers.
"""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import signal
import threading
import traceback
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from .chain_filter import StepResult, filter_chain
from .chains import CHAIN_NAMES
from .merge import merge_step, output_columns
from .profiles import Profile, get_profile
from .smoother import MomentLog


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
        profile, times, positions, states, engine, options = job_in.recv()
        job_in.close()
        progress = _delta(lambda d: out.send(("progress", chain, d)))
        results = filter_chain(chain, profile, times, positions, states, engine=engine, progress=progress, **options)
        out.send(("done", chain, results))
    except BaseException:  # report any failure to the parent instead of dying silently
        with contextlib.suppress(OSError):
            out.send(("error", chain, traceback.format_exc()))


def _send_job(conn, job) -> None:
    """Send ``job`` through ``conn`` (in a thread: the send blocks until the worker reads it) and close
    it; a worker that died first leaves a broken pipe, which the parent reports from the worker's side."""
    with contextlib.suppress(OSError):
        conn.send(job)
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
        Run the two chains at once: the upper one in a spawned process, the lower one here.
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
        memory). Picklable: the upper chain's process makes its own log with it.
    """
    options = {"gating": gating, "limits": limits, "smooth": bool(smooth), "moment_log": moment_log}
    profile = get_profile(exercise)
    times_s = np.asarray(times_s, dtype=float)
    positions_m = np.asarray(positions_m, dtype=float)
    states = np.asarray(states)
    results: dict[str, list[StepResult]] = {}
    if parallel:
        # The upper chain (the longer step) in one spawned process, the lower one here meanwhile:
        # one interpreter start and one import of the package fewer than a process per chain.
        ctx = mp.get_context("spawn")
        job_in, job_out = ctx.Pipe(duplex=False)
        out_in, out_out = ctx.Pipe(duplex=False)
        proc = ctx.Process(target=_worker, args=("upper", job_in, out_out), daemon=True)

        def handle(kind, chain, payload):
            if kind == "progress" and progress is not None:
                progress(payload)
            elif kind == "done":
                results[chain] = payload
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
            while "upper" not in results and out_in.poll():
                receive(0.0)

        def lower_progress(d):
            if progress is not None:
                progress(d)
            drain()

        try:
            with children_ignore_sigint():
                proc.start()
            # The parent keeps only its own ends: the worker's exit then closes the result pipe (EOF).
            job_in.close()
            out_out.close()
            job = (profile.to_dict() | {"name": profile.name}, times_s, positions_m, states, engine, options)
            threading.Thread(target=_send_job, args=(job_out, job), name="chain-job", daemon=True).start()
            results["lower"] = filter_chain(
                "lower",
                profile,
                times_s,
                positions_m,
                states,
                engine=engine,
                progress=_delta(lower_progress),
                **options,
            )
            while "upper" not in results:
                receive(1.0)
        except BaseException:  # Ctrl-C included: the worker ignores SIGINT, so stop it now
            if proc.pid is not None and proc.is_alive():
                proc.terminate()
            raise
        finally:
            if proc.pid is not None:
                proc.join(timeout=5)
                if proc.is_alive():
                    proc.terminate()
            out_in.close()
    else:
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
    """Pair the two chains' results frame by frame (by time) and merge them."""
    by_time = {r.time_s: r for r in upper}
    rows = []
    for lo in lower:
        rows.append(merge_step(lo, by_time.get(lo.time_s)).row())
    lower_times = {r.time_s for r in lower}
    for up in upper:
        if up.time_s not in lower_times:
            rows.append(merge_step(None, up).row())
    cols = output_columns()
    table = np.array(rows).reshape(-1, len(cols))
    if len(table):
        table = table[np.argsort(table[:, 0], kind="stable")]
    return RecordingResult(cols, table, lower, upper, profile)
