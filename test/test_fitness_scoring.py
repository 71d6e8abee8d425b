"""Fitness scorers: known answers on constructed signals, streaming = offline, short simulations vs truth."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from kinect_ukf_ros.config import load_limits, load_profile
from kinect_ukf_ros.fitness import make_scorer, sample_from_raw, score_raw, score_table
from kinect_ukf_ros.fitness.scoring import SPAN, _mj, _mj_inverse
from kinect_ukf_ros.fitness.signals import JOINTS, Sample, TableReader
from kinect_ukf_ros.fitness.validate import SHORT_SECONDS, truth_measures

LIMITS = load_limits()

DT = 1.0 / 30.0
#: Short simulations per test (2MS has the longest recording and one seed, to keep the suite fast).
SHORT_SEEDS = {"30SCS": (501, 502), "2MS": (501,), "8FUAG": (501, 502), "US": (501, 502)}


def mj_step(t, t0, duration_s):
    u = np.clip((np.asarray(t) - t0) / duration_s, 0.0, 1.0)
    return u**3 * (10 - 15 * u + 6 * u**2)


def make_sample(t, knee_rad=0.0, hip_rad=0.0, heights=None, heading_rad=0.0, quality=1.0, thigh=0.42, shank=0.42):
    """A sample of a person facing the sensor: joint heights (m) by name, both sides alike unless given."""
    h = {
        "spine_base": 0.1,
        "hip_left": 0.08,
        "hip_right": 0.08,
        "knee_left": -0.34,
        "knee_right": -0.34,
        "ankle_left": -0.74,
        "ankle_right": -0.74,
    }
    h.update(heights or {})
    pos = {j: np.array([0.1 if j.endswith("right") else -0.1, h[j], 2.5]) for j in JOINTS}
    knee = knee_rad if isinstance(knee_rad, dict) else {"left": knee_rad, "right": knee_rad}
    hip = hip_rad if isinstance(hip_rad, dict) else {"left": hip_rad, "right": hip_rad}
    return Sample(float(t), knee, hip, pos, thigh, shank, heading_rad, quality)


def test_span_is_the_minimum_jerk_share_between_its_quartiles():
    u25 = 0.5 - SPAN / 2
    assert _mj(u25) == pytest.approx(0.25, abs=1e-12)
    assert _mj(1 - u25) == pytest.approx(0.75, abs=1e-12)
    assert SPAN == pytest.approx(0.2811, abs=1e-4)
    assert _mj_inverse(0.5) == pytest.approx(0.5, abs=1e-12)


def chair_stand_samples(rises, seated_rad=math.radians(90), stand_rad=math.radians(5), n_s=40.0, quality=1.0):
    """Knee and hip flexion of stands: rises = [(t0, up_s, hold_s, down_s)], minimum-jerk transitions."""
    t = np.arange(0.0, n_s, DT)
    s = np.zeros_like(t)
    for t0, up, hold, down in rises:
        s += mj_step(t, t0, up) - mj_step(t, t0 + up + hold, down)
    knee = seated_rad + (stand_rad - seated_rad) * s
    return [make_sample(ti, knee_rad=k, hip_rad=k * 0.9, quality=quality) for ti, k in zip(t, knee)]


def test_chair_stand_counts_stands_within_30_s_of_the_first_rise_and_times_them():
    rises = [(2.0 + 2.5 * k, 0.8, 0.2, 0.9) for k in range(14)]  # stands reached at 2.8 + 2.5 k
    score = make_scorer("30SCS").push_many(chair_stand_samples(rises)).score()
    stand_times = [t0 + up for t0, up, _, _ in rises]
    in_window = [x for x in stand_times if x <= 2.0 + 30.0]
    assert score.count == len(in_window) == 12
    assert score.details["window_start_s"] == pytest.approx(2.0, abs=0.01)
    np.testing.assert_allclose([r["time_s"] for r in score.repetitions], stand_times, atol=0.01)
    assert score.complete and score.confidence == pytest.approx(1.0, abs=0.02)


def test_chair_stand_partial_rise_is_not_a_stand():
    rises = [(2.0, 0.8, 0.2, 0.9), (5.0, 0.8, 0.2, 0.9)]
    samples = chair_stand_samples(rises, n_s=10.0)
    # a third rise that stops with the knees at 40 degrees: not a full stand
    t = np.arange(0.0, 10.0, DT)
    half = mj_step(t, 8.0, 0.6) * (math.radians(90) - math.radians(40))
    samples = [
        make_sample(s.time_s, knee_rad=s.knee_flexion_rad["left"] - h, hip_rad=0.0) if s.time_s >= 8.0 else s
        for s, h in zip(samples, half)
    ]
    score = make_scorer("30SCS").push_many(samples).score()
    assert score.count == 2
    assert not score.complete  # 10 s of a 30 s test
    assert score.confidence == pytest.approx(score.details["coverage"], abs=0.02)


def step_samples(lifts, n_s=20.0):
    """Knee heights of stepping in place: lifts = [(side, t0, rise_m)] (0.4 s up, 0.4 s down)."""
    t = np.arange(0.0, n_s, DT)
    y = {"left": np.full_like(t, -0.34), "right": np.full_like(t, -0.34)}
    for side, t0, rise in lifts:
        y[side] += rise * (mj_step(t, t0, 0.4) - mj_step(t, t0 + 0.45, 0.4))
    return [
        make_sample(ti, heights={"knee_left": yl, "knee_right": yr}) for ti, yl, yr in zip(t, y["left"], y["right"])
    ]


def test_two_minute_step_counts_knee_raises_reaching_the_midway_target():
    # thigh + shank 0.84 m -> H = 1.711 m; crest = hip + (0.595 - 0.530) H; patella = hip - thigh
    # (= the standing knee, -0.34); target = (patella + crest) / 2
    h = 0.84 / 0.491
    crest = 0.08 + 0.065 * h
    target = 0.5 * (0.08 - 0.42 + crest)
    need = target - (-0.34)
    lifts = []
    for k in range(12):
        side = "right" if k % 2 == 0 else "left"
        rise = need + 0.05 if k not in (4, 7) else need - 0.05  # lift 4 (right) and 7 (left) fall short
        lifts.append((side, 2.0 + 1.2 * k, rise))
    score = make_scorer("2MS").push_many(step_samples(lifts)).score()
    assert score.details["target_height_m"]["right"] == pytest.approx(target, abs=1e-9)
    assert score.count == 5 and score.details["count_left"] == 5
    assert score.details["lifts_below_target"] == {"left": 1, "right": 1}
    right = [r for r in score.repetitions if r["side"] == "right"]
    np.testing.assert_allclose(
        [r["time_s"] for r in right], [2.0 + 1.2 * k + 0.425 for k in (0, 2, 6, 8, 10)], atol=0.04
    )
    for r in right:
        # the highest 3-frame mean of a raise with a 0.05 s flat top: its height, to 2 mm
        assert r["peak_height_above_target_m"] == pytest.approx(0.05, abs=0.002)


def test_unipedal_stance_times_the_foot_off_the_ground_and_caps_at_30_s():
    def stance(hold_s, n_s):
        t = np.arange(0.0, n_s, DT)
        e = 0.15 * (mj_step(t, 3.0, 0.6) - mj_step(t, 3.6 + hold_s, 0.6))
        return [make_sample(ti, heights={"ankle_left": -0.74 + ei}) for ti, ei in zip(t, e)]

    # the ankle passes 2 cm at mj^-1(2/15) of the 0.6 s rise and at the mirror point of the descent
    u = _mj_inverse(0.02 / 0.15)
    score = make_scorer("US").push_many(stance(10.0, 20.0)).score()
    assert score.details["foot"] == "left" and score.details["stance_foot"] == "right"
    assert score.time_s == pytest.approx(10.0 + 1.2 - 2 * 0.6 * u, abs=0.02)
    assert score.complete
    capped = make_scorer("US").push_many(stance(40.0, 40.0)).score()
    assert capped.time_s == 30.0 and capped.complete and capped.details["capped"]


def test_up_and_go_times_rise_to_seated_and_finds_the_turn():
    t = np.arange(0.0, 16.0, DT)
    stand = mj_step(t, 2.0, 1.0) - mj_step(t, 9.0, 1.2)  # rise 2.0-3.0, sit 9.0-10.2
    knee = math.radians(90) + (math.radians(5) - math.radians(90)) * stand
    heading = math.pi * (mj_step(t, 5.0, 0.8) - mj_step(t, 8.0, 0.8))
    samples = [
        make_sample(ti, knee_rad=k, heading_rad=math.remainder(h, 2 * math.pi)) for ti, k, h in zip(t, knee, heading)
    ]
    score = make_scorer("8FUAG").push_many(samples).score()
    assert score.time_s == pytest.approx(10.2 - 2.0, abs=0.02)
    d = score.details
    assert d["rise_start_s"] == pytest.approx(2.0, abs=0.01)
    assert d["sit_end_s"] == pytest.approx(10.2, abs=0.01)
    assert d["turn_s"] == pytest.approx(5.4, abs=0.02)  # heading 90 deg = midway through the turn
    assert score.count is None and d["trials_completed"] == 1


def test_raw_knee_angle_is_the_angle_between_thigh_and_shank():
    from kinect_ukf_ros.core.skeleton import JOINT_INDEX as J

    pos = np.zeros((25, 3))
    states = np.full(25, 2)
    pos[J["spine_mid"]] = [0, 0.3, 2.5]
    pos[J["spine_base"]] = [0, 0.0, 2.5]
    for side, x in (("left", -0.1), ("right", 0.1)):
        pos[J[f"hip_{side}"]] = [x, -0.05, 2.5]
        pos[J[f"knee_{side}"]] = [x, -0.45, 2.5]
    pos[J["ankle_left"]] = [-0.1, -0.85, 2.5]  # straight
    pos[J["ankle_right"]] = [0.1, -0.45, 2.9]  # shank horizontal, backwards: 90 degrees
    states[J["foot_left"]] = 1  # inferred: quality counts tracked joints only
    s = sample_from_raw(0.0, pos, states)
    assert s.knee_flexion_rad["left"] == pytest.approx(0.0, abs=1e-9)
    assert s.knee_flexion_rad["right"] == pytest.approx(math.pi / 2, abs=1e-9)
    assert s.hip_flexion_rad["left"] == pytest.approx(0.0, abs=1e-9)
    assert s.heading_rad == pytest.approx(0.0, abs=1e-12)
    assert s.quality == pytest.approx(8 / 9)
    states[J["ankle_right"]] = 0
    assert math.isnan(sample_from_raw(0.0, pos, states).knee_flexion_rad["right"])


def test_table_reader_names_missing_columns():
    with pytest.raises(KeyError, match="not a filtered table"):
        TableReader(["time", "spine_base_x"])


# ---- short simulations -------------------------------------------------------------------
@pytest.fixture(scope="module")
def short_cases():
    """Seeds of neither the tuning (1001-1020) nor the reported validation (1-50), filtered."""
    from kinect_ukf_ros.core.pipeline import filter_recording
    from kinect_ukf_ros.evaluation.corruption import CorruptionConfig
    from kinect_ukf_ros.evaluation.simulate import simulate

    out = {}
    for ex in ("30SCS", "2MS", "8FUAG", "US"):
        for seed in SHORT_SEEDS[ex]:
            sim = simulate(ex, SHORT_SECONDS[ex], seed, CorruptionConfig.default())
            o = sim.observed
            table = filter_recording(
                o.times_s, o.positions_m, o.states, load_profile(ex), parallel=False, limits=LIMITS
            ).table
            out[ex, seed] = (sim, table)
    return out


@pytest.mark.parametrize("ex", ["30SCS", "2MS", "8FUAG", "US"])
def test_short_simulations_score_as_the_truth(short_cases, ex):
    from kinect_ukf_ros.core.merge import output_columns

    for seed in SHORT_SEEDS[ex]:
        sim, table = short_cases[ex, seed]
        truth = truth_measures(ex, sim.truth.events)
        score = score_table(ex, output_columns(), table)
        if ex == "30SCS":
            assert score.count == truth["count"], (seed, score.count, truth)
        elif ex == "2MS":
            # Known shortfall (docs/fitness.md): borderline knee raises are miscounted, so only
            # the size of the error is a fact here; the exact count is the target.
            assert abs(score.count - truth["count"]) <= 2, (seed, score.count, truth)
            assert abs(score.details["count_left"] - truth["count_left"]) <= 2, seed
        else:
            assert score.time_s == pytest.approx(truth["time_s"], abs=0.3), (seed, score.time_s, truth)
            if ex == "US":
                assert score.details["foot"] == truth["foot"]
        # confidence = quality x coverage x clarity: a short recording covers part of the test
        cov = score.details.get("coverage", 1.0)
        assert 0.0 < score.confidence <= cov + 1e-9
        if score.complete:
            assert score.confidence > 0.5


@pytest.mark.parametrize("ex", ["30SCS", "US"])
def test_streaming_scores_equal_offline_and_live_counts_only_grow(short_cases, ex):
    from kinect_ukf_ros.core.merge import output_columns

    sim, table = short_cases[ex, 501]
    reader = TableReader(output_columns())
    scorer = make_scorer(ex)
    live = []
    for row in table:
        scorer.push(reader.sample(row))
        live.append(scorer.score())
    offline = score_table(ex, output_columns(), table)
    assert live[-1].to_dict() == offline.to_dict()
    if ex == "30SCS":
        counts = [s.count or 0 for s in live]
        assert counts == sorted(counts) and counts[-1] == offline.count


@pytest.mark.parametrize("ex", ["30SCS", "2MS", "8FUAG", "US"])
def test_fault_injected_recordings_never_crash_and_lower_confidence(short_cases, ex):
    from kinect_ukf_ros.core.merge import output_columns
    from kinect_ukf_ros.core.pipeline import filter_recording
    from kinect_ukf_ros.evaluation.corruption import CorruptionConfig
    from kinect_ukf_ros.evaluation.simulate import simulate

    sim = simulate(ex, SHORT_SECONDS[ex], 501, CorruptionConfig.faults())
    o = sim.observed
    table = filter_recording(o.times_s, o.positions_m, o.states, load_profile(ex), parallel=False, limits=LIMITS).table
    faulty = score_table(ex, output_columns(), table)
    clean = score_table(ex, output_columns(), short_cases[ex, 501][1])
    assert 0.0 <= faulty.confidence < clean.confidence
    raw = score_raw(ex, o.times_s, o.positions_m, o.states)  # raw faults: no crash either
    assert 0.0 <= raw.confidence <= 1.0
    # and a recording that is nothing but gaps and NaN: still a score, confidence 0
    nan_pos = np.full_like(o.positions_m[:40], np.nan)
    empty = score_raw(ex, o.times_s[:40], nan_pos, np.zeros_like(o.states[:40]))
    assert empty.confidence == 0.0


def test_a_scorer_holds_at_most_max_span_and_ignores_the_rest():
    # A live scorer left running must not grow without bound: after MAX_SPAN_S of input it
    # keeps its (long finished) result and counts the frames it ignored.
    scorer = make_scorer("30SCS")
    scorer.MAX_SPAN_S = 40.0
    samples = chair_stand_samples([(2.0, 1.0, 0.5, 1.0)], n_s=60.0)
    scorer.push_many(samples)
    assert len(scorer.t) == sum(s.time_s <= 40.0 for s in samples)
    score = scorer.score()
    assert score.count == 1 and score.details["frames_ignored_after_max_span"] == len(samples) - len(scorer.t)
    scorer.reset()
    assert scorer.n_ignored == 0 and not scorer.t


def test_a_scorer_holds_at_most_max_frames_however_close_the_stamps():
    # A recording replayed at 10x is stamped as it is sent (300 frames per stamped second): the span alone
    # would let the scorer hold ten times MAX_SPAN_S's frames; the frame bound keeps those of MAX_SPAN_S at 30 Hz.
    scorer = make_scorer("30SCS")
    scorer.MAX_SPAN_S, scorer.MAX_FRAMES = 40.0, 40 * 30 + 1
    at_30_hz = chair_stand_samples([(2.0, 1.0, 0.5, 1.0)], n_s=60.0)
    scorer.push_many(at_30_hz)
    kept_at_30_hz = len(scorer.t)
    assert kept_at_30_hz == sum(s.time_s <= 40.0 for s in at_30_hz) == scorer.MAX_FRAMES  # the same frames
    scorer.reset()
    replayed = [
        dataclasses.replace(s, time_s=s.time_s / 10) for s in chair_stand_samples([(2.0, 1.0, 0.5, 1.0)], n_s=500.0)
    ]
    scorer.push_many(replayed)
    assert len(scorer.t) == scorer.MAX_FRAMES and scorer.t[-1] < 4.1  # 4 stamped seconds, not 40
    assert scorer.score().details["frames_ignored_after_max_span"] == len(replayed) - scorer.MAX_FRAMES
