"""The ``kinect-ukf`` command: thin subcommands over the core, io and evaluation packages.

Each subcommand lives in its own module with ``register(subparsers)``, which adds a
parser and sets ``func`` to a callable ``func(args) -> int``.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from ..compile_notice import install as install_compile_notice
from ..core.errors import UserError

#: Subcommand modules, in the order ``--help`` lists them.
SUBCOMMANDS = (
    "filter_cmd",
    "plot_cmd",
    "bench_cmd",
    "launch_cmd",
    "simulate_cmd",
    "evaluate_cmd",
    "score_cmd",
    "tune_cmd",
    "warmup_cmd",
)


def exercise_choices() -> tuple[str, ...]:
    """Profile names for ``--exercise``: every profile in config/profiles.yaml (a site's own
    included), or the paper's four if that file cannot be read (the error then comes later,
    as one line, when the profile is loaded)."""
    from ..config import load_profiles
    from ..core.errors import ProfileError
    from ..core.profiles import EXERCISES

    try:
        return tuple(load_profiles())
    except ProfileError:
        return EXERCISES


def add_bag_options(parser: argparse.ArgumentParser) -> None:
    """``--topic`` and ``--marker-convention``, for an INPUT that is a ROS 2 bag (kinect_ukf_ros.io.rosbag)."""
    parser.add_argument(
        "--topic",
        metavar="TOPIC",
        default=None,
        help="ROS 2 bag INPUT: the skeleton topic to read, a MarkerArray or a compact PointCloud2 "
        "(default: the bag's only one, else kinect/bodies, kinect/body_points or "
        "body_tracking_data)",
    )
    parser.add_argument(
        "--marker-convention",
        choices=("kinect_v2", "azure_k4abt"),
        default=None,
        dest="marker_convention",
        help="ROS 2 bag INPUT: joint numbering and axes of the markers (default: azure_k4abt "
        "for a body_tracking_data topic, else kinect_v2)",
    )


def one_line_errors(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Make ``parser`` report option mistakes as one line on stderr (exit 2), without the usage."""

    def error(message: str) -> None:
        parser.exit(2, f"{parser.prog}: error: {' '.join(message.split())} (see --help)\n")

    parser.error = error  # type: ignore[method-assign]
    return parser


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="kinect-ukf",
        description="Filter Kinect v2 skeletons with the two-chain kinematic UKF.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in SUBCOMMANDS:
        importlib.import_module(f"{__name__}.{name}").register(sub)
    for p in [parser, *sub.choices.values()]:
        one_line_errors(p)
    return parser


def main(argv: list[str] | None = None) -> int:
    install_compile_notice("kinect-ukf")  # before any subcommand imports the core (a cold compile says so)
    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        if not getattr(args, "func", None):
            parser.print_help(sys.stderr)
            return 2
        return int(args.func(args) or 0)
    except UserError as exc:
        print(f"kinect-ukf: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("kinect-ukf: interrupted", file=sys.stderr)
        return 130
    except SystemError as exc:
        if not _from_interrupt(exc):
            raise
        print("kinect-ukf: interrupted", file=sys.stderr)
        return 130


def _from_interrupt(exc: BaseException) -> bool:
    """Whether ``exc`` was caused by a KeyboardInterrupt: a Ctrl-C that lands in a Python function
    that numba's compiled code calls (its ``_numba_unpickle``) comes out of the kernel as a
    SystemError ("returned a result with an exception set") raised from the KeyboardInterrupt."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        if isinstance(exc, KeyboardInterrupt):
            return True
        seen.add(id(exc))
        exc = exc.__cause__ or exc.__context__
    return False


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
