"""The neutral-posture prior leaves out a knee or elbow whose three joints the frame uses
(core/chain_filter.py ``ChainFilter._prior_for``): the joints fix a hinge's angle, so the prior could only pull a
bent knee towards straight; a frame that misses one of them keeps it."""

import numpy as np

from kinect_ukf_ros.config import load_limits, load_profile
from kinect_ukf_ros.core.calibration import DEFAULT_LENGTHS_M
from kinect_ukf_ros.core.chain_filter import ChainFilter, filter_chain
from kinect_ukf_ros.core.chains import CHAINS
from kinect_ukf_ros.core.kinematics import forward_kinematics
from kinect_ukf_ros.core.skeleton import FRAME_PERIOD_S, N_JOINTS, TrackingState
from kinect_ukf_ros.evaluation.synthetic import chain_directions

LOWER = CHAINS["lower"]
J = {n: i for i, n in enumerate(LOWER.joint_names)}
DOF = {n: i for i, n in enumerate(LOWER.dof_names)}


def _bent_knee_joints(knee_deg: float) -> np.ndarray:
    """The lower chain's joints with both knees bent ``knee_deg`` and every other angle 0 (so no other angle's
    prior has anything to pull)."""
    lengths = np.array([DEFAULT_LENGTHS_M[k] for k in LOWER.link_names])
    angles = np.zeros(len(LOWER.dof_names))
    for side in ("left", "right"):
        angles[DOF[f"knee_{side}_flexion"]] = np.radians(knee_deg)
    x = LOWER.make_state(np.array([0.0, -0.3, 2.4]), np.zeros(3), angles, np.zeros_like(angles), lengths)
    return forward_kinematics(LOWER, x, chain_directions("lower"))


def test_a_seen_bent_knee_is_not_pulled_towards_straight():
    # Noise-free joints under 8FUAG (R 1e-3): 2 s standing (the calibration), the knees bending to 90 deg over
    # 1 s, held 5 s. With the prior on the seen knee it settled 2.5 deg low; without it 0.8 deg low, as with
    # every prior made negligible (the rest is not a prior's).
    t = np.arange(int(round(8.0 / FRAME_PERIOD_S))) * FRAME_PERIOD_S
    knee = 90.0 * np.clip(t - 2.0, 0.0, 1.0)
    knee = 90.0 * (1 - np.cos(np.pi * knee / 90.0)) / 2  # smooth start and stop
    positions = np.full((len(t), N_JOINTS, 3), np.nan)
    positions[:, LOWER.joint_indices] = [_bent_knee_joints(k) for k in knee]
    states = np.zeros((len(t), N_JOINTS), dtype=np.int8)
    states[:, LOWER.joint_indices] = TrackingState.TRACKED
    out = filter_chain("lower", load_profile("8FUAG"), t, positions, states, limits=load_limits())
    knees = np.degrees([[r.angles_rad[DOF[f"knee_{s}_flexion"]] for s in ("left", "right")] for r in out[-30:]])
    assert np.abs(knees - 90.0).max() < 1.0


def test_the_prior_keeps_a_hinge_the_frame_does_not_see_whole():
    f = ChainFilter("lower", load_profile("8FUAG"))
    knee = {s: LOWER.angle_idx[DOF[f"knee_{s}_flexion"]] for s in ("left", "right")}
    every = np.ones(LOWER.n_obs, bool)
    idx, mean, var = f._prior_for(every)
    assert knee["left"] not in idx and knee["right"] not in idx
    assert len(idx) == len(mean) == len(var) == len(f._prior_idx) - 2
    no_ankle = every.copy()
    no_ankle[J["ankle_left"]] = False
    idx, _, var = f._prior_for(no_ankle)
    assert knee["left"] in idx and knee["right"] not in idx
    assert var[list(idx).index(knee["left"])] == load_profile("8FUAG").angle_prior_sd_rad ** 2
    # the other angles keep their prior whatever the frame sees
    assert set(f._prior_idx) - set(idx) == {knee["right"]}
