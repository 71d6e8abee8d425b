"""The pykinect2 body frame -> core Frame mapping, with a stand-in of pykinect2's exact attribute shape."""
from __future__ import annotations

import sys
from types import SimpleNamespace as NS

import numpy as np
import pytest


def standin_body_frame(rng, tracked_slots=(1, 4), relative_time=898102936090):
    def joint(x, y, z, state):
        return NS(Position=NS(x=x, y=y, z=z), TrackingState=state, JointType=0)

    bodies = []
    truth = {}
    for slot in range(6):
        if slot not in tracked_slots:
            bodies.append(NS(is_tracked=False, tracking_id=0, joints=None, joint_orientations=None))
            continue
        pos = rng.normal(size=(25, 3))
        states = rng.integers(0, 3, 25)
        quat_xyzw = rng.normal(size=(25, 4))
        quat_xyzw[3] = 0.0  # the SDK gives a zero quaternion for leaf joints (head)
        joints = [joint(*pos[j], int(states[j])) for j in range(25)]
        orients = [NS(Orientation=NS(x=q[0], y=q[1], z=q[2], w=q[3])) for q in quat_xyzw]
        tid = 72057594037927936 + slot
        bodies.append(NS(is_tracked=True, tracking_id=tid, joints=joints, joint_orientations=orients))
        truth[slot] = (tid, pos, states, quat_xyzw)
    return NS(bodies=bodies, relative_time=relative_time, floor_clip_plane=NS(x=0, y=1, z=0, w=0.7)), truth


def test_body_frame_maps_tracked_bodies_with_their_slots():
    from kinect_ukf_ros.ros.kinect_source import frame_from_body_frame

    bf, truth = standin_body_frame(np.random.default_rng(0))
    frame, slots = frame_from_body_frame(bf)
    assert slots == [1, 4]
    assert frame.time_s == pytest.approx(89810.293609)  # 100-ns ticks
    for slot, body in zip(slots, frame.bodies):
        tid, pos, states, q = truth[slot]
        assert body.tracking_id == tid
        np.testing.assert_array_equal(body.positions_m, pos)
        np.testing.assert_array_equal(body.states, states)
        np.testing.assert_array_equal(body.orientations_wxyz[0], [q[0, 3], q[0, 0], q[0, 1], q[0, 2]])  # wxyz
        assert np.isnan(body.orientations_wxyz[3]).all()  # zero quaternion: unknown


def test_no_rclpy_needed():
    import subprocess

    code = ("import sys, kinect_ukf_ros.ros.kinect_source, kinect_ukf_ros.ros.graph, "
            "kinect_ukf_ros.ros.profile_params; assert 'rclpy' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.skipif(sys.platform.startswith("win"), reason="checks the non-Windows message")
def test_open_kinect_off_windows_says_why():
    from kinect_ukf_ros.ros.kinect_source import KinectUnavailable, open_kinect

    with pytest.raises(KinectUnavailable, match="Windows"):
        open_kinect()
