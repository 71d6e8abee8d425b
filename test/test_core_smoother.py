"""The RTS smoother: filterpy's rts_smoother gives the same answer; smoothing never widens, never
crosses a re-initialisation, and changes nothing of the forward pass."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from kinect_ukf_ros.config import load_limits, load_profile
from kinect_ukf_ros.core.chain_filter import ChainFilter, filter_chain
from kinect_ukf_ros.core.pipeline import filter_recording
from kinect_ukf_ros.core.profiles import chain_value_velocity_idx, process_covariance
from kinect_ukf_ros.core.smoother import MomentLog, rts_smooth, smooth_moments, transition_matrix
from kinect_ukf_ros.io import read_recording

REPO = Path(__file__).resolve().parents[1]
TIMES, POSITIONS, STATES = read_recording(REPO / "data" / "Ges01_wavehand.csv").main_participant()
LIMITS = load_limits()
PROFILE = load_profile("US")


def linear_gaussian_case(seed=3, N=60):
    """A 2-D constant-velocity target with uneven dt, its Kalman filter by filterpy: (means, covs, Fs, Qs)."""
    rng = np.random.default_rng(seed)
    pairs = (np.array([0, 1]), np.array([2, 3]))
    q = np.array([1e-4, 1e-4, 4e-3, 4e-3])
    dts = rng.choice([0.0, 1 / 30, 2 / 30, 0.1], size=N)
    Fs = np.array([transition_matrix(4, pairs, dt) for dt in dts])
    Qs = np.array([process_covariance(q, pairs, dt) for dt in dts])
    kf = KalmanFilter(dim_x=4, dim_z=2)
    kf.x = np.zeros(4)
    kf.P = np.eye(4)
    kf.H = np.eye(2, 4)
    kf.R = np.eye(2) * 1e-3
    t = np.cumsum(dts)
    zs = np.stack([np.sin(t), np.cos(2 * t)], axis=1) + rng.normal(0, 0.03, (N, 2))
    means, covs, _, _ = kf.batch_filter(zs, Fs=list(Fs), Qs=list(Qs))
    return means, covs, Fs, Qs


def test_the_backward_pass_is_filterpys_rts_smoother():
    means, covs, Fs, Qs = linear_gaussian_case()
    ref_x, ref_P, _, _ = KalmanFilter(dim_x=4, dim_z=2).rts_smoother(means, covs, Fs=list(Fs), Qs=list(Qs))
    x_s, P_s = rts_smooth(means, covs, Fs, Qs)
    np.testing.assert_allclose(x_s, ref_x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(P_s, ref_P, rtol=0, atol=1e-12)


def smoothed_covariance_invariants(P_f, P_s):
    """P_s <= P_f (the difference positive semi-definite, up to rounding of the largest variance)."""
    for Pf, Ps in zip(P_f, P_s):
        tol = 1e-6 * np.abs(Pf).max()
        assert np.linalg.eigvalsh(Pf - Ps).min() >= -tol


def test_smoothing_narrows_the_covariance_and_ends_on_the_filter():
    means, covs, Fs, Qs = linear_gaussian_case(seed=5)
    x_s, P_s = rts_smooth(means, covs, Fs, Qs)
    smoothed_covariance_invariants(covs, P_s)
    np.testing.assert_array_equal(x_s[-1], means[-1])
    np.testing.assert_array_equal(P_s[-1], covs[-1])
    assert np.trace(P_s[0]) < np.trace(covs[0])


def run_logged(chain, times=TIMES, positions=POSITIONS, states=STATES):
    f = ChainFilter(chain, PROFILE, limits=LIMITS, record_moments=True)
    out = []
    for t, p, s in zip(times, positions, states):
        out.extend(f.push(float(t), p, s))
    out.extend(f.flush())
    return f, out


@pytest.mark.parametrize("chain", ["lower", "upper"])
def test_a_chains_smoother_is_filterpys_on_its_logged_moments(chain):
    """The chain's own backward pass (MomentLog, F and Q from each frame's dt) equals filterpy's
    rts_smoother given the same stored moments, F and Q; and P_k|N <= P_k|k on every frame."""
    f, out = run_logged(chain)
    log = f.moments
    assert len(log) == len(out) and not log.repaired_priors
    # One segment, split only where the filter moved its link lengths (a re-calibration is no Kalman
    # update: nothing is smoothed across it), each segment filterpy's rts_smoother on its own.
    starts = [k for k in range(len(log)) if log.starts_segment(k)]
    moved = [k for k in range(1, len(out)) if out[k].length_recalibrations > out[k - 1].length_recalibrations]
    assert starts == [0, *moved]
    n, pairs = log.n, chain_value_velocity_idx(f.chain)
    xs = np.array([log.state(k) for k in range(len(log))])
    Ps = np.array([log.covariance(k) for k in range(len(log))])
    Fs = [transition_matrix(n, pairs, log.dt(k)) for k in range(len(log))]
    Qs = [process_covariance(f._q, pairs, log.dt(k)) for k in range(len(log))]
    ref_x, ref_P = np.empty_like(xs), np.empty_like(Ps)
    for a, b in zip(starts, [*starts[1:], len(log)]):
        ref_x[a:b], ref_P[a:b], _, _ = KalmanFilter(dim_x=n, dim_z=1).rts_smoother(
            xs[a:b], Ps[a:b], Fs=Fs[a:b], Qs=Qs[a:b]
        )
    got = sorted(smooth_moments(log, f.chain, f._q), key=lambda kxp: kxp[0])
    x_s = np.array([x for _, x, _ in got])
    P_s = np.array([P for _, _, P in got])
    scale = np.abs(ref_P).max()
    np.testing.assert_allclose(P_s, ref_P, rtol=0, atol=1e-9 * scale)
    np.testing.assert_allclose(x_s, ref_x, rtol=0, atol=1e-7)
    smoothed_covariance_invariants(Ps, P_s)
    np.testing.assert_array_equal(x_s[-1], xs[-1])
    # The same log in small blocks, freed as the pass goes: the same answer.
    small = MomentLog(n, chunk=16)
    for k in range(len(log)):
        small.append(log.state(k), log.covariance(k), log.dt(k), log.starts_segment(k))
    freed = sorted(smooth_moments(small, f.chain, f._q, release=True), key=lambda kxp: kxp[0])
    np.testing.assert_array_equal(np.array([x for _, x, _ in freed]), x_s)
    assert small.nbytes == 0
    with pytest.raises(IndexError):
        small.state(0)


def test_recording_the_moments_changes_no_result():
    plain = filter_chain("upper", PROFILE, TIMES, POSITIONS, STATES, limits=LIMITS)
    _, logged = run_logged("upper")
    assert len(plain) == len(logged)
    for a, b in zip(plain, logged):
        np.testing.assert_array_equal(a.positions_m, b.positions_m)
        np.testing.assert_array_equal(a.velocities_rad_s, b.velocities_rad_s)
        assert a.nis == b.nis


def test_the_smoother_keeps_the_forward_decisions_and_the_limits():
    fwd = filter_recording(TIMES, POSITIONS, STATES, PROFILE, parallel=False, limits=LIMITS)
    smo = filter_recording(TIMES, POSITIONS, STATES, PROFILE, parallel=False, limits=LIMITS, smooth=True)
    assert smo.smoothed and not fwd.smoothed and smo.columns == fwd.columns
    kept = [i for i, c in enumerate(fwd.columns) if c == "time" or c.startswith(("nis_", "observed_", "gated_"))]
    np.testing.assert_array_equal(smo.table[:, kept], fwd.table[:, kept])
    for name, (lo, hi) in LIMITS.items():
        angle = smo.column(name)
        assert (angle >= lo).all() and (angle <= hi).all(), name
    # Smoother than the filter: less frame-to-frame acceleration of the joints.
    joints = [i for i, c in enumerate(fwd.columns) if c.endswith(("_x", "_y", "_z"))]
    accel = [np.abs(np.diff(r.table[:, joints], 2, axis=0)).mean() for r in (fwd, smo)]
    assert accel[1] < accel[0]


def test_a_reinitialisation_splits_the_smoothing():
    """After the person is out of view past reinit_after_s, the frames before their return are
    smoothed exactly as if the recording had ended there: nothing flows back across the reinit."""
    times, positions, states = TIMES.copy(), POSITIONS.copy(), STATES.copy()
    back = 100  # first frame after the gap
    times[back:] += PROFILE.reinit_after_s + 1.0
    f, out = run_logged("lower", times, positions, states)
    starts = [k for k in range(len(f.moments)) if f.moments.starts_segment(k)]
    assert len(starts) == 2 and out[starts[1]].time_s == times[back] and f.counters.reinits == 1
    whole = f.smoothed(out)
    g, head = run_logged("lower", times[:back], positions[:back], states[:back])
    alone = g.smoothed(head)
    for a, b in zip(whole[: len(head)], alone):
        np.testing.assert_array_equal(a.angles_rad, b.angles_rad)
        np.testing.assert_array_equal(a.positions_m, b.positions_m)
    # The new segment's last frame is the filter's own.
    np.testing.assert_array_equal(whole[-1].angles_rad, out[-1].angles_rad)
    # Freeing the log as the backward pass goes gives the same results, and uses the log up.
    released = f.smoothed(out, release=True)
    assert f.moments is None
    for a, b in zip(whole, released):
        np.testing.assert_array_equal(a.positions_m, b.positions_m)
        np.testing.assert_array_equal(a.velocities_rad_s, b.velocities_rad_s)


def test_filter_smooth_writes_the_smoothed_table_marked_and_every_reader_takes_it(tmp_path, capsys):
    """``filter --smooth``: the smoother's table, the filter's columns, a comment line first; the
    filtered-CSV reader, ``score`` and ``plot --filtered``'s reader accept it; without --smooth
    the output is the filter's, with no comment."""
    from kinect_ukf_ros.cli import main
    from kinect_ukf_ros.cli.score_cmd import score_file
    from kinect_ukf_ros.io import SMOOTHED_COMMENT, is_smoothed, read_filtered_csv

    sample = REPO / "data" / "Ges01_wavehand.csv"
    out, plain = tmp_path / "s.csv", tmp_path / "f.csv"
    assert main(["filter", str(sample), "--exercise", "US", "--smooth", "-o", str(out)]) == 0
    assert main(["filter", str(sample), "--exercise", "US", "-o", str(plain)]) == 0
    assert out.read_text().splitlines()[0] == f"# {SMOOTHED_COMMENT}"
    assert is_smoothed(out) and not is_smoothed(plain)
    columns, table = read_filtered_csv(out)
    expected = filter_recording(TIMES, POSITIONS, STATES, PROFILE, parallel=False, limits=LIMITS, smooth=True)
    assert columns == list(expected.columns)
    np.testing.assert_array_equal(table, expected.table)
    fwd_columns, fwd_table = read_filtered_csv(plain)
    assert fwd_columns == columns and not np.array_equal(fwd_table, table)
    score, kind = score_file(out, "US")
    assert kind == "smoothed" and score.time_s is not None
    capsys.readouterr()


def test_evaluate_smooth_scores_the_smoother_beside_the_filter():
    """On a seeded simulation the smoothed estimate is closer to the truth than the causal one,
    without its lag, within the ranges; the evaluate checks name each of the issue's bars."""
    from kinect_ukf_ros.cli.evaluate_cmd import checks
    from kinect_ukf_ros.evaluation.compare import evaluate_simulation
    from kinect_ukf_ros.evaluation.simulate import simulate

    r = evaluate_simulation(simulate("2MS", 8.0, 1), methods=("raw", "holt", "one_euro", "ukf", "ukf_smooth"))
    u, s = r["ukf"], r["ukf_smooth"]
    assert s["rmse_mm"] < u["rmse_mm"] and abs(s["lag_ms"]) < abs(u["lag_ms"])
    assert s["out_of_range_frames"] == 0
    names = [name for name, _, _ in checks({"2MS": r})]
    for bar in (
        "RMSE <= 0.8x ukf",
        "knee flexion RMSE <= 3 deg",
        "hip flexion RMSE <= 3 deg",
        "lag 0 +- 1 frame",
        "length SD <= ukf",
    ):
        assert f"2MS: ukf_smooth {bar}" in names, bar


def test_plot_smooth_with_an_already_filtered_csv_is_one_line_exit_2(tmp_path, capsys):
    from kinect_ukf_ros.cli import main

    sample = REPO / "data" / "Ges01_wavehand.csv"
    assert main(["plot", str(sample), "--filtered", str(sample), "--smooth", "-o", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "--smooth" in err and len(err.strip().splitlines()) == 1


def test_evaluate_recordings_refuses_smooth_in_one_line(tmp_path, capsys):
    from kinect_ukf_ros.cli import main

    assert main(["evaluate", "--recordings", str(tmp_path), "--exercise", "US", "--smooth"]) == 2
    err = capsys.readouterr().err
    assert "--smooth" in err and len(err.strip().splitlines()) == 1


def test_smoothing_in_place_gives_the_same_results():
    """The smoothed results put into the forward pass's own list equal those in a new list."""
    f, out = run_logged("upper")
    whole = f.smoothed(out)
    filtered = list(out)
    same = f.smoothed(out, release=True, in_place=True)
    assert same is out and all(a is not b for a, b in zip(same, filtered))
    for a, b in zip(whole, same):
        np.testing.assert_array_equal(a.positions_m, b.positions_m)
        np.testing.assert_array_equal(a.angles_rad, b.angles_rad)
        np.testing.assert_array_equal(a.root_velocity_m_s, b.root_velocity_m_s)
        np.testing.assert_array_equal(a.angle_sd_rad, b.angle_sd_rad)
