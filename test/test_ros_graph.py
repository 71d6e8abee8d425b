"""The whole graph as four processes over real DDS equals the offline pipeline, fed by either wire format."""

from __future__ import annotations

import functools

import numpy as np
from conftest_ros import requires_rclpy
from ros_helpers import SHIPPED, graph_for_test

from kinect_ukf_ros.config import load_limits, load_profile

LIMITS = load_limits()

pytestmark = requires_rclpy


@functools.cache
def offline(path, exercise):
    """The recording at ``path`` and its offline filter result, computed once per run (callers only read them)."""
    from kinect_ukf_ros.core.pipeline import filter_recording
    from kinect_ukf_ros.io import read_recording

    rec = read_recording(path)
    times, pos, states = rec.main_participant(lost_after_s=0.5)
    return rec, filter_recording(times, pos, states, load_profile(exercise), parallel=False, limits=LIMITS)


_SDS: dict[tuple, tuple] = {}  # (id(rec), exercise, dof_names) -> (rec, result): each computed once per run


def offline_sds(rec, exercise, dof_names):
    """Per frame, the angle and angular-velocity SDs of ``dof_names`` from the offline chain filters
    (computed once per recording object, exercise and names: callers only read the arrays)."""
    key = (id(rec), exercise, tuple(dof_names))
    hit = _SDS.get(key)
    if hit is None or hit[0] is not rec:
        hit = _SDS[key] = (rec, _offline_sds(rec, exercise, dof_names))
    return hit[1]


def _offline_sds(rec, exercise, dof_names):
    from kinect_ukf_ros.core.chain_filter import ChainFilter
    from kinect_ukf_ros.core.chains import get_chain

    times, pos, states = rec.main_participant(lost_after_s=0.5)
    angle, vel = {}, {}
    for chain in ("lower", "upper"):
        f = ChainFilter(chain, load_profile(exercise), limits=LIMITS)
        res = [r for i in range(len(times)) for r in f.push(float(times[i]), pos[i], states[i])]
        res += f.flush()
        for k, d in enumerate(get_chain(chain).dof_names):
            angle[d] = [r.angle_sd_rad[k] for r in res]
            vel[d] = [r.velocity_sd_rad_s[k] for r in res]
    return np.array([angle[d] for d in dof_names]).T, np.array([vel[d] for d in dof_names]).T


def _run_graph(ros_procs, ros_probe, input_format, ready_topic):
    """Replay the shipped recording through the graph whose filters read ``input_format``; returns its
    joint_states, link_lengths, joint_states_sd, the driver's last status and the merger's last output
    diagnostics (key -> value). Every node exits 0."""
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from ros_helpers import from_node
    from sensor_msgs.msg import JointState

    from kinect_ukf_ros.ros import graph
    from kinect_ukf_ros.ros.node_util import LATCHED_QOS

    rec, expected = offline(SHIPPED, "US")
    joint_states = ros_probe.subscribe(JointState, graph.JOINT_STATES_TOPIC, keep=lambda m: True)
    lengths = ros_probe.subscribe(JointState, graph.LINK_LENGTHS_TOPIC, keep=lambda m: True)
    sds = ros_probe.subscribe(JointState, graph.JOINT_STATES_SD_TOPIC, keep=lambda m: True)
    driver = ros_probe.subscribe(DiagnosticStatus, graph.DRIVER_STATUS_TOPIC, LATCHED_QOS, keep=lambda m: True)
    merger = ros_probe.subscribe(DiagnosticArray, graph.DIAGNOSTICS_TOPIC, 10, keep=from_node(graph.MERGER_NAME))
    specs = graph_for_test(
        exercise="US",
        source="replay",
        replay_file=SHIPPED,
        rate=1.0,
        input_format=input_format,
        wait_for_topics=(ready_topic,),
        extra={graph.MERGER_NAME: {"diagnostics_period_s": 0.2}},
    )
    assert [s.parameters["input_format"] for s in specs if s.name.endswith("filter")] == [input_format] * 2
    ros_procs.start_graph(specs)
    ros_probe.release_when_matched(ready_topic=ready_topic)
    n = len(expected.table)
    assert n > 100
    ok = ros_probe.spin_until(
        lambda: len(joint_states) >= n and len(lengths) >= n and len(sds) >= n, timeout_s=rec.duration_s + 15.0
    )
    assert ok, f"{len(joint_states)} of {n} frames came out"

    def kv(st):
        return {v.key: v.value for v in st.values}

    def merger_out():
        return [kv(st) for a in merger for st in a.status if st.name.endswith(": output")]

    # The driver's last status (latched, after the replay) and the merger's count of all n frames out.
    assert ros_probe.spin_until(
        lambda: (
            driver
            and kv(driver[-1])["finished"] == "true"
            and any(int(o["merged"]) + int(o["partial"]) >= n for o in merger_out())
        ),
        timeout_s=30.0,
    ), (kv(driver[-1]) if driver else None, merger_out()[-1:], len(merger))
    ros_probe.spin_until(lambda: False, 0.3)  # nothing more may come
    assert len(joint_states) == n
    codes = ros_procs.stop()
    assert all(c == 0 for c in codes.values()), codes
    for sub in ros_probe.subscriptions[-5:]:
        ros_probe.node.destroy_subscription(sub)
    del ros_probe.subscriptions[-5:]
    return list(joint_states), list(lengths), list(sds), kv(driver[-1]), merger_out()[-1]


def test_replayed_graph_reproduces_offline_filter_in_both_wire_formats(ros_procs, ros_probe):
    """The graph fed by the compact frame (the default) and fed by the MarkerArray gives the same output,
    number for number, and both equal the offline pipeline. The driver builds only the format the filters
    read (nobody subscribes to the other), the merger no kinect_ukf/skeleton (nobody subscribes)."""
    rec, expected = offline(SHIPPED, "US")
    n = len(expected.table)
    runs = {fmt: _run_graph(ros_procs, ros_probe, fmt, f"test_probe/ready_{fmt}") for fmt in ("points", "markers")}
    for fmt, (joint_states, lengths, sds, driver, merger) in runs.items():
        _check_against_offline(rec, expected, joint_states, lengths, sds)
        other = "markers" if fmt == "points" else "points"
        assert (int(driver[f"{fmt}_published"]), int(driver[f"{other}_published"])) == (n, 0), (fmt, driver)
        assert int(driver["frames_published"]) == n
        assert (int(merger["merged"]), int(merger["skeleton_published"])) == (n, 0), (fmt, merger)
    # The two wire formats: the same numbers exactly (the same frames reach the same filter).
    for k in range(3):
        a, b = runs["points"][k], runs["markers"][k]
        assert [list(m.name) for m in a] == [list(m.name) for m in b]
        np.testing.assert_array_equal(np.array([m.position for m in a]), np.array([m.position for m in b]))
        np.testing.assert_array_equal(np.array([m.velocity for m in a]), np.array([m.velocity for m in b]))


def _check_against_offline(rec, expected, joint_states, lengths, sds):
    n = len(expected.table)
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in joint_states]
    assert stamps == sorted(stamps) and len(set(stamps)) == n
    cols = {c: i for i, c in enumerate(expected.columns)}
    names = list(joint_states[0].name)
    got_pos = np.array([m.position for m in joint_states])
    got_vel = np.array([m.velocity for m in joint_states])
    want_pos = expected.table[:, [cols[d] for d in names]]
    want_vel = expected.table[:, [cols[f"{d}_vel"] for d in names]]
    print(
        f"max |live - offline|: angles {np.abs(got_pos - want_pos).max():.3g} rad, "
        f"velocities {np.abs(got_vel - want_vel).max():.3g} rad/s"
    )
    np.testing.assert_allclose(got_pos, want_pos, rtol=0, atol=1e-6)
    np.testing.assert_allclose(got_vel, want_vel, rtol=0, atol=1e-6)
    link_names = list(lengths[0].name)
    np.testing.assert_allclose(
        np.array([m.position for m in lengths]), expected.table[:, [cols[k] for k in link_names]], rtol=0, atol=1e-6
    )
    # kinect_ukf/joint_states_sd: the same names, each DOF's SDs from its chain's covariance, as offline.
    assert all(list(m.name) == names for m in sds)
    sd_want = offline_sds(rec, "US", names)
    np.testing.assert_allclose(np.array([m.position for m in sds]), sd_want[0], rtol=0, atol=1e-6)
    np.testing.assert_allclose(np.array([m.velocity for m in sds]), sd_want[1], rtol=0, atol=1e-6)
    assert (sd_want[0] > 0).all() and (sd_want[1] > 0).all()
    # The stamps carry the recording's timing: stamp_i - stamp_0 = t_i - t_0 (rate 1).
    t = expected.table[:, 0]
    np.testing.assert_allclose((np.array(stamps) - stamps[0]) * 1e-9, t - t[0], atol=2e-9)
