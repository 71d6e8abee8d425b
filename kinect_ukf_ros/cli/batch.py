"""A folder of recordings through ``kinect-ukf filter``: resumable, with a manifest, on this machine or a Dask cluster.

The contract (docs/formats.md, "Folders and datasets"):

* Each recording of the folder becomes ``<stem>_filtered.csv`` in the output folder, written atomically
  (a temporary file renamed over it), so an output that exists is whole, and writing it twice gives
  the same file: a file done again after a lost worker is harmless.
* An output already complete (:mod:`..io.manifest` defines it) is skipped; ``--force`` redoes all.
* A file that fails is one line (on stderr) and a ``failed`` manifest entry; the others go on. The
  command exits 1 if any failed.
* The manifest is written by this process alone (never by a worker), atomically, as files finish
  (by a thread, as often as :data:`MANIFEST_COST_RATIO` allows, and on every exit, Ctrl-C included).
* Local workers (``--jobs N``): processes forked from a fork server that has imported the chain
  filter once (spawned processes where there is none: :func:`_pool_context`). A worker that dies
  (killed, out of memory) breaks the pool; the files it held go to a new pool, each at most
  :data:`MAX_ATTEMPTS` times in all.
* A Dask cluster (``--scheduler ADDRESS``): one task per file, run where the workers see the same
  paths (a shared file system). The scheduler reruns the tasks of a lost worker (up to its
  ``distributed.scheduler.allowed-failures``, default 3, then the file fails). A task writes a staged
  file that this process renames into place (:func:`run_dask`): only the run puts outputs in place.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import socket
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from datetime import datetime, timezone
from multiprocessing import get_context
from pathlib import Path

from .. import __version__
from ..core.errors import UserError
from ..io import FILTERED_SUFFIX, kimore, list_recordings
from ..io.json_safe import json_safe
from ..io.manifest import (
    MANIFEST_NAME,
    file_stamp,
    folder_lock,
    is_complete,
    read_manifest,
    remove_temporaries,
    write_manifest,
)
from ..io.paths import describe_os_error, distinct_outputs, output_file, output_folder
from ..io.rosbag import is_bag

#: Times one file is given to a local worker pool before a worker dying under it fails it.
MAX_ATTEMPTS = 3
#: While a run goes on, the manifest is written again when this many times the last write's cost has
#: passed (each write is the whole file: under 10 ms for a hundred files, 1.5 s for NTU RGB+D's 56,880
#: (27 MB) at load 12 on 2 cores), so
#: keeping it up to date costs at most ~5 % of the run; it is always written on exit.
MANIFEST_COST_RATIO = 20
#: Seconds to wait for the Dask scheduler to answer.
CONNECT_TIMEOUT_S = 30


@dataclass
class Task:
    """One recording to filter: absolute paths (a Dask worker's working folder is not ours)."""

    index: int
    input: str
    output: str
    options: dict
    attempts: int = 0


# ----------------------------------------------------------------------------------------------- worker side


def _filter(input_path: Path, output_path: Path, options: dict):
    """The filtering of one file (a module global, looked up per call, so a test can wrap it in a worker)."""
    from .filter_cmd import filter_file

    bag = is_bag(input_path)
    options = dict(options)
    if not bag:
        options["topic"] = options["convention"] = None
    return filter_file(input_path, output_path, parallel=False, **options)


def job(input_path: str, output_path: str, options: dict) -> dict:
    """Filter one file in a worker (local process or Dask worker); what happened, never an exception."""
    start, cpu = time.perf_counter(), time.process_time()
    result = {"ok": False, "worker": f"{socket.gethostname()}:{os.getpid()}", "error": None}
    try:
        s = _filter(Path(input_path), Path(output_path), options)
        result.update(ok=True, frames=s.n_frames, rows=s.n_rows, duration_s=s.duration_s, staged=output_path)
    except UserError as exc:
        result["error"] = str(exc)
    except Exception as exc:  # a bug: still one line, and the other files go on
        result["error"] = f"{input_path}: internal error: {type(exc).__name__}: {' '.join(str(exc).split())}"
    result["wall_s"], result["cpu_s"] = time.perf_counter() - start, time.process_time() - cpu
    return result


def _worker_init() -> None:
    """Local worker start: SIGTERM (the parent stopping the batch) unwinds like an exception, so
    an output being written is removed rather than left as a temporary file."""
    import signal

    def stop(signum, frame):
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, stop)


def _died(task: Task, how: str) -> dict:
    return {
        "ok": False,
        "worker": None,
        "wall_s": None,
        "cpu_s": None,
        "error": f"{task.input}: the worker filtering it died {how} (killed, or out of memory?)",
    }


# ----------------------------------------------------------------------------------------------- executors


def _stop_workers(pool: ProcessPoolExecutor) -> None:
    """Stop a batch now (Ctrl-C): SIGTERM to each worker, whose output being written is then removed."""
    terminate = getattr(pool, "terminate_workers", None)  # Python 3.14
    if terminate is not None:
        terminate()
        return
    for process in list((getattr(pool, "_processes", None) or {}).values()):
        if process.is_alive():
            process.terminate()


#: What the local workers' fork server imports once, before it forks them (:func:`_pool_context`).
POOL_PRELOAD = ("kinect_ukf_ros.cli.batch", "kinect_ukf_ros.cli.filter_cmd", "kinect_ukf_ros.core.chain_filter")


def _pool_context():
    """The local workers' start method: a fork server that has imported :data:`POOL_PRELOAD` (the
    chain filter with numba's compiled kernels: about a second of CPU per import) and forks each
    worker from there, so a run pays that import once instead of once per worker; a spawned
    worker where there is no fork server (Windows). A forked worker starts as a fresh one would
    (the server is a clean interpreter, not this process): nothing of this run's state, SIGINT
    ignored as the server had it from :func:`~kinect_ukf_ros.core.pipeline.children_ignore_sigint`."""
    import multiprocessing

    if "forkserver" not in multiprocessing.get_all_start_methods():
        return get_context("spawn")
    context = get_context("forkserver")
    context.set_forkserver_preload(list(POOL_PRELOAD))
    return context


def run_local(tasks: list[Task], jobs: int, on_result: Callable[[Task, dict], None]) -> None:
    """Filter ``tasks`` in ``jobs`` spawned processes, calling ``on_result`` here as each finishes.

    At most ``jobs`` files are handed out at a time, so when a worker dies (the pool is then broken,
    and every file it held fails with ``BrokenProcessPool``) exactly the files in flight go again,
    to a new pool, each at most :data:`MAX_ATTEMPTS` times.
    """
    from concurrent.futures.process import BrokenProcessPool

    from ..core.pipeline import children_ignore_sigint

    context = _pool_context()

    def new_pool() -> ProcessPoolExecutor:
        return ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_worker_init)

    def settle(future) -> bool:
        """Take a finished future's result; False if the pool broke under it (the file then goes again)."""
        task = inflight.pop(future)
        try:
            result = future.result()
        except BrokenProcessPool:
            if task.attempts < MAX_ATTEMPTS:
                todo.appendleft(task)
            else:
                on_result(task, _died(task, f"{task.attempts} times"))
            return False
        on_result(task, result)
        return True

    workers = max(1, min(jobs, len(tasks)))
    todo = deque(tasks)
    inflight: dict = {}
    pool = new_pool()
    try:
        while todo or inflight:
            broken = False
            with children_ignore_sigint():  # the workers (started by submit) never see Ctrl-C: this process stops them
                while todo and len(inflight) < workers:
                    try:
                        future = pool.submit(job, todo[0].input, todo[0].output, todo[0].options)
                    except BrokenProcessPool:  # a worker died since the last wait
                        broken = True
                        break
                    task = todo.popleft()
                    task.attempts += 1
                    inflight[future] = task
            for future in wait(inflight, return_when=FIRST_COMPLETED)[0] if not broken else ():
                broken |= not settle(future)
            if broken:  # the others in flight fail too, at once: all go again
                for future in list(inflight):
                    settle(future)
                pool.shutdown(wait=True)
                pool = new_pool()
    except BaseException:
        _stop_workers(pool)
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def staged_output(output: str, run_id: str) -> str:
    """Where a cluster task writes ``output`` for the run ``run_id``: a hidden name beside it
    (``.<name>.<run_id>.tmp``, which :func:`~kinect_ukf_ros.io.manifest.remove_temporaries` removes)."""
    folder, name = os.path.split(output)
    return os.path.join(folder, f".{name}.{run_id}.tmp")


def _put_in_place(task: Task, result: dict) -> dict:
    """A cluster task's result, its staged output renamed into place here (the run's process, which
    holds the folder's lock) if it succeeded."""
    if result.get("ok"):
        try:
            os.replace(result.pop("staged"), task.output)
        except OSError as exc:
            result = result | {"ok": False, "error": f"{task.output}: cannot put it in place: {describe_os_error(exc)}"}
    return result


def run_dask(tasks: list[Task], address: str, on_result: Callable[[Task, dict], None]) -> None:
    """Filter ``tasks`` on the Dask cluster whose scheduler is at ``address``, one task per file,
    calling ``on_result`` here as each finishes (in the order they finish).

    Each task writes its output under a staged name (:func:`staged_output`) and this process renames
    it into place when the result comes: Dask cannot stop a task that is already running, so after a
    Ctrl-C (the futures cancelled) such a task still finishes on its worker, and its file must not
    become an output behind this run's back (or a later run's, with other settings). What it leaves
    is a hidden temporary that the next run removes; the file itself is ``pending`` and done again."""
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise UserError(
            "--scheduler needs Dask distributed: pip install 'kinect_ukf_ros[cluster]' (or 'dask[distributed]')"
        ) from None
    try:
        client = Client(address, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise UserError(f"{address}: cannot reach the Dask scheduler: {' '.join(str(exc).split())}") from None
    futures: dict = {}
    try:
        run_id = hashlib.sha1(f"{os.getpid()} {time.time()}".encode()).hexdigest()[:10]
        for task in tasks:
            task.attempts = 1  # the scheduler's reruns of a lost worker's tasks are not seen here
        submitted = client.map(
            job,
            [t.input for t in tasks],
            [staged_output(t.output, run_id) for t in tasks],
            [t.options for t in tasks],
            key=[f"kinect-ukf-filter-{run_id}-{t.index}" for t in tasks],
            pure=False,
        )
        futures = dict(zip(submitted, tasks))
        for future in as_completed(submitted, loop=client.loop):
            task = futures.pop(future)
            try:
                result = _put_in_place(task, future.result())
            except Exception as exc:  # KilledWorker: lost workers past allowed-failures
                if type(exc).__name__ == "KilledWorker":
                    result = _died(task, "each time the cluster tried it")
                else:
                    result = {
                        "ok": False,
                        "worker": None,
                        "wall_s": None,
                        "cpu_s": None,
                        "error": f"{task.input}: cluster error: {type(exc).__name__}: {' '.join(str(exc).split())}",
                    }
            future.release()
            on_result(task, result)
    except BaseException:
        if futures:
            client.cancel(list(futures))
        raise
    finally:
        client.close()


# ----------------------------------------------------------------------------------------------- the run


def _now() -> str:
    return datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def settings(options: dict) -> tuple[dict, str]:
    """What the outputs depend on, readable, and its hash (the manifest's ``settings_key``): the
    profile's values, the joint limits, every option of the filtering and the package version."""
    from ..config import load_limits, load_profile

    profile = load_profile(options["exercise"])
    readable = {k: v for k, v in options.items() if k != "exercise"}
    readable = {"profile": profile.name, **readable, "version": __version__}
    full = {**readable, "profile_values": profile.to_dict(), "limits": load_limits()}
    key = hashlib.sha1(json.dumps(json_safe(full), sort_keys=True, default=str).encode()).hexdigest()
    return json_safe(readable), key


class _Book:
    """The manifest being kept: entries in input order, rewritten by a thread of its own soon after each
    change (as :data:`MANIFEST_COST_RATIO` allows), so that it follows the files as they finish while this
    thread waits on the workers; :meth:`close` writes it a last time.

    Changes to ``run`` and ``entries`` are made holding ``lock``, then announced with :meth:`changed`.
    """

    def __init__(self, path: Path, run: dict, entries: list[dict]):
        self.path, self.run, self.entries = path, run, entries
        self.lock = threading.Lock()
        self._next = -float("inf")
        self._dirty, self._stop = threading.Event(), threading.Event()
        self._error: BaseException | None = None
        self._write()
        self._thread = threading.Thread(target=self._writer, name="kinect-ukf manifest", daemon=True)
        self._thread.start()

    def counts(self) -> dict:
        out = {s: 0 for s in ("done", "skipped", "failed", "pending")}
        for e in self.entries:
            out[e["status"]] += 1
        return out

    def changed(self) -> None:
        if self._error is not None:  # the manifest cannot be written (disk full...): stop the run
            raise self._error
        self._dirty.set()

    def close(self) -> None:
        """Stop the writer and write the manifest as it now is."""
        self._stop.set()
        self._dirty.set()
        self._thread.join()
        with self.lock:
            self._write()

    def _write(self) -> None:
        t = time.monotonic()
        self.run["counts"] = self.counts()
        write_manifest(self.path, self.run, self.entries)
        end = time.monotonic()
        self._next = end + MANIFEST_COST_RATIO * (end - t)

    def _writer(self) -> None:
        while True:
            self._dirty.wait()
            delay = self._next - time.monotonic()
            if self._stop.is_set() or (delay > 0 and self._stop.wait(delay)):
                return
            self._dirty.clear()
            try:
                with self.lock:
                    self._write()
            except BaseException as exc:
                self._error = exc
                return


def run_folder(args: argparse.Namespace, tty: bool, options: dict) -> int:
    """``kinect-ukf filter DIR -o OUT/``: 0 if every file is done (now or before), 1 if any failed.

    ``options`` are :func:`.filter_cmd.filter_file`'s keyword arguments for every file (the
    exercise included), the same on each worker.
    """
    root = Path(args.input)
    inputs = list_recordings(root, recursive=getattr(args, "recursive", False))
    out_dir: Path = output_folder(args.output, inputs)
    # Each input's place under the input folder names it in the manifest and places its output under
    # OUT/ (a flat run: the file name, as before --recursive).
    places = [p.relative_to(root) for p in inputs]
    outputs = [out_dir / rel.parent / f"{p.stem}{FILTERED_SUFFIX}" for p, rel in zip(inputs, places)]
    manifest_path = out_dir / MANIFEST_NAME
    distinct_outputs(outputs + [manifest_path])
    for sub in sorted({o.parent for o in outputs} - {out_dir}):
        output_folder(sub, inputs)
    for out in outputs + [manifest_path]:
        output_file(out, inputs)
    readable, key = settings(options)
    scheduler = getattr(args, "scheduler", None)
    force = getattr(args, "force", False)
    start = time.perf_counter()
    with folder_lock(out_dir):
        previous = {} if force else read_manifest(manifest_path)
        names_in: dict[Path, list[str]] = {out_dir: [MANIFEST_NAME]}  # output names by folder
        for o in outputs:
            names_in.setdefault(o.parent, []).append(o.name)
        for folder, names in names_in.items():
            remove_temporaries(folder, names)  # left by a run that was killed
        entries, tasks, stamps = [], [], {}
        for i, (inp, out, rel) in enumerate(zip(inputs, outputs, places)):
            entry = {
                "input": rel.as_posix(),
                "output": out.relative_to(out_dir).as_posix(),
                "status": "pending",
                "settings_key": key,
                "profile": readable["profile"],
                "error": None,
            }
            try:
                kimore.check_position_file(inp)  # a listed KIMORE recording without its positions: say so
                stamps[i] = file_stamp(inp)
            except UserError as exc:
                entries.append(entry | {"status": "failed", "error": str(exc)})
                continue
            except OSError as exc:
                entries.append(entry | {"status": "failed", "error": f"{inp}: {describe_os_error(exc)}"})
                continue
            prev = previous.get(entry["input"])
            if not force and is_complete(prev, key, stamps[i], out):
                entries.append(prev | {"status": "skipped"})
                continue
            entry["input_size"], entry["input_mtime_ns"] = stamps[i]
            entries.append(entry)
            tasks.append(Task(i, os.path.abspath(inp), os.path.abspath(out), options))
        n_jobs = max(1, min(args.jobs, len(tasks)))
        how = f"the Dask cluster at {scheduler}" if scheduler else f"{n_jobs} job{'s' if n_jobs > 1 else ''}"
        run = {
            "command": "kinect-ukf filter",
            "input_folder": os.path.abspath(args.input),
            "output_folder": os.path.abspath(out_dir),
            "executor": how,
            "settings": readable,
            "settings_key": key,
            "started": _now(),
            "finished": None,
            "state": "running",
            "force": bool(force),
        }
        failures = [e["error"] for e in entries if e["status"] == "failed"]
        from .progress import Progress

        bar = Progress(len(tasks), str(args.input), unit="file")
        for line in failures if tty else ():
            bar.write(f"kinect-ukf: error: {line}")
        book = _Book(manifest_path, run, entries)  # from its first write on, the manifest says how the run ended

        def on_result(task: Task, result: dict) -> None:
            with book.lock:
                error = record(task, result)
            if error is not None:
                failures.append(error)
                if tty:
                    bar.write(f"kinect-ukf: error: {error}")
            bar.update(1)
            book.changed()

        def record(task: Task, result: dict) -> str | None:
            """Put a file's result into its manifest entry; the error, if it failed."""
            entry = entries[task.index]
            entry.update(
                attempts=task.attempts,
                worker=result["worker"],
                wall_s=result["wall_s"],
                cpu_s=result["cpu_s"],
                finished=_now(),
            )
            if result["ok"]:
                try:
                    entry["output_size"], entry["output_mtime_ns"] = file_stamp(task.output)
                    entry.update(
                        status="done",
                        error=None,
                        frames=result["frames"],
                        rows=result["rows"],
                        duration_s=result["duration_s"],
                    )
                except OSError as exc:
                    result = {"error": f"{task.output}: not found after writing: {describe_os_error(exc)}"}
            if entry["status"] == "done":
                return None
            entry.update(status="failed", error=result["error"])
            return result["error"]

        try:
            if tasks:
                if scheduler:
                    run_dask(tasks, scheduler, on_result)
                else:
                    run_local(tasks, args.jobs, on_result)
            with book.lock:
                run["state"] = "finished"
        except BaseException as exc:
            with book.lock:
                run["state"] = "stopped" if isinstance(exc, UserError) else "interrupted"
                if isinstance(exc, UserError):
                    run["error"] = str(exc)
            raise
        finally:
            bar.close()
            wall = time.perf_counter() - start
            done = [e for e in entries if e["status"] == "done"]
            frames = sum(e["frames"] for e in done)
            with book.lock:
                run.update(
                    finished=_now(),
                    wall_s=wall,
                    files_per_s=len(done) / wall if wall > 0 else None,
                    frames_per_s=frames / wall if wall > 0 else None,
                    worker_cpu_s=sum(e["cpu_s"] for e in done),
                )
            book.close()
            for folder, names in names_in.items():
                remove_temporaries(folder, names)
    if not tty:  # the bar did not show them; say them once, one line each
        for line in failures:
            print(f"kinect-ukf: error: {line}", file=sys.stderr)
    c = book.counts()
    rate = f" ({len(done) / wall:.2f} files/s, {frames / wall:.0f} frames/s)" if done and wall > 0 else ""
    print(
        f"{args.input}: filtered {c['done']} of {len(inputs)} recordings into {out_dir} in {wall:.1f} s "
        f"with {how}{rate}"
        + (f"; {c['skipped']} skipped (complete before)" if c["skipped"] else "")
        + (f"; {c['failed']} failed" if c["failed"] else "")
        + f"; manifest {manifest_path}"
    )
    return 1 if c["failed"] else 0
