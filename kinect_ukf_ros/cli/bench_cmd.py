"""``kinect-ukf bench``: speed of the UKF step (fast vs filterpy), or of the ROS graph (--ros)."""

from __future__ import annotations

import json


def register(sub) -> None:
    p = sub.add_parser(
        "bench",
        help="benchmark the UKF step (structured and full-state engines vs stock filterpy) or the ROS graph",
        description="Time one predict+update per chain, the structured, full-state batched and stock-filterpy "
        "engines side by side on the same frames (pinned to one core). With --ros, "
        "replay a recording through the four ROS processes and report latency and CPU per frame.",
    )
    p.add_argument("--frames", type=int, default=300, help="frames timed per chain (default 300)")
    p.add_argument("--filterpy-frames", type=int, default=None, help="frames for the filterpy path (default: --frames)")
    p.add_argument("--exercise", default="2MS", help="profile (default 2MS)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    p.add_argument(
        "--paced",
        action="store_true",
        help="also time the structured step with a one-frame (33 ms) sleep before each push, as a live node "
        "runs it (adds about frames x 33 ms per chain)",
    )
    p.add_argument("--ros", action="store_true", help="benchmark the ROS graph instead (needs ROS 2)")
    p.add_argument("--seconds", type=float, default=120.0, help="--ros: seconds of 30 Hz input (default 120)")
    p.add_argument(
        "--wire",
        default="points",
        choices=("points", "markers", "both"),
        help="--ros: what the filters read: the compact PointCloud2 (points, the default graph), the "
        "MarkerArray with a kinect_ukf/skeleton subscriber (markers, the graph before the compact "
        "frame), or both, one after the other, side by side (default points)",
    )
    p.add_argument(
        "--executor",
        default=None,
        choices=("events", "single", "both"),
        help="--ros: the rclpy executor every node spins: the experimental EventsExecutor (events), "
        "SingleThreadedExecutor (single), or both, one after the other, side by side (default: "
        "$KINECT_UKF_EXECUTOR, else events)",
    )
    p.set_defaults(func=run)


def run(args) -> int:
    if args.ros:
        from ..ros.bench import WIRES, format_ros_bench, format_ros_bench_comparison, run_ros_bench
        from ..ros.node_util import EXECUTORS

        wires = WIRES if args.wire == "both" else (args.wire,)
        executors = EXECUTORS if args.executor == "both" else (args.executor,)
        if len(wires) == 1 and len(executors) == 1:
            result = run_ros_bench(seconds=args.seconds, wire=wires[0], executor=executors[0])
            print(json.dumps(result) if args.json else format_ros_bench(result))
            return 0
        results = [run_ros_bench(seconds=args.seconds, wire=w, executor=e) for w in wires for e in executors]
        print(
            json.dumps(results)
            if args.json
            else "\n\n".join([*(format_ros_bench(r) for r in results), format_ros_bench_comparison(results)])
        )
        return 0
    from ..benchmarks import format_core_bench, run_core_bench

    result = run_core_bench(
        frames=args.frames, filterpy_frames=args.filterpy_frames, exercise=args.exercise, paced=args.paced
    )
    print(json.dumps(result) if args.json else format_core_bench(result))
    return 0
