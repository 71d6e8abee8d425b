"""Profiles: the paper's Tables 1-3, read from config/profiles.yaml, and their validation."""

import copy

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from kinect_ukf_ros.config import load_limits, load_profile, load_profiles
from kinect_ukf_ros.core.chains import CHAINS
from kinect_ukf_ros.core.errors import ProfileError
from kinect_ukf_ros.core.profiles import EXERCISES, profile_from_dict

LIMITS = load_limits()

# Transcribed independently from Appendix A.4 of the paper (per frame).
TABLE_1_R = {"2MS": 1e-4, "30SCS": 1e-4, "8FUAG": 1e-3, "US": 1e-4}
TABLE_2_LOWER = {  # variable: (2MS, 30SCS, 8FUAG, US)
    "root_position": (1e-6, 1e-6, 1e-6, 1e-8),
    "root_velocity": (1e-4, 1e-3, 1e-2, 1e-6),
    "root_angle": (1e-6, 1e-6, 1e-6, 1e-8),
    "root_angular_velocity": (1e-4, 1e-3, 1e-2, 1e-6),
    "hip_angle": (1e-6, 1e-6, 1e-6, 1e-8),
    "hip_angular_velocity": (1e-1, 1e-3, 1e-3, 1e-6),
    "knee_angle": (1e-6, 1e-6, 1e-6, 1e-8),
    "knee_angular_velocity": (1e-1, 1e-2, 1e-1, 1e-5),
    "ankle_angle": (1e-6, 1e-6, 1e-6, 1e-8),
    "ankle_angular_velocity": (1e-4, 1e-4, 1e-1, 1e-5),
    "link_length": (1e-9, 1e-9, 1e-9, 1e-11),
}
TABLE_3_UPPER = {
    "root_position": (1e-8, 1e-7, 1e-7, 1e-8),
    "root_velocity": (1e-6, 1e-4, 1e-3, 1e-6),
    "root_angle": (1e-8, 1e-7, 1e-7, 1e-8),
    "root_angular_velocity": (1e-6, 1e-5, 1e-3, 1e-6),
    "spine_angle": (1e-8, 1e-7, 1e-7, 1e-8),
    "spine_angular_velocity": (1e-6, 1e-5, 1e-4, 1e-6),
    "neck_angle": (1e-8, 1e-7, 1e-7, 1e-8),
    "neck_angular_velocity": (1e-6, 1e-5, 1e-4, 1e-6),
    "shoulder_center_angle": (1e-8, 1e-7, 1e-7, 1e-8),
    "shoulder_center_angular_velocity": (1e-6, 1e-5, 1e-4, 1e-6),
    "shoulder_angle": (1e-8, 1e-7, 1e-7, 1e-8),
    "shoulder_angular_velocity": (1e-5, 1e-5, 1e-4, 1e-5),
    "elbow_angle": (1e-8, 1e-7, 1e-7, 1e-8),
    "elbow_angular_velocity": (1e-5, 1e-4, 1e-4, 1e-4),
    "link_length": (1e-11, 1e-10, 1e-10, 1e-11),
}


@pytest.mark.parametrize("col, exercise", list(enumerate(EXERCISES)))
def test_profiles_equal_the_papers_tables(col, exercise):
    p = load_profile(exercise)
    assert p.observation_variance_m2 == TABLE_1_R[exercise]
    assert p.initial_posture == ("standing" if exercise in ("2MS", "US") else "seated")
    assert p.calibration_frames == 30
    for key, values in TABLE_2_LOWER.items():
        assert p.variances["lower"][key] == values[col], key
    for key, values in TABLE_3_UPPER.items():
        assert p.variances["upper"][key] == values[col], key
    assert set(p.variances["lower"]) == set(TABLE_2_LOWER)
    assert set(p.variances["upper"]) == set(TABLE_3_UPPER)


@pytest.mark.parametrize("units, to_si", [("per_frame", 900.0), ("per_second", 1.0)])
def test_process_variance_maps_groups_onto_the_state(units, to_si):
    # Velocity variances tabled per frame ((rad/frame)^2) become (rad/s)^2 times 30^2.
    d = copy.deepcopy(load_profiles()["2MS"])
    d["velocity_units"] = units
    lower = CHAINS["lower"]
    q = dict(zip(lower.state_names, profile_from_dict("2MS", d).process_variance(lower)))
    assert q["root_x"] == 1e-6 and q["root_vz"] == pytest.approx(1e-4 * to_si, rel=1e-12)
    assert q["pelvis_rotation"] == 1e-6 and q["pelvis_rotation_vel"] == pytest.approx(1e-4 * to_si, rel=1e-12)
    assert q["hip_left_abduction_vel"] == pytest.approx(1e-1 * to_si, rel=1e-12)
    assert q["knee_right_flexion_vel"] == pytest.approx(1e-1 * to_si, rel=1e-12)
    assert q["ankle_left_rotation_vel"] == pytest.approx(1e-4 * to_si, rel=1e-12)
    assert q["length_hip_left_knee_left"] == 1e-9 and q["ankle_right_flexion"] == 1e-6
    d = copy.deepcopy(load_profiles()["US"])
    d["velocity_units"] = units
    upper = CHAINS["upper"]
    q = dict(zip(upper.state_names, profile_from_dict("US", d).process_variance(upper)))
    assert q["elbow_left_flexion_vel"] == pytest.approx(1e-4 * to_si, rel=1e-12)
    assert q["shoulder_right_rotation_vel"] == pytest.approx(1e-5 * to_si, rel=1e-12)
    assert q["sternoclavicular_left_abduction_vel"] == pytest.approx(1e-6 * to_si, rel=1e-12)
    assert q["neck_rotation"] == 1e-8 and q["length_neck_head"] == 1e-11


def test_tables_are_read_per_frame_by_default():
    assert all(load_profile(e).velocity_units == "per_frame" for e in EXERCISES)


def test_profiles_are_plain_dicts_that_round_trip():
    profiles = load_profiles()
    assert set(EXERCISES) <= set(profiles)
    for name, d in profiles.items():
        assert isinstance(d, dict)
        again = profile_from_dict(name, load_profile(name).to_dict())
        assert again == load_profile(name)


def test_unknown_exercise_names_the_choices():
    with pytest.raises(ProfileError, match=r"unknown exercise 'XYZ': expected one of 2MS, 30SCS, 8FUAG, US"):
        load_profile("XYZ")


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda d: d["lower"].pop("knee_angle"), "missing lower.knee_angle"),
        (lambda d: d["upper"].__setitem__("elbow_angle", -1.0), "upper.elbow_angle must be a positive finite number"),
        (lambda d: d["upper"].__setitem__("elbow_angle", "big"), "upper.elbow_angle must be a number"),
        (lambda d: d["lower"].__setitem__("tail_angle", 1.0), "unknown lower key 'tail_angle'"),
        (lambda d: d.__setitem__("initial_posture", "lying"), "initial_posture must be one of"),
        (lambda d: d.__setitem__("calibration_frames", 0), "calibration_frames must be a positive integer"),
        (
            lambda d: d.__setitem__("observation_variance_m2", float("nan")),
            "observation_variance_m2 must be a positive",
        ),
        (lambda d: d.pop("upper"), "missing the 'upper' variances"),
        (lambda d: d.__setitem__("velocity_units", "per_hour"), "velocity_units must be one of"),
    ],
)
def test_malformed_profiles_are_rejected_with_the_reason(mutate, message):
    d = copy.deepcopy(load_profiles()["2MS"])
    mutate(d)
    with pytest.raises(ProfileError, match=message):
        profile_from_dict("site", d)


def test_a_site_profile_in_yaml_loads_without_code(tmp_path):
    import yaml

    d = copy.deepcopy(load_profiles()["US"])
    d["lower"]["knee_angular_velocity"] = 3e-3
    path = tmp_path / "profiles.yaml"
    path.write_text(yaml.safe_dump({"profiles": {"SQUAT": d}}))
    p = load_profile("SQUAT", path)
    assert p.variances["lower"]["knee_angular_velocity"] == 3e-3


def test_the_core_resolves_names_only_from_a_table_it_is_given():
    from kinect_ukf_ros.core.profiles import get_profile

    assert get_profile("US", load_profiles()) == load_profile("US")
    with pytest.raises(TypeError, match="config.load_profile"):
        get_profile("US")


def test_broken_yaml_is_one_clear_error(tmp_path):
    path = tmp_path / "profiles.yaml"
    path.write_text("profiles: [unclosed\n")
    with pytest.raises(ProfileError, match=r"profiles.yaml: not valid YAML"):
        load_profiles(path)


def test_joint_variance_scale_multiplies_r_per_kind_of_joint():
    p = load_profile("2MS")
    scale = dict(zip(CHAINS["lower"].joint_names, p.observation_scale(CHAINS["lower"])))
    assert scale["ankle_left"] == scale["foot_right"] == 10.0
    assert scale["knee_left"] == scale["hip_right"] == scale["spine_base"] == 1.0
    assert (load_profile("8FUAG").observation_scale(CHAINS["lower"]) == 1.0).all()  # its R is already 1e-3
    assert (p.observation_scale(CHAINS["upper"]) == 1.0).all()


def test_a_huge_joint_variance_scale_is_the_same_as_not_tracking_the_joint():
    import numpy as np

    from kinect_ukf_ros.core.chain_filter import filter_chain
    from kinect_ukf_ros.core.skeleton import JOINT_INDEX
    from kinect_ukf_ros.evaluation.synthetic import sinusoidal_recording

    rec = sinusoidal_recording(3.0, seed=5, noise_m=0.01)
    d = load_profile("30SCS").to_dict() | {"joint_variance_scale": {"foot": 1e12}}
    big = filter_chain("lower", load_profile(d), rec.times_s, rec.positions_m, rec.states, gating=False, limits=LIMITS)
    states = rec.states.copy()
    states[:, [JOINT_INDEX["foot_left"], JOINT_INDEX["foot_right"]]] = 0
    d["joint_variance_scale"] = {}
    gone = filter_chain("lower", load_profile(d), rec.times_s, rec.positions_m, states, gating=False, limits=LIMITS)
    # Every joint but the feet (whose own link lengths the two calibrations set differently).
    others = [i for i, j in enumerate(CHAINS["lower"].joint_names) if not j.startswith("foot")]
    a = np.stack([r.positions_m for r in big])[:, others]
    b = np.stack([r.positions_m for r in gone])[:, others]
    assert np.abs(a - b).max() < 1e-6


@pytest.mark.parametrize(
    "scale, message",
    [
        ({"toe": 3.0}, "unknown joint kind 'toe'"),
        ({"ankle": -1.0}, "joint_variance_scale.ankle must be a positive"),
        ([1, 2], "joint_variance_scale must be a mapping"),
    ],
)
def test_bad_joint_variance_scales_are_named(scale, message):
    d = copy.deepcopy(load_profiles()["2MS"]) | {"joint_variance_scale": scale}
    with pytest.raises(ProfileError, match=message):
        profile_from_dict("2MS", d)


@settings(max_examples=60, deadline=None)
@given(
    key=st.sampled_from(["calibration_frames", "divergence_frames", "gate_max_frames"]),
    value=st.one_of(
        st.sampled_from([float("nan"), float("inf"), -float("inf"), 1e300, -1, 0, 2.5, True, "3", None, [3], 10**30]),
        st.floats(allow_nan=True, allow_infinity=True),
        st.integers(-(10**40), 10**40),
    ),
)
def test_frame_counts_are_validated_never_raise_anything_else(key, value):
    """Any value of a frame-count key is taken (a whole number 1-108000) or refused with ProfileError."""
    from kinect_ukf_ros.config import load_profiles
    from kinect_ukf_ros.core.errors import ProfileError
    from kinect_ukf_ros.core.profiles import MAX_FRAME_COUNT, profile_from_dict

    d = dict(load_profiles()["US"])
    d[key] = value
    ok = (
        not isinstance(value, bool)
        and isinstance(value, (int, float))
        and value == value
        and abs(value) != float("inf")
        and float(value).is_integer()
        and 1 <= value <= MAX_FRAME_COUNT
    )
    try:
        profile = profile_from_dict("US", d)
    except ProfileError as exc:
        assert not ok and key in str(exc)
    else:
        assert ok and getattr(profile, key) == int(value)


@pytest.mark.parametrize("chain", ["lower", "upper"])
def test_the_process_covariance_function_is_process_covariance_bit_for_bit(chain):
    """``ProcessCovariance`` (what the chain filter builds Q with each frame) gives the bytes of
    ``process_covariance`` at every elapsed time: none, under a frame, one, jittered, long, absurd."""
    from kinect_ukf_ros.core.chains import get_chain
    from kinect_ukf_ros.core.profiles import ProcessCovariance, chain_value_velocity_idx, process_covariance

    c = get_chain(chain)
    q = load_profile("US").process_variance(c)
    pairs = chain_value_velocity_idx(c)
    f = ProcessCovariance(q, pairs)
    rng = np.random.default_rng(3)
    dts = [0.0, -1.0, 1e-9, 0.01, 1 / 30, 1 / 30 + 1e-12, 0.0334, 0.1, 2.5, 1e5, 1e12, float("inf"), float("nan")]
    dts += list(rng.uniform(0.02, 0.05, 200)) + list(rng.exponential(1.0, 50))
    for dt in dts:
        a, b = f(dt), process_covariance(q, pairs, dt)
        assert a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes(), dt
