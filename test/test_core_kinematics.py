"""Forward kinematics and the chains' layout: known answers and conventions."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from kinect_ukf_ros.core.chains import CHAINS, get_chain
from kinect_ukf_ros.core.kinematics import block_frames, forward_kinematics, matrix_from_euler_xzy
from kinect_ukf_ros.core.skeleton import JOINT_NAMES
from kinect_ukf_ros.evaluation.synthetic import chain_directions


def test_euler_xzy_matches_scipy_intrinsic_sequence():
    rng = np.random.default_rng(0)
    angles = rng.uniform(-np.pi, np.pi, (50, 3))
    ours = matrix_from_euler_xzy(angles[:, 0], angles[:, 1], angles[:, 2])
    ref = Rotation.from_euler("XZY", angles).as_matrix()
    np.testing.assert_allclose(ours, ref, atol=1e-14)


def test_state_layout_follows_the_appendix():
    lower, upper = CHAINS["lower"], CHAINS["upper"]
    # 12 root states + 2 * (3 hip + 1 knee + 2 ankle) * 2 + 8 lengths
    assert lower.n == 44 and lower.n_obs == 9
    # 12 root + (3 spine + 2 * (3 + 3 + 1) + 3 + 3) * 2 + 10 lengths
    assert upper.n == 68 and upper.n_obs == 11
    assert lower.state_names[:12] == (
        "root_x",
        "root_y",
        "root_z",
        "root_vx",
        "root_vy",
        "root_vz",
        "pelvis_flexion",
        "pelvis_abduction",
        "pelvis_rotation",
        "pelvis_flexion_vel",
        "pelvis_abduction_vel",
        "pelvis_rotation_vel",
    )
    assert lower.state_names[12:18] == (
        "hip_right_flexion",
        "hip_right_abduction",
        "hip_right_rotation",
        "hip_right_flexion_vel",
        "hip_right_abduction_vel",
        "hip_right_rotation_vel",
    )
    assert lower.state_names[18:20] == ("knee_right_flexion", "knee_right_flexion_vel")
    assert lower.state_names[-8:] == (
        "length_spine_base_hip_right",
        "length_hip_right_knee_right",
        "length_knee_right_ankle_right",
        "length_ankle_right_foot_right",
        "length_spine_base_hip_left",
        "length_hip_left_knee_left",
        "length_knee_left_ankle_left",
        "length_ankle_left_foot_left",
    )
    assert lower.joint_names == (
        "spine_base",
        "hip_left",
        "knee_left",
        "ankle_left",
        "foot_left",
        "hip_right",
        "knee_right",
        "ankle_right",
        "foot_right",
    )
    assert upper.joint_names == (
        "spine_base",
        "spine_mid",
        "spine_shoulder",
        "neck",
        "head",
        "shoulder_left",
        "elbow_left",
        "wrist_left",
        "shoulder_right",
        "elbow_right",
        "wrist_right",
    )
    assert [b.name for b in upper.blocks] == [
        "spine_base",
        "spine_mid",
        "sternoclavicular_left",
        "shoulder_left",
        "elbow_left",
        "sternoclavicular_right",
        "shoulder_right",
        "elbow_right",
        "spine_shoulder",
        "neck",
    ]
    for chain in CHAINS.values():
        assert set(chain.joint_names) <= set(JOINT_NAMES)
        assert len(set(chain.state_names)) == chain.n
        for dof in chain.dof_names:
            assert dof.rsplit("_", 1)[1] in ("flexion", "abduction", "rotation")


def test_get_chain_rejects_unknown_names():
    with pytest.raises(ValueError, match="unknown chain"):
        get_chain("middle")


@pytest.mark.parametrize("name", ["lower", "upper"])
def test_zero_angles_give_the_straight_posture(name):
    chain = CHAINS[name]
    d = chain_directions(name)
    lengths = np.linspace(0.1, 0.5, len(chain.links))
    root = np.array([0.2, -0.3, 2.5])
    x = chain.make_state(root, np.zeros(3), np.zeros(len(chain.dof_names)), np.zeros(len(chain.dof_names)), lengths)
    p = dict(zip(chain.joint_names, forward_kinematics(chain, x, d)))
    L = dict(zip(chain.link_names, lengths))
    np.testing.assert_allclose(p["spine_base"], root)
    down, up = np.array([0, -1.0, 0]), np.array([0, 1.0, 0])
    if name == "lower":
        for side in ("left", "right"):
            hip = root + d[chain.link_names.index(f"length_spine_base_hip_{side}")] * L[f"length_spine_base_hip_{side}"]
            np.testing.assert_allclose(p[f"hip_{side}"], hip, atol=1e-15)
            knee = hip + down * L[f"length_hip_{side}_knee_{side}"]
            ankle = knee + down * L[f"length_knee_{side}_ankle_{side}"]
            foot = ankle + np.array([0, 0, -1.0]) * L[f"length_ankle_{side}_foot_{side}"]
            np.testing.assert_allclose(p[f"knee_{side}"], knee, atol=1e-15)
            np.testing.assert_allclose(p[f"ankle_{side}"], ankle, atol=1e-15)
            np.testing.assert_allclose(p[f"foot_{side}"], foot, atol=1e-15)
    else:
        mid = root + up * L["length_spine_base_spine_mid"]
        sh = mid + up * L["length_spine_mid_spine_shoulder"]
        neck = sh + up * L["length_spine_shoulder_neck"]
        head = neck + up * L["length_neck_head"]
        for j, v in (("spine_mid", mid), ("spine_shoulder", sh), ("neck", neck), ("head", head)):
            np.testing.assert_allclose(p[j], v, atol=1e-15)
        for side, sign in (("left", -1.0), ("right", 1.0)):
            s = sh + np.array([sign, 0, 0]) * L[f"length_spine_shoulder_shoulder_{side}"]
            e = s + down * L[f"length_shoulder_{side}_elbow_{side}"]
            w = e + down * L[f"length_elbow_{side}_wrist_{side}"]
            np.testing.assert_allclose(p[f"shoulder_{side}"], s, atol=1e-15)
            np.testing.assert_allclose(p[f"elbow_{side}"], e, atol=1e-15)
            np.testing.assert_allclose(p[f"wrist_{side}"], w, atol=1e-15)


def _pose(chain, **angles_deg):
    a = np.zeros(len(chain.dof_names))
    for k, v in angles_deg.items():
        a[chain.dof_names.index(k)] = np.radians(v)
    x = chain.make_state([0, 0, 2.0], np.zeros(3), a, np.zeros_like(a), np.full(len(chain.links), 0.3))
    return dict(zip(chain.joint_names, forward_kinematics(chain, x, chain_directions(chain.name))))


def test_anatomical_signs_read_positively():
    lower, upper = CHAINS["lower"], CHAINS["upper"]
    # Hip flexion brings the knee forward (towards the sensor, -z); knee flexion takes the ankle back.
    p = _pose(lower, hip_right_flexion=90)
    assert p["knee_right"][2] < p["hip_right"][2] - 0.29
    p = _pose(lower, knee_left_flexion=90)
    assert p["ankle_left"][2] > p["knee_left"][2] + 0.29
    # Abduction takes each limb outward: right to +x, left to -x.
    assert _pose(lower, hip_right_abduction=30)["knee_right"][0] > _pose(lower)["knee_right"][0]
    assert _pose(lower, hip_left_abduction=30)["knee_left"][0] < _pose(lower)["knee_left"][0]
    # Dorsiflexion lifts the toes.
    assert _pose(lower, ankle_right_flexion=20)["foot_right"][1] > _pose(lower)["foot_right"][1]
    # Elbow flexion brings the wrist forward; shoulder flexion too; spine flexion bends forward.
    p = _pose(upper, elbow_left_flexion=90)
    assert p["wrist_left"][2] < p["elbow_left"][2] - 0.29
    assert _pose(upper, shoulder_right_flexion=90)["elbow_right"][2] < 2.0 - 0.29
    assert _pose(upper, spine_mid_flexion=30)["head"][2] < 2.0
    # Internal rotation of the right hip with the knee bent swings the ankle outward (+x).
    bent = _pose(lower, knee_right_flexion=90, hip_right_rotation=30)
    assert bent["ankle_right"][0] > _pose(lower, knee_right_flexion=90)["ankle_right"][0]


def test_forward_kinematics_is_batched():
    chain = CHAINS["upper"]
    rng = np.random.default_rng(1)
    X = rng.normal(0, 0.5, (4, 7, chain.n))
    X[..., chain.length_idx] = np.abs(X[..., chain.length_idx])
    d = chain_directions("upper")
    batched = forward_kinematics(chain, X, d)
    assert batched.shape == (4, 7, chain.n_obs, 3)
    one = np.array([[forward_kinematics(chain, x, d) for x in row] for row in X])
    # The same arithmetic, but numpy may order a stack of 3x3 products' sums differently
    # from a single product's: equal to the last bit or two (a few 1e-16 m).
    np.testing.assert_allclose(batched, one, rtol=0, atol=4e-15)


@pytest.mark.parametrize("name", ["lower", "upper"])
def test_link_lengths_are_kept_by_any_angles(name):
    chain = CHAINS[name]
    rng = np.random.default_rng(2)
    X = rng.normal(0, 1.0, (100, chain.n))
    lengths = rng.uniform(0.05, 0.5, len(chain.links))
    X[:, chain.length_idx] = lengths
    p = forward_kinematics(chain, X, chain_directions(name))
    seg = np.linalg.norm(p[:, chain.link_child_obs] - p[:, chain.link_parent_obs], axis=2)
    np.testing.assert_allclose(seg, np.broadcast_to(lengths, seg.shape), rtol=1e-12)


def test_block_frames_are_rotations():
    chain = CHAINS["upper"]
    X = np.random.default_rng(3).normal(0, 1.0, (20, chain.n))
    F = block_frames(chain, X)
    np.testing.assert_allclose(F @ np.swapaxes(F, -1, -2), np.broadcast_to(np.eye(3), F.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(F), 1.0, atol=1e-12)
