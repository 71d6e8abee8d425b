"""The nodes' executor (node_util): chosen by KINECT_UKF_EXECUTOR, and subscription callbacks that read
the message info get it from either executor (one message through rclpy's EventsExecutor, in process)."""

from __future__ import annotations

import time

import pytest
from conftest_ros import requires_rclpy
from ros_helpers import unique_domain_id

pytestmark = requires_rclpy


def test_executor_name_is_events_unless_the_environment_says_single():
    from kinect_ukf_ros.ros.node_util import EXECUTOR_ENV, StartupError, executor_name

    assert executor_name({}) == "events"
    assert executor_name({EXECUTOR_ENV: ""}) == "events"
    assert executor_name({EXECUTOR_ENV: "single"}) == "single"
    with pytest.raises(StartupError) as err:
        executor_name({EXECUTOR_ENV: "multi"})
    assert err.value.code == 2 and "events, single" in str(err.value)


def test_message_info_callback_takes_two_arguments_or_one_pair():
    import inspect

    from kinect_ukf_ros.ros.node_util import with_message_info

    got = []
    cb = with_message_info(lambda msg, info: got.append((msg, info)))
    cb("m", {"publication_sequence_number": 3})  # stock executors
    cb(("n", {"publication_sequence_number": 4}))  # rclpy 7.1's EventsExecutor
    assert got == [("m", {"publication_sequence_number": 3}), ("n", {"publication_sequence_number": 4})]
    # rclpy hands the info only to a callback it cannot call with the message alone.
    with pytest.raises(TypeError):
        inspect.signature(cb).bind(object())
    inspect.signature(cb).bind(object(), object())


@pytest.mark.parametrize("kind", ["single", "events"])
def test_each_executor_delivers_the_sequence_number(kind):
    import rclpy
    from rclpy.context import Context
    from std_msgs.msg import String

    from kinect_ukf_ros.ros import drops
    from kinect_ukf_ros.ros.node_util import FRAME_QOS, make_executor, with_message_info

    ctx = Context()
    rclpy.init(context=ctx, domain_id=unique_domain_id())
    try:
        node = rclpy.create_node("executor_probe", context=ctx)
        got = []
        sub = node.create_subscription(
            String,
            "executor_probe/x",
            with_message_info(lambda m, i: got.append((m.data, drops.sequence_number(i)))),
            FRAME_QOS,
        )
        pub = node.create_publisher(String, "executor_probe/x", FRAME_QOS)
        executor = make_executor(kind, context=ctx)
        executor.add_node(node)
        deadline = time.monotonic() + 10.0
        while sub.get_publisher_count() < 1 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        for k in range(3):
            pub.publish(String(data=f"m{k}"))
        while len(got) < 3 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        executor.shutdown()
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    assert got == [("m0", 1), ("m1", 2), ("m2", 3)]


@pytest.mark.parametrize("kind", ["single", "events"])
def test_the_nodes_spin_loop_runs_every_callback_and_stops_when_the_node_is_done(kind):
    """node_util._spin (what every node runs): each message reaches its callback, and the loop returns once a
    callback sets ``node.done`` (the EventsExecutor runs many callbacks per call: the check still comes)."""
    import rclpy
    from rclpy.context import Context
    from std_msgs.msg import String

    from kinect_ukf_ros.ros.node_util import FRAME_QOS, _spin, make_executor

    ctx = Context()
    rclpy.init(context=ctx, domain_id=unique_domain_id())
    try:
        node = rclpy.create_node("spin_probe", context=ctx)
        node.done = False
        got = []

        def on_msg(m):
            got.append(m.data)
            node.done = m.data == "last"

        sub = node.create_subscription(String, "spin_probe/x", on_msg, FRAME_QOS)
        pub = node.create_publisher(String, "spin_probe/x", FRAME_QOS)
        executor = make_executor(kind, context=ctx)
        executor.add_node(node)
        deadline = time.monotonic() + 10.0
        while sub.get_publisher_count() < 1 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        for k in range(20):
            pub.publish(String(data=f"m{k}"))
        pub.publish(String(data="last"))
        _spin(executor, kind, node)
        executor.shutdown()
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    assert got == [f"m{k}" for k in range(20)] + ["last"]


def test_profiled_writes_the_threads_stats_only_when_the_environment_names_a_folder(tmp_path):
    import os
    import pstats

    from kinect_ukf_ros.ros.node_util import PROFILE_ENV, profiled

    def work():
        return sum(i * i for i in range(20000))

    with profiled("quiet", environ={}):
        work()
    assert not list(tmp_path.iterdir())
    with profiled("some_node", environ={PROFILE_ENV: str(tmp_path / "prof")}):
        work()
    files = list((tmp_path / "prof").iterdir())
    assert [f.name for f in files] == [f"some_node.{os.getpid()}.prof"]
    stats = pstats.Stats(str(files[0]))
    assert any(name == "work" for (_, _, name) in stats.stats)


def test_a_replaying_driver_under_the_profile_variable_writes_its_two_threads_stats(tmp_path):
    """KINECT_UKF_PROFILE on a node process: the executor's thread and the driver's replay thread each
    write their stats as the node ends (docs/speed.md)."""
    import pstats
    import subprocess
    import sys

    from ros_helpers import ros_env

    env = dict(ros_env(unique_domain_id()), KINECT_UKF_PROFILE=str(tmp_path))
    p = subprocess.run(
        [sys.executable, "-m", "kinect_ukf_ros.ros.driver_node", "--ros-args"]
        + ["-p", "rate:=20.0", "-p", "end_grace_s:=0.0", "-p", "max_frames:=40"],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert p.returncode == 0, p.stderr
    names = sorted(f.name.rsplit(".", 2)[0] for f in tmp_path.iterdir())  # <label>.<pid>.prof
    assert names == ["kinect_driver", "kinect_driver.replay"]
    replay = pstats.Stats(str(next(tmp_path.glob("kinect_driver.replay.*.prof"))))
    assert any(name == "_publish" and calls == 40 for (_, _, name), (calls, *_) in replay.stats.items())
