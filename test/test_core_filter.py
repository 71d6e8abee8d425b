"""The chain filter: convergence, recovered angles, constant lengths, tracking states,
the filterpy reference path, and the parallel pipeline."""

import copy

import numpy as np
import pytest

from kinect_ukf_ros.config import load_limits, load_profile, load_profiles
from kinect_ukf_ros.core.calibration import DEFAULT_LENGTHS_M
from kinect_ukf_ros.core.chain_filter import ENGINES, ChainFilter, filter_chain
from kinect_ukf_ros.core.chains import CHAINS
from kinect_ukf_ros.core.kinematics import forward_kinematics
from kinect_ukf_ros.core.merge import MODELLED_JOINTS, merge_step, output_columns
from kinect_ukf_ros.core.pipeline import filter_recording
from kinect_ukf_ros.core.profiles import chain_value_velocity_idx, process_covariance
from kinect_ukf_ros.core.skeleton import JOINT_INDEX, N_JOINTS
from kinect_ukf_ros.core.structured_ukf import StructuredUKF
from kinect_ukf_ros.core.ukf import BatchedUKF, FilterpyUKF
from kinect_ukf_ros.evaluation.synthetic import chain_directions, sinusoidal_recording

LIMITS = load_limits()


def matched(exercise, r=1e-6):
    """The exercise's profile with R matched to noise-free input."""
    d = copy.deepcopy(load_profiles()[exercise])
    d["observation_variance_m2"] = r
    return d


def static_frames(chain, angles, seconds=20.0, root=(0.0, -0.3, 2.5)):
    n = int(seconds * 30)
    t = np.arange(n) / 30.0
    L = np.array([DEFAULT_LENGTHS_M[k] for k in chain.link_names])
    x = chain.make_state(root, np.zeros(3), angles, np.zeros_like(angles), L)
    p = forward_kinematics(chain, x, chain_directions(chain.name))
    pos = np.full((n, N_JOINTS, 3), np.nan)
    st = np.zeros((n, N_JOINTS), dtype=np.int8)
    pos[:, chain.joint_indices] = p
    st[:, chain.joint_indices] = 2
    return t, pos, st, p


RANGES_DEG = {"flexion": (0, 60), "abduction": (-20, 20), "rotation": (-20, 20)}


def random_lower_posture(rng):
    chain = CHAINS["lower"]
    a = np.zeros(len(chain.dof_names))
    for i, name in enumerate(chain.dof_names):
        lo, hi = (
            (20, 90)
            if name.startswith("knee")
            else (-20, 20)
            if name.startswith("ankle")
            else RANGES_DEG[name.rsplit("_", 1)[1]]
        )
        a[i] = np.radians(rng.uniform(lo, hi))
    a[0:2] = 0.0  # pelvis upright, as the calibration frame assumes
    a[2] = rng.uniform(-0.5, 0.5)  # any heading
    return a


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lower_angles_are_recovered_from_noise_free_positions(seed):
    chain = CHAINS["lower"]
    a = random_lower_posture(np.random.default_rng(seed))
    t, pos, st, truth = static_frames(chain, a)
    res = filter_chain("lower", load_profile(matched("US")), t, pos, st, limits=LIMITS)
    err_deg = np.degrees(np.abs(res[-1].angles_rad - a))
    assert err_deg.max() < 0.5, dict(zip(chain.dof_names, err_deg.round(3)))
    assert np.abs(res[-1].positions_m - truth).max() < 1e-3


@pytest.mark.parametrize("seed", [0, 1])
def test_upper_elbow_angles_and_positions_are_recovered(seed):
    # The upper chain is redundant (a twist can sit in spine_base, spine_mid or the
    # clavicles), so only invariant angles are identifiable: the elbows.
    chain = CHAINS["upper"]
    rng = np.random.default_rng(seed)
    a = np.radians(rng.uniform(-15, 15, len(chain.dof_names)))
    a[0:3] = 0.0
    for side in ("left", "right"):
        a[chain.dof_names.index(f"elbow_{side}_flexion")] = np.radians(rng.uniform(20, 120))
        a[chain.dof_names.index(f"shoulder_{side}_abduction")] = np.radians(rng.uniform(10, 40))
    t, pos, st, truth = static_frames(chain, a)
    res = filter_chain("upper", load_profile(matched("US")), t, pos, st, limits=LIMITS)
    for side in ("left", "right"):
        i = chain.dof_names.index(f"elbow_{side}_flexion")
        assert abs(np.degrees(res[-1].angles_rad[i] - a[i])) < 0.5
    # Measured 1.4-3.2 mm: the redundant upper chain keeps a larger posterior spread, and
    # the unscented mean of a curved H sits that far from H at the posterior mean.
    assert np.abs(res[-1].positions_m - truth).max() < 4e-3


@pytest.mark.parametrize("exercise", ["2MS", "US"])
def test_converges_on_noise_free_motion(exercise):
    # Every DOF moving at once (+-0.1 rad at 0.3 Hz), each chain starting from the generic
    # standing posture of these profiles. Measured over the last 2 s: lower 0.1-0.3 mm RMS,
    # upper 0.5 mm RMS (1.6 mm at worst, at the wrists).
    rec = sinusoidal_recording(12.0, seed=4, amplitude_rad=0.1, frequency_hz=0.3)
    for name in ("lower", "upper"):
        res = filter_chain(
            name, load_profile(matched(exercise)), rec.times_s, rec.positions_m, rec.states, limits=LIMITS
        )
        est = np.stack([r.positions_m for r in res])
        err = np.linalg.norm(est - rec.truth_positions_m[name], axis=2)
        assert np.degrees(np.abs(rec.truth_angles_rad[name][0])).max() > 10  # it starts away from the truth
        assert np.sqrt(np.mean(err[-60:] ** 2)) < 1e-3, (name, err[-60:].max())
        assert err[-60:].max() < 2e-3


@pytest.mark.parametrize("exercise", ["2MS", "30SCS", "8FUAG", "US"])
def test_filtered_lengths_hold_while_the_input_breathes_by_centimetres(exercise):
    rec = sinusoidal_recording(10.0, seed=5, noise_m=0.004)
    pos = rec.positions_m.copy()
    t = rec.times_s
    # Move the knees and elbows along their limbs by +-3 cm: thigh, shank, upper arm and
    # forearm lengths in the input vary by ~6 cm peak to peak, as Kinect v2 skeletons do.
    for joint, a, b, f in (
        ("knee_left", "hip_left", "ankle_left", 0.5),
        ("knee_right", "hip_right", "ankle_right", 0.7),
        ("elbow_left", "shoulder_left", "wrist_left", 0.6),
    ):
        u = pos[:, JOINT_INDEX[b]] - pos[:, JOINT_INDEX[a]]
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        pos[:, JOINT_INDEX[joint]] += 0.03 * np.sin(2 * np.pi * f * t)[:, None] * u
    raw_thigh = np.linalg.norm(pos[:, JOINT_INDEX["knee_left"]] - pos[:, JOINT_INDEX["hip_left"]], axis=1)
    assert np.ptp(raw_thigh) > 0.05 and raw_thigh.std() > 0.02
    for name in ("lower", "upper"):
        res = filter_chain(name, load_profile(exercise), t, pos, rec.states, limits=LIMITS)
        sd = np.stack([r.lengths_m for r in res])[30:].std(axis=0)
        # Measured: under 0.2 mm everywhere except the lower chain under 2MS and 30SCS
        # (their loose lower-body R/Q ratio lets a 6 cm breathing through at ~1.2 mm SD).
        limit = 1.5e-3 if (name == "lower" and exercise in ("2MS", "30SCS")) else 1e-3
        assert sd.max() < limit, dict(zip(CHAINS[name].link_names, sd.round(5)))
        assert sd.max() < raw_thigh.std() / 10


@pytest.mark.parametrize("name", ["lower", "upper"])
def test_one_step_from_the_same_state_is_the_same_in_both_paths(name):
    rec = sinusoidal_recording(2.0, seed=17, noise_m=0.01, inferred_fraction=0.1, missing_fraction=0.05)
    fast = ChainFilter(
        name, load_profile("2MS"), calibration_frames=1, engine="fast", limits=LIMITS
    )  # the full-state batched engine
    ref = ChainFilter(name, load_profile("2MS"), calibration_frames=1, engine="filterpy", limits=LIMITS)
    fast.push(rec.times_s[0], rec.positions_m[0], rec.states[0])
    ref.push(rec.times_s[0], rec.positions_m[0], rec.states[0])
    for i in range(1, 40):
        fast.ukf.x, fast.ukf.P = ref.ukf.x.copy(), ref.ukf.P.copy()  # both from the same state
        iterations = fast.ukf.iterations, ref.ukf.iterations
        a = fast.push(rec.times_s[i], rec.positions_m[i], rec.states[i])[0]
        b = ref.push(rec.times_s[i], rec.positions_m[i], rec.states[i])[0]
        assert a.n_observed == b.n_observed
        # Both re-linearise the same updates the same number of times (ukf.iterate_update).
        # The unscented sums' 1/alpha^2 (1e6) weights amplify rounding, through each
        # re-linearisation too, by an amount that depends on BLAS's summation order (numpy
        # builds differ): up to ~1e-8 in the state has been seen. The bounds are six orders
        # of magnitude below the 1 cm observation noise.
        k = fast.ukf.iterations - iterations[0]
        assert k == ref.ukf.iterations - iterations[1]
        assert np.abs(fast.state - ref.state).max() < 1e-6
        assert np.abs(a.positions_m - b.positions_m).max() < 1e-8
        assert abs(a.nis - b.nis) < 1e-6 * max(1.0, b.nis)


def test_fast_path_equals_the_filterpy_path():
    # Whole trajectories: per-step differences of 1e-14 (cross-covariance summation order)
    # are amplified by the 1/alpha^2 sigma-point weights and carried by the filter, so the
    # velocity states end up to a few 1e-8 apart (see core/ukf.py); positions, angles
    # and lengths stay within 1e-8.
    # 6 s (180 frames, 170 inferred and ~1200 missing joint observations; was 10 s): the same code in every
    # step, and the length re-calibration at 4 s moves no link here at either length.
    rec = sinusoidal_recording(6.0, seed=3, noise_m=0.01, inferred_fraction=0.05, missing_fraction=0.03)
    assert len(rec.times_s) == 180
    for name in ("lower", "upper"):
        fast = filter_chain(
            name, load_profile("2MS"), rec.times_s, rec.positions_m, rec.states, engine="fast", limits=LIMITS
        )
        ref = filter_chain(
            name, load_profile("2MS"), rec.times_s, rec.positions_m, rec.states, engine="filterpy", limits=LIMITS
        )
        assert len(fast) == len(ref) == 180
        for key, tol in (("positions_m", 1e-8), ("angles_rad", 1e-8), ("lengths_m", 1e-8), ("velocities_rad_s", 1e-7)):
            diff = max(np.abs(getattr(a, key) - getattr(b, key)).max() for a, b in zip(fast, ref))
            assert diff <= tol, (name, key, diff)
        assert [a.n_observed for a in fast] == [b.n_observed for b in ref]


def test_tracking_states_shape_the_update():
    rec = sinusoidal_recording(2.0, seed=6, noise_m=0.005)
    st = rec.states.copy()
    pos = rec.positions_m.copy()
    st[40, JOINT_INDEX["knee_left"]] = 0  # one not-tracked joint: the observation shrinks
    pos[40, JOINT_INDEX["knee_left"]] = np.nan
    lower_joints = CHAINS["lower"].joint_indices
    st[45, lower_joints] = 0  # the whole lower body lost: predict-only
    pos[45, lower_joints] = np.nan
    st[50, JOINT_INDEX["ankle_right"]] = 1  # inferred: still used
    res = filter_chain("lower", load_profile("2MS"), rec.times_s, pos, st, limits=LIMITS)
    assert res[39].n_observed == 9 and res[40].n_observed == 8
    assert res[45].predict_only and res[45].n_observed == 0 and res[45].nis == 0.0
    assert res[50].n_observed == 9
    for r in res:
        assert np.isfinite(r.positions_m).all() and np.isfinite(r.angles_rad).all() and np.isfinite(r.nis)


def test_inferred_joints_count_less():
    rec = sinusoidal_recording(3.0, seed=7)
    jump = rec.positions_m.copy()
    k = JOINT_INDEX["foot_right"]
    jump[60:, k] += [0.0, 0.0, -0.1]  # the foot jumps 10 cm at frame 60
    inferred = rec.states.copy()
    inferred[60:, k] = 1
    tracked = filter_chain("lower", load_profile("2MS"), rec.times_s, jump, rec.states, limits=LIMITS)
    trusted_less = filter_chain("lower", load_profile("2MS"), rec.times_s, jump, inferred, limits=LIMITS)
    foot = CHAINS["lower"].joint_names.index("foot_right")
    pulled = abs(tracked[62].positions_m[foot, 2] - rec.truth_positions_m["lower"][62, foot, 2])
    pulled_inferred = abs(trusted_less[62].positions_m[foot, 2] - rec.truth_positions_m["lower"][62, foot, 2])
    assert pulled_inferred < pulled


def test_calibration_waits_then_releases_every_buffered_frame():
    rec = sinusoidal_recording(2.0, seed=8)
    f = ChainFilter("upper", load_profile("US"), limits=LIMITS)
    counts = [len(f.push(t, p, s)) for t, p, s in zip(rec.times_s, rec.positions_m, rec.states)]
    assert counts[:29] == [0] * 29 and counts[29] == 30 and set(counts[30:]) == {1}
    short = ChainFilter("upper", load_profile("US"), limits=LIMITS)
    for i in range(10):
        assert short.push(rec.times_s[i], rec.positions_m[i], rec.states[i]) == []
    assert len(short.flush()) == 10


def test_frames_before_the_body_appears_are_ignored_and_stale_stamps_dropped():
    rec = sinusoidal_recording(2.0, seed=9)
    f = ChainFilter("lower", load_profile("2MS"), calibration_frames=5, limits=LIMITS)
    empty = np.full((N_JOINTS, 3), np.nan)
    assert f.push(0.0, empty, np.zeros(N_JOINTS)) == []
    out = []
    for t, p, s in zip(rec.times_s[:10] + 1.0, rec.positions_m, rec.states):
        out += f.push(t, p, s)
    assert len(out) == 10 and out[0].time_s == 1.0
    assert f.push(out[-1].time_s, rec.positions_m[10], rec.states[10]) == []  # same stamp again
    assert f.push(out[-1].time_s - 0.1, rec.positions_m[10], rec.states[10]) == []  # backwards
    assert f.counters.dropped == 2


def test_gaps_predict_with_the_q_of_the_elapsed_time():
    rec = sinusoidal_recording(3.0, seed=10)
    keep = np.ones(len(rec.times_s), bool)
    keep[50:54] = False  # four frames missing
    res = filter_chain(
        "lower", load_profile("2MS"), rec.times_s[keep], rec.positions_m[keep], rec.states[keep], limits=LIMITS
    )
    f = ChainFilter("lower", load_profile("2MS"), limits=LIMITS)
    for t, p, s in zip(rec.times_s[:50], rec.positions_m[:50], rec.states[:50]):
        f.push(t, p, s)
    P_before = f.covariance.copy()
    f.ukf.predict(f._transition(5 / 30), process_covariance(f._q, f._advance_idx, 5 / 30))
    grown_5 = np.diag(f.covariance) - np.diag(P_before)
    assert len(res) == keep.sum()
    assert np.all(np.diag(f.covariance) > np.diag(P_before))
    assert grown_5[CHAINS["lower"].length_idx].min() >= 5 * 1e-9 * (1 - 1e-6)


@pytest.mark.parametrize("name", ["lower", "upper"])
def test_q_of_one_frame_is_the_table_and_of_k_frames_k_per_frame_steps(name):
    chain = CHAINS[name]
    for exercise in ("2MS", "US"):
        q = load_profile(exercise).process_variance(chain)
        pairs = chain_value_velocity_idx(chain)
        assert np.array_equal(process_covariance(q, pairs, 1 / 30), np.diag(q))
        F = np.eye(chain.n)
        F[pairs[0], pairs[1]] = 1 / 30
        Q1 = np.diag(q)
        acc = Q1.copy()
        for k in range(2, 8):
            acc = F @ acc @ F.T + Q1  # one more per-frame prediction, no observation between
            Qk = process_covariance(q, pairs, k / 30)
            assert np.allclose(Qk, acc, rtol=1e-12, atol=1e-15 * np.abs(acc).max()), k


@pytest.mark.parametrize("s", [0.3, 0.97, 1.0, 1.03, 1.5, 2.0, 6.0, 30.0, 300.0])
def test_q_of_any_elapsed_time_is_positive_semidefinite(s):
    chain = CHAINS["lower"]
    q = load_profile("2MS").process_variance(chain)
    Q = process_covariance(q, chain_value_velocity_idx(chain), s / 30)
    pos, vel = chain_value_velocity_idx(chain)
    det = Q[pos, pos] * Q[vel, vel] - Q[pos, vel] ** 2  # the 2x2 block of each pair
    assert np.all(np.diag(Q) > 0) and np.all(det >= -1e-12 * (Q[pos, pos] * Q[vel, vel]))
    assert np.allclose(Q, Q.T)


def test_reinitialises_after_the_body_was_lost_longer_than_the_profile_allows():
    rec = sinusoidal_recording(4.0, seed=11)
    st = rec.states.copy()
    pos = rec.positions_m.copy()
    st[60:90] = 0  # one second away
    pos[60:90] = np.nan
    res = filter_chain("upper", load_profile("US"), rec.times_s, pos, st, limits=LIMITS)
    assert res[89].reinits == 0 and res[90].reinits == 1
    np.testing.assert_allclose(res[90].lengths_m, res[59].lengths_m, atol=1e-4)


def test_set_profile_keeps_the_state():
    rec = sinusoidal_recording(2.0, seed=12)
    f = ChainFilter("lower", load_profile("2MS"), limits=LIMITS)
    for t, p, s in zip(rec.times_s[:40], rec.positions_m[:40], rec.states[:40]):
        f.push(t, p, s)
    x = f.state.copy()
    f.set_profile(load_profile("US"))
    np.testing.assert_array_equal(f.state, x)
    r = f.push(rec.times_s[40], rec.positions_m[40], rec.states[40])[0]
    assert r.profile == "US" and r.reinits == 0


def test_a_broken_covariance_is_repaired_and_counted():
    rec = sinusoidal_recording(2.0, seed=13)
    f = ChainFilter("lower", load_profile("2MS"), limits=LIMITS)
    for t, p, s in zip(rec.times_s[:35], rec.positions_m[:35], rec.states[:35]):
        f.push(t, p, s)
    P = f.ukf.P.copy()
    P[5, 5] = -1.0  # not positive definite
    f.ukf.P = P
    r = f.push(rec.times_s[35], rec.positions_m[35], rec.states[35])[0]
    assert r.repairs >= 1
    assert np.isfinite(r.positions_m).all()
    assert np.linalg.eigvalsh(f.covariance).min() > 0


ENGINE_CLASSES = {
    "structured": lambda x0, P0, repairs: StructuredUKF(x0, P0, np.arange(len(x0)), repairs=repairs),
    "fast": BatchedUKF,
    "filterpy": FilterpyUKF,
}


@pytest.mark.parametrize("engine", sorted(ENGINES))
def test_engines_share_one_interface(engine):
    # The same batched hx, settable x and P, and a repair count carried from the constructor.
    n = 4
    fx = lambda x: x * 2.0  # noqa: E731 (elementwise over leading axes)
    hx = lambda x: x[..., :2] + 1.0  # noqa: E731
    ukf = ENGINE_CLASSES[engine](np.zeros(n), np.eye(n), repairs=3)
    assert ukf.repairs == 3
    ukf.x, ukf.P = np.arange(n, dtype=float), np.eye(n) * 0.5
    ukf.predict(fx, np.zeros((n, n)))
    assert np.allclose(ukf.x, 2.0 * np.arange(n)) and np.allclose(ukf.P, 2.0 * np.eye(n))
    _, zp, S = ukf.predict_observation(np.eye(2), hx)
    assert np.allclose(zp, [1.0, 3.0]) and np.allclose(S, 3.0 * np.eye(2))
    nis = ukf.update(np.array([2.0, 3.0]), np.eye(2), hx)
    assert np.isclose(nis, 1.0 / 3.0)  # innovation (1, 0), S = 3 I
    assert np.allclose(ukf.x, [2.0 / 3.0, 2.0, 4.0, 6.0])  # gain P / S = 2/3 on the first state
    ukf.P = -np.eye(n)  # not positive definite: the next sigma points need a repair
    ukf.redraw()
    assert ukf.repairs == 4


def test_non_finite_updates_are_discarded():
    rec = sinusoidal_recording(2.0, seed=14)
    f = ChainFilter("lower", load_profile("2MS"), limits=LIMITS)
    for t, p, s in zip(rec.times_s[:35], rec.positions_m[:35], rec.states[:35]):
        f.push(t, p, s)
    huge = rec.positions_m[35].copy()
    huge[JOINT_INDEX["knee_left"]] = 1e308
    r = f.push(rec.times_s[35], huge, rec.states[35])[0]
    assert np.isfinite(r.positions_m).all() and np.isfinite(r.angles_rad).all() and np.isfinite(r.nis)


def test_merge_averages_the_two_roots():
    rec = sinusoidal_recording(2.0, seed=15, noise_m=0.01)
    lo = filter_chain("lower", load_profile("2MS"), rec.times_s, rec.positions_m, rec.states, limits=LIMITS)[-1]
    up = filter_chain("upper", load_profile("2MS"), rec.times_s, rec.positions_m, rec.states, limits=LIMITS)[-1]
    m = merge_step(lo, up)
    assert m.joint_names == MODELLED_JOINTS and len(MODELLED_JOINTS) == 19
    root = (lo.positions_m[0] + up.positions_m[0]) / 2
    np.testing.assert_allclose(m.positions_m[0], root)
    knee = m.positions_m[m.joint_names.index("knee_left")]
    np.testing.assert_allclose(knee, lo.positions_m[2] + root - lo.positions_m[0])
    row = m.row()
    assert len(row) == len(output_columns()) and np.isfinite(row).all()
    only = merge_step(lo, None).row()
    assert np.isnan(only[output_columns().index("elbow_left_flexion")])
    np.testing.assert_allclose(only[1:4], lo.positions_m[0])


def test_parallel_pipeline_equals_sequential_and_the_chain_filters():
    rec = sinusoidal_recording(3.0, seed=16, noise_m=0.01)
    par = filter_recording(
        rec.times_s, rec.positions_m, rec.states, load_profile("30SCS"), parallel=True, limits=LIMITS
    )
    seq = filter_recording(
        rec.times_s, rec.positions_m, rec.states, load_profile("30SCS"), parallel=False, limits=LIMITS
    )
    np.testing.assert_array_equal(par.table, seq.table)
    assert par.table.shape == (90, len(output_columns())) and np.isfinite(par.table).all()
    lo = filter_chain("lower", load_profile("30SCS"), rec.times_s, rec.positions_m, rec.states, limits=LIMITS)
    np.testing.assert_array_equal(
        par.column("knee_left_flexion"),
        [r.angles_rad[CHAINS["lower"].dof_names.index("knee_left_flexion")] for r in lo],
    )
