"""``kinect-ukf filter``: filter a recording (or a folder of them) into a CSV of joint kinematics.

Examples
--------
::

    kinect-ukf filter data/Ges01_wavehand.csv --exercise US -o wavehand_filtered.csv
    kinect-ukf filter recordings/ --exercise 2MS -o filtered/ --jobs 4
    kinect-ukf filter data/Ges01_wavehand.csv --exercise US --smooth -o wavehand_smoothed.csv
    kinect-ukf filter recordings/ --exercise 2MS -o filtered/ --scheduler tcp://head:8786

A folder run is resumable and keeps a manifest (:mod:`.batch`).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from ..core.errors import UserError
from ..core.participant import LOST_AFTER_S
from ..io import FILTERED_SUFFIX, SMOOTHED_COMMENT, read_recording, write_table_csv
from ..io.manifest import MANIFEST_NAME
from ..io.paths import input_path, output_file
from ..io.rosbag import is_bag
from . import add_bag_options, exercise_choices
from .interrupts import committing

#: Frames from which ``kinect-ukf filter FILE`` runs one chain in a second process. Below it
#: the second process's start (a Python start and the package's import with numba's kernels,
#: alongside this process's own import), the two processes slowing each other and the transfer of
#: the results cost more wall time than running the two chains one after the other saves: at 3600
#: frames two processes were no faster on the project's 2-core machine with nothing else running
#: (docs/speed.md, "2026-12-22, offline throughput"); twice that length is required. The output is
#: the same either way.
PARALLEL_MIN_FRAMES = 7200


def idle_core() -> bool:
    """Whether another CPU is likely free for the second chain's process: the 1-minute load average
    at most the usable CPUs less one. Without a free CPU the second process only adds its start's
    CPU to the wall time (docs/speed.md, "One process or two, and when")."""
    try:
        cpus = len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        cpus = os.cpu_count() or 1
    try:
        load = os.getloadavg()[0]
    except (AttributeError, OSError):  # Windows
        return cpus >= 2
    return cpus >= 2 and load <= cpus - 1


@dataclass
class FilterSummary:
    """What one filtered file amounts to.

    Attributes
    ----------
    input, output : Path
    n_frames : int
        Frames in the input.
    n_rows : int
        Rows written (frames with a repeated time are dropped by the filter).
    duration_s : float
        Recording length (s).
    wall_s : float
        Time spent reading, filtering and writing (s).
    """

    input: Path
    output: Path
    n_frames: int
    n_rows: int
    duration_s: float
    wall_s: float

    def line(self) -> str:
        speed = f", {self.duration_s / self.wall_s:.1f}x real time" if self.wall_s > 0 else ""
        dropped = f" ({self.n_frames - self.n_rows} dropped: repeated times)" if self.n_rows < self.n_frames else ""
        return (
            f"{self.input}: {self.n_rows} frames{dropped}, {self.duration_s:.1f} s recorded, "
            f"filtered in {self.wall_s:.1f} s{speed} -> {self.output}"
        )


def _jobs(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, not {value}")
    return value


def _seconds(text: str) -> float:
    """A finite, non-negative number of seconds (``nan``, ``inf`` and ``-1`` are refused)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"must be a finite number of seconds, 0 or more, not {text}")
    return value


def register(subparsers) -> None:
    """Add the ``filter`` subcommand."""
    p = subparsers.add_parser(
        "filter",
        help="filter a recording (or a folder of recordings) into joint kinematics (CSV)",
        description="Filter the main participant of a skeleton recording with the two-chain UKF "
        "and write one CSV row per frame (joint positions, angles, angular velocities, "
        "link lengths, NIS). Input formats: the project CSV, NTU RGB+D .skeleton, "
        "the Kinect SDK dump, ROS 2 bags of skeleton MarkerArrays or kinect/body_points clouds (MCAP or sqlite3; "
        "detected from the content).",
    )
    p.add_argument("input", metavar="INPUT", type=Path, help="recording file or ROS 2 bag, or a folder of recordings")
    p.add_argument("--exercise", required=True, choices=exercise_choices(), help="exercise profile")
    p.add_argument(
        "--profiles-file",
        type=Path,
        metavar="YAML",
        default=None,
        help="profiles file to take the exercise's profile from (default: config/profiles.yaml), "
        "e.g. one written by kinect-ukf tune",
    )
    p.add_argument(
        "-o",
        "--output",
        required=True,
        type=Path,
        metavar="OUTPUT",
        help="output CSV (for a folder INPUT: the output folder, created if missing; "
        f"outputs are named <input stem>{FILTERED_SUFFIX})",
    )
    p.add_argument(
        "--jobs",
        type=_jobs,
        default=os.cpu_count() or 1,
        metavar="N",
        help="recordings filtered at once for a folder INPUT (default: CPU count)",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help=f"folder INPUT: filter every recording again, even those the output folder's {MANIFEST_NAME} "
        "shows complete (default: skip them)",
    )
    p.add_argument(
        "--recursive",
        action="store_true",
        help="folder INPUT: the recordings of its sub-folders too, each output in the same sub-folder of "
        "OUTPUT (a dataset kept in folders, such as KIMORE's)",
    )
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        default=None,
        help="folder INPUT: filter on the Dask distributed cluster whose scheduler is at ADDRESS "
        "(tcp://host:8786); the workers must see INPUT and OUTPUT at the same paths "
        "(needs the 'cluster' extra)",
    )
    p.add_argument(
        "--lost-after",
        type=_seconds,
        default=LOST_AFTER_S,
        metavar="SECONDS",
        dest="lost_after_s",
        help="how long the followed person may be out of view before the closest "
        f"body is taken instead (default {LOST_AFTER_S:g} s)",
    )
    p.add_argument(
        "--smooth",
        action="store_true",
        help="offline: RTS-smooth each chain's forward pass (every frame's estimate uses the frames "
        "after it too; docs/smoother.md); same columns, a '# kinect-ukf: smoothed' line first. The "
        "forward moments wait in temporary files in TMPDIR (0.43 MB per recorded second, removed however "
        "the run ends)",
    )
    add_bag_options(p)
    p.set_defaults(func=run)


def filter_file(
    input_path: Path,
    output_path: Path,
    exercise: str,
    parallel: bool = True,
    progress_bar: bool = False,
    lost_after_s: float = LOST_AFTER_S,
    topic: str | None = None,
    convention: str | None = None,
    last_write: bool = False,
    smooth: bool = False,
) -> FilterSummary:
    """Read, filter and write one recording.

    Parameters
    ----------
    input_path : Path
        Recording in any supported format (never written to).
    output_path : Path
        Output CSV; written to a temporary file beside it, then renamed over it.
    exercise : str
        Exercise profile name (any profile in config/profiles.yaml).
    parallel : bool
        Run the two chains at once (one in a spawned process) if the recording has at
        least :data:`PARALLEL_MIN_FRAMES` frames and a CPU looks free (:func:`idle_core`); one
        after the other in this process otherwise (the same output).
    progress_bar : bool
        Show progress on stderr (:class:`.progress.Progress`: a bar on a terminal, else a line
        every few seconds).
    lost_after_s : float
        Passed to :meth:`Recording.main_participant`.
    topic, convention : str, optional
        ROS 2 bag input: passed to :func:`~kinect_ukf_ros.io.read_recording`.
    last_write : bool
        The command's only output (:func:`.interrupts.committing`): a Ctrl-C during the write is
        held, and dropped once the output is in place.
    smooth : bool
        RTS-smooth the forward pass (``filter_recording(smooth=True)``, the moments in temporary
        files: ``io.moment_file``); the output's first line is then the comment
        :data:`~kinect_ukf_ros.io.SMOOTHED_COMMENT`.

    Returns
    -------
    FilterSummary

    Raises
    ------
    UserError
        Bad input, output that would overwrite the input, unwritable output.
    """
    start = time.perf_counter()
    output_file(output_path, [input_path])
    recording = read_recording(input_path, topic=topic, convention=convention)
    times_s, positions_m, states = recording.main_participant(lost_after_s=lost_after_s)
    if not (states > 0).any():
        raise UserError(f"{input_path}: nobody is in view in any frame")
    from ..core.pipeline import ChainWorker, filter_recording

    # The second chain's process, started before the chain filter is imported here (with numba's
    # kernels, ~1 s), so that both processes import at once; only for a recording whose chain
    # work outweighs the process's start (PARALLEL_MIN_FRAMES), when a core is free for it.
    worker = ChainWorker() if parallel and len(times_s) >= PARALLEL_MIN_FRAMES and idle_core() else None
    bar = None
    try:
        from ..config import load_limits, load_profile
        from ..io.moment_file import file_moment_log

        if progress_bar:
            from .progress import Progress

            bar = Progress(2 * len(times_s), str(input_path), unit="chain-frame")
        result = filter_recording(
            times_s,
            positions_m,
            states,
            load_profile(exercise),
            parallel=worker is not None,
            limits=load_limits(),
            smooth=smooth,
            moment_log=file_moment_log if smooth else None,
            progress=None if bar is None else bar.update,
            worker=worker,
        )
    finally:
        if worker is not None:
            worker.close()  # a worker filter_recording never took (an error before it): stopped
        if bar is not None:
            bar.close()
    with committing() if last_write else contextlib.nullcontext():
        write_table_csv(output_path, list(result.columns), result.table, comments=[SMOOTHED_COMMENT] if smooth else ())
    return FilterSummary(
        input_path, output_path, len(times_s), len(result.table), recording.duration_s, time.perf_counter() - start
    )


def file_options(args: argparse.Namespace) -> dict:
    """:func:`filter_file`'s keyword arguments from the command line, the same for every file of a folder
    (a folder run hashes them into its manifest: an option added here makes earlier outputs stale)."""
    return {
        "exercise": args.exercise,
        "lost_after_s": args.lost_after_s,
        "topic": args.topic,
        "convention": args.marker_convention,
        "smooth": args.smooth,
    }


def site_profile(exercise: str, profiles_file: Path | None):
    """``exercise`` as given (looked up later in config/profiles.yaml), or its validated
    :class:`~kinect_ukf_ros.core.profiles.Profile` from ``profiles_file``."""
    if profiles_file is None:
        return exercise
    from ..config import load_profile

    return load_profile(exercise, profiles_file)


def run(args: argparse.Namespace) -> int:
    """Run ``kinect-ukf filter``; 0 on success, 1 if any file of a folder failed."""
    args.exercise = site_profile(args.exercise, getattr(args, "profiles_file", None))
    tty = sys.stderr.isatty()
    if input_path(args.input, folder_ok=True).is_dir() and not is_bag(args.input):
        from .batch import run_folder

        return run_folder(args, tty, file_options(args))
    output: Path = args.output
    if output.is_dir():
        output = output / f"{args.input.stem}{FILTERED_SUFFIX}"
    output_file(output, [args.input])
    summary = filter_file(args.input, output, parallel=True, progress_bar=True, last_write=True, **file_options(args))
    print(summary.line())
    return 0
