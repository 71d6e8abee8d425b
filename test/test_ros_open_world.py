"""The graph next to other software: best-effort publishers, another driver's frame, stamps that jump,
sim time, who is followed, and services and diagnostics under abuse (real processes over real DDS)."""

from __future__ import annotations

import json
import time

import numpy as np
from conftest_ros import requires_rclpy
from ros_helpers import SHIPPED, from_node, graph_for_test

pytestmark = requires_rclpy

BIG_ID = 72057594037931554  # a Kinect v2 tracking id: more than a float64 holds exactly


# --- no DDS: the stamp screen -------------------------------------------------------------------


def test_stamp_screen_drops_one_wild_stamp_and_follows_a_real_jump_one_frame_late():
    from kinect_ukf_ros.ros.stamps import StampScreen

    ms = 1_000_000
    s = StampScreen(jump_s=1.0)
    acts = [s.push(t * 33 * ms, t) for t in range(5)]
    assert [a for out in acts for a, _, _ in out] == ["take"] * 5
    # One frame 9 s ahead: held, then judged an outlier when the stream goes on without it.
    assert s.push(9_000 * ms, "wild") == []
    assert s.push(5 * 33 * ms, 5) == [("outlier", "wild", 9_000 * ms), ("take", 5, 5 * 33 * ms)]
    # The same for one frame 5 s behind.
    assert s.push(-5_000 * ms, "old") == []
    assert [a for a, _, _ in s.push(6 * 33 * ms, 6)] == ["outlier", "take"]
    # Small steps back and repeats are single drops.
    assert [a for a, _, _ in s.push(4 * 33 * ms, "late")] == ["stale"]
    assert [a for a, _, _ in s.push(6 * 33 * ms, "again")] == ["duplicate"]
    # Time really goes back (a looped bag): the held frame and the next are taken, marked as a jump.
    assert s.push(-10_000 * ms, "loop0") == []
    assert s.push(-9_967 * ms, "loop1") == [("jump_back", "loop0", -10_000 * ms), ("take", "loop1", -9_967 * ms)]
    # And forward (a paused driver).
    assert s.push(60_000 * ms, "f0") == []
    assert [a for a, _, _ in s.push(60_033 * ms, "f1")] == ["jump_forward", "take"]


# --- real DDS -----------------------------------------------------------------------------------


def _kv(st):
    return {kv.key: kv.value for kv in st.values}


def _frames():
    from kinect_ukf_ros.io import read_recording

    return [f for f in read_recording(SHIPPED).frames if f.bodies]


def _start_filters_and_merger(ros_procs, ros_probe, extra=None, wait_topics=()):
    """The filters (with their default, best-effort input QoS: no driver of ours) and the merger."""
    from kinect_ukf_ros.ros import graph

    specs = [
        s
        for s in graph_for_test(exercise="US", replay_file=SHIPPED, extra=extra or {}, input_format="markers")
        if s.name != graph.DRIVER_NAME
    ]
    specs = [
        graph.NodeSpec(
            s.name,
            s.executable,
            s.module,
            {k: v for k, v in s.parameters.items() if k not in graph.OWN_DRIVER_FILTER_PARAMS},
        )
        for s in specs
    ]
    ros_procs.start_graph(specs)
    assert ros_probe.spin_until(
        lambda: (
            all(s.get_publisher_count() >= 1 for s in ros_probe.subscriptions)
            and all(p.get_subscription_count() >= n for p, n in wait_topics)
        ),
        timeout_s=40,
    ), "nodes did not come up"
    ros_probe.spin_until(lambda: False, 0.5)


def test_best_effort_publisher_stamps_that_jump_and_who_is_followed(ros_procs, ros_probe):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String
    from visualization_msgs.msg import MarkerArray

    from kinect_ukf_ros.ros import conversions as conv
    from kinect_ukf_ros.ros import graph
    from kinect_ukf_ros.ros.node_util import LATCHED_QOS

    out = ros_probe.subscribe(JointState, graph.JOINT_STATES_TOPIC)
    person = ros_probe.subscribe(String, graph.PERSON_TOPIC, LATCHED_QOS)
    status = {
        c: ros_probe.subscribe(DiagnosticStatus, graph.CHAIN_STATUS_TOPIC.format(chain=c), LATCHED_QOS)
        for c in ("lower", "upper")
    }
    diag = ros_probe.subscribe(DiagnosticArray, graph.DIAGNOSTICS_TOPIC, 50, keep=from_node(graph.LOWER_FILTER_NAME))
    # A sensor publishing best effort (REP-2003): a reliable subscription would not match it at all.
    best_effort = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
    pub = ros_probe.node.create_publisher(MarkerArray, graph.BODIES_TOPIC, best_effort)
    _start_filters_and_merger(ros_procs, ros_probe, wait_topics=[(pub, 2)])

    frames = _frames()
    base = time.time_ns() - 60 * 10**9
    sent = []

    def send(k, stamp_ns, tracking_id):
        f = frames[k % len(frames)]
        for b in f.bodies:
            b.tracking_id = tracking_id
        pub.publish(conv.markers_from_frame(f, conv.time_msg_from_ns(stamp_ns)))
        sent.append(stamp_ns)
        ros_probe.spin_until(lambda: False, 1 / 30)

    def stamp(k):
        return base + round(k * 1e9 / 30)

    # 60 frames (the chain calibrates in 30), one wild stamp, 45 more, then 75 after time jumps back: each
    # phase the calibration and as many frames again as the 80 % counts below need (was 90 + 60 + 90).
    for k in range(60):
        send(k, stamp(k), BIG_ID)
    wild = stamp(59) + 9 * 10**9  # one frame stamped 9 s ahead
    send(60, wild, BIG_ID)
    for k in range(60, 105):
        send(k, stamp(k), BIG_ID)

    # Time goes back 8.5 s (a looped bag), and someone else is in view from then on. The stamps after the jump
    # are none of those before it, so an output with one of them is an output after the jump.
    def stamp_after_jump(k):
        return stamp(k - 105) - 5 * 10**9

    for k in range(105, 180):
        send(k, stamp_after_jump(k), 4242)
    got = lambda: {conv.ns_from_time_msg(m.header.stamp) for m in out}  # noqa: E731
    assert ros_probe.spin_until(lambda: stamp_after_jump(179) in got(), timeout_s=15), (
        f"no output for the last frame after the jump back ({len(out)} frames out)"
    )
    ros_probe.spin_until(lambda: False, 1.5)
    stamps_out = got()
    assert wild not in stamps_out
    # After the wild stamp the frames go on (best effort on a loaded machine may lose a few samples; before,
    # every frame after it was dropped as stale).
    after_wild = [stamp(k) for k in range(60, 105)]
    assert sum(s in stamps_out for s in after_wild) >= 0.8 * len(after_wild)
    # After the jump back: output again once the chain calibrated on the new time (30 frames).
    after_jump = [stamp_after_jump(k) for k in range(135, 180)]
    assert sum(s in stamps_out for s in after_jump) >= 0.8 * len(after_jump)
    for c in ("lower", "upper"):
        v = _kv(status[c][-1])
        assert v["time_jumps_back"] == "1" and v["frames_dropped_outlier_stamp"] == "1", (c, v)
        assert v["person_id"] == "4242"
    # Who: the 64-bit id exactly, then the change to the other person, latched with the first stamp of each.
    people = [json.loads(m.data) for m in person]
    assert [p["tracking_id"] for p in people] == [BIG_ID, 4242], people
    assert people[1]["since_stamp_ns"] in stamps_out and people[1]["since_stamp_ns"] < stamp(0)
    # The filter's own /diagnostics: input rate and latency checks under '<node>: input'.
    names = {st.name for a in diag for st in a.status}
    assert {f"{graph.LOWER_FILTER_NAME}: input", f"{graph.LOWER_FILTER_NAME}: filter"} <= names
    inputs = [_kv(st) for a in diag for st in a.status if st.name.endswith(": input")]
    assert max(float(v["rate_hz"]) for v in inputs) > 5


def _azure_markers(frame, stamp, frame_id):
    """The Azure Kinect ROS driver's body_tracking_data for ``frame``: k4abt joint ids, no ns, its axes."""
    from visualization_msgs.msg import Marker, MarkerArray

    from kinect_ukf_ros.ros import conversions as conv

    to_azure = {k: a for a, k in conv.AZURE_TO_KINECT_V2.items()}
    out = MarkerArray()
    for m in conv.markers_from_frame(frame, stamp, frame_id).markers:
        if m.action != Marker.ADD:
            continue
        j = m.id % 100
        if j not in to_azure or m.color.a < 0.75:
            continue
        p = conv.input_axes_from_kinect([m.pose.position.x, m.pose.position.y, m.pose.position.z], "azure_k4abt")
        m.ns, m.id = "", to_azure[j]
        m.pose.position.x, m.pose.position.y, m.pose.position.z = (float(v) for v in p)
        out.markers.append(m)
    return out


def test_outputs_are_in_the_axes_of_the_frame_they_name_under_either_convention(ros_procs, ros_probe):
    from visualization_msgs.msg import MarkerArray

    from kinect_ukf_ros.core.skeleton import JOINT_INDEX
    from kinect_ukf_ros.ros import conversions as conv
    from kinect_ukf_ros.ros import graph
    from kinect_ukf_ros.ros.node_util import FRAME_QOS

    skeleton = ros_probe.subscribe(MarkerArray, graph.SKELETON_TOPIC)
    pub = ros_probe.node.create_publisher(MarkerArray, graph.BODIES_TOPIC, FRAME_QOS)
    azure = {"marker_convention": "azure_k4abt"}
    _start_filters_and_merger(
        ros_procs,
        ros_probe,
        extra={graph.LOWER_FILTER_NAME: azure, graph.UPPER_FILTER_NAME: azure},
        wait_topics=[(pub, 2)],
    )
    frames = _frames()
    base = time.time_ns() - 60 * 10**9
    inputs = {}  # stamp -> (frame_id, {joint index: position in that frame's axes})
    for k in range(100):  # 50 frames of each: 150 joints of each compared (more than 50 asked; was 75 frames)
        f = frames[k % len(frames)]
        stamp = conv.time_msg_from_ns(base + round(k * 1e9 / 30))
        # The first half in this package's convention (Kinect v2 camera axes), the rest as the Azure driver's.
        msg = (
            conv.markers_from_frame(f, stamp, "kinect_v2_camera")
            if k < 50
            else _azure_markers(f, stamp, "depth_camera_link")
        )
        inputs[conv.ns_from_time_msg(stamp)] = (
            msg.markers[-1].header.frame_id,
            {
                m.id % 100 if m.ns else conv.AZURE_TO_KINECT_V2[m.id]: np.array(
                    [m.pose.position.x, m.pose.position.y, m.pose.position.z]
                )
                for m in msg.markers
                if m.action == m.ADD
            },
        )
        pub.publish(msg)
        ros_probe.spin_until(lambda: False, 1 / 30)
    assert ros_probe.spin_until(lambda: len(skeleton) >= 90, timeout_s=15), len(skeleton)
    err = {"kinect_v2_camera": [], "depth_camera_link": []}
    for m in skeleton:
        frame_id, joints = inputs[conv.ns_from_time_msg(m.markers[0].header.stamp)]
        assert m.markers[0].header.frame_id == frame_id
        for mk in m.markers[1:]:
            j = mk.id % 100
            if j in (JOINT_INDEX["spine_base"], JOINT_INDEX["head"], JOINT_INDEX["knee_left"]) and j in joints:
                err[frame_id].append(
                    np.linalg.norm([mk.pose.position.x, mk.pose.position.y, mk.pose.position.z] - joints[j])
                )
    for frame_id, e in err.items():
        print(frame_id, f"mean {np.mean(e) * 1e3:.1f} mm, max {np.max(e) * 1e3:.1f} mm over {len(e)} joints")
        # Within the filter's error (a turn by 180 degrees would be off by twice the joints' x-y distance, >0.2 m).
        assert len(e) > 50 and np.mean(e) < 0.05 and np.max(e) < 0.15, (frame_id, np.mean(e), np.max(e))


def test_sim_time_runs_on_clock(ros_procs, ros_probe):
    from diagnostic_msgs.msg import DiagnosticArray
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import JointState
    from visualization_msgs.msg import MarkerArray

    from kinect_ukf_ros.ros import conversions as conv
    from kinect_ukf_ros.ros import graph
    from kinect_ukf_ros.ros.node_util import FRAME_QOS

    out = ros_probe.subscribe(JointState, graph.JOINT_STATES_TOPIC)
    diag = ros_probe.subscribe(DiagnosticArray, graph.DIAGNOSTICS_TOPIC, 50, keep=from_node(graph.MERGER_NAME))
    pub = ros_probe.node.create_publisher(MarkerArray, graph.BODIES_TOPIC, FRAME_QOS)
    clock = ros_probe.node.create_publisher(Clock, "/clock", 10)
    sim = {"use_sim_time": True}
    _start_filters_and_merger(
        ros_procs,
        ros_probe,
        extra={n: sim for n in (graph.LOWER_FILTER_NAME, graph.UPPER_FILTER_NAME, graph.MERGER_NAME)},
        wait_topics=[(pub, 2), (clock, 3)],
    )
    frames = _frames()
    base = 1000 * 10**9  # a bag's time: far from the wall clock
    # 120 frames: 4 s on /clock (the merger's diagnostics every 1 s of it), 90 outputs after calibration.
    for k in range(120):
        t = base + round(k * 1e9 / 30)
        clock.publish(Clock(clock=conv.time_msg_from_ns(t + 20_000_000)))
        pub.publish(conv.markers_from_frame(frames[k % len(frames)], conv.time_msg_from_ns(t)))
        ros_probe.spin_until(lambda: False, 1 / 30)
    assert ros_probe.spin_until(lambda: len(out) >= 80 and len(diag) >= 2, timeout_s=10), (len(out), len(diag))
    # Timers run on /clock (diagnostics came) and latency is measured against it: tens of ms, not 1.8e9 s.
    lower = [_kv(st) for a in diag for st in a.status if st.name.endswith("lower chain") and _kv(st)["latency_ms_mean"]]
    assert lower and float(lower[-1]["latency_ms_mean"]) < 1000, lower[-1]
    assert diag[-1].header.stamp.sec < 2000


def test_every_reset_call_is_answered_and_output_returns_after_a_burst(ros_procs, ros_probe):
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import JointState
    from std_srvs.srv import Trigger
    from visualization_msgs.msg import MarkerArray

    from kinect_ukf_ros.ros import conversions as conv
    from kinect_ukf_ros.ros import graph
    from kinect_ukf_ros.ros.node_util import FRAME_QOS, SERVICE_QOS

    out = ros_probe.subscribe(JointState, graph.JOINT_STATES_TOPIC)
    diag = {
        n: ros_probe.subscribe(DiagnosticArray, graph.DIAGNOSTICS_TOPIC, 50, keep=from_node(n))
        for n in (graph.LOWER_FILTER_NAME, graph.UPPER_FILTER_NAME)
    }
    pub = ros_probe.node.create_publisher(MarkerArray, graph.BODIES_TOPIC, FRAME_QOS)
    _start_filters_and_merger(ros_procs, ros_probe, wait_topics=[(pub, 2)])
    frames = _frames()
    base = time.time_ns() - 600 * 10**9
    k = [0]
    # Each recorded frame's MarkerArray built once and re-stamped for every message that sends it (building
    # one costs ~2 ms, more than sending it: 2000 of them at once took seconds).
    templates = [conv.markers_from_frame(f, conv.time_msg_from_ns(base)) for f in frames]

    def msg():
        k[0] += 1
        m = templates[k[0] % len(frames)]
        stamp = conv.time_msg_from_ns(base + round(k[0] * 1e9 / 30))
        for marker in m.markers:
            marker.header.stamp = stamp
        return m

    # 100 callers at once on each node's ~/reset, each its own client (as 100 `ros2 service call`s).
    for node in (graph.LOWER_FILTER_NAME, graph.MERGER_NAME):
        clients = [ros_probe.node.create_client(Trigger, f"/{node}/reset", qos_profile=SERVICE_QOS) for _ in range(100)]
        assert ros_probe.spin_until(lambda clients=clients: all(c.service_is_ready() for c in clients), timeout_s=20)
        futures = [c.call_async(Trigger.Request()) for c in clients]
        ros_probe.spin_until(lambda futures=futures: all(f.done() for f in futures), timeout_s=30)
        answered = [f.result() for f in futures if f.done() and f.result() is not None]
        assert len(answered) == 100 and all(r.success for r in answered), (node, len(answered))
        for c in clients:
            ros_probe.node.destroy_client(c)
    # A burst of 2000 messages at once, then the sensor's own pace again: the output comes back.
    for _ in range(60):  # at most 60 frames at the sensor's pace: until the output flows
        pub.publish(msg())
        ros_probe.spin_until(lambda: False, 1 / 30)
        if len(out) >= 20:
            break
    assert ros_probe.spin_until(lambda: len(out) >= 20, timeout_s=10)
    for _ in range(2000):
        pub.publish(msg())
    burst_end_ns, t_end = base + round(k[0] * 1e9 / 30), time.monotonic()
    back = None
    for _ in range(150):  # at most 150 frames (5 s) at the sensor's pace: until the output is back
        pub.publish(msg())
        ros_probe.spin_until(lambda: False, 1 / 30)
        if out and conv.ns_from_time_msg(out[-1].header.stamp) > burst_end_ns:
            back = time.monotonic() - t_end
            break
    assert back is not None, "no output for the frames after the burst"
    print(f"output of post-burst frames {back:.2f} s after the 2000-message burst was sent")
    alive = {n: p.poll() for n, p, _ in ros_procs.procs}
    assert all(rc is None for rc in alive.values()), alive
    # Each filter is on /diagnostics itself, whether or not the merger runs: stop the merger, they stay.
    merger = next(p for n, p, _ in ros_procs.procs if n == graph.MERGER_NAME)
    merger.terminate()
    merger.wait(timeout=10)
    n0 = {n: len(v) for n, v in diag.items()}
    assert ros_probe.spin_until(lambda: all(len(v) >= n0[n] + 2 for n, v in diag.items()), timeout_s=10)


def test_another_publishers_compact_frames_are_filtered_and_a_bad_cloud_is_counted(ros_procs, ros_probe):
    """The filters' default input (input_format points) fed by another publisher's PointCloud2 (not this
    package's driver): two bodies, the followed one's 64-bit id carried; a cloud that is no skeleton frame
    (no joint field) is dropped whole and counted as bad_cloud, and filtering goes on."""
    from diagnostic_msgs.msg import DiagnosticStatus
    from sensor_msgs.msg import JointState, PointCloud2

    from kinect_ukf_ros.core.skeleton import Body, Frame
    from kinect_ukf_ros.ros import conversions as conv
    from kinect_ukf_ros.ros import graph
    from kinect_ukf_ros.ros.node_util import FRAME_QOS, LATCHED_QOS

    out = ros_probe.subscribe(JointState, graph.JOINT_STATES_TOPIC)
    status = ros_probe.subscribe(DiagnosticStatus, graph.CHAIN_STATUS_TOPIC.format(chain="lower"), LATCHED_QOS)
    pub = ros_probe.node.create_publisher(PointCloud2, graph.BODY_POINTS_TOPIC, FRAME_QOS)
    specs = [s for s in graph_for_test(exercise="US", replay_file=SHIPPED) if s.name != graph.DRIVER_NAME]
    assert all(s.parameters["input_format"] == "points" for s in specs if s.name.endswith("_filter"))
    ros_procs.start_graph(specs)
    assert ros_probe.spin_until(
        lambda: (
            pub.get_subscription_count() >= 2 and all(s.get_publisher_count() >= 1 for s in ros_probe.subscriptions)
        ),
        timeout_s=40,
    ), "nodes did not come up"
    ros_probe.spin_until(lambda: False, 0.5)

    frames = _frames()[:60]
    base = time.time_ns() - 10**9
    for k, f in enumerate(frames):
        far = Body(
            tracking_id=7, positions_m=f.bodies[0].positions_m + [0.0, 0.0, 1.5], states=f.bodies[0].states
        )  # someone further away, in slot 3
        f2 = Frame(f.time_s, [f.bodies[0], far])
        f2.bodies[0].tracking_id = BIG_ID
        msg = conv.points_msg_from_frame(f2, conv.time_msg_from_ns(base + round(k * 1e9 / 30)), body_indices=[1, 3])
        if k == 45:
            bad = conv.points_msg_from_frame(f2, conv.time_msg_from_ns(base + round((k - 0.5) * 1e9 / 30)))
            bad.fields = [fl for fl in bad.fields if fl.name != "joint"]
            pub.publish(bad)
        pub.publish(msg)
        ros_probe.spin_until(lambda: False, 1 / 30)

    def counted():
        v = _kv(status[-1]) if status else {}
        return v.get("frames_dropped_bad_cloud") == "1" and v.get("frames_in") == str(len(frames) + 1)

    assert ros_probe.spin_until(lambda: len(out) >= len(frames) and counted(), timeout_s=20), (
        len(out),
        _kv(status[-1]) if status else None,
    )
    v = _kv(status[-1])
    assert v["person_id"] == str(BIG_ID) and v["markers_dropped_unknown_marker"] == "0"
    assert all(np.isfinite(m.position).all() for m in out)
