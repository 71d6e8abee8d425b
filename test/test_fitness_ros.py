"""kinect_ukf/fitness over real DDS: the live score equals the offline one; reset and exercise switch; a
subscriber that appears after the frames gets the latest score (it is built only while someone listens)."""

from __future__ import annotations

import json

import pytest
from conftest_ros import requires_rclpy
from ros_helpers import SHIPPED, graph_for_test

from kinect_ukf_ros.config import load_limits, load_profile

LIMITS = load_limits()

pytestmark = requires_rclpy


def test_live_fitness_score_equals_offline_and_restarts_on_reset_and_exercise_change(ros_procs, ros_probe, tmp_path):
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter
    from std_msgs.msg import String
    from std_srvs.srv import Trigger

    from kinect_ukf_ros.core.pipeline import filter_recording
    from kinect_ukf_ros.evaluation.simulate import simulate, write_observed_csv
    from kinect_ukf_ros.fitness import score_table
    from kinect_ukf_ros.io import read_recording
    from kinect_ukf_ros.ros import graph
    from kinect_ukf_ros.ros.merger_node import FITNESS_TOPIC
    from kinect_ukf_ros.ros.node_util import LATCHED_QOS

    sim = simulate("30SCS", 6.0, 21)  # 3 stands (9 s, replayed at rate 1 as well, gave 4)
    path = write_observed_csv(tmp_path / "chair.csv", sim.observed)
    times, pos, states = read_recording(path).main_participant(lost_after_s=0.5)
    res = filter_recording(times, pos, states, load_profile("30SCS"), parallel=False, limits=LIMITS)
    expected = score_table("30SCS", res.columns, res.table)
    assert expected.count >= 2

    box = ros_probe.subscribe(String, FITNESS_TOPIC, LATCHED_QOS)
    specs = graph_for_test(
        exercise="30SCS", source="replay", replay_file=path, rate=1.0, extra={graph.MERGER_NAME: {"exercise": "30SCS"}}
    )
    ros_procs.start_graph(specs)
    ros_probe.release_when_matched()

    def latest():
        return json.loads(box[-1].data) if box else None

    driver = next(p for name, p, _ in ros_procs.procs if name == graph.DRIVER_NAME)
    ok = ros_probe.spin_until(lambda: driver.poll() is not None, timeout_s=sim.truth.times_s[-1] + 30.0)
    assert ok, "the replay did not end"
    # Live times are capture stamps (s); offline ones the recording's clock: compare from the window start.
    want = expected.to_dict()
    last_frame_s = res.table[-1, 0] - want["details"]["window_start_s"]

    def scored_the_last_frame():
        got = latest()
        start = got and got.get("details", {}).get("window_start_s")
        return start is not None and abs(got["frame_time_s"] - start - last_frame_s) < 1e-4

    # The last frames reach the merger and its score goes out (the checks below say what differs if not).
    ros_probe.spin_until(scored_the_last_frame, timeout_s=10.0)
    got = latest()
    assert got is not None and got["exercise"] == "30SCS"
    assert got["count"] == want["count"]
    assert [r["time_s"] - got["details"]["window_start_s"] for r in got["repetitions"]] == pytest.approx(
        [r["time_s"] - want["details"]["window_start_s"] for r in want["repetitions"]], abs=1e-4
    )
    assert got["frame_time_s"] - got["details"]["window_start_s"] == pytest.approx(
        res.table[-1, 0] - want["details"]["window_start_s"], abs=1e-4
    )
    assert got["confidence"] == pytest.approx(want["confidence"], abs=1e-4)

    n_before = len(box)
    resp = ros_probe.call(Trigger, f"/{graph.MERGER_NAME}/reset", Trigger.Request())
    assert resp.success and "30SCS" in resp.message
    assert ros_probe.spin_until(lambda: len(box) > n_before, 5.0)
    fresh = latest()
    assert fresh["exercise"] == "30SCS" and fresh["count"] is None and fresh["repetitions"] == []

    req = SetParameters.Request(parameters=[Parameter("exercise", value="US").to_parameter_msg()])
    assert ros_probe.call(SetParameters, f"/{graph.MERGER_NAME}/set_parameters", req).results[0].successful
    assert ros_probe.spin_until(lambda: latest()["exercise"] == "US", 5.0)
    assert latest()["time_s"] is None and latest()["confidence"] == 0.0
    bad = SetParameters.Request(parameters=[Parameter("exercise", value="HOP").to_parameter_msg()])
    result = ros_probe.call(SetParameters, f"/{graph.MERGER_NAME}/set_parameters", bad).results[0]
    assert not result.successful and "expected one of" in result.reason


def test_a_subscriber_that_appears_after_the_frames_gets_the_score_of_the_last_one(ros_procs, ros_probe):
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    from kinect_ukf_ros.ros import graph
    from kinect_ukf_ros.ros.conversions import ns_from_time_msg
    from kinect_ukf_ros.ros.merger_node import FITNESS_TOPIC
    from kinect_ukf_ros.ros.node_util import LATCHED_QOS

    joint_states = ros_probe.subscribe(JointState, graph.JOINT_STATES_TOPIC)
    ros_procs.start_graph(
        graph_for_test(
            exercise="US", source="replay", replay_file=SHIPPED, extra={graph.MERGER_NAME: {"exercise": "US"}}
        )
    )
    ros_probe.release_when_matched()
    driver = next(p for name, p, _ in ros_procs.procs if name == graph.DRIVER_NAME)
    assert ros_probe.spin_until(lambda: driver.poll() is not None, timeout_s=60.0), "the replay did not end"
    ros_probe.spin_until(lambda: False, 1.5)  # the last frames reach the merger
    assert joint_states
    last_ns = ns_from_time_msg(joint_states[-1].header.stamp)

    box = ros_probe.subscribe(String, FITNESS_TOPIC, LATCHED_QOS)
    assert ros_probe.spin_until(lambda: box and json.loads(box[-1].data)["stamp_ns"] == last_ns, timeout_s=10.0)
    assert json.loads(box[-1].data)["exercise"] == "US"
