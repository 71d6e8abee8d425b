"""``kinect-ukf plot``: PNG figures of a recording before and after filtering, like the paper's.

Examples
--------
::

    kinect-ukf plot data/Ges01_wavehand.csv --exercise US -o figures/
    kinect-ukf plot rec.csv --filtered rec_filtered.csv -o figures/ --joint wrist_right --time 2.5
    kinect-ukf plot data/Ges01_wavehand.csv --exercise US --smooth -o figures/
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from ..core.errors import UserError
from ..core.skeleton import JOINT_INDEX
from ..io import read_filtered_csv, read_recording
from ..io.paths import input_path, output_file, output_folder
from ..io.rosbag import is_bag
from . import add_bag_options, exercise_choices

DEFAULT_JOINTS = ("knee_right", "hip_right", "foot_left")
DEFAULT_ANGLES = ("knee_left_flexion",)
DEFAULT_LINKS = ("length_knee_left_ankle_left", "length_knee_right_ankle_right")


def register(subparsers) -> None:
    """Add the ``plot`` subcommand."""
    p = subparsers.add_parser(
        "plot",
        help="PNG figures of a recording before (red) and after (blue) filtering",
        description="Write PNG figures like the paper's: joint trajectories raw vs filtered, a joint "
        "angle and its angular velocity, link lengths raw vs filtered, and the skeleton "
        "at one instant in the coronal plane. The recording is filtered first, unless "
        "--filtered gives its filtered CSV (from kinect-ukf filter).",
    )
    p.add_argument("input", metavar="INPUT", type=Path, help="recording file or ROS 2 bag (any supported format)")
    p.add_argument("--exercise", choices=exercise_choices(), help="exercise profile (required unless --filtered)")
    p.add_argument("--filtered", type=Path, metavar="FILE", help="already-filtered CSV of INPUT")
    p.add_argument(
        "-o",
        "--output",
        required=True,
        type=Path,
        metavar="OUTDIR",
        help="folder for the PNG files (created if missing)",
    )
    p.add_argument(
        "--joint",
        action="append",
        metavar="NAME",
        help=f"joint trajectory to plot, repeatable (default: {', '.join(DEFAULT_JOINTS)})",
    )
    p.add_argument(
        "--angle",
        action="append",
        metavar="DOF",
        help=f"joint angle to plot, repeatable (default: {', '.join(DEFAULT_ANGLES)})",
    )
    p.add_argument(
        "--link",
        action="append",
        metavar="NAME",
        help=f"link length to plot, repeatable (default: {', '.join(DEFAULT_LINKS)})",
    )
    p.add_argument(
        "--time",
        type=float,
        metavar="T",
        dest="time_s",
        help="instant of the skeleton figure, s from the start (default: mid-recording)",
    )
    p.add_argument(
        "--smooth",
        action="store_true",
        help="plot the RTS-smoothed motion (offline; docs/smoother.md) instead of the filter's "
        "(a --filtered CSV is plotted as it is; one from filter --smooth is marked smoothed)",
    )
    add_bag_options(p)
    p.set_defaults(func=run)


def _check_names(kind: str, names: list[str], available: list[str], source: str) -> None:
    for name in names:
        if name not in available:
            if not available:
                raise UserError(f"{source}: has no {kind} columns, so no {kind} {name!r} to plot")
            raise UserError(f"unknown {kind} {name!r}; choose from: {', '.join(available)}")


def run(args: argparse.Namespace) -> int:
    """Run ``kinect-ukf plot``; prints the files written."""
    from .. import plots

    if args.filtered is None and args.exercise is None:
        raise UserError("--exercise is required unless --filtered gives an already-filtered CSV")
    if args.filtered is not None and args.smooth:
        raise UserError(
            "--smooth smooths the recording plot filters itself; a --filtered CSV is plotted as it "
            "is (write a smoothed one with kinect-ukf filter --smooth)"
        )
    inputs = [input_path(args.input, folder_ok=is_bag(args.input))] + (
        [input_path(args.filtered)] if args.filtered is not None else []
    )
    output_folder(args.output, inputs, create=False)
    recording = read_recording(args.input, topic=args.topic, convention=args.marker_convention)
    times_s, positions_m, states = recording.main_participant()
    if args.filtered is not None:
        from ..io import is_smoothed

        columns, table = read_filtered_csv(args.filtered)
        smoothed = is_smoothed(args.filtered)
    else:
        smoothed = args.smooth
        from ..core.merge import output_columns

        columns, table = list(output_columns()), None
    index = {c: k for k, c in enumerate(columns)}

    joints = args.joint or list(DEFAULT_JOINTS)
    angles = args.angle or list(DEFAULT_ANGLES)
    links = args.link or list(DEFAULT_LINKS)
    source = str(args.filtered) if args.filtered is not None else "the filter's output"
    _check_names("joint", joints, plots.filtered_joint_names(columns), source)
    _check_names("angle", angles, [c for c in columns if f"{c}_vel" in index], source)
    _check_names("link", links, [c for c in columns if c.startswith("length_")], source)
    if args.time_s is not None and not times_s[0] <= args.time_s <= times_s[-1]:
        raise UserError(f"--time {args.time_s:g} s is outside the recording ({times_s[0]:g} s to {times_s[-1]:g} s)")

    if table is None:
        from ..config import load_limits, load_profile
        from ..core.pipeline import filter_recording
        from ..io.moment_file import file_moment_log
        from .progress import Progress

        with Progress(2 * len(times_s), str(args.input), unit="chain-frame") as bar:
            result = filter_recording(
                times_s,
                positions_m,
                states,
                load_profile(args.exercise),
                parallel=True,
                limits=load_limits(),
                progress=bar.update,
                smooth=args.smooth,
                moment_log=file_moment_log if args.smooth else None,
            )
        table = result.table
    if len(table) == 0:
        raise UserError(f"{args.filtered or args.input}: the filtered table has no rows")
    f_times_s = table[:, index["time"]]

    def col(name: str) -> np.ndarray:
        return table[:, index[name]]

    out_dir: Path = output_folder(args.output, inputs)
    stem = args.input.stem
    title = f"{stem} (smoothed)" if smoothed else stem
    instant_s = args.time_s if args.time_s is not None else 0.5 * (times_s[0] + times_s[-1])
    names = (
        [f"{stem}_trajectory_{joint}.png" for joint in joints]
        + [f"{stem}_angle_{dof}.png" for dof in angles]
        + [f"{stem}_{link}.png" for link in links]
        + [f"{stem}_skeleton_t{instant_s:.2f}s.png"]
    )
    for name in names:  # all refused before any is written
        output_file(out_dir / name, inputs)
    written = []
    for joint in joints:
        j = JOINT_INDEX[joint]
        filtered = np.stack([col(f"{joint}_{a}") for a in "xyz"], axis=1)
        written.append(
            plots.plot_joint_trajectory(
                out_dir / f"{stem}_trajectory_{joint}.png",
                joint,
                times_s,
                positions_m[:, j],
                f_times_s,
                filtered,
                title=title,
                mark_time_s=instant_s,
            )
        )
    for dof in angles:
        written.append(
            plots.plot_angle(
                out_dir / f"{stem}_angle_{dof}.png", dof, f_times_s, col(dof), col(f"{dof}_vel"), title=title
            )
        )
    for link in links:
        written.append(
            plots.plot_link_length(
                out_dir / f"{stem}_{link}.png",
                link,
                times_s,
                plots.raw_link_length_m(positions_m, states, link),
                f_times_s,
                col(link),
                title=title,
            )
        )
    i_raw = plots.nearest_index(times_s, instant_s)
    i_f = plots.nearest_index(f_times_s, instant_s)
    filtered_joints = {n: np.array([col(f"{n}_{a}")[i_f] for a in "xyz"]) for n in plots.filtered_joint_names(columns)}
    written.append(
        plots.plot_skeleton(
            out_dir / f"{stem}_skeleton_t{instant_s:.2f}s.png",
            times_s[i_raw],
            positions_m[i_raw],
            states[i_raw],
            filtered_joints,
            title=title,
        )
    )
    for path in written:
        print(path)
    print(f"{args.input}: {len(written)} figures in {out_dir}", file=sys.stderr)
    return 0
