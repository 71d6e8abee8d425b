"""Readers of KIMORE raw folders and UI-PRMD Kinect episodes: small files written here, then the shared data."""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import numpy as np
import pytest

from kinect_ukf_ros.cli import main
from kinect_ukf_ros.core.errors import UserError
from kinect_ukf_ros.core.skeleton import JOINT_INDEX, N_JOINTS
from kinect_ukf_ros.io import (
    FORMAT_KIMORE,
    FORMAT_KINECT_SDK,
    FORMAT_UIPRMD,
    detect_format,
    find_recordings,
    list_recordings,
    read_recording,
    uiprmd,
)
from kinect_ukf_ros.io.uiprmd import N_UIPRMD_JOINTS, read_episodes

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data"
KIMORE = SHARED / "kimore-dev"
UIPRMD = SHARED / "uiprmd-dev" / "Segmented Movements"


# ----------------------------------------------------------------------------- KIMORE files
def kimore_folder(
    tmp_path: Path, n: int = 5, stamp: str = "011214_104211", blank: int = 3, orientation: bool = True
) -> tuple[Path, np.ndarray, np.ndarray]:
    """A KIMORE raw folder: ``blank`` empty lines, then ``n`` frames; returns (folder, positions, states)."""
    rng = np.random.default_rng(1)
    pos = np.round(rng.uniform(-1, 1, (n, N_JOINTS, 3)) + [0, 0, 2.5], 6)
    states = rng.integers(1, 3, (n, N_JOINTS))
    states[:, 0] = 2
    head = "\n" * blank
    lines = [
        ",".join(
            f"{float(pos[i, j, 0])!r},{float(pos[i, j, 1])!r},{float(pos[i, j, 2])!r},{states[i, j]}"
            for j in range(N_JOINTS)
        )
        + ","
        for i in range(n)
    ]
    folder = tmp_path / "Raw"
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"JointPosition{stamp}.csv").write_text(head + "\n".join(lines) + "\n")
    ticks = 23248424127 + 333333 * np.arange(n)
    (folder / f"TimeStamp{stamp}.csv").write_text(head + "\n".join(f"{t}," for t in ticks) + "\n")
    if orientation:
        q = np.zeros((n, N_JOINTS, 4))
        q[:, :, 0] = 2.0  # w, not normalised: the reader normalises
        q[:, JOINT_INDEX["head"]] = 0.0  # a leaf joint: no orientation
        (folder / f"JointOrientation{stamp}.csv").write_text(
            head + "\n".join(",".join(map(str, row.ravel())) + "," for row in q) + "\n"
        )
    (folder / "Shortcut.lnk").write_bytes(b"\x00\x01binary")
    return folder, pos, states


def test_kimore_folder_and_position_file_read_the_same(tmp_path):
    folder, pos, states = kimore_folder(tmp_path)
    by_folder = read_recording(folder)
    by_file = read_recording(folder / "JointPosition011214_104211.csv")
    assert by_folder.format == by_file.format == FORMAT_KIMORE
    assert len(by_folder.frames) == 5
    t, p, s = by_file.main_participant()
    np.testing.assert_allclose(t, 333333 * np.arange(5) * 1e-7, atol=1e-9)
    np.testing.assert_array_equal(p, pos)
    np.testing.assert_array_equal(s, states)
    np.testing.assert_array_equal(by_folder.main_participant()[1], p)
    q = by_file.frames[0].bodies[0].orientations_wxyz
    np.testing.assert_allclose(q[JOINT_INDEX["spine_base"]], [1, 0, 0, 0])
    assert np.isnan(q[JOINT_INDEX["head"]]).all()


def test_kimore_without_orientation_file(tmp_path):
    folder, pos, _ = kimore_folder(tmp_path, orientation=False)
    rec = read_recording(folder)
    np.testing.assert_array_equal(rec.main_participant()[1], pos)
    assert np.isnan(rec.frames[0].bodies[0].orientations_wxyz).all()


def test_kimore_is_detected_apart_from_the_sdk_dump(tmp_path):
    folder, _, _ = kimore_folder(tmp_path)
    line = [ln for ln in (folder / "JointPosition011214_104211.csv").read_text().split("\n") if ln][0]
    assert detect_format("x", line) == FORMAT_KIMORE
    assert detect_format("x", "23248424127," + line) == FORMAT_KINECT_SDK


def error_of(path) -> str:
    with pytest.raises(UserError) as info:
        read_recording(path)
    message = str(info.value)
    assert "\n" not in message
    return message


def test_kimore_errors(tmp_path):
    folder, _, _ = kimore_folder(tmp_path)
    pos_file = folder / "JointPosition011214_104211.csv"
    time_file = folder / "TimeStamp011214_104211.csv"
    # frame counts differ: named in the partner file
    time_file.write_text(time_file.read_text().rsplit("\n", 2)[0] + "\n")
    assert error_of(pos_file) == f"{time_file}: 4 frames, but {pos_file.name} has 5"
    time_file.unlink()
    assert error_of(pos_file) == f"{pos_file}: no {time_file.name} beside it (the frame times)"
    # a state of 3 on the first data line (line 4, after 3 empty lines): the line names the joint
    folder, _, _ = kimore_folder(tmp_path / "b")
    pos_file = folder / "JointPosition011214_104211.csv"
    lines = pos_file.read_text().split("\n")
    fields = lines[3].split(",")
    fields[4 * JOINT_INDEX["knee_left"] + 3] = "3"
    lines[3] = ",".join(fields)
    pos_file.write_text("\n".join(lines))
    assert "line 4" in error_of(pos_file) and "knee_left" in error_of(pos_file)
    # time going backwards
    folder, _, _ = kimore_folder(tmp_path / "c")
    time_file = folder / "TimeStamp011214_104211.csv"
    time_file.write_text("\n\n\n1000,\n900,\n1100,\n1200,\n1300,\n")
    assert "line 5: time goes backwards" in error_of(folder)


def test_kimore_folder_with_two_recordings_or_a_missing_position_file(tmp_path):
    folder, _, _ = kimore_folder(tmp_path)
    kimore_folder(tmp_path, stamp="011214_104999")
    message = error_of(folder)
    assert message.startswith(f"{folder}: folder with 2 KIMORE recordings")
    (folder / "JointPosition011214_104999.csv").unlink()  # its TimeStamp file still names the recording
    assert error_of(folder).startswith(f"{folder}: folder with 2 KIMORE recordings")
    assert find_recordings([tmp_path]) == [
        folder / "JointPosition011214_104211.csv",
        folder / "JointPosition011214_104999.csv",
    ]
    with pytest.raises(UserError, match="JointPosition011214_104999.csv: no such file") as err:
        read_recording(folder / "JointPosition011214_104999.csv")
    # It says why the file was looked for: its partners are there.
    assert str(err.value).endswith(
        "the KIMORE recording's TimeStamp011214_104999.csv and JointOrientation011214_104999.csv "
        "are there without its joint positions"
    )
    # A folder run over it: that recording fails with the same line, the other is filtered.
    out = tmp_path / "out"
    assert main(["filter", str(folder), "--exercise", "30SCS", "-o", str(out)]) == 1
    manifest = json.loads((out / "kinect-ukf-manifest.json").read_text())
    failed = [e for e in manifest["files"] if e["status"] == "failed"]
    assert [e["error"] for e in failed] == [str(err.value)]


def test_a_folder_whose_recordings_lie_in_sub_folders_says_where(tmp_path):
    folder, _, _ = kimore_folder(tmp_path / "E_ID1" / "Es5" / "Raw")
    with pytest.raises(UserError) as err:
        list_recordings(tmp_path / "E_ID1")
    assert str(err.value).startswith(f"{tmp_path / 'E_ID1'}: folder with no recordings")
    assert f"1 of its sub-folders holds some (e.g. {folder})" in str(err.value)
    # Only the sub-folders --recursive would take: not a hidden one.
    kimore_folder(tmp_path / "E_ID2" / ".cache")
    with pytest.raises(UserError) as err:
        list_recordings(tmp_path / "E_ID2")
    assert str(err.value).endswith("folder with no recordings (no *.csv, *.skeleton, *.txt files)")


def test_find_recordings_skips_partners_and_outputs(tmp_path):
    folder, _, _ = kimore_folder(tmp_path / "a" / "Es5")
    other = tmp_path / "b"
    other.mkdir()
    (other / "take.csv").write_text("time\n")
    (other / "take_filtered.csv").write_text("time\n")
    (other / "notes.md").write_text("x")
    assert find_recordings([tmp_path]) == [folder / "JointPosition011214_104211.csv", other / "take.csv"]
    with pytest.raises(UserError, match="no such file or folder"):
        find_recordings([tmp_path / "nothing"])


# ----------------------------------------------------------------------------- UI-PRMD files
def write_episode(folder: Path, stem: str, offsets_cm: np.ndarray, angles_deg: np.ndarray, gz: bool = True) -> Path:
    for kind, values in (("Positions", offsets_cm), ("Angles", angles_deg)):
        d = folder / "Kinect" / kind
        d.mkdir(parents=True, exist_ok=True)
        text = "\n".join(",".join(f"{v:.6f}" for v in row.ravel()) for row in values) + "\n"
        name = d / f"{stem}_{kind.lower()}.txt{'.gz' if gz else ''}"
        name.write_bytes(gzip.compress(text.encode()) if gz else text.encode())
    return folder / "Kinect" / "Positions" / f"{stem}_positions.txt{'.gz' if gz else ''}"


def test_uiprmd_forward_kinematics_known_answer(tmp_path):
    """Root at (10, 100, -200) cm rotated Rz(90) Rx(90); the spine 30 cm up its y axis: Rx(90) turns
    (0, 30, 0) to (0, 0, 30) and Rz(90) keeps it (the other order, Rx Rz, would give (-30, 0, 0));
    the chest 20 cm up the spine's own y axis, which has no further rotation: (0, 0, 50) in all."""
    offsets = np.zeros((1, N_UIPRMD_JOINTS, 3))
    angles = np.zeros((1, N_UIPRMD_JOINTS, 3))
    offsets[0, 0] = [10, 100, -200]
    angles[0, 0] = [90, 0, 90]  # x, y, z
    offsets[0, 1] = [0, 30, 0]
    offsets[0, 2] = [0, 20, 0]
    path = write_episode(tmp_path, "m01_s01_e01", offsets, angles)
    rec = read_recording(path)
    assert rec.format == FORMAT_UIPRMD
    p = rec.frames[0].bodies[0].positions_m
    h = uiprmd.SENSOR_HEIGHT_M
    # camera space: x -> -x, z -> -z, y minus the sensor height, cm -> m
    np.testing.assert_allclose(p[JOINT_INDEX["spine_base"]], [-0.10, 1.00 - h, 2.00], atol=1e-9)
    np.testing.assert_allclose(p[JOINT_INDEX["spine_mid"]], [-0.10, 1.00 - h, 1.70], atol=1e-6)
    np.testing.assert_allclose(p[JOINT_INDEX["spine_shoulder"]], [-0.10, 1.00 - h, 1.50], atol=1e-6)
    s = rec.frames[0].bodies[0].states
    assert s[JOINT_INDEX["hand_left"]] == 0 and np.isnan(p[JOINT_INDEX["thumb_right"]]).all()
    assert (s > 0).sum() == 19  # 22 UI-PRMD joints less its neck and collars (no SDK joint of their own)
    # the angles file given instead reads the same
    angles_file = tmp_path / "Kinect" / "Angles" / "m01_s01_e01_angles.txt.gz"
    np.testing.assert_array_equal(read_recording(angles_file).frames[0].bodies[0].positions_m, p)


def test_uiprmd_episodes_back_to_back(tmp_path):
    rng = np.random.default_rng(2)
    paths = []
    for e, n in ((1, 4), (2, 6)):
        offsets = rng.normal(0, 10, (n, N_UIPRMD_JOINTS, 3))
        offsets[:, 0] += [0, 90, -230]
        paths.append(
            write_episode(tmp_path, f"m01_s02_e0{e}", offsets, rng.normal(0, 20, (n, N_UIPRMD_JOINTS, 3)), gz=e == 1)
        )
    rec, starts = read_episodes(paths)
    assert list(starts) == [0, 4, 10]
    np.testing.assert_allclose(rec.times_s(), np.arange(10) / 30.0)
    second = read_recording(paths[1]).main_participant()[1]
    np.testing.assert_array_equal(rec.main_participant()[1][4:], second)


def test_uiprmd_errors(tmp_path):
    offsets = np.zeros((3, N_UIPRMD_JOINTS, 3))
    path = write_episode(tmp_path, "m01_s01_e01", offsets, offsets[:2], gz=False)
    angles = tmp_path / "Kinect" / "Angles" / "m01_s01_e01_angles.txt"
    assert error_of(path) == f"{angles}: 2 frames, but {path.name} has 3"
    path.write_text("1," * 65 + "x\n")
    assert error_of(path) == f"{path}: line 1: column 'right_leg_toes_z': not a number: 'x'"
    angles.unlink()
    assert "needs both its positions and its angles file" in error_of(path)
    bad = tmp_path / "take.txt"
    bad.write_text("1," * 65 + "1\n")
    assert "a UI-PRMD Kinect episode is named <stem>_positions.txt" in error_of(bad)
    broken = tmp_path / "m01_s01_e02_positions.txt.gz"
    broken.write_bytes(gzip.compress(b"1,2\n")[:12])
    assert error_of(broken).startswith(f"{broken}: corrupt gzip file")


# ----------------------------------------------------------------------------- the shared data
KIMORE_SQUATS = sorted(KIMORE.glob("CG/*/*/Es5/Raw/JointPosition*.csv")) if KIMORE.is_dir() else []


@pytest.mark.skipif(not KIMORE_SQUATS, reason="shared KIMORE data absent")
def test_shared_kimore_squats_read():
    """Every shared squat recording reads; the person stands facing the sensor (left hip at -x, the
    head above the spine base, 1-4 m away), at about 30 Hz."""
    assert len(KIMORE_SQUATS) >= 40
    for path in KIMORE_SQUATS[:: max(1, len(KIMORE_SQUATS) // 8)]:
        t, p, s = read_recording(path).main_participant()
        assert len(t) > 100 and set(np.unique(s)) <= {0, 1, 2}
        assert 0.030 < np.median(np.diff(t)) < 0.037
        ok = s == 2
        mean = np.array([np.nanmean(np.where(ok[:, j, None], p[:, j], np.nan), axis=0) for j in range(N_JOINTS)])
        assert mean[JOINT_INDEX["hip_left"], 0] < mean[JOINT_INDEX["hip_right"], 0]
        assert mean[JOINT_INDEX["head"], 1] > mean[JOINT_INDEX["spine_base"], 1] + 0.4
        assert 1.0 < mean[JOINT_INDEX["spine_base"], 2] < 4.0


@pytest.mark.skipif(not KIMORE.is_dir(), reason="shared KIMORE data absent")
def test_shared_kimore_incomplete_folder_is_one_line():
    missing = [p for p in find_recordings([KIMORE]) if not p.is_file()]
    if not missing:  # here: NE_ID11's Es5, its TimeStamp and JointOrientation files only
        pytest.skip("no incomplete KIMORE recording in the shared data")
    for path in missing:
        assert error_of(path).startswith(f"{path}: no such file or folder: the KIMORE recording's TimeStamp")
        assert "\n" not in error_of(path)


@pytest.mark.skipif(not UIPRMD.is_dir(), reason="shared UI-PRMD data absent")
def test_shared_uiprmd_squat_in_camera_space():
    """A subject's ten deep squats back to back: the feet stay on the floor (ankle SD per axis under 5 cm;
    the README's other rotation orders give 12-25), the subject faces the sensor as a KIMORE subject
    does (left hip at -x, head up, 2-3 m away), consecutive episodes join within 1 cm."""
    paths = sorted((UIPRMD / "Kinect" / "Positions").glob("m01_s01_e*_positions.txt.gz"))
    rec, starts = read_episodes(paths)
    assert len(starts) == 11
    _, p, s = rec.main_participant()
    for ankle in ("ankle_left", "ankle_right"):
        assert p[:, JOINT_INDEX[ankle]].std(axis=0).max() < 0.05
    assert np.isfinite(p[:, s[0] > 0]).all() and (s == s[0]).all()
    mean = p.mean(axis=0)  # NaN for the joints UI-PRMD lacks
    assert mean[JOINT_INDEX["hip_left"], 0] < mean[JOINT_INDEX["hip_right"], 0]
    assert mean[JOINT_INDEX["head"], 1] > mean[JOINT_INDEX["spine_base"], 1] + 0.4
    assert 1.5 < mean[JOINT_INDEX["spine_base"], 2] < 3.5
    jumps = [np.abs(p[i, JOINT_INDEX["spine_base"]] - p[i - 1, JOINT_INDEX["spine_base"]]).max() for i in starts[1:-1]]
    assert max(jumps) < 0.01


def test_list_recordings_of_a_kimore_folder(tmp_path):
    from kinect_ukf_ros.io import list_recordings

    folder, _, _ = kimore_folder(tmp_path)
    assert list_recordings(folder) == [folder / "JointPosition011214_104211.csv"]
