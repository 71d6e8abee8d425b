"""Hostile input on kinect/bodies: the nodes keep running, publish nothing non-finite, and count
every drop with its reason (filter status and the merger's /diagnostics), logging each reason
once instead of per message."""

from __future__ import annotations

import math
import time

import numpy as np
from conftest_ros import requires_rclpy
from ros_helpers import SHIPPED, graph_for_test

from kinect_ukf_ros.core.counters import COUNTER_NAMES

pytestmark = requires_rclpy


# --- no DDS: the accounting helpers ---------------------------------------------------------


def test_sequence_gaps_count_lost_messages_and_a_restarted_publisher_sets_a_new_baseline():
    from kinect_ukf_ros.ros.drops import SequenceGaps, sequence_number

    g = SequenceGaps()
    assert [g.update(s) for s in (7, 8, 12, 13)] == [0, 0, 3, 0]  # first message: baseline, not a loss
    assert [g.update(s) for s in (1, 2, 5)] == [0, 0, 2]  # a new publisher (restart) starts again at 1
    assert (g.lost, g.restarts) == (5, 1)
    assert g.update(None) == 0 and g.lost == 5
    assert sequence_number({"publication_sequence_number": 9}) == 9
    assert sequence_number({"publication_sequence_number": 0}) is None and sequence_number(None) is None


def test_the_merger_counts_states_lost_after_the_last_one_taken_once_the_filter_says_the_driver_finished():
    """The last states of a replay lost on the way to the merger leave no gap behind them: the merger counts the
    filter's results_out minus the last sequence number it took, once the filter's status says the driver
    finished (not before: more are then on their way), recomputed as later states come in."""
    from kinect_ukf_ros.ros.merger_node import _ChainIn

    inp = _ChainIn("lower")
    for seq in (1, 2, 3, 5):  # one lost before the last: a gap
        inp.seq.update(seq)
    inp.status = {"results_out": "9", "driver_finished": "false"}
    assert (inp.lost_at_end(), inp.drops()["merger_queue_overflow"]) == (0, 1)  # still filtering: no count yet
    inp.status = {"results_out": "9", "driver_finished": "true"}
    assert (inp.lost_at_end(), inp.drops()["merger_queue_overflow"]) == (4, 5)  # 6..9 never came
    inp.seq.update(6)  # one of them was on its way
    assert (inp.lost_at_end(), inp.drops()["merger_queue_overflow"]) == (3, 4)
    inp.status = {"results_out": "6", "driver_finished": "true"}
    assert inp.lost_at_end() == 0
    assert _ChainIn("upper").lost_at_end() == 0  # nothing taken: a merger that never saw this chain counts nothing
    inp.status = {"results_out": "", "driver_finished": "true"}
    assert inp.lost_at_end() == 0


def test_drop_log_says_the_first_drop_then_at_most_once_per_period_with_the_count():
    from kinect_ukf_ros.ros.drops import DropLog

    log = DropLog(period_s=10.0)
    first = log.add("stale_stamp", 1, now_s=100.0)
    assert first and "dropped 1 stale_stamp" in first
    assert [log.add("stale_stamp", 1, now_s=100.0 + k) for k in range(1, 9)] == [None] * 8
    assert log.add("nan_pose", 3, now_s=101.0)  # another reason: its own first line
    later = log.add("stale_stamp", 2, now_s=111.0)
    assert "dropped 10 more stale_stamp" in later and "(11 in all)" in later
    assert log.counts == {"stale_stamp": 11, "nan_pose": 3}
    assert log.add("stale_stamp", 0, now_s=200.0) is None and log.counts["stale_stamp"] == 11


def test_chain_state_message_carries_the_core_robustness_counters():
    from kinect_ukf_ros.core.chain_filter import StepResult
    from kinect_ukf_ros.core.chains import get_chain
    from kinect_ukf_ros.core.counters import ChainCounters
    from kinect_ukf_ros.ros import conversions as conv

    chain = get_chain("lower")
    n = len(chain.dof_names)
    r = StepResult(
        chain="lower",
        time_s=1.0,
        positions_m=np.zeros((chain.n_obs, 3)),
        angles_rad=np.zeros(n),
        velocities_rad_s=np.zeros(n),
        lengths_m=np.ones(len(chain.link_names)),
        root_velocity_m_s=np.zeros(3),
        nis=1.0,
        n_observed=9,
        predict_only=False,
        n_gated=2,
        **{k: 10 + i for i, k in enumerate(COUNTER_NAMES)},
    )
    msg = conv.state_msg_from_result(r, chain, conv.time_msg_from_ns(10**9))
    assert set(COUNTER_NAMES) <= set(msg.name)
    back = conv.result_from_state_msg(msg, chain)
    assert back.counts() == r.counts() and back.n_gated == 2
    # A publisher of an older layout (no counter entries) still reads, as zeros.
    keep = [i for i, k in enumerate(msg.name) if k not in COUNTER_NAMES + ("n_gated",)]
    msg.name = [msg.name[i] for i in keep]
    msg.position = [msg.position[i] for i in keep]
    msg.velocity = [msg.velocity[i] for i in keep]
    old = conv.result_from_state_msg(msg, chain)
    assert old.counts() == ChainCounters().counts() and old.n_gated == 0


# --- real DDS: filters and merger as processes, the test publishing hostile frames ------------


def non_finite_fields(msg, path="") -> list[str]:
    """Every float field (at any depth, in sequences too) of a ROS message that is NaN or inf."""
    bad = []
    if isinstance(msg, float):
        return [] if math.isfinite(msg) else [path]
    if isinstance(msg, (list, tuple)) or (hasattr(msg, "dtype") and hasattr(msg, "__len__")):
        arr = np.asarray(msg)
        if arr.dtype.kind == "f":
            return [] if np.isfinite(arr).all() else [path]
        if arr.dtype == object or arr.dtype.kind not in "biuSU":
            for i, m in enumerate(msg):
                bad += non_finite_fields(m, f"{path}[{i}]")
        return bad
    if hasattr(msg, "get_fields_and_field_types"):
        for name in msg.get_fields_and_field_types():
            bad += non_finite_fields(getattr(msg, name), f"{path}.{name}")
    return bad


class Hostile:
    """Publishes the test's kinect/bodies messages, built from the shipped recording, and tracks
    what the filters must count (markers and frames, by reason)."""

    def __init__(self, probe, pub):
        from kinect_ukf_ros.io import read_recording

        self.probe, self.pub = probe, pub
        self.frames = [f for f in read_recording(SHIPPED).frames if f.bodies]
        # Stamps well behind the nodes' clock, so 1200 frames at 30 Hz stay in the past.
        self.base_ns = time.time_ns() - 120 * 10**9
        self.k = 0
        self.last_ns = None
        self.published = 0
        self.expect = {
            "unknown_marker": 0,
            "nan_pose": 0,
            "stale_stamp": 0,
            "duplicate_stamp": 0,
            "future_stamp": 0,
            "no_stamp": 0,
        }
        self.six_body_stamps = []

    def msg(self, stamp_ns=None, edit=None):
        from kinect_ukf_ros.ros import conversions as conv

        frame = self.frames[self.k % len(self.frames)]
        if stamp_ns is None:
            stamp_ns = self.base_ns + round(self.k * 1e9 / 30)
            self.k += 1
            self.last_ns = stamp_ns
        msg = conv.markers_from_frame(frame, conv.time_msg_from_ns(stamp_ns))
        if edit:
            edit(msg)
        return msg

    def send(self, msg, pause=0.004):
        self.pub.publish(msg)
        self.published += 1
        self.probe.spin_until(lambda: False, pause)

    def missing_joints(self):
        """The legs and arms left out; then a body without spine_base; then only the head."""
        from visualization_msgs.msg import Marker

        from kinect_ukf_ros.core.skeleton import JOINT_INDEX

        def drop_ids(keep):
            def edit(msg):
                msg.markers = [m for m in msg.markers if m.action != Marker.ADD or keep(m.id % 100)]

            return edit

        for _ in range(5):
            self.send(self.msg(edit=drop_ids(lambda j: j < 10)))
        self.send(self.msg(edit=drop_ids(lambda j: j != JOINT_INDEX["spine_base"])))
        self.send(self.msg(edit=drop_ids(lambda j: j == JOINT_INDEX["head"])))

    def unknown_markers(self):
        """Joint 40, joint 99, a negative id (3 per frame)."""
        from visualization_msgs.msg import Marker

        def unknown(msg):
            for mid in (40, 99, -5):
                m = Marker()
                m.header = msg.markers[1].header
                m.ns, m.id, m.type, m.action = msg.markers[1].ns, mid, Marker.SPHERE, Marker.ADD
                m.pose.position.x, m.pose.position.z, m.color.a = 0.1, 2.0, 1.0
                msg.markers.append(m)

        for _ in range(5):
            self.send(self.msg(edit=unknown))
            self.expect["unknown_marker"] += 3

    def nan_poses(self):
        """NaN / inf poses (3 markers per frame), a NaN orientation and a NaN tracking state
        (alpha); then a whole body of NaN positions."""

        def nan_pose(msg):
            msg.markers[3].pose.position.x = float("nan")
            msg.markers[5].pose.position.y = float("inf")
            msg.markers[7].pose.position.z = float("-inf")
            msg.markers[9].pose.orientation.w = float("nan")
            msg.markers[11].color.a = float("nan")

        for _ in range(5):
            self.send(self.msg(edit=nan_pose))
            self.expect["nan_pose"] += 3
        self.send(self.msg(edit=lambda msg: [setattr(m.pose.position, "x", float("nan")) for m in msg.markers[1:]]))
        self.expect["nan_pose"] += 25

    def six_bodies(self):
        """The followed body and five others, farther away, each with its own id."""
        from visualization_msgs.msg import Marker

        def six(msg):
            joints = [m for m in msg.markers if m.action == Marker.ADD]
            for b in range(1, 6):
                for m in joints:
                    c = Marker()
                    c.header, c.type, c.action, c.color = m.header, m.type, m.action, m.color
                    c.ns, c.id = f"body_{1000 + b}", b * 100 + m.id % 100
                    c.pose.position.x, c.pose.position.y = m.pose.position.x + 0.3 * b, m.pose.position.y
                    c.pose.position.z = m.pose.position.z + 0.5 * b
                    c.pose.orientation = m.pose.orientation
                    msg.markers.append(c)

        for _ in range(5):
            self.send(self.msg(edit=six))
            self.six_body_stamps.append(self.last_ns)

    def bad_stamps(self):
        """Stamps out of order, a duplicate, one far in the future, and an array with no marker
        (no stamp); then ten good frames."""
        from visualization_msgs.msg import MarkerArray

        self.send(self.msg())
        self.send(self.msg(stamp_ns=self.last_ns - 5 * 33_333_333))
        self.expect["stale_stamp"] += 1
        self.send(self.msg(stamp_ns=self.last_ns))
        self.expect["duplicate_stamp"] += 1
        self.send(self.msg(stamp_ns=time.time_ns() + 3600 * 10**9))
        self.expect["future_stamp"] += 1
        self.send(MarkerArray())
        self.expect["no_stamp"] += 1
        for _ in range(10):
            self.send(self.msg())

    def burst(self):
        """1000 messages at once, then 20 paced ones. Each recorded frame's message is built once and
        re-stamped for each later message of the burst (building one costs ~2 ms, as much as sending it)."""
        from kinect_ukf_ros.ros import conversions as conv

        built = {}
        for _ in range(1000):
            i = self.k % len(self.frames)
            if i not in built:
                built[i] = self.msg()
            else:
                self.last_ns = self.base_ns + round(self.k * 1e9 / 30)
                self.k += 1
                stamp = conv.time_msg_from_ns(self.last_ns)
                for m in built[i].markers:
                    m.header.stamp = stamp
            self.pub.publish(built[i])
        self.published += 1000
        for _ in range(20):
            self.send(self.msg(), pause=0.03)


def status_values(status_msgs) -> dict:
    return dict((kv.key, kv.value) for kv in status_msgs[-1].values)


def check_every_frame_counted(v, h, chain_outputs):
    """A filter's final status ``v``: each hostile input counted under its reason, the burst's
    losses counted, every frame taken in gone out or counted."""
    for reason, n in h.expect.items():
        key = ("markers_dropped_" if reason in ("unknown_marker", "nan_pose") else "frames_dropped_") + reason
        assert int(v[key]) == n, (key, v[key], n)
    lost = int(v["frames_dropped_queue_overflow"])
    assert 0 < lost < 1000, lost  # a burst of 1000 overflows a 200-deep queue; what was lost is counted
    frame_drops = sum(
        int(v[f"frames_dropped_{r}"])
        for r in ("stale_stamp", "duplicate_stamp", "future_stamp", "outlier_stamp", "no_stamp")
    )
    assert int(v["frames_in"]) == int(v["results_out"]) + frame_drops + int(v["frames_before_person"]) + int(
        v["frames_dropped_filter"]
    ) + int(v["frames_discarded_reset"]) + int(v["frames_pending"])
    assert int(v["results_out"]) == len(chain_outputs)
    for k in COUNTER_NAMES:
        assert v[k].isdigit(), (k, v[k])


def check_the_same_person_followed(h, lower_states):
    """With six bodies in view the filter kept following the same person (the others are >= 0.5 m farther)."""
    from kinect_ukf_ros.core.skeleton import JOINT_INDEX
    from kinect_ukf_ros.ros import conversions as conv

    lower = {conv.ns_from_time_msg(m.header.stamp): m for m in lower_states}
    for s in h.six_body_stamps:
        m = lower[s]
        z = m.position[list(m.name).index("spine_base_z")]
        k = round((s - h.base_ns) * 30 / 1e9)
        z_obs = h.frames[k % len(h.frames)].bodies[0].positions_m[JOINT_INDEX["spine_base"], 2]
        assert abs(z - z_obs) < 0.15, (z, z_obs)


def check_merger_diagnostics(diagnostics, final):
    """The merger's /diagnostics carry each chain's drop counts by reason and its robustness
    counters, and a burst of drops turns the chain's diagnostics to WARN, naming the reason."""
    from diagnostic_msgs.msg import DiagnosticStatus

    per_chain = {}
    for arr in diagnostics:
        for st in arr.status:
            for c in ("lower", "upper"):
                if st.name.endswith(f"{c} chain"):
                    per_chain[c] = dict((kv.key, kv.value) for kv in st.values)
    for c in ("lower", "upper"):
        d, v = per_chain[c], final(c)
        for key in (
            "frames_dropped_stale_stamp",
            "frames_dropped_duplicate_stamp",
            "frames_dropped_future_stamp",
            "frames_dropped_no_stamp",
            "frames_dropped_queue_overflow",
            "markers_dropped_unknown_marker",
            "markers_dropped_nan_pose",
        ):
            assert d[f"filter_{key}"] == v[key], (c, key)
        assert set(COUNTER_NAMES) | {"merger_dropped_queue_overflow", "merger_dropped_late"} <= set(d)
    assert any(
        st.level == DiagnosticStatus.WARN and "queue_overflow" in st.message
        for arr in diagnostics
        for st in arr.status
        if st.name.endswith("chain")
    ), "a burst of drops turns the chain's diagnostics to WARN, naming the reason"


def check_one_log_line_per_reason(procs):
    """The burst's hundreds of losses are not hundreds of lines; no traceback."""
    for name, _, log in procs:
        if "filter" not in name:
            continue
        warn = [ln for ln in log.read_text(errors="replace").splitlines() if "[WARN]" in ln]
        for reason in (
            "queue_overflow",
            "unknown_marker",
            "nan_pose",
            "stale_stamp",
            "duplicate_stamp",
            "future_stamp",
            "no_stamp",
        ):
            n = sum(f" {reason}" in ln for ln in warn)
            assert 1 <= n <= 2, (name, reason, n, warn)
        assert len(warn) <= 20, warn  # 7 reasons, each at most twice, the burst's time jump and outliers
        assert "Traceback" not in log.read_text(errors="replace")


def test_hostile_bodies_keep_the_nodes_up_with_no_nan_out_and_every_drop_counted(ros_procs, ros_probe):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from sensor_msgs.msg import JointState
    from visualization_msgs.msg import MarkerArray

    from kinect_ukf_ros.ros import conversions as conv
    from kinect_ukf_ros.ros import graph
    from kinect_ukf_ros.ros.node_util import FRAME_QOS, LATCHED_QOS

    big = FRAME_QOS.__class__(
        history=FRAME_QOS.history, depth=2000, reliability=FRAME_QOS.reliability, durability=FRAME_QOS.durability
    )
    outputs = {
        t: ros_probe.subscribe(JointState, t, big)
        for t in (
            graph.JOINT_STATES_TOPIC,
            graph.LINK_LENGTHS_TOPIC,
            graph.CHAIN_STATE_TOPIC.format(chain="lower"),
            graph.CHAIN_STATE_TOPIC.format(chain="upper"),
        )
    }
    skeleton = ros_probe.subscribe(MarkerArray, graph.SKELETON_TOPIC, big)
    status = {
        c: ros_probe.subscribe(DiagnosticStatus, graph.CHAIN_STATUS_TOPIC.format(chain=c), LATCHED_QOS)
        for c in ("lower", "upper")
    }
    diagnostics = ros_probe.subscribe(DiagnosticArray, graph.DIAGNOSTICS_TOPIC, 10)
    pub = ros_probe.node.create_publisher(MarkerArray, graph.BODIES_TOPIC, FRAME_QOS)
    # The filters' input is reliable here (graph.OWN_DRIVER_FILTER_PARAMS, the QoS override parameter), so every
    # paced frame is taken and each drop below is the one the test made.
    specs = [
        s
        for s in graph_for_test(exercise="US", replay_file=SHIPPED, input_format="markers")
        if s.name != graph.DRIVER_NAME
    ]
    ros_procs.start_graph(specs)
    assert ros_probe.spin_until(
        lambda: (
            pub.get_subscription_count() >= 2 and all(s.get_publisher_count() >= 1 for s in ros_probe.subscriptions)
        ),
        timeout_s=30,
    ), "nodes did not come up"
    ros_probe.spin_until(lambda: False, 0.5)

    h = Hostile(ros_probe, pub)
    for _ in range(40):  # calibration (30 frames) and a few filtered frames
        h.send(h.msg())
    h.missing_joints()
    h.unknown_markers()
    h.nan_poses()
    h.six_bodies()
    h.bad_stamps()

    # Everything so far was taken (paced); then a burst of 1000 messages at once.
    def taken_all():
        return all(status[c] and int(status_values(status[c])["frames_in"]) == h.published for c in status)

    assert ros_probe.spin_until(taken_all, timeout_s=15), "the paced frames were not all taken"
    h.burst()

    def final(c):
        if not status[c]:
            return None
        v = status_values(status[c])
        return (
            v
            if int(v["frames_in"]) + int(v["frames_dropped_queue_overflow"]) == h.published
            and int(v["frames_pending"]) == 0
            else None
        )

    assert ros_probe.spin_until(lambda: final("lower") and final("upper"), timeout_s=40), {
        c: status_values(status[c]) for c in status if status[c]
    }

    def merger_caught_up():
        """The probe has every chain result, and the merger's /diagnostics the filters' final counts."""
        latest = {}
        for arr in diagnostics:
            for st in arr.status:
                latest[st.name] = dict((kv.key, kv.value) for kv in st.values)
        chain_diag = {c: next((d for n, d in latest.items() if n.endswith(f"{c} chain")), {}) for c in status}
        return all(
            len(outputs[graph.CHAIN_STATE_TOPIC.format(chain=c)]) == int(final(c)["results_out"])
            and chain_diag[c].get("filter_frames_dropped_queue_overflow") == final(c)["frames_dropped_queue_overflow"]
            and chain_diag[c].get("filter_frames_dropped_no_stamp") == final(c)["frames_dropped_no_stamp"]
            for c in status
        )

    # The merger's last states and diagnostics (the checks below say what is missing if they never come).
    ros_probe.spin_until(merger_caught_up, timeout_s=10)

    alive = {n: p.poll() for n, p, _ in ros_procs.procs}
    assert all(rc is None for rc in alive.values()), f"a node died: {alive}"
    for c in ("lower", "upper"):
        v = final(c)
        print(c, {k: x for k, x in v.items() if k.startswith(("frames_", "markers_", "results"))})  # shown with -s
        check_every_frame_counted(v, h, outputs[graph.CHAIN_STATE_TOPIC.format(chain=c)])

    # Nothing non-finite anywhere in any output message.
    for topic, msgs in [*outputs.items(), (graph.SKELETON_TOPIC, skeleton)]:
        assert msgs, f"nothing on {topic}"
        bad = [(topic, i, f) for i, m in enumerate(msgs) for f in non_finite_fields(m)]
        assert not bad, bad[:5]
    stamps = [conv.ns_from_time_msg(m.header.stamp) for m in outputs[graph.JOINT_STATES_TOPIC]]
    assert stamps == sorted(set(stamps))

    check_the_same_person_followed(h, outputs[graph.CHAIN_STATE_TOPIC.format(chain="lower")])
    check_merger_diagnostics(diagnostics, final)
    check_one_log_line_per_reason(ros_procs.procs)


def test_frames_lost_after_the_last_one_taken_are_counted_once_the_driver_reports_its_count(ros_procs, ros_probe):
    """The last frames of a replay lost in transport leave no gap in the sequence numbers of the frames taken:
    a filter counts them (queue_overflow, queue_overflow_at_end) from the driver's final count on
    kinect/driver_status, so published = taken + lost holds at the end. The test is the driver here: it
    sends 40 clouds, then says it published 60."""
    from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
    from sensor_msgs.msg import PointCloud2

    from kinect_ukf_ros.io import read_recording
    from kinect_ukf_ros.ros import conversions as conv
    from kinect_ukf_ros.ros import graph
    from kinect_ukf_ros.ros.node_util import FRAME_QOS, LATCHED_QOS

    (spec,) = [
        s
        for s in graph_for_test(exercise="US", replay_file=SHIPPED, input_format="points")
        if s.name == graph.LOWER_FILTER_NAME
    ]
    status = ros_probe.subscribe(DiagnosticStatus, graph.CHAIN_STATUS_TOPIC.format(chain="lower"), LATCHED_QOS)
    pub = ros_probe.node.create_publisher(PointCloud2, graph.BODY_POINTS_TOPIC, FRAME_QOS)
    driver_status = ros_probe.node.create_publisher(DiagnosticStatus, graph.DRIVER_STATUS_TOPIC, LATCHED_QOS)
    ros_procs.start_graph([spec])
    assert ros_probe.spin_until(
        lambda: pub.get_subscription_count() >= 1 and driver_status.get_subscription_count() >= 1 and status,
        timeout_s=30,
    ), "the filter did not come up"

    def say(finished: bool, published: int) -> None:
        values = {"frames_published": published, "points_published": published, "finished": str(finished).lower()}
        driver_status.publish(
            DiagnosticStatus(name="kinect_driver", values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])
        )

    def latest():
        return status_values(status)

    say(False, 0)
    assert ros_probe.spin_until(lambda: latest().get("driver_finished") == "false", timeout_s=15), latest()
    frames = [f for f in read_recording(SHIPPED).frames if f.bodies]
    base_ns = time.time_ns() - 60 * 10**9
    for k in range(40):
        pub.publish(conv.points_msg_from_frame(frames[k], conv.time_msg_from_ns(base_ns + round(k * 1e9 / 30))))
        ros_probe.spin_until(lambda: False, 0.01)
    assert ros_probe.spin_until(lambda: int(latest()["frames_in"]) == 40, timeout_s=15), latest()
    assert latest()["frames_dropped_queue_overflow"] == "0"  # nothing lost that the node knows of
    say(True, 60)  # 20 more went out and never came
    assert ros_probe.spin_until(lambda: latest()["queue_overflow_at_end"] == "20", timeout_s=15), latest()
    v = latest()
    assert (v["frames_in"], v["frames_dropped_queue_overflow"], v["driver_finished"]) == ("40", "20", "true")
    say(True, 40)  # a count the node has all of: nothing lost
    assert ros_probe.spin_until(lambda: latest()["frames_dropped_queue_overflow"] == "0", timeout_s=15), latest()
