"""What rclpy costs a node per message on this machine, before any work of ours (a developer's command).

One process publishes two serialized JointStates of a chain state's size (110 values) every 1/30 s, in
bursts of ``--burst`` pairs; another takes them raw with no-op callbacks, spinning the executor the nodes
spin (node_util._spin), and prints its own CPU per message over ``--seconds``, by thread. Bursts share one
wake-up between several messages, so the difference says what a wake-up costs against a take.

    .venv/bin/python scripts/rclpy_floor.py [--burst 1] [--executor events|single] [--seconds 15]

Runs on ROS_DOMAIN_ID 92 (or $ROS_DOMAIN_ID), localhost only.
"""

from __future__ import annotations

import argparse
import collections
import os
import subprocess
import sys
import time

N_VALUES = 110  # about a chain state message's position and velocity entries


def _thread_ticks() -> dict[str, int]:
    out: collections.Counter = collections.Counter()
    for t in os.listdir("/proc/self/task"):
        try:
            stat = open(f"/proc/self/task/{t}/stat").read()
        except OSError:
            continue
        name = stat[stat.index("(") + 1 : stat.rindex(")")]
        fields = stat[stat.rindex(")") + 2 :].split()
        out[name] += int(fields[11]) + int(fields[12])
    return dict(out)


def publish(seconds: float, burst: int) -> None:
    import numpy as np
    import rclpy
    from rclpy.qos import QoSProfile
    from sensor_msgs.msg import JointState

    from kinect_ukf_ros.ros import cdr

    rclpy.init()
    node = rclpy.create_node("rclpy_floor_pub")
    pubs = [node.create_publisher(JointState, f"/rclpy_floor/{c}", QoSProfile(depth=100)) for c in "ab"]
    names = cdr.names_run([f"v{i}" for i in range(N_VALUES)])
    values = np.arange(float(N_VALUES))
    time.sleep(3.0)  # discovery
    end, k = time.monotonic() + seconds + 6.0, 0
    try:
        while time.monotonic() < end and rclpy.ok():
            for _ in range(burst):
                for p in pubs:
                    p.publish(cdr.joint_state_bytes(1, k, "", names, values, values))
            k += 1
            time.sleep(1 / 30)
    except Exception:  # stopped by the subscriber's SIGTERM (rclpy shut the context down) mid-publish
        if rclpy.ok():
            raise
    node.destroy_node()
    rclpy.try_shutdown()


def subscribe(seconds: float, executor: str) -> str:
    import rclpy
    from rclpy.qos import QoSProfile
    from rclpy.task import Future
    from sensor_msgs.msg import JointState

    from kinect_ukf_ros.ros.node_util import make_executor, with_message_info

    rclpy.init()
    node = rclpy.create_node("rclpy_floor_sub")
    count = [0]

    def on_message(msg, info):
        count[0] += 1

    for c in "ab":
        node.create_subscription(
            JointState, f"/rclpy_floor/{c}", with_message_info(on_message), QoSProfile(depth=100), raw=True
        )
    ex = make_executor(executor)
    ex.add_node(node)
    never = Future()

    def spin():
        if executor == "events":
            ex.spin_until_future_complete(never, timeout_sec=0.1)
        else:
            ex.spin_once(timeout_sec=0.1)

    start = time.monotonic()
    while count[0] < 60 and time.monotonic() - start < 30:
        spin()
    n0, c0, ticks0 = count[0], time.process_time(), _thread_ticks()
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        spin()
    n1, c1, ticks1 = count[0], time.process_time(), _thread_ticks()
    ex.shutdown()
    node.destroy_node()
    rclpy.shutdown()
    n = n1 - n0
    if n == 0:
        return "no message arrived: is another process on this ROS_DOMAIN_ID?"
    by_thread = {k: v - ticks0.get(k, 0) for k, v in ticks1.items() if v - ticks0.get(k, 0) > 0}
    return (
        f"{executor} executor: {n} messages, {1e3 * (c1 - c0) / n:.3f} ms of CPU per message "
        f"(process; clock ticks by thread: {by_thread})"
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--burst", type=int, default=1, help="pairs of messages per 1/30 s wake-up (default 1)")
    p.add_argument("--executor", default="events", choices=("events", "single"))
    p.add_argument("--seconds", type=float, default=15.0)
    p.add_argument("--role", choices=("pub",), help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    os.environ.setdefault("ROS_DOMAIN_ID", "92")
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    if a.role == "pub":
        publish(a.seconds, a.burst)
        return 0
    pub = subprocess.Popen(
        [sys.executable, __file__, "--role", "pub", "--burst", str(a.burst), "--seconds", str(a.seconds)]
    )
    try:
        print(f"burst {a.burst}: " + subscribe(a.seconds, a.executor), flush=True)
    finally:
        pub.terminate()
        pub.wait()
    return 0


if __name__ == "__main__":
    sys.exit(main())
