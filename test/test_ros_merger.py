"""The merger when one chain stops: the other chain's part goes on, diagnostics say ERROR."""

from __future__ import annotations

import signal

import numpy as np
from conftest_ros import requires_rclpy
from ros_helpers import SHIPPED, from_node, graph_for_test

pytestmark = requires_rclpy


def test_when_the_upper_chain_stops_the_lower_goes_on_and_diagnostics_report_error(ros_procs, ros_probe):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from sensor_msgs.msg import JointState
    from test_ros_graph import offline
    from visualization_msgs.msg import MarkerArray

    from kinect_ukf_ros.core.chains import get_chain
    from kinect_ukf_ros.ros import graph

    rec, expected = offline(SHIPPED, "US")
    joint_states = ros_probe.subscribe(JointState, graph.JOINT_STATES_TOPIC)
    skeleton = ros_probe.subscribe(MarkerArray, graph.SKELETON_TOPIC)
    lengths = ros_probe.subscribe(JointState, graph.LINK_LENGTHS_TOPIC)
    diagnostics = ros_probe.subscribe(DiagnosticArray, graph.DIAGNOSTICS_TOPIC, 10, keep=from_node(graph.MERGER_NAME))
    # 2 s, not less: the first 50 frames must come out merged, and on a loaded 2-core machine one chain's
    # result has been seen to reach the merger more than 0.5 s after the other's.
    ros_procs.start_graph(
        graph_for_test(exercise="US", replay_file=SHIPPED, extra={graph.MERGER_NAME: {"chain_timeout_s": 2.0}})
    )
    ros_probe.release_when_matched()
    assert ros_probe.spin_until(lambda: len(joint_states) >= 50, timeout_s=30)
    upper = next(p for name, p, _ in ros_procs.procs if name == graph.UPPER_FILTER_NAME)
    upper.send_signal(signal.SIGINT)
    assert upper.wait(timeout=10) == 0  # clean shutdown on Ctrl-C

    lower_dofs = list(get_chain("lower").dof_names)
    ok = ros_probe.spin_until(
        lambda: min(len(joint_states), len(lengths), len(skeleton)) >= len(expected.table),
        timeout_s=rec.duration_s + 10,
    )
    assert ok, f"{len(joint_states)} of {len(expected.table)}"
    partial = [m for m in joint_states if list(m.name) == lower_dofs]
    assert len(partial) >= 30, "the lower chain's frames went on alone"
    assert [list(m.name) for m in joint_states[:50]] == [lower_dofs + list(get_chain("upper").dof_names)] * 50
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in joint_states]
    assert stamps == sorted(set(stamps))
    # Every output of a frame carries that frame's stamp.
    assert [m.header.stamp for m in lengths] == [m.header.stamp for m in joint_states]
    assert [m.markers[0].header.stamp for m in skeleton] == [m.header.stamp for m in joint_states]
    for m in joint_states + lengths:
        assert np.isfinite(m.position).all() and np.isfinite(m.velocity).all()
    assert all(np.isfinite([mk.pose.position.x for mk in m.markers]).all() for m in skeleton)
    # The partial frames hold the lower chain's own (offline) numbers.
    cols = {c: i for i, c in enumerate(expected.columns)}
    index = {s: i for i, s in enumerate(stamps)}
    rows = [index[p.header.stamp.sec * 10**9 + p.header.stamp.nanosec] for p in partial]
    np.testing.assert_allclose(
        [p.position for p in partial], expected.table[rows][:, [cols[d] for d in lower_dofs]], rtol=0, atol=1e-6
    )

    def upper_status(arr):
        return next(s for s in arr.status if s.name.endswith("upper chain"))

    # The next diagnostics period reports it; on a loaded machine that message can take seconds.
    assert ros_probe.spin_until(
        lambda: any(upper_status(a).level == DiagnosticStatus.ERROR for a in diagnostics), timeout_s=30
    )
    err = next(upper_status(a) for a in diagnostics if upper_status(a).level == DiagnosticStatus.ERROR)
    assert "upper" in err.message
    lower_ok = [s for a in diagnostics for s in a.status if s.name.endswith("lower chain")]
    values = {kv.key: kv.value for kv in lower_ok[-1].values}
    assert values["profile"] == "US" and float(values["rate_hz"]) >= 0
    assert {"latency_ms_mean", "nis_mean", "repairs", "reinits", "divergences", "gated_total"} <= set(values)
