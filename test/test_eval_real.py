"""The truth-free report on real recordings: known answers on made-up arrays, then the command."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from kinect_ukf_ros.cli import main
from kinect_ukf_ros.core.chain_filter import StepResult
from kinect_ukf_ros.core.skeleton import JOINT_INDEX, N_JOINTS
from kinect_ukf_ros.evaluation.metrics import LINKS
from kinect_ukf_ros.evaluation.real import checks, longest_run, recording_report, summarise

REPO = Path(__file__).resolve().parents[1]
KIMORE = REPO.parent / "shared" / "data" / "kimore-dev"


def test_longest_run():
    assert longest_run(np.array([0, 1, 1, 0, 1, 1, 1, 0, 1], bool)) == (3, 4)
    assert longest_run(np.zeros(5, bool)) == (0, -1)
    assert longest_run(np.ones(4, bool)) == (4, 0)


def step(chain: str, t: float, nis: float, n_obs: int, n_gated: int = 0, divergences: int = 0) -> StepResult:
    z = np.zeros(0)
    # A divergence restart is a re-initialisation too (ChainFilter counts it in both).
    return StepResult(
        chain,
        t,
        z,
        z,
        z,
        z,
        np.zeros(3),
        nis,
        n_obs,
        n_obs == 0,
        n_gated=n_gated,
        divergences=divergences,
        reinits=divergences,
    )


def skeleton_frames(n: int) -> np.ndarray:
    """A standing skeleton, the same every frame, joints spread 10 cm apart along x."""
    pos = np.zeros((n, N_JOINTS, 3))
    pos[:, :, 0] = 0.1 * np.arange(N_JOINTS)
    pos[:, :, 2] = 2.5
    return pos


def test_recording_report_known_answers():
    """60 frames at 30 Hz, the first 30 (1 s) skipped. Filtered: constant. Raw: the filtered skeleton
    with the left knee 5 mm off along y, alternately +-, so each link ending at it has a length SD
    of ~5 mm and every other link 0; in frames 40-51 the left ankle is 20 cm off (12 frames = 0.4 s)."""
    n = 60
    t = np.arange(n) / 30.0
    est = skeleton_frames(n)
    raw = est.copy()
    knee = JOINT_INDEX["knee_left"]
    raw[:, knee, 1] += 0.005 * (-1.0) ** np.arange(n)
    raw[40:52, JOINT_INDEX["ankle_left"], 1] += 0.20
    states = np.full((n, N_JOINTS), 2)
    states[:, JOINT_INDEX["hand_left"]] = 0
    steps = {
        "lower": [step("lower", ti, nis=27.0, n_obs=9) for ti in t],
        "upper": [
            step("upper", ti, nis=16.5, n_obs=11, n_gated=1 if i >= 45 else 0, divergences=i // 50)
            for i, ti in enumerate(t)
        ],
    }
    rep = recording_report(t, raw, states, t, est, steps)
    assert rep["frames"] == 30
    assert rep["length_sd_mm"] == pytest.approx(0.0, abs=1e-9)
    raw_sd = []
    for a, b in LINKS:
        lengths = np.linalg.norm(raw[30:, JOINT_INDEX[b]] - raw[30:, JOINT_INDEX[a]], axis=-1)
        raw_sd.append(1000 * lengths.std())
    assert rep["length_sd_raw_mm"] == pytest.approx(np.median(raw_sd))
    # distances: the knee 5 mm in every frame, the ankle 200 mm in 12, the others 0 (19 joints x 30 frames)
    d = np.zeros((30, 19))
    d[:, 0] = 5.0
    d[10:22, 1] = 200.0
    assert rep["dist_median_mm"] == pytest.approx(0.0, abs=1e-9)
    assert rep["dist_p90_mm"] == pytest.approx(np.percentile(d, 90), abs=1e-6)
    assert rep["dist_max_mm"] == pytest.approx(200.0)
    assert rep["longest_far_s"] == pytest.approx(12 / 30.0)
    assert rep["longest_far_joint"] == "ankle_left" and rep["longest_far_at_s"] == pytest.approx(40 / 30.0)
    assert rep["nis_per_dof_lower"] == pytest.approx(1.0) and rep["nis_per_dof_upper"] == pytest.approx(0.5)
    # 15 of the 30 scored upper frames gate 1 joint of 12 offered, the lower never: 15 / (30 * 9 + 30 * 11 + 15)
    assert rep["gated_fraction"] == pytest.approx(15 / (30 * 9 + 30 * 11 + 15))
    assert rep["restarts_upper"] == 1 and rep["restarts_lower"] == 0


def test_summary_and_checks():
    base = {
        "frames": 10,
        "length_sd_raw_mm": 20.0,
        "length_sd_mm": 0.8,
        "dist_median_mm": 15.0,
        "dist_p90_mm": 40.0,
        "dist_max_mm": 100.0,
        "longest_far_s": 0.1,
        "gated_fraction": 0.01,
        "nis_per_dof_lower": 1.0,
        "nis_per_dof_upper": 2.0,
        "restarts_lower": 0,
        "restarts_upper": 1,
    }
    reports = {
        "a": dict(base),
        "b": dict(base, length_sd_mm=1.4, dist_p90_mm=70.0, longest_far_s=0.5),
        "c": dict(base, length_sd_mm=0.9),
    }
    summary = summarise(list(reports.values()))
    assert summary["length_sd_mm"] == pytest.approx(0.9)
    assert summary["worst_dist_p90_mm"] == 70.0 and summary["restarts_upper"] == 3
    rows = {name.split(" <=")[0]: (ok, fig) for name, ok, fig in checks(reports, summary)}
    assert rows["median link-length SD"][0] is True
    assert rows["distance median"][0] is True
    assert rows["distance p90"] == (False, "2 of 3 recordings; worst 70.0 mm")
    assert rows["run > 15 cm"] == (False, "2 of 3 recordings; worst 0.50 s")


def write_kimore(folder: Path, seconds: float = 3.0, seed: int = 1) -> np.ndarray:
    """A simulated chair stand written as a KIMORE raw folder; returns its times (s)."""
    from kinect_ukf_ros.evaluation.simulate import simulate

    obs = simulate("30SCS", seconds, seed).observed
    folder.mkdir(parents=True)
    pos = np.nan_to_num(obs.positions_m)
    lines = [
        ",".join(f"{float(p[j, 0])!r},{float(p[j, 1])!r},{float(p[j, 2])!r},{int(s[j])}" for j in range(N_JOINTS)) + ","
        for p, s in zip(pos, obs.states)
    ]
    (folder / "JointPosition1.csv").write_text("\n\n" + "\n".join(lines) + "\n")
    ticks = np.round(obs.times_s * 1e7).astype(np.int64) + 10**10
    (folder / "TimeStamp1.csv").write_text("\n\n" + "\n".join(f"{t}," for t in ticks) + "\n")
    return (ticks - ticks[0]) * 1e-7


def test_evaluate_recordings_json_and_a_bad_recording(tmp_path, capsys):
    """Two readable recordings and one with a missing JointPosition file: the report covers the two,
    the third is one error line, and the exit status says something failed."""
    times = write_kimore(tmp_path / "a" / "Raw", seed=1)
    write_kimore(tmp_path / "b" / "Raw", seed=2)
    broken = tmp_path / "c" / "Raw"
    broken.mkdir(parents=True)
    (broken / "TimeStamp9.csv").write_text("1,\n")
    code = main(["evaluate", "--recordings", str(tmp_path), "--exercise", "30SCS", "--json"])
    out, err = capsys.readouterr()
    assert code == 1
    assert err.strip() == (
        f"kinect-ukf: error: {broken / 'JointPosition9.csv'}: no such file or folder: "
        "the KIMORE recording's TimeStamp9.csv is there without its joint positions"
    )
    data = json.loads(out)
    assert sorted(data["recordings"]) == ["a/Raw/JointPosition1.csv", "b/Raw/JointPosition1.csv"]
    rep = data["recordings"]["a/Raw/JointPosition1.csv"]
    assert rep["frames"] == np.sum(times >= times[0] + 1.0 - 1e-9)  # the first second skipped
    # the simulator's links breathe by centimetres; the filter holds them
    assert rep["length_sd_raw_mm"] > 5.0 and rep["length_sd_mm"] < rep["length_sd_raw_mm"] / 3
    assert data["summary"]["recordings"] == 2 and len(data["checks"]) == 4


def test_evaluate_recordings_needs_one_exercise(tmp_path, capsys):
    write_kimore(tmp_path / "Raw")
    assert main(["evaluate", "--recordings", str(tmp_path)]) == 2
    assert "give exactly one --exercise" in capsys.readouterr().err
    assert main(["evaluate", "--recordings", str(tmp_path / "none"), "--exercise", "30SCS"]) == 2
    assert "no such file or folder" in capsys.readouterr().err


@pytest.mark.skipif(not (KIMORE / "CG" / "Expert" / "E_ID2" / "Es5").is_dir(), reason="shared KIMORE data absent")
def test_evaluate_recordings_on_a_shared_kimore_squat(capsys):
    """A real squat (E_ID2, 11 s): raw links breathe by centimetres, the filter's hardly at all,
    and no lower-body restart."""
    code = main(
        ["evaluate", "--recordings", str(KIMORE / "CG" / "Expert" / "E_ID2" / "Es5"), "--exercise", "30SCS", "--json"]
    )
    assert code == 0
    rep = next(iter(json.loads(capsys.readouterr().out)["recordings"].values()))
    assert rep["length_sd_raw_mm"] > 5.0 and rep["length_sd_mm"] < 0.3 * rep["length_sd_raw_mm"]
    assert rep["dist_median_mm"] < 50.0
