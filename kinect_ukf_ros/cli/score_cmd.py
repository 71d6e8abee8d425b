"""``kinect-ukf score``: the Senior Fitness Test result of a recording (counts, times, confidence).

Examples
--------
::

    kinect-ukf score recording.csv --exercise 30SCS -o result.json     # raw: filters first
    kinect-ukf score filtered.csv --exercise 2MS                        # output of kinect-ukf filter
    kinect-ukf score recording.csv --exercise 30SCS --smooth            # raw: filters, then RTS-smooths
    kinect-ukf score --validate --seeds 50                              # simulated recordings vs truth
"""

from __future__ import annotations

import json
from pathlib import Path

from ..core.errors import UserError
from ..fitness import EXERCISES
from . import add_bag_options


def register(subparsers) -> None:
    """Add the ``score`` subcommand."""
    p = subparsers.add_parser(
        "score",
        help="fitness test result (stands, steps, up-and-go or one-leg time) of a recording",
        description="Score a Senior Fitness Test recording: 30-second chair stand (stands in 30 s), "
        "2-minute step (right-knee steps to the target height in 2 min; left too), 8-foot "
        "up-and-go (rise to seated, s) or unipedal stance (time on one foot, s, at most 30), "
        "each with per-repetition detail and a confidence in [0, 1]. INPUT is a raw recording "
        "(any format `kinect-ukf filter` reads, ROS 2 bags included; it is filtered first with the exercise's "
        "profile) or a filtered CSV from `kinect-ukf filter` (recognised by its columns). "
        "Method and validation: docs/fitness.md.",
    )
    p.add_argument("input", metavar="INPUT", type=Path, nargs="?", help="recording or filtered CSV")
    p.add_argument("--exercise", choices=EXERCISES, help="the test performed")
    p.add_argument("-o", "--output", type=Path, metavar="FILE.json", help="write the result as JSON here")
    p.add_argument("--filtered", action="store_true", help="INPUT is a filtered CSV (default: detected)")
    p.add_argument(
        "--validate",
        action="store_true",
        help="instead of INPUT: score simulated recordings of each test against their truth, "
        "filtered and raw, and print the table (python -m kinect_ukf_ros.cli.fitness_validate)",
    )
    p.add_argument("--seeds", type=int, default=50, help="--validate: recordings per test")
    p.add_argument("--first-seed", type=int, default=1, help="--validate: first seed")
    p.add_argument("--faults", action="store_true", help="--validate: also the simulator's fault preset")
    p.add_argument("--jobs", type=int, default=1, help="--validate: parallel processes")
    p.add_argument(
        "--smooth",
        action="store_true",
        help="score the RTS-smoothed motion (offline; docs/smoother.md): a raw INPUT is filtered and "
        "smoothed, --validate smooths every recording (a filtered INPUT is scored as it is)",
    )
    add_bag_options(p)
    p.set_defaults(func=run)


def is_filtered_csv(path: Path) -> bool:
    """True if the file's header row (after any ``#`` comment lines) is a filtered table's
    (``observed_lower`` and the knee DOFs)."""
    from ..io._common import iter_lines

    lines = iter_lines(path)
    try:
        _, line = next(lines)
        while line.startswith("#"):
            _, line = next(lines)
    except (UserError, StopIteration):
        return False  # the reader says what is wrong
    finally:
        lines.close()
    cols = {c.strip() for c in line.split(",")}
    return {"time", "observed_lower", "knee_left_flexion", "knee_right_flexion"} <= cols


def score_file(
    path: Path,
    exercise: str,
    filtered: bool | None = None,
    topic: str | None = None,
    convention: str | None = None,
    smooth: bool = False,
):
    """Score one file (or ROS 2 bag); returns ``(Score, kind)`` with kind ``filtered``,
    ``smoothed`` (a filtered CSV of ``filter --smooth``), ``raw`` or ``raw, smoothed`` (a raw
    input filtered and smoothed here: ``smooth``)."""
    from ..fitness import score_table
    from ..io.paths import input_path
    from ..io.rosbag import is_bag

    path = input_path(path, folder_ok=is_bag(path))
    kind = "filtered" if (filtered or (filtered is None and is_filtered_csv(path))) else "raw"
    if kind == "filtered":
        from ..io import is_smoothed, read_filtered_csv

        columns, table = read_filtered_csv(path)
        kind = "smoothed" if is_smoothed(path) else kind
        try:
            return score_table(exercise, columns, table), kind
        except KeyError as exc:
            raise UserError(f"{path}: {exc.args[0]}") from None
    from ..config import load_limits, load_profile
    from ..core.pipeline import filter_recording
    from ..io import read_recording
    from ..io.moment_file import file_moment_log

    rec = read_recording(path, topic=topic, convention=convention)
    times, positions, states = rec.main_participant()
    if not len(times):
        raise UserError(f"{path}: no frames")
    from .progress import Progress

    with Progress(2 * len(times), str(path), unit="chain-frame") as bar:
        result = filter_recording(
            times,
            positions,
            states,
            load_profile(exercise),
            limits=load_limits(),
            progress=bar.update,
            smooth=smooth,
            moment_log=file_moment_log if smooth else None,
        )
    if not len(result.table):
        raise UserError(f"{path}: no frame with a usable spine base: nothing to score")
    return score_table(exercise, result.columns, result.table), "raw, smoothed" if smooth else kind


def run(args) -> int:
    if args.validate:
        from .fitness_validate import validate

        if args.seeds < 1:
            raise UserError(f"--seeds {args.seeds}: need at least 1")
        exercises = [args.exercise] if args.exercise else list(EXERCISES)
        return validate(
            exercises,
            range(args.first_seed, args.first_seed + args.seeds),
            faults=args.faults,
            jobs=max(1, args.jobs),
            smooth=args.smooth,
        )
    if args.input is None:
        raise UserError("score: INPUT is required (or --validate)")
    if args.exercise is None:
        raise UserError("score: --exercise is required (2MS, 30SCS, 8FUAG or US)")
    if args.output:
        from ..io.paths import input_path, output_file
        from ..io.rosbag import is_bag

        output_file(args.output, [input_path(args.input, folder_ok=is_bag(args.input))])
    score, kind = score_file(
        args.input,
        args.exercise,
        True if args.filtered else None,
        topic=args.topic,
        convention=args.marker_convention,
        smooth=args.smooth,
    )
    print(f"{args.input} ({kind}): {score.summary()}")
    for r in score.repetitions:
        items = ", ".join(f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}" for k, v in r.items() if v is not None)
        print(f"  {items}")
    if args.output:
        from ..io.atomic import atomic_open
        from .interrupts import committing

        doc = {"input": str(args.input), "input_kind": kind, **score.to_dict()}
        with committing(), atomic_open(args.output) as f:
            f.write(json.dumps(doc, indent=1, allow_nan=False) + "\n")
        print(f"wrote {args.output}")
    return 0
