"""Observation noise learned from recordings: the estimator's arithmetic, the profile it writes, and
recovery of a known noise level from simulated recordings."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from kinect_ukf_ros.config import load_limits, load_profile
from kinect_ukf_ros.core.profiles import profile_from_dict
from kinect_ukf_ros.evaluation.tuning import MIN_SAMPLES, Samples, estimate, profile_with, q_scale_from_nis, tune


def test_estimate_means_fallbacks_and_inferred_scale():
    p = load_profile("30SCS")
    s = Samples()
    s.tracked = {"knee": [4e-4, 2e-4] * MIN_SAMPLES, "wrist": [1e-4] * (MIN_SAMPLES - 1)}
    s.inferred = {"knee": [9e-4] * MIN_SAMPLES}
    s.nis, s.dof = {"lower": 30.0, "upper": 0.0}, {"lower": 15, "upper": 0}
    e = estimate(s, p)
    assert e["variance_m2"]["knee"] == pytest.approx(3e-4)
    # too few wrist samples: the profile's own R for wrists
    assert e["variance_m2"]["wrist"] == pytest.approx(
        p.observation_variance_m2 * p.joint_variance_scale.get("wrist", 1)
    )
    assert e["inferred_variance_scale"] == pytest.approx(3.0)
    assert e["nis_per_dof"]["lower"] == 2.0 and np.isnan(e["nis_per_dof"]["upper"])


def test_profile_with_writes_the_variances_it_was_given():
    p = load_profile("30SCS")
    var = {"knee": 4e-5, "ankle": 4e-4, "wrist": 1e-4}
    d = profile_with(p, var, 2.5, q_scale={"lower": 0.5})
    q = profile_from_dict("30SCS", d)
    for kind, v in var.items():
        assert q.observation_variance_m2 * q.joint_variance_scale[kind] == pytest.approx(v, rel=1e-3)
    assert q.inferred_variance_scale == 2.5
    assert q.variances["lower"]["knee_angle"] == pytest.approx(0.5 * p.variances["lower"]["knee_angle"], rel=1e-3)
    assert q.variances["upper"] == p.variances["upper"]
    assert q_scale_from_nis(1.3) == 1.0 and q_scale_from_nis(0.25) == 0.25
    # EM's velocity variances replace the named keys (4 significant digits), the rest stay
    d = profile_with(p, var, 2.5, process_variance={"lower": {"knee_angular_velocity": 3.14159e-4}})
    q = profile_from_dict("30SCS", d)
    assert q.variances["lower"]["knee_angular_velocity"] == 3.142e-4
    assert {k: v for k, v in q.variances["lower"].items() if k != "knee_angular_velocity"} == {
        k: v for k, v in p.variances["lower"].items() if k != "knee_angular_velocity"
    }


def test_tune_recovers_a_known_noise_level():
    """A simulated chair stand whose only corruption is white noise, 8 mm SD per coordinate at every joint
    and 25 mm at the ankles and feet: the tuned SDs of the ankles and feet come out within 20 % of 25 mm,
    the arm joints' within 25 % of 8 mm, and every ankle or foot above twice every knee, hip and arm joint."""
    from kinect_ukf_ros.evaluation.corruption import JITTER_SD_MM, CorruptionConfig
    from kinect_ukf_ros.evaluation.simulate import simulate

    sd = {k: (25.0 if ("ankle" in k or "foot" in k) else 8.0) for k in JITTER_SD_MM}
    cfg = replace(CorruptionConfig.clean(), jitter=True, jitter_sd_mm=sd)
    o = simulate("30SCS", 20.0, 1, cfg).observed
    tuned, history = tune(
        [(o.times_s, o.positions_m, o.states)], load_profile("30SCS"), iterations=1, limits=load_limits()
    )
    prof = profile_from_dict("30SCS", tuned)
    sd_mm = {k: 1000 * np.sqrt(prof.observation_variance_m2 * s) for k, s in prof.joint_variance_scale.items()}
    for kind in ("ankle", "foot"):
        assert sd_mm[kind] == pytest.approx(25.0, rel=0.2)
    for kind in ("shoulder", "elbow", "wrist"):
        assert sd_mm[kind] == pytest.approx(8.0, rel=0.25)
    assert min(sd_mm["ankle"], sd_mm["foot"]) > 2 * max(sd_mm[k] for k in ("knee", "hip", "shoulder", "elbow", "wrist"))
    assert len(history) == 2


def test_tune_command_writes_a_profiles_file_that_filter_and_evaluate_take(tmp_path, capsys):
    """tune writes a complete profiles file (every profile, the tuned one under its exercise's name);
    load_profiles (what the filter node's profiles_file parameter calls) validates it, and filter and
    evaluate --recordings run with it and give other numbers than with the paper's profile."""
    import yaml
    from test_eval_real import write_kimore

    from kinect_ukf_ros.cli import main
    from kinect_ukf_ros.config import load_profiles
    from kinect_ukf_ros.core.profiles import EXERCISES

    write_kimore(tmp_path / "rec" / "Raw", seconds=5.0)
    out = tmp_path / "site.yaml"
    assert main(["tune", str(tmp_path / "rec"), "--exercise", "30SCS", "-o", str(out), "--iterations", "1"]) == 0
    text = out.read_text()
    assert text.startswith("# Written by kinect-ukf tune --exercise 30SCS from 1 recordings")
    table = load_profiles(out)
    assert set(EXERCISES) <= set(table)
    assert table["30SCS"] == yaml.safe_load(text)["profiles"]["30SCS"]
    assert table["2MS"] == load_profiles()["2MS"]
    assert table["30SCS"]["joint_variance_scale"] != load_profiles()["30SCS"].get("joint_variance_scale")
    capsys.readouterr()
    rec = tmp_path / "rec" / "Raw" / "JointPosition1.csv"
    assert (
        main(["filter", str(rec), "--exercise", "30SCS", "--profiles-file", str(out), "-o", str(tmp_path / "a.csv")])
        == 0
    )
    assert main(["filter", str(rec), "--exercise", "30SCS", "-o", str(tmp_path / "b.csv")]) == 0
    assert (tmp_path / "a.csv").read_text() != (tmp_path / "b.csv").read_text()
    capsys.readouterr()
    assert (
        main(["evaluate", "--recordings", str(rec), "--exercise", "30SCS", "--profiles-file", str(out), "--json"]) == 0
    )
    assert json.loads(capsys.readouterr().out)["summary"]["recordings"] == 1
    bad = tmp_path / "bad.yaml"
    bad.write_text("profiles: {30SCS: {initial_posture: lying}}\n")
    assert (
        main(["filter", str(rec), "--exercise", "30SCS", "--profiles-file", str(bad), "-o", str(tmp_path / "c.csv")])
        == 2
    )
    assert "initial_posture" in capsys.readouterr().err
    # The simulated tables take the file too: its tuned 30SCS gives other UKF figures than the shipped one.
    sim = ["evaluate", "--exercise", "30SCS", "--seeds", "1", "--seconds", "4", "--json"]
    assert main(sim + ["--profiles-file", str(out)]) == 0
    tuned = json.loads(capsys.readouterr().out)["30SCS"]["ukf"]
    assert main(sim) == 0
    shipped = json.loads(capsys.readouterr().out)["30SCS"]["ukf"]
    assert tuned["rmse_mm"] != shipped["rmse_mm"]
    assert main(sim + ["--profiles-file", str(bad)]) == 2
    assert "initial_posture" in capsys.readouterr().err


def test_em_recovers_a_known_velocity_variance():
    """A standing lower body whose knees, hips and ankles follow random accelerations (per-frame
    velocity changes of variance 3e-4, 1e-4 and 3e-5 (rad/frame)^2, a weak spring to the posture),
    20 s, white noise of 5 mm SD on every joint: tuned from the 2MS tables (knee and hip 0.1, about 270
    and 800 times too loose) with the EM Q (5 passes, step 2), the knee's and the hip's velocity
    variances come out within 15 % of the truth's realised mean squared velocity change, the ankle's
    within a factor 2 (it converges slowest: its joints see it through the short foot link), and the
    angle variances the EM leaves as they were."""
    from kinect_ukf_ros.core.chains import CHAINS
    from kinect_ukf_ros.evaluation.synthetic import random_acceleration_recording

    qv = {"knee": 3e-4, "hip": 1e-4, "ankle": 3e-5}
    rec = random_acceleration_recording(20.0, 1, qv, 0.005)
    groups = np.array(CHAINS["lower"].dof_groups())
    dv = np.diff(rec.truth_angles_rad["lower"], 2, axis=0)  # rad/frame per frame
    realised = {g: float(np.mean(dv[:, groups == g] ** 2)) for g in qv}
    start = load_profile("2MS")
    tuned, history = tune(
        [(rec.times_s, rec.positions_m, rec.states)], start, iterations=5, limits=load_limits(), q="em"
    )
    q = profile_from_dict("2MS", tuned).variances["lower"]
    assert q["knee_angular_velocity"] == pytest.approx(realised["knee"], rel=0.15)
    assert q["hip_angular_velocity"] == pytest.approx(realised["hip"], rel=0.15)
    assert realised["ankle"] / 2 < q["ankle_angular_velocity"] < 2 * realised["ankle"]
    for key in ("knee_angle", "hip_angle", "root_position", "link_length"):
        assert q[key] == start.variances["lower"][key]
    assert history[0]["process_samples"]["lower"]["knee_angular_velocity"] > 2 * MIN_SAMPLES
    assert len(history) == 6


def test_the_angle_m_step_gives_back_the_tables_tiny_angle_variance():
    """Why the angle variances are kept: on the same recording the angle M-step returns the table's
    own 1e-6 rad^2 (to 1 %) whatever the motion, i.e. the data do not move it."""
    from kinect_ukf_ros.evaluation.synthetic import random_acceleration_recording
    from kinect_ukf_ros.evaluation.tuning import recording_samples

    rec = random_acceleration_recording(10.0, 2, {"knee": 3e-4, "hip": 1e-4}, 0.005)
    p = load_profile("2MS")
    est = estimate(recording_samples(p, rec.times_s, rec.positions_m, rec.states, load_limits(), em=True), p)
    for key in ("knee_angle", "hip_angle"):
        assert est["angle_variance"]["lower"][key] == pytest.approx(p.variances["lower"][key], rel=0.01)


def test_tune_command_q_em_writes_velocity_variances_and_q_none_keeps_the_tables(tmp_path):
    """``tune --q em`` writes EM's velocity variances into the profile (and names them in
    the header) and leaves the angle variances as they were; ``--r keep`` beside it leaves R as it
    was; ``--q none`` and ``--no-q-scale`` keep the start's Q, key for key; ``--q none --r keep``
    (nothing to tune) is a user error."""
    from test_eval_real import write_kimore

    from kinect_ukf_ros.cli import main
    from kinect_ukf_ros.config import load_profiles

    write_kimore(tmp_path / "rec" / "Raw", seconds=10.0)
    paper = load_profiles()["30SCS"]
    runs = {}
    for name, extra in (
        ("em", ["--q", "em"]),
        ("keep", ["--q", "em", "--r", "keep"]),
        ("none", ["--q", "none"]),
        ("noscale", ["--no-q-scale"]),
    ):
        out = tmp_path / f"{name}.yaml"
        argv = ["tune", str(tmp_path / "rec"), "--exercise", "30SCS", "-o", str(out), "--iterations", "1"]
        assert main(argv + extra) == 0
        runs[name] = (out.read_text(), load_profiles(out)["30SCS"])
    text, em = runs["em"]
    assert "# Velocity variances by EM (per frame at 30 Hz" in text
    assert em["lower"]["knee_angular_velocity"] != paper["lower"]["knee_angular_velocity"]
    for chain in ("lower", "upper"):
        assert {k: v for k, v in em[chain].items() if not k.endswith("velocity")} == {
            k: v for k, v in paper[chain].items() if not k.endswith("velocity")
        }
    for name in ("none", "noscale"):
        text, prof = runs[name]
        assert "Velocity variances by EM" not in text
        assert (prof["lower"], prof["upper"]) == (paper["lower"], paper["upper"])
    text, keep = runs["keep"]
    assert "observation noise kept as it was (--r keep)" in text
    for key in ("observation_variance_m2", "joint_variance_scale", "inferred_variance_scale"):
        assert keep[key] == paper[key]
    assert keep["lower"]["knee_angular_velocity"] != paper["lower"]["knee_angular_velocity"]
    argv = ["tune", str(tmp_path / "rec"), "--exercise", "30SCS", "-o", str(tmp_path / "x.yaml")]
    assert main(argv + ["--q", "none", "--r", "keep"]) == 2
    assert not (tmp_path / "x.yaml").exists()
