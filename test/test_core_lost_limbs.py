"""A limb the filter has lost is re-anchored on joints that agree with its lengths
(``ChainFilter._reanchor_lost_limbs``, ``core/limb_ik.py``); a jump or a swap is not followed."""

import numpy as np

from kinect_ukf_ros.config import load_limits, load_profile
from kinect_ukf_ros.core.calibration import DEFAULT_LENGTHS_M
from kinect_ukf_ros.core.chain_filter import ChainFilter
from kinect_ukf_ros.core.chains import CHAINS
from kinect_ukf_ros.core.kinematics import forward_kinematics
from kinect_ukf_ros.core.limb_ik import fit_limb
from kinect_ukf_ros.core.skeleton import FRAME_PERIOD_S, N_JOINTS, TrackingState
from kinect_ukf_ros.evaluation.synthetic import chain_directions

LOWER = CHAINS["lower"]
J = {n: i for i, n in enumerate(LOWER.joint_names)}
DOF = {n: i for i, n in enumerate(LOWER.dof_names)}
LEFT_LEG = np.array(
    [i for i, d in enumerate(LOWER.dof_names) if d.startswith(("hip_left_", "knee_left_", "ankle_left_"))]
)


def _state(**deg) -> np.ndarray:
    lengths = np.array([DEFAULT_LENGTHS_M[k] for k in LOWER.link_names])
    angles = np.zeros(len(LOWER.dof_names))
    for name, value in deg.items():
        angles[DOF[name]] = np.radians(value)
    return LOWER.make_state(np.array([0.0, -0.3, 2.4]), np.zeros(3), angles, np.zeros_like(angles), lengths)


def test_fit_limb_recovers_a_leg_posture_from_its_joints():
    truth = _state(hip_left_flexion=40, hip_left_abduction=10, knee_left_flexion=60, ankle_left_flexion=10)
    directions = chain_directions("lower")
    joints = np.array([J["knee_left"], J["ankle_left"], J["foot_left"]])
    observed = forward_kinematics(LOWER, truth, directions)[joints]
    start = _state()
    lo, hi = (b[LEFT_LEG] for b in _bounds())
    angles, rms = fit_limb(
        LOWER, start, directions, LEFT_LEG, joints, observed, [start[LOWER.angle_idx[LEFT_LEG]]], lo, hi
    )
    assert rms < 1e-4
    fitted = start.copy()
    fitted[LOWER.angle_idx[LEFT_LEG]] = angles
    assert np.abs(forward_kinematics(LOWER, fitted, directions)[joints] - observed).max() < 1e-4
    assert abs(np.degrees(angles[list(LEFT_LEG).index(DOF["knee_left_flexion"])]) - 60.0) < 0.1


def _bounds():
    from kinect_ukf_ros.core.limits import chain_bounds

    return chain_bounds(LOWER, load_limits())


def _run(joints_per_frame, fold_at=None):
    """A 2MS lower chain over noise-free frames (list of (n_joints, 3)); at frame ``fold_at`` its left
    leg is folded (knee at its upper bound, hip flexed 130 deg) as a wide prior's update left it at 5 Hz."""
    f = ChainFilter("lower", load_profile("2MS"), limits=load_limits())
    out = []
    for k, joints in enumerate(joints_per_frame):
        positions = np.full((N_JOINTS, 3), np.nan)
        positions[LOWER.joint_indices] = joints
        states = np.zeros(N_JOINTS, dtype=np.int8)
        states[LOWER.joint_indices] = TrackingState.TRACKED
        if k == fold_at:
            x = np.array(f.ukf.x)
            x[LOWER.angle_idx[DOF["knee_left_flexion"]]] = np.radians(150.0)
            x[LOWER.angle_idx[DOF["hip_left_flexion"]]] = np.radians(130.0)
            f._restore(x, np.array(f.ukf.P))
        out += f.push(k * FRAME_PERIOD_S, positions, states)
    return f, out


def test_a_folded_leg_on_joints_that_agree_with_it_is_re_anchored():
    standing = forward_kinematics(LOWER, _state(), chain_directions("lower"))
    f, out = _run([standing] * 90, fold_at=60)
    assert f.counters.reanchors == 1
    knee = np.degrees([r.angles_rad[DOF["knee_left_flexion"]] for r in out])
    leg = [
        np.abs(r.positions_m[[J["knee_left"], J["ankle_left"]]] - standing[[J["knee_left"], J["ankle_left"]]]).max()
        for r in out
    ]
    back = 60 + load_profile("2MS").gate_max_frames  # the fold, then gate_max_frames lost: re-anchored at the last
    assert knee[back - 1] < 5.0 and max(leg[back:]) < 0.02
    assert knee[back - 2] > 45.0  # still lost the frame before


def test_a_leg_swap_is_not_followed():
    # One leg raised (left knee and hip at 90 deg): the Kinect exchanges the legs for 10 frames. The
    # exchanged joints agree with the lengths (both legs have the same), but they lie on the other leg's
    # state: a swap, not a lost leg.
    raised = forward_kinematics(LOWER, _state(hip_left_flexion=90, knee_left_flexion=90), chain_directions("lower"))
    swapped = raised.copy()
    for j in ("knee", "ankle", "foot"):
        swapped[[J[f"{j}_left"], J[f"{j}_right"]]] = raised[[J[f"{j}_right"], J[f"{j}_left"]]]
    f, out = _run([raised] * 60 + [swapped] * 10 + [raised] * 20)
    assert f.counters.reanchors == 0


def test_a_leg_that_jumps_stretches_its_thigh_and_is_not_followed():
    standing = forward_kinematics(LOWER, _state(), chain_directions("lower"))
    jumped = standing.copy()
    jumped[[J["knee_left"], J["ankle_left"], J["foot_left"]]] += np.array([0.0, 0.0, -0.25])  # towards the sensor
    f, out = _run([standing] * 60 + [jumped] * 10 + [standing] * 20)
    assert f.counters.reanchors == 0
