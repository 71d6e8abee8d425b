"""A knee that bends faster than any knee (core/screening.py ``hinge_jumps``; core/limits.py
``clip_speed``): at the top of a UI-PRMD straight-leg raise the Kinect flips the ankle about the knee
for a frame (the knee reading 100 deg against 20), which passed the chi-square gate under 2MS's loose
leg table, and the velocity the update took from it carried the knee to 145 deg and to its other
bound in the next frames."""

import numpy as np
import pytest

from kinect_ukf_ros.config import load_limits, load_profile
from kinect_ukf_ros.core import screening as sc
from kinect_ukf_ros.core.calibration import DEFAULT_LENGTHS_M
from kinect_ukf_ros.core.chain_filter import filter_chain
from kinect_ukf_ros.core.chains import CHAINS
from kinect_ukf_ros.core.kinematics import forward_kinematics
from kinect_ukf_ros.core.limits import HINGE_MAX_SPEED_RAD_S, clip_speed, observed_flexion
from kinect_ukf_ros.core.skeleton import FRAME_PERIOD_S, N_JOINTS, TrackingState
from kinect_ukf_ros.evaluation.synthetic import chain_directions

LOWER = CHAINS["lower"]
LAYOUT = sc.Layout.of_chain(LOWER)
ALL = np.ones(LOWER.n_obs, bool)
ROWS = sc.MaskRows.of_mask(LAYOUT, ALL)
J = {n: i for i, n in enumerate(LOWER.joint_names)}
DOF = {n: i for i, n in enumerate(LOWER.dof_names)}


def _standing_joints():
    lengths = np.array([DEFAULT_LENGTHS_M[k] for k in LOWER.link_names])
    n_dof = len(LOWER.dof_names)
    x = LOWER.make_state(np.array([0.0, -0.3, 2.4]), np.zeros(3), np.zeros(n_dof), np.zeros(n_dof), lengths)
    return forward_kinematics(LOWER, x, chain_directions("lower"))


def _flipped(joints, deg, side="right"):
    """``joints`` with the ankle and foot of ``side`` turned ``deg`` about the knee (about the camera's x axis)."""
    a = np.radians(deg)
    rot = np.array([[1.0, 0.0, 0.0], [0.0, np.cos(a), -np.sin(a)], [0.0, np.sin(a), np.cos(a)]])
    out = joints.copy()
    k = out[J[f"knee_{side}"]]
    for j in (f"ankle_{side}", f"foot_{side}"):
        out[J[j]] = k + rot @ (out[J[j]] - k)
    return out


def test_a_knee_that_jumps_beyond_the_bound_refuses_the_joint_that_moved():
    zp = _standing_joints()
    z = _flipped(zp, 70.0)
    assert np.degrees(observed_flexion(*z[[J["hip_right"], J["knee_right"], J["ankle_right"]]])) == pytest.approx(70.0)
    refused = sc.hinge_jumps(z, zp, ALL, ROWS, LAYOUT)
    assert [LOWER.joint_names[i] for i in np.flatnonzero(refused)] == ["ankle_right"]  # the farther of knee, ankle
    # Within the bound: kept; the bound is per frame at 30 Hz, so two frames' time allows twice the angle.
    assert not sc.hinge_jumps(_flipped(zp, 40.0), zp, ALL, ROWS, LAYOUT).any()
    assert not sc.hinge_jumps(z, zp, ALL, ROWS, LAYOUT, frames=2).any()
    # A knee that moved (the ankle on its prediction) is the one refused.
    z2 = zp.copy()
    z2[J["knee_right"]] += np.array([0.0, 0.0, -0.30])
    assert [LOWER.joint_names[i] for i in np.flatnonzero(sc.hinge_jumps(z2, zp, ALL, ROWS, LAYOUT))] == ["knee_right"]
    # The screen: the loose gate passes the flip (S wide), the hinge test refuses the ankle and the limb
    # below takes the foot that moved with it.
    n = LOWER.n_obs
    memory = sc.GateMemory.fresh(n)
    lengths = np.array([DEFAULT_LENGTHS_M[k] for k in LOWER.link_names])
    s = sc.screen(
        z.ravel(),
        np.full(n, 1e-4),
        ALL,
        ROWS,
        LAYOUT,
        memory,
        lengths,
        chi2=16.27,
        max_frames=5,
        length_tol_m=0.10,
        prediction=(zp.ravel(), np.eye(3 * n) * 0.25**2),
    )
    assert {LOWER.joint_names[i] for i in np.flatnonzero(~s.keep)} == {"ankle_right", "foot_right"}


def test_clip_speed_brings_the_velocities_within_the_bound():
    x = np.array([0.0, 12.0, -30.0, 5.0])
    y, n = clip_speed(x, np.array([1, 2, 3]), 10.0)
    assert n == 2 and np.array_equal(y, [0.0, 10.0, -10.0, 5.0]) and x[1] == 12.0  # x itself untouched
    same, n = clip_speed(y, np.array([1, 2, 3]), 10.0)
    assert n == 0 and same is y


def test_a_one_frame_ankle_flip_leaves_the_standing_knee_straight():
    n = int(round(6.0 / FRAME_PERIOD_S))
    t = np.arange(n) * FRAME_PERIOD_S
    joints = _standing_joints()
    positions = np.full((n, N_JOINTS, 3), np.nan)
    positions[:, LOWER.joint_indices] = joints
    flip = 90
    positions[flip, LOWER.joint_indices] = _flipped(joints, 70.0)
    states = np.zeros((n, N_JOINTS), dtype=np.int8)
    states[:, LOWER.joint_indices] = TrackingState.TRACKED
    out = filter_chain("lower", load_profile("2MS"), t, positions, states, limits=load_limits())
    i = [r.time_s for r in out].index(t[flip])
    assert out[i].gated_mask & sc.bits([J["ankle_right"], J["foot_right"]]) == sc.bits(
        [J["ankle_right"], J["foot_right"]]
    )
    knee = np.degrees([r.angles_rad[DOF["knee_right_flexion"]] for r in out])
    speed = np.array([r.velocities_rad_s[DOF["knee_right_flexion"]] for r in out])
    assert np.abs(knee[i:]).max() < 5.0
    assert np.abs(speed).max() <= HINGE_MAX_SPEED_RAD_S


def test_the_hinge_test_takes_the_predicted_state_joints_where_given():
    # A wide prior's unscented mean is no posture: averaging a leg's sigma points draws the ankle in
    # towards the knee, so its flexion reads far from the state's (simulated 2MS at 15 Hz: 105-178 deg
    # against an observed 1-4). Against that mean a straight observed leg "jumped"; against the
    # predicted state's own joints it did not.
    straight = _standing_joints()
    drawn_in = _flipped(straight, 150.0)
    assert sc.hinge_jumps(straight, drawn_in, ALL, ROWS, LAYOUT, frames=2).any()
    n = LOWER.n_obs
    lengths = np.array([DEFAULT_LENGTHS_M[k] for k in LOWER.link_names])
    kwargs = dict(chi2=1e9, max_frames=5, length_tol_m=10.0, frames=2)  # only the hinge test can refuse
    S = np.eye(3 * n) * 0.5**2
    args = (straight.ravel(), np.full(n, 1e-4), ALL, ROWS, LAYOUT, sc.GateMemory.fresh(n), lengths)
    on_mean = sc.screen(*args, prediction=(drawn_in.ravel(), S), **kwargs)
    assert not on_mean.keep.all()
    on_state = sc.screen(*args, prediction=(drawn_in.ravel(), S), predicted_joints=straight.ravel(), **kwargs)
    assert on_state.keep.all() and on_state.n_gated == 0


def test_2ms_at_15_hz_gates_no_more_than_one_percent_and_beats_raw():
    # Every 2nd frame of a simulated step test: the hinge test on the unscented mean of the wider prior
    # refused 3.5 % of the joints and the UKF lost to the raw joints (28.5 against 24.9 mm, seeds 1-3).
    from kinect_ukf_ros.evaluation.compare import evaluate_simulation
    from kinect_ukf_ros.evaluation.simulate import at_rate, simulate

    r = evaluate_simulation(at_rate(simulate("2MS", 16.0, 1), 15), ("raw", "ukf"))
    assert r["ukf"]["rmse_mm"] < r["raw"]["rmse_mm"], (r["ukf"]["rmse_mm"], r["raw"]["rmse_mm"])
    assert r["ukf"]["gated_fraction"] <= 0.01, r["ukf"]["gated_fraction"]
