"""The pelvis tilt's prior follows a share of the trunk's lean (``pelvis_tilt_trunk_share``, ChainFilter):
the lower chain's joints barely see the pelvis tilt (the hips lie almost on its axis), so without it the
tilt stays upright and hip flexion is the thigh against the vertical, where Plug-in Gait's is the thigh
against a pelvis that tilts forward with the trunk (docs/evaluation.md, "The pelvis tilt from the trunk")."""

import dataclasses

import numpy as np
import pytest

from kinect_ukf_ros.config import load_limits, load_profile, load_profiles
from kinect_ukf_ros.core.calibration import DEFAULT_LENGTHS_M
from kinect_ukf_ros.core.chain_filter import filter_chain
from kinect_ukf_ros.core.chains import CHAINS
from kinect_ukf_ros.core.errors import ProfileError
from kinect_ukf_ros.core.kinematics import forward_kinematics
from kinect_ukf_ros.core.profiles import profile_from_dict
from kinect_ukf_ros.core.skeleton import FRAME_PERIOD_S, JOINT_INDEX, N_JOINTS, TrackingState
from kinect_ukf_ros.evaluation.synthetic import chain_directions

LOWER = CHAINS["lower"]
LEAN_RAD = 0.4  # the trunk 23 deg forward, legs straight and still
TILT_RAD = 0.2  # the pelvis half of it: the hips flexed by as much, so that the thighs stay vertical
SPINE = 0.30  # m, spine_base -> spine_mid


def _standing_leaning(seconds=4.0, spine_state=TrackingState.TRACKED):
    """Straight, still, vertical legs (generic lengths) facing the sensor under a pelvis tilted TILT_RAD
    forward, the trunk leaning LEAN_RAD forward (to -z)."""
    n = int(round(seconds / FRAME_PERIOD_S))
    t = np.arange(n) * FRAME_PERIOD_S
    lengths = np.array([DEFAULT_LENGTHS_M[k] for k in LOWER.link_names])
    names = list(LOWER.dof_names)
    angles = np.zeros(len(names))
    for dof in ("pelvis_flexion", "hip_left_flexion", "hip_right_flexion"):
        angles[names.index(dof)] = TILT_RAD
    x = LOWER.make_state(np.array([0.0, -0.3, 2.4]), np.zeros(3), angles, np.zeros(len(names)), lengths)
    positions = np.full((n, N_JOINTS, 3), np.nan)
    positions[:, LOWER.joint_indices] = forward_kinematics(LOWER, x, chain_directions("lower"))
    positions[:, JOINT_INDEX["spine_mid"]] = positions[0, JOINT_INDEX["spine_base"]] + SPINE * np.array(
        [0.0, np.cos(LEAN_RAD), -np.sin(LEAN_RAD)]
    )
    states = np.zeros((n, N_JOINTS), dtype=np.int8)
    states[:, LOWER.joint_indices] = TrackingState.TRACKED
    states[:, JOINT_INDEX["spine_mid"]] = spine_state
    return t, positions, states


def _last_second(share, spine_state=TrackingState.TRACKED):
    profile = dataclasses.replace(load_profile("30SCS"), pelvis_tilt_trunk_share=share)
    t, positions, states = _standing_leaning(spine_state=spine_state)
    results = filter_chain("lower", profile, t, positions, states, limits=load_limits())
    names = list(LOWER.dof_names)
    angles = np.array([r.angles_rad for r in results[-30:]])
    joints = np.array([r.positions_m for r in results[-30:]])
    return (
        angles[:, names.index("pelvis_flexion")].mean(),
        angles[:, [names.index("hip_left_flexion"), names.index("hip_right_flexion")]].mean(),
        joints,
    )


def test_the_pelvis_tilt_is_found_from_the_trunk_and_the_hip_flexes_with_it():
    pelvis, hip, joints = _last_second(TILT_RAD / LEAN_RAD)
    # 0.196 rad: the other angles' neutral-posture priors hold a little back (0.173 while the calibration
    # took the hips' directions with the pelvis upright).
    assert pelvis == pytest.approx(TILT_RAD, abs=0.01)
    assert hip == pytest.approx(TILT_RAD, abs=0.01)  # the vertical thighs against the tilted pelvis
    # Without the trunk the joints alone leave the tilt near upright, the hips near straight.
    for share, state in ((0.0, TrackingState.TRACKED), (0.5, TrackingState.NOT_TRACKED)):
        p, h, upright = _last_second(share, state)
        assert p < 0.5 * TILT_RAD and h < 0.5 * TILT_RAD, (share, state, p, h)
        # The tilt lies where the chain's joints barely look: both fit them within a centimetre.
        assert np.abs(joints - upright).max() < 0.01


def test_calibration_takes_the_hip_directions_in_the_pelvis_frame_the_prior_holds():
    """The root-to-hip directions are the pelvis frame's: given the window's tilt they come out as the
    chain's own, whose hips a tilted pelvis moved (not rotated by the tilt)."""
    from kinect_ukf_ros.core.calibration import calibrate

    t, positions, states = _standing_leaning(seconds=1.0)
    truth = chain_directions("lower")
    hips = np.flatnonzero(LOWER.fixed_link_mask)
    tilted = calibrate(LOWER, positions, states, np.full(len(t), TILT_RAD))
    assert np.abs(tilted.directions[hips] - truth[hips]).max() < 1e-9
    upright = calibrate(LOWER, positions, states)  # as without the share: the tilt taken for upright
    assert np.abs(upright.directions[hips] - truth[hips]).max() > 0.02


def test_the_shipped_profiles_share_and_a_bad_share_is_refused():
    shipped = load_profiles()
    for name in ("2MS", "30SCS", "8FUAG", "US"):
        assert load_profile(name).pelvis_tilt_trunk_share == shipped[name]["pelvis_tilt_trunk_share"] == 0.5
    base = dict(shipped["30SCS"])
    for bad in (-0.1, 1.5, float("nan"), True, "half"):
        with pytest.raises(ProfileError, match="pelvis_tilt_trunk_share"):
            profile_from_dict("x", {**base, "pelvis_tilt_trunk_share": bad})
