"""Readers of the three input formats, the project CSV round trip, and the main participant."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from kinect_ukf_ros.core.skeleton import JOINT_INDEX, JOINT_NAMES, N_JOINTS, Body, Frame
from kinect_ukf_ros.io import (
    FORMAT_KINECT_SDK,
    FORMAT_NTU,
    FORMAT_PROJECT_CSV,
    Recording,
    list_recordings,
    read_recording,
    write_recording_csv,
)
from kinect_ukf_ros.io.project_csv import header

REPO = Path(__file__).resolve().parents[1]
SHARED_SAMPLES = REPO.parent / "shared" / "data" / "kinectreader"
SHIPPED_SAMPLE = REPO / "data" / "Ges01_wavehand.csv"
SHARED_FILES = sorted(SHARED_SAMPLES.glob("Ges*.csv")) if SHARED_SAMPLES.is_dir() else []


# ----------------------------------------------------------------------------- file makers
def skeleton(seed: int = 0, depth_m: float = 2.5) -> tuple[np.ndarray, np.ndarray]:
    """A plausible body: positions (25,3) m around ``depth_m``, all joints tracked."""
    rng = np.random.default_rng(seed)
    pos = np.round(rng.uniform(-0.8, 0.8, (N_JOINTS, 3)), 6)
    pos[:, 2] += depth_m
    pos[JOINT_INDEX["spine_base"], 2] = depth_m
    return pos, np.full(N_JOINTS, 2, dtype=np.int8)


def sdk_line(ticks: int, pos: np.ndarray, states: np.ndarray, trailing_comma: bool = True) -> str:
    values = [str(ticks)]
    for j in range(N_JOINTS):
        values += [repr(float(v)) for v in pos[j]] + [str(int(states[j]))]
    return ",".join(values) + ("," if trailing_comma else "")


def ntu_text(frames: list[list[tuple[int, np.ndarray, np.ndarray, np.ndarray]]]) -> str:
    """NTU text for frames of (tracking id, positions (25,3), states (25,), quats (25,4))."""
    out = [str(len(frames))]
    for bodies in frames:
        out.append(str(len(bodies)))
        for tid, pos, states, quat in bodies:
            out.append(f"{tid} 0 1 1 1 1 0 0.02764709 0.05745083 2")
            out.append("25")
            for j in range(N_JOINTS):
                x, y, z = (repr(float(v)) for v in pos[j])
                w, qx, qy, qz = (repr(float(v)) for v in quat[j])
                out.append(f"{x} {y} {z} 270.1 190.2 900.5 540.6 {w} {qx} {qy} {qz} {int(states[j])}")
    return "\n".join(out) + "\n"


def unit_quats(seed: int) -> np.ndarray:
    q = np.random.default_rng(seed).normal(size=(N_JOINTS, 4))
    return np.round(q / np.linalg.norm(q, axis=1, keepdims=True), 7)


def frames_equal(a: list[Frame], b: list[Frame]) -> bool:
    if len(a) != len(b):
        return False
    for fa, fb in zip(a, b):
        if fa.time_s != fb.time_s or len(fa.bodies) != len(fb.bodies):
            return False
        for ba, bb in zip(fa.bodies, fb.bodies):
            if (
                ba.tracking_id != bb.tracking_id
                or not np.array_equal(ba.positions_m, bb.positions_m, equal_nan=True)
                or not np.array_equal(ba.states, bb.states)
                or not np.array_equal(ba.orientations_wxyz, bb.orientations_wxyz, equal_nan=True)
            ):
                return False
    return True


# ----------------------------------------------------------------------------- Kinect SDK dump
@pytest.mark.parametrize("trailing_comma", [True, False])
@pytest.mark.parametrize("newline", ["\n", "\r\n"])
def test_sdk_dump_values_and_times(tmp_path, trailing_comma, newline):
    p0, s0 = skeleton(0)
    p1, s1 = skeleton(1)
    s1[[3, 7]] = [1, 0]
    p1[7] = np.nan  # a not-tracked joint may lack a position
    path = tmp_path / "dump.csv"
    path.write_text(
        newline.join(
            [sdk_line(89810293609, p0, s0, trailing_comma), sdk_line(89810293609 + 333_333, p1, s1, trailing_comma)]
        )
        + newline,
        newline="",
    )
    rec = read_recording(path)
    assert rec.format == FORMAT_KINECT_SDK and rec.path == path
    assert [f.time_s for f in rec.frames] == [0.0, pytest.approx(0.0333333, abs=1e-12)]
    assert [len(f.bodies) for f in rec.frames] == [1, 1]
    b0, b1 = rec.frames[0].bodies[0], rec.frames[1].bodies[0]
    assert b0.tracking_id == 0 and b1.tracking_id == 0
    np.testing.assert_array_equal(b0.positions_m, p0)
    np.testing.assert_array_equal(b1.positions_m, p1)
    np.testing.assert_array_equal(b1.states, s1)
    assert np.isnan(b0.orientations_wxyz).all()


def test_sdk_dump_equal_ticks_allowed(tmp_path):
    pos, st = skeleton()
    path = tmp_path / "d.csv"
    path.write_text("\n".join([sdk_line(10, pos, st)] * 3) + "\n")
    assert [f.time_s for f in read_recording(path).frames] == [0.0, 0.0, 0.0]


def _check_real_sample(path: Path) -> Recording:
    rec = read_recording(path)
    lines = [ln for ln in path.read_text().split("\n") if ln.strip()]
    assert rec.format == FORMAT_KINECT_SDK
    assert len(rec.frames) == len(lines)
    times = rec.times_s()
    assert times[0] == 0.0 and (np.diff(times) > 0).all()
    steps_ms = np.diff(times) * 1e3
    # ~33 ms frames with occasional dropped frames (SOURCE.md)
    assert np.median(steps_ms) == pytest.approx(33.3, abs=1.5) and steps_ms.max() < 110
    first = [float(v) for v in lines[0].rstrip(",").split(",")]
    body = rec.frames[0].bodies[0]
    np.testing.assert_array_equal(body.positions_m, np.reshape(first[1:], (25, 4))[:, :3])
    ticks = [int(ln.split(",", 1)[0]) for ln in lines]
    assert rec.frames[-1].time_s == pytest.approx((ticks[-1] - ticks[0]) * 1e-7, abs=1e-9)
    # a standing adult 1.5-4 m in front of the sensor, head above spine base
    t, pos, st = rec.main_participant()
    assert np.isfinite(pos).all() and set(np.unique(st)) <= {1, 2}
    assert 1.5 < np.median(pos[:, JOINT_INDEX["spine_base"], 2]) < 4.0
    assert (pos[:, JOINT_INDEX["head"], 1] > pos[:, JOINT_INDEX["spine_base"], 1]).all()
    return rec


def test_shipped_sample():
    rec = _check_real_sample(SHIPPED_SAMPLE)
    assert len(rec.frames) == 154  # data/README.md


@pytest.mark.skipif(not SHARED_FILES, reason="shared KinectReader samples not present")
@pytest.mark.parametrize("path", SHARED_FILES, ids=lambda p: p.name)
def test_shared_samples(path):
    _check_real_sample(path)


@pytest.mark.skipif(not (SHARED_SAMPLES / "Ges01_wavehand.csv").is_file(), reason="shared samples absent")
def test_shipped_sample_is_the_shared_one():
    a = read_recording(SHIPPED_SAMPLE).main_participant()
    b = read_recording(SHARED_SAMPLES / "Ges01_wavehand.csv").main_participant()
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)


# ----------------------------------------------------------------------------- NTU
def test_ntu_bodies_ids_orientations_and_30hz(tmp_path):
    big_id = 72057594037931101
    pa, sa = skeleton(0, 3.0)
    pb, sb = skeleton(1, 2.0)
    qa, qb = unit_quats(0), unit_quats(1)
    sa[5] = 1
    frames = [[(big_id, pa, sa, qa)], [], [(big_id, pa, sa, qa), (7, pb, sb, qb)]]
    path = tmp_path / "S001C001P001R001A001.skeleton"
    path.write_text(ntu_text(frames))
    rec = read_recording(path)
    assert rec.format == FORMAT_NTU
    assert [f.time_s for f in rec.frames] == [0.0, 1 / 30, 2 / 30]
    assert [[b.tracking_id for b in f.bodies] for f in rec.frames] == [[big_id], [], [big_id, 7]]
    body = rec.frames[2].bodies[1]
    np.testing.assert_array_equal(body.positions_m, pb)
    np.testing.assert_array_equal(body.orientations_wxyz, qb)
    np.testing.assert_array_equal(rec.frames[0].bodies[0].states, sa)
    # main participant: the only body, then absent, then kept (not the closer id 7)
    t, pos, st = rec.main_participant()
    np.testing.assert_array_equal(pos[0], pa)
    assert np.isnan(pos[1]).all() and (st[1] == 0).all()
    np.testing.assert_array_equal(pos[2], pa)


# ----------------------------------------------------------------------------- project CSV
def random_frames(seed: int, n: int = 12, orientations: bool = True) -> list[Frame]:
    rng = np.random.default_rng(seed)
    frames, t = [], 0.0
    for _ in range(n):
        t += float(rng.choice([0.0333333333, 0.0666666667]))
        bodies = []
        for tid in rng.choice([3, 72057594037931101, -1], size=int(rng.integers(0, 3)), replace=False):
            pos = rng.normal(0.0, 0.5, (N_JOINTS, 3)) + [0.0, 0.0, 2.5]
            states = rng.integers(0, 3, N_JOINTS).astype(np.int8)
            pos[(states == 0) & (rng.random(N_JOINTS) < 0.5)] = np.nan
            quat = rng.normal(size=(N_JOINTS, 4)) if orientations else None
            bodies.append(Body(int(tid), pos, states, quat))
        frames.append(Frame(t, bodies))
    return frames


@pytest.mark.parametrize("orientations", [True, False])
def test_project_csv_round_trip_is_exact(tmp_path, orientations):
    frames = random_frames(5, orientations=orientations)
    assert any(not f.bodies for f in frames) and any(len(f.bodies) == 2 for f in frames)
    path = write_recording_csv(tmp_path / "rec.csv", frames)
    rec = read_recording(path)
    assert rec.format == FORMAT_PROJECT_CSV
    assert frames_equal(rec.frames, frames)
    # and writing what was read gives the same bytes
    again = write_recording_csv(tmp_path / "again.csv", rec)
    assert again.read_bytes() == path.read_bytes()


def test_project_csv_without_body_column_is_one_body_per_row(tmp_path):
    p0, s0 = skeleton(0)
    rows = [",".join(header(with_body=False))]
    for t in (0.0, 0.5, 0.5, 1.25):
        rows.append(
            ",".join([repr(t)] + [v for j in range(N_JOINTS) for v in [*(repr(float(c)) for c in p0[j]), str(s0[j])]])
        )
    path = tmp_path / "single.csv"
    path.write_text("\n".join(rows) + "\n")
    rec = read_recording(path)
    assert [f.time_s for f in rec.frames] == [0.0, 0.5, 0.5, 1.25]
    assert all(len(f.bodies) == 1 and f.bodies[0].tracking_id == 0 for f in rec.frames)
    # the writer leaves the body column out again for such a recording
    out = write_recording_csv(tmp_path / "out.csv", rec)
    assert out.read_text().split("\n", 1)[0] == rows[0]


def test_project_csv_columns_matched_by_name_and_empty_means_nan(tmp_path):
    frames = random_frames(9, n=4, orientations=False)
    path = write_recording_csv(tmp_path / "a.csv", frames)
    lines = path.read_text().splitlines()
    table = [ln.split(",") for ln in lines]
    order = [0] + list(reversed(range(1, len(table[0]))))  # 'time' first marks the format
    shuffled = tmp_path / "b.csv"
    shuffled.write_text("\n".join(",".join(row[k] for k in order) for row in table).replace("nan", "") + "\n")
    assert frames_equal(read_recording(shuffled).frames, frames)


def test_format_detected_from_content_not_extension(tmp_path):
    pos, st = skeleton()
    sdk = tmp_path / "looks_like_ntu.skeleton"
    sdk.write_text(sdk_line(5, pos, st) + "\n")
    ntu = tmp_path / "looks_like_sdk.csv"
    ntu.write_text(ntu_text([[(1, pos, st, unit_quats(0))]]))
    proj = tmp_path / "recording.txt"
    write_recording_csv(proj, [Frame(0.0, [Body(0, pos, st)])])
    assert [read_recording(p).format for p in (sdk, ntu, proj)] == [FORMAT_KINECT_SDK, FORMAT_NTU, FORMAT_PROJECT_CSV]


# ----------------------------------------------------------------------------- main participant
def test_main_participant_closest_and_stable(tmp_path):
    near, st = skeleton(0, 2.0)
    far, _ = skeleton(1, 3.0)
    nearer, _ = skeleton(2, 1.0)
    frames = []
    for i in range(10):
        t = i / 30
        bodies = [Body(11, far, st), Body(22, near, st)]
        if i == 4:  # someone walks right in front of the sensor for one frame
            bodies.append(Body(33, nearer, st))
        if i == 6:  # and person 11 comes closer than 22 for a frame
            bodies[0] = Body(11, nearer, st)
        frames.append(Frame(t, bodies))
    frames.append(Frame(10 / 30, [Body(11, far, st)]))  # 22 absent for a frame: NaN, not 11
    frames.append(Frame(11 / 30, [Body(11, far, st), Body(22, near, st)]))
    path = write_recording_csv(tmp_path / "crowd.csv", frames)
    times, pos, states = read_recording(path).main_participant()
    assert times.shape == (12,) and pos.shape == (12, 25, 3) and states.shape == (12, 25)
    followed = [i for i in range(12) if i != 10]
    for i in followed:
        np.testing.assert_array_equal(pos[i], near)
    assert np.isnan(pos[10]).all() and (states[10] == 0).all()


def test_main_participant_switches_after_lost_after_s():
    a, st = skeleton(0, 2.0)
    b, _ = skeleton(1, 3.0)
    frames = [Frame(0.0, [Body(1, a, st), Body(2, b, st)])]
    frames += [Frame(t, [Body(2, b, st)]) for t in (0.2, 0.4, 0.7)]
    rec = Recording(Path("x.csv"), FORMAT_PROJECT_CSV, frames)
    _, pos, _ = rec.main_participant(lost_after_s=0.5)
    assert np.array_equal(pos[0], a) and np.isnan(pos[1:3]).all() and np.array_equal(pos[3], b)
    _, pos, _ = rec.main_participant(lost_after_s=0.1)
    assert np.array_equal(pos[1], b) and np.array_equal(pos[3], b)


# ----------------------------------------------------------------------------- folders, speed
def test_list_recordings(tmp_path):
    for name in ("b.csv", "a.skeleton", "c.TXT", "a_filtered.csv", ".hidden.csv", "notes.md"):
        (tmp_path / name).write_text("x")
    (tmp_path / "sub.csv").mkdir()
    assert [p.name for p in list_recordings(tmp_path)] == ["a.skeleton", "b.csv", "c.TXT"]


def test_two_minutes_read_the_same_in_every_format(tmp_path):
    """3600 frames (2 min at 30 Hz) written in each format read back as the same frames.

    How fast they read is a benchmark's figure (docs/robustness.md), not a test's bound.
    """
    rng = np.random.default_rng(0)
    pos = np.round(rng.normal(0, 0.4, (3600, N_JOINTS, 3)) + [0, 0, 2.5], 6)
    st = rng.integers(1, 3, (3600, N_JOINTS))
    sdk = tmp_path / "long_sdk.csv"
    sdk.write_text("\n".join(sdk_line(1000 + 333_333 * i, pos[i], st[i]) for i in range(3600)) + "\n")
    ntu = tmp_path / "long.skeleton"
    q = unit_quats(0)
    ntu.write_text(ntu_text([[(72057594037931101, pos[i], st[i], q)] for i in range(3600)]))
    proj = write_recording_csv(
        tmp_path / "long_project.csv", [Frame(i / 30, [Body(5, pos[i], st[i])]) for i in range(3600)]
    )
    for path in (sdk, ntu, proj):
        rec = read_recording(path)
        assert len(rec.frames) == 3600, path.name
        got = np.stack([f.bodies[0].positions_m for f in rec.frames])
        np.testing.assert_allclose(got, pos, atol=1e-6, err_msg=path.name)
        np.testing.assert_array_equal(np.stack([f.bodies[0].states for f in rec.frames]), st, err_msg=path.name)


def test_names_list_is_the_sdk_order():
    assert header(False)[1:5] == [f"{JOINT_NAMES[0]}_{c}" for c in ("x", "y", "z", "state")]
    assert header(False)[-1] == "thumb_right_state" and len(header(True)) == 2 + 100


@pytest.mark.parametrize(
    "text",
    ["1,2,3", "", ",", ",,", "1,,2", ",1", "1,", " ,1", "1, ,2", "1,\t", "1, 2", "nan,1", "1,2,3,\t,", "1 ,2", "a"],
)
def test_the_empty_field_shortcut_is_the_regex(text):
    """``_empty_as_nan`` skips the empty-field pattern for texts it cannot match: the same text and count."""
    from kinect_ukf_ros.io.project_csv import _EMPTY_FIELD, _empty_as_nan

    assert _empty_as_nan(text) == _EMPTY_FIELD.subn("nan", text)


def test_the_empty_field_shortcut_is_the_regex_on_any_text():
    from hypothesis import given, settings
    from hypothesis import strategies as st

    from kinect_ukf_ros.io.project_csv import _EMPTY_FIELD, _empty_as_nan

    @settings(max_examples=500, deadline=None)
    @given(st.text(alphabet=",0123456789.e-nan \t\n", max_size=40))
    def check(text):
        assert _empty_as_nan(text) == _EMPTY_FIELD.subn("nan", text)

    check()
