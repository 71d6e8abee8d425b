"""Message conversions (no DDS): skeleton MarkerArrays and chain-state JointStates."""

from __future__ import annotations

import numpy as np
import pytest
from conftest_ros import requires_rclpy

pytestmark = requires_rclpy


def make_frame(seed=0, n_bodies=2):
    from kinect_ukf_ros.core.skeleton import N_JOINTS, Body, Frame

    rng = np.random.default_rng(seed)
    bodies = []
    for b in range(n_bodies):
        pos = rng.normal(size=(N_JOINTS, 3))
        states = rng.integers(0, 3, size=N_JOINTS)
        q = rng.normal(size=(N_JOINTS, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        q[[3, 15, 19, 21, 22, 23, 24]] = np.nan  # leaf joints: no orientation
        bodies.append(Body(tracking_id=72057594037928000 + 7 * b, positions_m=pos, states=states, orientations_wxyz=q))
    return Frame(time_s=0.0, bodies=bodies)


def test_frame_round_trip_keeps_positions_states_orientations_and_ids():
    from kinect_ukf_ros.ros import conversions as conv

    frame = make_frame()
    stamp = conv.time_msg_from_ns(1_797_000_000_123_456_789)
    msg = conv.markers_from_frame(frame, stamp, "depth_camera_link", body_indices=[0, 4])
    assert msg.markers[0].action == msg.markers[0].DELETEALL  # carries the stamp even with no body
    joint_markers = msg.markers[1:]
    assert {m.id for m in joint_markers} == {b * 100 + j for b in (0, 4) for j in range(25)}
    assert all(m.type == m.SPHERE and m.header.frame_id == "depth_camera_link" for m in joint_markers)
    back = conv.frame_from_markers(msg, origin_ns=1_797_000_000_000_000_000)
    assert back.stamp_ns == 1_797_000_000_123_456_789
    assert back.frame.time_s == pytest.approx(0.123456789, abs=1e-12)
    assert back.body_indices == [0, 4]
    assert (back.dropped_unknown_id, back.dropped_non_finite) == (0, 0)
    for a, b in zip(frame.bodies, back.frame.bodies):
        assert a.tracking_id == b.tracking_id
        np.testing.assert_array_equal(a.positions_m, b.positions_m)
        np.testing.assert_array_equal(a.states, b.states)
        np.testing.assert_array_equal(a.orientations_wxyz, b.orientations_wxyz)  # NaN where unknown


def test_empty_frame_still_has_its_stamp():
    from kinect_ukf_ros.core.skeleton import Frame
    from kinect_ukf_ros.ros import conversions as conv

    msg = conv.markers_from_frame(Frame(0.0, []), conv.time_msg_from_ns(5_000_000_001))
    back = conv.frame_from_markers(msg)
    assert back.stamp_ns == 5_000_000_001 and back.frame.bodies == []


def test_unknown_ids_and_nan_poses_are_dropped_and_counted():
    from kinect_ukf_ros.ros import conversions as conv

    msg = conv.markers_from_frame(make_frame(n_bodies=1), conv.time_msg_from_ns(1))
    msg.markers[1].id = 40  # joint index 40: not a Kinect v2 joint
    msg.markers[2].pose.position.x = float("nan")
    back = conv.frame_from_markers(msg)
    assert back.dropped_unknown_id == 1 and back.dropped_non_finite == 1
    body = back.frame.bodies[0]
    assert np.isnan(body.positions_m[[0, 1]]).all() and (body.states[[0, 1]] == 0).all()
    assert np.isfinite(body.positions_m[2:]).all()


def test_foreign_markers_without_state_are_tracked_and_azure_joints_are_mapped():
    from visualization_msgs.msg import Marker, MarkerArray

    from kinect_ukf_ros.core.skeleton import JOINT_INDEX
    from kinect_ukf_ros.ros import conversions as conv

    def azure_marker(body_id, joint, xyz):
        m = Marker()
        m.header.frame_id = "depth_camera_link"
        m.header.stamp = conv.time_msg_from_ns(42)
        m.id = body_id * 100 + joint
        m.type = Marker.SPHERE
        m.pose.position.x, m.pose.position.y, m.pose.position.z = xyz
        m.pose.orientation.w = 1.0
        m.color.a = 1.0
        return m

    msg = MarkerArray(
        markers=[
            azure_marker(3, 0, (0.1, 0.2, 2.0)),  # PELVIS
            azure_marker(3, 26, (0.0, -0.6, 2.1)),  # HEAD
            azure_marker(3, 27, (0.0, -0.6, 2.0)),  # NOSE: no Kinect v2 joint
            azure_marker(3, 40, (0.0, 0.0, 2.0)),
        ]
    )  # not an Azure joint
    back = conv.frame_from_markers(msg, convention="azure_k4abt")
    (body,) = back.frame.bodies
    assert body.tracking_id == 3 and back.dropped_unknown_id == 1
    # Azure depth camera (x right, y down, z forward) -> Kinect v2 camera space (x left, y up).
    np.testing.assert_allclose(body.positions_m[JOINT_INDEX["spine_base"]], (-0.1, -0.2, 2.0))
    np.testing.assert_allclose(body.positions_m[JOINT_INDEX["head"]], (0.0, 0.6, 2.1))
    assert body.states[JOINT_INDEX["head"]] == 2 and body.usable().sum() == 2
    # Read in the Kinect v2 convention, the same foreign markers count as tracked joints 0 and 26->unknown.
    back2 = conv.frame_from_markers(msg)
    assert back2.frame.bodies[0].states[0] == 2 and back2.dropped_unknown_id == 3


def test_chain_state_message_round_trip_is_exact():
    from kinect_ukf_ros.core.chains import get_chain
    from kinect_ukf_ros.core.step_result import StepResult
    from kinect_ukf_ros.ros import conversions as conv

    rng = np.random.default_rng(3)
    for name in ("lower", "upper"):
        chain = get_chain(name)
        r = StepResult(
            chain=name,
            time_s=1.5,
            positions_m=rng.normal(size=(chain.n_obs, 3)),
            angles_rad=rng.normal(size=len(chain.dof_names)),
            velocities_rad_s=rng.normal(size=len(chain.dof_names)),
            lengths_m=rng.uniform(0.1, 0.5, len(chain.link_names)),
            root_velocity_m_s=rng.normal(size=3),
            nis=12.25,
            n_observed=7,
            predict_only=False,
            repairs=1,
            reinits=2,
            dropped=3,
            rejected_updates=4,
            profile="US",
        )
        msg = conv.state_msg_from_result(r, chain, conv.time_msg_from_ns(1_500_000_000))
        back = conv.result_from_state_msg(msg, chain, "US")
        for field in ("positions_m", "angles_rad", "velocities_rad_s", "lengths_m", "root_velocity_m_s"):
            np.testing.assert_array_equal(getattr(back, field), getattr(r, field))
        assert (
            back.nis,
            back.n_observed,
            back.predict_only,
            back.repairs,
            back.reinits,
            back.dropped,
            back.rejected_updates,
        ) == (12.25, 7, False, 1, 2, 3, 4)
        assert back.time_s == 1.5


def test_profile_parameter_names_round_trip_and_digit_names_are_mapped():
    from kinect_ukf_ros.config import load_profiles
    from kinect_ukf_ros.core.profiles import profile_from_dict
    from kinect_ukf_ros.ros import profile_params as pp

    profiles = load_profiles()
    flat = pp.flatten_profiles(profiles)
    assert "profiles.ex_2MS.lower.knee_angle" in flat and "profiles.US.upper.elbow_angle" in flat
    assert not any(name.split(".")[1][0].isdigit() for name in flat)  # valid `-p` tokens
    back = pp.unflatten_profiles(flat)
    assert back == profiles
    for name, d in back.items():
        assert profile_from_dict(name, d) == profile_from_dict(name, profiles[name])


# --- the compact frame: sensor_msgs/PointCloud2 (io.body_points layout) --------------------------


def _bodies_equal(a, b, orientations=True):
    assert a.tracking_id == b.tracking_id
    np.testing.assert_array_equal(a.positions_m, b.positions_m)
    np.testing.assert_array_equal(a.states, b.states)
    if orientations:
        np.testing.assert_array_equal(a.orientations_wxyz, b.orientations_wxyz)


def test_points_round_trip_keeps_positions_states_orientations_ids_and_slots():
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import PointCloud2

    from kinect_ukf_ros.ros import conversions as conv

    frame = make_frame(n_bodies=3)
    frame.bodies[1].tracking_id = -5  # negative ids come back as they went
    frame.bodies[2].tracking_id = 2**63 - 1  # the largest int64
    frame.bodies[0].positions_m[[4, 9]] = np.nan  # not sent: absent, not tracked
    frame.bodies[0].states[5] = 0  # not tracked with a position: sent with state 0
    stamp = conv.time_msg_from_ns(1_797_000_000_123_456_789)
    msg = conv.points_msg_from_frame(frame, stamp, "depth_camera_link", body_indices=[0, 4, 5])
    assert (msg.height, msg.width, msg.point_step, msg.is_bigendian) == (1, 3 * 25 - 2, 72, False)
    assert msg.row_step == 72 * msg.width and len(msg.data) == msg.row_step
    assert [f.name for f in msg.fields] == [
        "x",
        "y",
        "z",
        "qx",
        "qy",
        "qz",
        "qw",
        "tracking_id_lo",
        "tracking_id_hi",
        "joint",
        "state",
        "body",
    ]
    wire = deserialize_message(serialize_message(msg), PointCloud2)  # what a subscriber gets
    back = conv.frame_from_points(wire, origin_ns=1_797_000_000_000_000_000)
    assert back.stamp_ns == 1_797_000_000_123_456_789 and back.frame_id == "depth_camera_link"
    assert back.frame.time_s == pytest.approx(0.123456789, abs=1e-12)
    assert back.body_indices == [0, 4, 5] and back.axes == "kinect_v2"
    assert (back.dropped_unknown_id, back.dropped_non_finite) == (0, 0)
    frame.bodies[0].states[[4, 9]] = 0  # what the not-sent joints read as
    frame.bodies[0].orientations_wxyz[[4, 9]] = np.nan
    for a, b in zip(frame.bodies, back.frame.bodies):
        _bodies_equal(a, b)


def test_points_and_markers_decode_to_the_same_frames_over_a_whole_recording():
    """The two wire formats carry the same frames: the filters see the same input either way."""
    from ros_helpers import SHIPPED

    from kinect_ukf_ros.core.skeleton import Frame
    from kinect_ukf_ros.io import read_recording
    from kinect_ukf_ros.ros import conversions as conv

    frames = read_recording(SHIPPED).frames + [Frame(0.0, []), make_frame(seed=4, n_bodies=6)]
    for k, f in enumerate(frames):
        stamp = conv.time_msg_from_ns(10**18 + k * 33_333_333)
        slots = list(range(len(f.bodies)))[::-1]
        a = conv.frame_from_markers(conv.markers_from_frame(f, stamp, "cam", slots), origin_ns=10**18)
        b = conv.frame_from_points(conv.points_msg_from_frame(f, stamp, "cam", slots), origin_ns=10**18)
        assert (a.stamp_ns, a.frame_id, a.body_indices, a.frame.time_s) == (
            b.stamp_ns,
            b.frame_id,
            b.body_indices,
            b.frame.time_s,
        )
        assert len(a.frame.bodies) == len(b.frame.bodies) == len(f.bodies)
        for x, y in zip(a.frame.bodies, b.frame.bodies):
            _bodies_equal(x, y, orientations=False)  # the MarkerArray reads identity as unknown
            known = np.isfinite(x.orientations_wxyz).all(axis=1)
            np.testing.assert_array_equal(x.orientations_wxyz[known], y.orientations_wxyz[known])


def test_points_bytes_are_the_documented_layout_point_by_point():
    """points_from_frame (filled per body in place) against the layout written out joint by joint with
    struct: the same bytes, for frames of 0-6 bodies with missing joints, odd states, any 64-bit id."""
    import struct

    from kinect_ukf_ros.core.skeleton import Frame
    from kinect_ukf_ros.io import body_points

    def reference(frame, slots):
        out = b""
        for b, slot in zip(frame.bodies, slots):
            tid = int(b.tracking_id) & (2**64 - 1)
            for j in range(25):
                p, q = b.positions_m[j], b.orientations_wxyz[j]
                if not np.isfinite(p).all():
                    continue
                q = q if np.isfinite(q).all() else np.full(4, np.nan)
                out += struct.pack("<7dQ3B5x", *p, q[1], q[2], q[3], q[0], tid, j, int(b.states[j]) & 255, slot & 255)
        return out

    rng = np.random.default_rng(8)
    for k in range(60):
        frame = make_frame(seed=k, n_bodies=k % 7) if k % 7 else Frame(0.0, [])
        for b in frame.bodies:
            b.positions_m[rng.random(25) < 0.2] = np.nan
            b.orientations_wxyz[rng.random(25) < 0.2, rng.integers(4)] = np.inf
            b.tracking_id = int(rng.integers(-(2**62), 2**62)) * (1 if k % 3 else 2)
        slots = list(rng.permutation(6)[: len(frame.bodies)])
        packed = body_points.points_from_frame(frame, slots)
        assert packed.dtype == body_points.POINT_DTYPE
        sent = reference(frame, [int(s) for s in slots])
        assert packed.tobytes() == sent and len(packed) * 72 == len(sent)


def test_own_cloud_layout_decodes_as_the_general_reader_does():
    """This package's layout is read as float64 slots and bytes; the same points declared field by field in
    another order (so read by the general, field-by-field path) decode to the same frame, also with joint
    ids and states out of range and repeated joints."""
    from types import SimpleNamespace as F

    from kinect_ukf_ros.io import body_points

    own = [F(name=n, offset=o, datatype=t) for n, o, t in body_points.FIELDS]
    shuffled = own[::-1]
    rng = np.random.default_rng(9)
    stamp = F(sec=3, nanosec=4)
    for k in range(60):
        frame = make_frame(seed=k, n_bodies=1 + k % 4)
        for b in frame.bodies:
            b.positions_m[rng.random(25) < 0.2] = np.nan
            b.orientations_wxyz[rng.random(25) < 0.2, rng.integers(4)] = np.nan
        data = bytearray(body_points.points_from_frame(frame).tobytes())
        raw = np.frombuffer(data, np.uint8).reshape(-1, 72)
        n = len(raw)
        raw[rng.random(n) < 0.1, 64] = 200  # no joint
        raw[rng.random(n) < 0.1, 65] = 9  # no state
        raw[1, 64] = raw[0, 64]  # a joint twice
        a = body_points.frame_from_cloud_fields(own, bytes(data), n, 1, 72, False, stamp, "cam", 5)
        b = body_points.frame_from_cloud_fields(shuffled, bytes(data), n, 1, 72, False, stamp, "cam", 5)
        assert (a.stamp_ns, a.body_indices, a.dropped_unknown_id, a.dropped_non_finite) == (
            b.stamp_ns,
            b.body_indices,
            b.dropped_unknown_id,
            b.dropped_non_finite,
        )
        assert a.dropped_unknown_id == int((raw[:, 64] >= 25).sum())
        assert len(a.frame.bodies) == len(b.frame.bodies) == len(frame.bodies)
        for x, y in zip(a.frame.bodies, b.frame.bodies):
            _bodies_equal(x, y)
            assert x.positions_m.dtype == y.positions_m.dtype and x.states.dtype == y.states.dtype


def test_one_whole_body_decodes_as_the_general_reader_does():
    """The usual frame (one body, every joint with a position) takes the own layout's shortcut
    (``body_points._whole_body``); it gives the general, field-by-field path's frame, states out of range and
    NaN orientations included, with arrays the caller may write."""
    from types import SimpleNamespace as F

    from kinect_ukf_ros.io import body_points

    own = [F(name=n, offset=o, datatype=t) for n, o, t in body_points.FIELDS]
    rng = np.random.default_rng(11)
    stamp = F(sec=3, nanosec=4)
    for k in range(40):
        frame = make_frame(seed=100 + k, n_bodies=1)
        frame.bodies[0].orientations_wxyz[rng.random(25) < 0.2, rng.integers(4)] = np.nan
        data = bytearray(body_points.points_from_frame(frame, [k % 6]).tobytes())
        raw = np.frombuffer(data, np.uint8).reshape(-1, 72)
        raw[rng.random(25) < 0.1, 65] = 9  # no state
        cols = body_points._own_columns(np.frombuffer(bytes(data), np.uint8), 25)
        assert body_points._whole_body(*cols) is not None  # the shortcut is what is tested here
        a = body_points.frame_from_cloud_fields(own, bytes(data), 25, 1, 72, False, stamp, "cam", 5)
        b = body_points.frame_from_cloud_fields(own[::-1], bytes(data), 25, 1, 72, False, stamp, "cam", 5)
        assert (a.stamp_ns, a.frame.time_s, a.body_indices, a.dropped_unknown_id, a.dropped_non_finite) == (
            b.stamp_ns,
            b.frame.time_s,
            b.body_indices,
            b.dropped_unknown_id,
            b.dropped_non_finite,
        )
        assert a.body_indices == [k % 6]
        (x,), (y,) = a.frame.bodies, b.frame.bodies
        _bodies_equal(x, y)
        assert x.positions_m.dtype == y.positions_m.dtype and x.states.dtype == y.states.dtype
        for arr in (x.positions_m, x.states, x.orientations_wxyz):
            assert arr.flags.writeable
    # Not one whole body: a joint without a position, two bodies, a joint twice
    frame = make_frame(seed=7, n_bodies=1)
    cols = body_points._own_columns(np.frombuffer(body_points.points_from_frame(frame).tobytes(), np.uint8), 25)
    pos, joint, slot, tid, quat, state = cols
    assert body_points._whole_body(*cols) is not None
    inf = pos.copy()
    inf[3, 0] = np.inf
    assert body_points._whole_body(inf, joint, slot, tid, quat, state) is None
    other = tid.copy()
    other[5] += 1
    assert body_points._whole_body(pos, joint, slot, other, quat, state) is None
    twice = joint.copy()
    twice[1] = twice[0]
    assert body_points._whole_body(pos, twice, slot, tid, quat, state) is None


def test_empty_cloud_carries_the_stamp():
    from kinect_ukf_ros.core.skeleton import Frame
    from kinect_ukf_ros.ros import conversions as conv

    msg = conv.points_msg_from_frame(Frame(0.0, []), conv.time_msg_from_ns(5_000_000_001))
    assert msg.width == 0 and len(msg.data) == 0
    back = conv.frame_from_points(msg)
    assert back.stamp_ns == 5_000_000_001 and back.frame.bodies == []


def test_foreign_cloud_layouts_are_read_by_field_name():
    """Another publisher's cloud: fields in another order, big-endian, float32, without state, body or
    tracking id (then tracked, slot 0, id = slot); bad joint ids and NaN positions dropped and counted."""
    from sensor_msgs.msg import PointCloud2, PointField

    from kinect_ukf_ros.io.body_points import CloudLayoutError
    from kinect_ukf_ros.ros import conversions as conv

    dtype = np.dtype(
        {
            "names": ["joint", "z", "y", "x"],
            "formats": [">u2", ">f4", ">f4", ">f4"],
            "offsets": [0, 4, 8, 12],
            "itemsize": 16,
        }
    )
    pts = np.zeros(4, dtype)
    pts["joint"] = [3, 7, 25, 8]
    pts["x"], pts["y"], pts["z"] = [0.5, 1.5, 0.0, np.nan], [0.25, 0.75, 0.0, 0.0], [2.0, 2.5, 0.0, 0.0]
    fields = [PointField(name="joint", offset=0, datatype=PointField.UINT16, count=1)] + [
        PointField(name=n, offset=o, datatype=PointField.FLOAT32, count=1) for n, o in (("z", 4), ("y", 8), ("x", 12))
    ]
    msg = PointCloud2(height=1, width=4, fields=fields, is_bigendian=True, point_step=16, row_step=64)
    msg.data = pts.tobytes()
    msg.header.stamp = conv.time_msg_from_ns(7)
    back = conv.frame_from_points(msg)
    assert (back.dropped_unknown_id, back.dropped_non_finite) == (1, 1)
    (body,) = back.frame.bodies
    assert body.tracking_id == 0 and back.body_indices == [0]
    np.testing.assert_array_equal(body.positions_m[[3, 7]], [[0.5, 0.25, 2.0], [1.5, 0.75, 2.5]])
    assert (body.states[[3, 7]] == 2).all() and body.usable().sum() == 2
    assert np.isnan(body.orientations_wxyz).all()

    msg.fields = fields[1:]  # no joint field
    with pytest.raises(CloudLayoutError, match="joint"):
        conv.frame_from_points(msg)
    msg.fields = fields
    msg.width = 5  # more points than bytes
    with pytest.raises(CloudLayoutError, match="holds only 64 bytes"):
        conv.frame_from_points(msg)


# --- serialized messages read from their bytes (ros/cdr.py) -----------------------------------


def _decoded_equal(a, b):
    assert (a.stamp_ns, a.frame_id, a.body_indices, a.dropped_unknown_id, a.dropped_non_finite, a.axes) == (
        b.stamp_ns,
        b.frame_id,
        b.body_indices,
        b.dropped_unknown_id,
        b.dropped_non_finite,
        b.axes,
    )
    assert (a.stamp.sec, a.stamp.nanosec, a.frame.time_s) == (b.stamp.sec, b.stamp.nanosec, b.frame.time_s)
    assert len(a.frame.bodies) == len(b.frame.bodies)
    for x, y in zip(a.frame.bodies, b.frame.bodies):
        _bodies_equal(x, y)


def test_a_serialized_cloud_reads_as_the_deserialized_message_does():
    """frame_from_serialized_points (the filters' raw subscription) against rclpy's own deserialization
    and frame_from_points: frames of 0-6 bodies, frame_ids of every length modulo the CDR alignment,
    another publisher's field layout, and the same layout bytes again (recognised, not parsed again)."""
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import PointCloud2, PointField

    from kinect_ukf_ros.core.skeleton import Frame
    from kinect_ukf_ros.ros import conversions as conv

    for k in range(40):
        frame = make_frame(seed=k, n_bodies=k % 7) if k % 9 else Frame(0.0, [])
        stamp = conv.time_msg_from_ns(1_797_000_000_000_000_000 + k * 33_333_333)
        msg = conv.points_msg_from_frame(frame, stamp, "cam" + "x" * (k % 9), list(range(len(frame.bodies))))
        if k % 5 == 4:  # a foreign publisher: the same points, fields declared in reverse order
            msg.fields = list(reversed(msg.fields))
        raw = serialize_message(msg)
        a = conv.frame_from_serialized_points(raw, origin_ns=1_797_000_000_000_000_000)
        b = conv.frame_from_points(deserialize_message(raw, PointCloud2), origin_ns=1_797_000_000_000_000_000)
        _decoded_equal(a, b)
    # a layout without the joint field is refused as a bad cloud either way
    msg = conv.points_msg_from_frame(make_frame(), conv.time_msg_from_ns(5), "cam")
    msg.fields = [f for f in msg.fields if f.name != "joint"] + [PointField(name="j", offset=64, datatype=2, count=1)]
    with pytest.raises(conv.CloudLayoutError, match="joint"):
        conv.frame_from_serialized_points(serialize_message(msg))


def test_serialized_bytes_that_end_early_are_a_bad_cloud_not_a_crash():
    from rclpy.serialization import serialize_message

    from kinect_ukf_ros.ros import conversions as conv

    raw = serialize_message(conv.points_msg_from_frame(make_frame(n_bodies=1), conv.time_msg_from_ns(5), "cam"))
    for cut in (3, 8, 17, 30, 60, 200, len(raw) - 1900):
        with pytest.raises(conv.CloudLayoutError):
            conv.frame_from_serialized_points(raw[:cut])
    with pytest.raises(conv.CloudLayoutError):  # not little-endian CDR, and not a cloud rclpy can read either
        conv.frame_from_serialized_points(b"\x00\x00\x00\x00" + raw[4:60])


def test_a_serialized_joint_state_reads_as_the_deserialized_message_does():
    """cdr.state_fields (the merger's raw subscription) against rclpy: names, position, velocity, effort (empty
    ones too) and the header, for frame_ids of every length modulo the alignment; repeated names give the
    same list object (the layout is looked up once)."""
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import JointState

    from kinect_ukf_ros.ros import cdr
    from kinect_ukf_ros.ros import conversions as conv

    rng = np.random.default_rng(11)
    for k in range(60):
        n = int(rng.integers(0, 12))
        names = [("j" * int(rng.integers(1, 6))) + str(i) for i in range(n)] if k % 3 else ["a", "bb", "ccc"][: n % 4]
        msg = JointState(name=names)
        msg.header.stamp = conv.time_msg_from_ns(10**18 + k)
        msg.header.frame_id = "f" * (k % 9)
        msg.position = rng.normal(size=len(names)).tolist()
        msg.velocity = rng.normal(size=len(names) if k % 2 else 0).tolist()
        msg.effort = rng.normal(size=k % 3).tolist()
        raw = serialize_message(msg)
        got = cdr.state_fields(raw)
        ref = deserialize_message(raw, JointState)
        assert (got["sec"], got["nanosec"], got["frame_id"]) == (
            ref.header.stamp.sec,
            ref.header.stamp.nanosec,
            ref.header.frame_id,
        )
        assert got["name"] == list(ref.name)
        for f in ("position", "velocity", "effort"):
            np.testing.assert_array_equal(got[f], np.asarray(getattr(ref, f)))
        assert cdr.state_fields(raw)["name"] is got["name"]  # the same names again: recognised, not parsed
    assert cdr.state_fields(b"\x00\x00\x00\x00" + raw[4:]) is None  # big-endian CDR: left to rclpy


def test_a_joint_state_cut_short_or_with_an_impossible_count_is_refused():
    """cdr.state_fields on every prefix of a serialized JointState raises SerializedError (never returns
    fields from bytes that end early), and so does a name count larger than the message."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from kinect_ukf_ros.ros import cdr
    from kinect_ukf_ros.ros import conversions as conv

    msg = JointState(name=["pelvis_flexion", "knee"], position=[0.5, -1.0], velocity=[2.0, 3.0])
    msg.header.stamp = conv.time_msg_from_ns(12_345)
    msg.header.frame_id = "cam"
    raw = serialize_message(msg)
    end = len(raw) - 4  # the message ends with the empty effort's count; the serializer pads to 8 bytes
    assert cdr.state_fields(raw[:end])["name"] == ["pelvis_flexion", "knee"]
    for cut in range(2, end):
        with pytest.raises(cdr.SerializedError):
            cdr.state_fields(raw[:cut])
    forged = bytearray(raw)
    forged[20:24] = (10**6).to_bytes(4, "little")  # the name count, after the 4-byte frame_id "cam\0"
    with pytest.raises(cdr.SerializedError, match="more names than bytes"):
        cdr.state_fields(bytes(forged))


def test_joint_states_serialized_here_read_as_the_message_rclpy_serializes():
    """cdr.joint_state_bytes (what the filters and the merger publish) deserializes, in rclpy, to the
    JointState that serialize_message would have sent: names, position, velocity, an empty effort and the
    header, for frame_ids and names of every length modulo the CDR alignment."""
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    from kinect_ukf_ros.ros import cdr

    rng = np.random.default_rng(12)
    for k in range(40):
        names = ["n" * int(rng.integers(1, 7)) + str(i) for i in range(int(rng.integers(0, 9)))]
        pos, vel = rng.normal(size=len(names)), rng.normal(size=len(names) if k % 3 else 0)
        raw = cdr.joint_state_bytes(k, 999_999_999 - k, "f" * (k % 9), cdr.names_run(names), pos, vel)
        msg = deserialize_message(raw, JointState)
        assert (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id) == (
            k,
            999_999_999 - k,
            "f" * (k % 9),
        )
        assert list(msg.name) == names and len(msg.effort) == 0
        np.testing.assert_array_equal(np.asarray(msg.position), pos)
        np.testing.assert_array_equal(np.asarray(msg.velocity), vel)
        assert cdr.state_fields(raw)["name"] == names  # and the merger's reader reads it back


def test_a_serialized_chain_state_is_the_state_message():
    """serialized_state_from_result (what a filter publishes) is state_msg_from_result on the wire."""
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import JointState

    from kinect_ukf_ros.core.chains import get_chain
    from kinect_ukf_ros.core.counters import COUNTER_NAMES
    from kinect_ukf_ros.core.step_result import StepResult
    from kinect_ukf_ros.ros import conversions as conv

    rng = np.random.default_rng(13)
    for k, name in enumerate(("lower", "upper") * 4):
        chain = get_chain(name)
        n = len(chain.dof_names)
        r = StepResult(
            chain=name,
            time_s=1.5,
            positions_m=rng.normal(size=(chain.n_obs, 3)),
            angles_rad=np.where(rng.random(n) < 0.1, np.nan, rng.normal(size=n)),
            velocities_rad_s=rng.normal(size=n),
            lengths_m=rng.uniform(0.1, 0.5, len(chain.link_names)),
            root_velocity_m_s=rng.normal(size=3),
            nis=12.25,
            n_observed=7,
            predict_only=bool(k % 2),
            angle_sd_rad=rng.normal(size=n) if k % 3 else None,
            velocity_sd_rad_s=rng.normal(size=n) if k % 3 else None,
            **{c: int(rng.integers(0, 99)) for c in COUNTER_NAMES},
        )
        args = (r, chain, conv.time_msg_from_ns(1_500_000_000 + k), "cam" + "x" * k)
        extra = {
            "axes": ("kinect_v2", "azure_k4abt")[k % 2],
            "person_id": (None, 2**40 + k)[k % 2],
            "time_jumps_back": k,
        }
        a = conv.state_msg_from_result(*args, **extra)
        b = deserialize_message(conv.serialized_state_from_result(*args, **extra), JointState)
        assert (a.header.stamp.sec, a.header.stamp.nanosec, a.header.frame_id) == (
            b.header.stamp.sec,
            b.header.stamp.nanosec,
            b.header.frame_id,
        )
        assert list(a.name) == list(b.name) and len(b.effort) == 0
        assert np.asarray(a.position).tobytes() == np.asarray(b.position).tobytes()
        assert np.asarray(a.velocity).tobytes() == np.asarray(b.velocity).tobytes()
        assert np.isfinite(np.asarray(b.position)).all()


def test_the_merger_reads_and_merges_chain_states_without_the_filter_or_its_kernels():
    """The merger runs no filter: importing its node, decoding both chains' state messages and merging
    them loads neither ``core.chain_filter`` nor numba's kernels (about 170 MB and a second per process,
    or a compile of its own on a fresh install)."""
    import subprocess
    import sys

    code = """
import sys
import numpy as np
import kinect_ukf_ros.ros.merger_node
from kinect_ukf_ros.core.chains import get_chain
from kinect_ukf_ros.core.merge import merge_step
from kinect_ukf_ros.core.step_result import StepResult
from kinect_ukf_ros.ros import conversions as conv
back = {}
for name in ("lower", "upper"):
    chain = get_chain(name)
    r = StepResult(chain=name, time_s=1.0, positions_m=np.zeros((chain.n_obs, 3)),
        angles_rad=np.zeros(len(chain.dof_names)), velocities_rad_s=np.zeros(len(chain.dof_names)),
        lengths_m=np.full(len(chain.link_names), 0.3), root_velocity_m_s=np.zeros(3), nis=1.0,
        n_observed=chain.n_obs, predict_only=False)
    back[name] = conv.result_from_state_msg(conv.state_msg_from_result(r, chain, conv.time_msg_from_ns(10**9)), chain)
merge_step(back["lower"], back["upper"])
loaded = [m for m in ("kinect_ukf_ros.core.chain_filter", "kinect_ukf_ros.core._structured_numba",
    "kinect_ukf_ros.core._kinematics_numba", "numba") if m in sys.modules]
assert not loaded, loaded
"""
    subprocess.run([sys.executable, "-c", code], check=True)


def test_a_serialized_cloud_is_the_message_on_the_wire():
    """serialized_points_from_frame (what the driver publishes) deserializes, in rclpy, to
    points_msg_from_frame's message, from as many bytes as serialize_message writes (rclpy leaves its
    padding bytes unwritten, so the bytes themselves differ there): no body, one, several, with slots, and
    frame_ids of every length modulo the CDR alignment; and the filters' reader reads the frame back."""
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import PointCloud2

    from kinect_ukf_ros.io.body_points import POINT_DTYPE, frame_from_points_dtype
    from kinect_ukf_ros.ros import cdr
    from kinect_ukf_ros.ros import conversions as conv

    for k in range(12):
        n_bodies = k % 4
        frame = make_frame(seed=k, n_bodies=n_bodies)
        slots = list(range(5, 5 - n_bodies, -1)) if k % 2 else None
        args = (frame, conv.time_msg_from_ns(1_700_000_000_123_456_789 + k), "f" * (k % 9), slots)
        raw, msg = conv.serialized_points_from_frame(*args), conv.points_msg_from_frame(*args)
        assert deserialize_message(raw, PointCloud2) == msg
        assert len(raw) == len(serialize_message(msg))
        fields = cdr.cloud_fields(raw)
        back = frame_from_points_dtype(POINT_DTYPE, fields["data"], fields["width"], conv.time_msg_from_ns(0), "")
        sent = {b.tracking_id: b for b in frame.bodies}
        assert sorted(b.tracking_id for b in back.frame.bodies) == sorted(sent)
        for b in back.frame.bodies:
            np.testing.assert_array_equal(b.positions_m, sent[b.tracking_id].positions_m)
