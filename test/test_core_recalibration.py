"""The link-length re-calibration (core/calibration.py, ``recalibrated_lengths``; ChainFilter): the first
second is not always the person's length (KIMORE NE_ID21: the right shank 0.497 m in it against
0.384 m over the recording), so at each of ``RECALIBRATION_TIMES_S`` the median of the tracked lengths
so far replaces a calibrated length it contradicts, and the length is constant in between."""

import numpy as np
import pytest

from kinect_ukf_ros.config import load_limits, load_profile
from kinect_ukf_ros.core.calibration import (
    DEFAULT_LENGTHS_M,
    RECALIBRATION_TIMES_S,
    RECALIBRATION_TOL_M,
    recalibrated_lengths,
)
from kinect_ukf_ros.core.chain_filter import filter_chain
from kinect_ukf_ros.core.chains import CHAINS
from kinect_ukf_ros.core.skeleton import FRAME_PERIOD_S, JOINT_INDEX, N_JOINTS, TrackingState
from kinect_ukf_ros.evaluation.synthetic import chain_directions

LOWER = CHAINS["lower"]
SHANK = LOWER.link_names.index("length_knee_right_ankle_right")


def test_a_length_the_window_median_contradicts_is_replaced_by_that_median():
    rng = np.random.default_rng(0)
    window = 0.384 + 0.02 * rng.standard_normal((120, 3))
    window[:, 2] = np.nan
    window[:59, 2] = 0.30  # tracked in 59 of 120 frames: under half
    calibrated = np.array([0.497, np.median(window[:, 1]) + 0.9 * RECALIBRATION_TOL_M, 0.40])
    out = recalibrated_lengths(window, calibrated)
    assert out[0] == np.median(window[:, 0])  # 11 cm off: replaced
    assert out[1] == calibrated[1]  # within the tolerance: kept
    assert out[2] == calibrated[2]  # too few tracked frames: kept
    window[59, 2] = 0.30  # now tracked in half the frames (60 of 120)
    assert recalibrated_lengths(window, calibrated)[2] == 0.30
    assert np.array_equal(recalibrated_lengths(window[:0], calibrated), calibrated)  # empty window


def _standing(seconds):
    """A still, standing lower chain (generic lengths) for ``seconds``, every joint tracked."""
    from kinect_ukf_ros.core.kinematics import forward_kinematics

    n = int(round(seconds / FRAME_PERIOD_S))
    t = np.arange(n) * FRAME_PERIOD_S
    lengths = np.array([DEFAULT_LENGTHS_M[k] for k in LOWER.link_names])
    x = LOWER.make_state(np.array([0.0, -0.3, 2.4]), np.zeros(3), *(np.zeros(len(LOWER.dof_names)),) * 2, lengths)
    joints = forward_kinematics(LOWER, x, chain_directions("lower"))
    positions = np.full((n, N_JOINTS, 3), np.nan)
    positions[:, LOWER.joint_indices] = joints
    states = np.zeros((n, N_JOINTS), dtype=np.int8)
    states[:, LOWER.joint_indices] = TrackingState.TRACKED
    return t, positions, states


def test_a_shank_too_long_in_the_first_second_is_recalibrated_once_and_then_constant():
    t, positions, states = _standing(RECALIBRATION_TIMES_S[-1] + 2.0)
    knee, ankle, foot = (JOINT_INDEX[f"{j}_right"] for j in ("knee", "ankle", "foot"))
    first = t < 1.0
    shank = positions[0, ankle] - positions[0, knee]
    shift = 0.10 * shank / np.linalg.norm(shank)  # the ankle (and the foot with it) 10 cm down the shank
    positions[first, ankle] += shift
    positions[first, foot] += shift
    out = filter_chain("lower", load_profile("30SCS"), t, positions, states, limits=load_limits())
    shanks = np.array([r.lengths_m[SHANK] for r in out])
    times = np.array([r.time_s for r in out])
    true = DEFAULT_LENGTHS_M["length_knee_right_ankle_right"]
    assert shanks[0] == pytest.approx(true + 0.10, abs=1e-3)  # the first second's length
    at = times >= RECALIBRATION_TIMES_S[0] - 0.5 * FRAME_PERIOD_S
    assert shanks[at] == pytest.approx(true, abs=1e-3)  # the window's median, from then on
    assert out[-1].length_recalibrations == 1  # that link, once: the later windows agree with it
    # Constant between re-calibrations (the constant-length model): the length moves in one frame only.
    steps = np.abs(np.diff(shanks))
    assert (steps > 1e-3).sum() == 1 and steps[np.flatnonzero(at)[0] - 1] > 0.09
