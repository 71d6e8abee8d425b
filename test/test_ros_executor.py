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
