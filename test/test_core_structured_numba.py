"""The compiled structured-UKF arithmetic (optional, numba) against the numpy path it replaces.

Tolerance: the compiled kernels compute the same formulas in another order (and apply the gain
through the Cholesky factor of S instead of S^-1), so the two paths differ by rounding, which
the filter's feedback carries along a recording: estimates within 1e-6 m on positions and
1e-5 rad on angles (measured: at most 2.4e-8 m and 8e-8 rad, docs/speed.md), every gating,
swap and observed-joint decision the same. The prediction is operation for operation the
numpy one: the same bits.
"""

import numpy as np
import pytest

from kinect_ukf_ros.config import load_limits, load_profile
from kinect_ukf_ros.core import calibration, chain_filter, kinematics, screening, structured_ukf
from kinect_ukf_ros.core.chain_filter import filter_chain
from kinect_ukf_ros.core.structured_ukf import StructuredUKF
from kinect_ukf_ros.core.ukf import linear_update, unscented_transform
from kinect_ukf_ros.evaluation.corruption import CorruptionConfig
from kinect_ukf_ros.evaluation.simulate import simulate

nb = pytest.importorskip("kinect_ukf_ros.core._structured_numba")

POS_TOL_M = 1e-6
ANGLE_TOL_RAD = 1e-5


@pytest.fixture
def numpy_path(monkeypatch):
    """A context in which every kernel is switched off (the path without numba)."""

    def switch_off():
        monkeypatch.setattr(structured_ukf, "_kernels", None)
        monkeypatch.setattr(screening, "_kernels", None)
        monkeypatch.setattr(calibration, "_kernels", None)
        monkeypatch.setattr(chain_filter, "_kernels", None)
        monkeypatch.setattr(kinematics, "_kernel", None)

    return switch_off


def _covariance(rng, n):
    a = rng.normal(size=(n, n))
    return a @ a.T / n + 0.1 * np.eye(n)


def test_prediction_has_the_numpy_paths_bits():
    rng = np.random.default_rng(1)
    n = 12
    x, P, Q = rng.normal(size=n), _covariance(rng, n), 0.01 * _covariance(rng, n)
    Q.flags.writeable = False  # as ChainFilter keeps it
    pos, vel = np.arange(6, dtype=np.int64), np.arange(6, 12, dtype=np.int64)

    def fx(s):
        out = s.copy()
        out[..., pos] += 0.04 * s[..., vel]
        return out

    x1, P1 = nb.predict(x, P, Q, pos, vel, 0.04)
    P_ref = fx(fx(P).T) + Q
    assert np.array_equal(x1, fx(x))
    assert np.array_equal(P1, 0.5 * (P_ref + P_ref.T))


def test_kernels_agree_with_the_numpy_formulas():
    rng = np.random.default_rng(2)
    n, obs = 10, np.array([0, 2, 3, 5, 7])
    x, P = rng.normal(size=n), _covariance(rng, n)
    u = StructuredUKF(x, P, obs)
    u.redraw()
    ref = StructuredUKF(x, P, obs)
    ref._nb = None
    ref.redraw()
    np.testing.assert_allclose(u.sigmas, ref.sigmas, rtol=0, atol=1e-12)
    np.testing.assert_allclose(u._Lx, ref._Lx, rtol=0, atol=1e-12)
    h = np.tanh(u.sigmas[:, :6]) + u.sigmas[:, 1:7] ** 2
    R = 0.1 * np.eye(6)
    zp, S = nb.unscented(h, u._Wm, u._Wc, R)
    zp_ref, S_ref = unscented_transform(h, u._Wm, u._Wc, R)
    np.testing.assert_allclose(zp, zp_ref, rtol=0, atol=1e-9)
    np.testing.assert_allclose(S, S_ref, rtol=1e-7, atol=1e-9)
    idx, z, r = np.array([1, 4, 8], dtype=np.int64), rng.normal(size=3), np.array([0.1, 0.2, 0.3])
    x1, P1, ok = nb.linear_update(x, P, idx, z, r)
    x_ref, P_ref = linear_update(x, P, idx, z, r)
    assert ok
    np.testing.assert_allclose(x1, x_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(P1, P_ref, rtol=0, atol=1e-12)
    assert np.array_equal(P1, P1.T)
    S3 = _covariance(rng, 9)
    y = rng.normal(size=(3, 3))
    info = nb.block_information(S3, 3)
    ref_info = np.linalg.inv(np.stack([S3[3 * j : 3 * j + 3, 3 * j : 3 * j + 3] for j in range(3)]))
    np.testing.assert_allclose(info, ref_info, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(nb.mahalanobis2(y, info), np.einsum("ji,jik,jk->j", y, ref_info, y), rtol=1e-12)


def test_a_covariance_that_is_not_positive_definite_is_repaired_and_counted():
    n, obs = 6, np.array([0, 1, 2])
    P = np.eye(n)
    P[4, 4] = -1.0
    u = StructuredUKF(np.zeros(n), P, obs)
    u.redraw()
    assert u.repairs == 1
    assert np.linalg.eigvalsh(u.P).min() > 0
    assert np.isfinite(u.sigmas).all()
    ok = nb.draw(np.zeros(n), np.full((n, n), np.nan), u._perm, u._unperm, obs.astype(np.int64), 1.0)[-1]
    assert not ok


def _recordings():
    for ex, seed, faults in (("2MS", 1, True), ("US", 2, False)):
        o = simulate(ex, 12.0, seed, CorruptionConfig.faults() if faults else None).observed
        yield ex, (o.times_s, o.positions_m, o.states)


@pytest.mark.parametrize("chain", ["lower", "upper"])
def test_compiled_and_numpy_paths_agree_over_whole_recordings(chain, numpy_path):
    assert structured_ukf.BACKEND == "numba"
    runs = []
    for exercise, (t, p, s) in _recordings():
        runs.append(filter_chain(chain, load_profile(exercise), t, p, s, limits=load_limits()))
    numpy_path()
    for (exercise, (t, p, s)), fast in zip(_recordings(), runs):
        ref = filter_chain(chain, load_profile(exercise), t, p, s, limits=load_limits())
        assert len(fast) == len(ref)
        pos = max(float(np.abs(a.positions_m - b.positions_m).max()) for a, b in zip(fast, ref))
        ang = max(float(np.abs(a.angles_rad - b.angles_rad).max()) for a, b in zip(fast, ref))
        assert pos < POS_TOL_M and ang < ANGLE_TOL_RAD, (exercise, pos, ang)
        for attr in ("gated_mask", "swapped", "n_observed", "diverged"):
            assert [getattr(a, attr) for a in fast] == [getattr(b, attr) for b in ref], attr
        assert fast[-1].iterated_updates == ref[-1].iterated_updates


def test_the_fused_step_kernels_give_the_bits_of_their_parts():
    """predict_draw, observe and update_check are the kernels they chain, in one call each."""
    from kinect_ukf_ros.core.chains import CHAINS
    from kinect_ukf_ros.evaluation.synthetic import chain_directions

    chain = CHAINS["lower"]
    rng = np.random.default_rng(7)
    n = chain.n
    x = rng.normal(scale=0.3, size=n)
    x[chain.length_idx] = rng.uniform(0.1, 0.5, size=len(chain.length_idx))
    P, Q = 1e-3 * _covariance(rng, n), 1e-4 * _covariance(rng, n)
    pos = np.concatenate([np.arange(3), chain.angle_idx]).astype(np.int64)
    vel = np.concatenate([np.arange(3, 6), chain.vel_idx]).astype(np.int64)
    u = StructuredUKF(x, P, structured_ukf.observed_state_idx(chain))
    args = (u._perm, u._unperm, u._obs64, u._spread)
    fused = nb.predict_draw(x, P, Q, pos, vel, 1 / 30, *args)
    x1, P1 = nb.predict(x, P, Q, pos, vel, 1 / 30)
    parts = (x1, P1, *nb.draw(x1, P1, *args))
    assert all(np.array_equal(a, b) for a, b in zip(fused, parts))
    sig, Lx = fused[2], fused[4]
    joints = np.array([0, 2, 3, 5, 8], dtype=np.int64)
    kin = (*kinematics.kernel_arguments(chain, chain_directions("lower")), joints)
    R = np.diag(np.full(3 * joints.size, 1e-4))
    h, zp, S = nb.observe(sig, *kin, u._Wm, u._Wc, R)
    h_ref = kinematics.forward_kinematics(chain, sig, kin[4])[:, joints].reshape(len(sig), -1)
    assert np.array_equal(h, h_ref)
    assert all(np.array_equal(a, b) for a, b in zip((zp, S), nb.unscented(h_ref, u._Wm, u._Wc, R)))
    max_step = np.full(n, np.inf)
    max_step[chain.angle_idx] = np.pi
    for z in (zp + 0.01 * rng.normal(size=zp.size), zp + 0.3 * rng.normal(size=zp.size), zp.copy()):
        out = nb.update_check(x1, P1, Lx, h, zp, S, z, float(u._Wc[1]), max_step, 1e-4, R, 3.0, *kin)
        ref = nb.update(x1, P1, Lx, h, zp, S, z, float(u._Wc[1]))
        assert all(np.array_equal(a, b) for a, b in zip(out[:6], ref))
        moved, too_far = nb.step_sizes(ref[0], x1, max_step, 1e-4)
        h1 = kinematics.forward_kinematics(chain, ref[0], kin[4])[joints].ravel()
        holds = not moved or (not too_far and nb.linearisation_holds(z, h1, R, ref[3], 3.0))
        assert out[6] == holds


def test_the_per_frame_checks_agree_with_their_numpy_versions(monkeypatch):
    """hinge_jumps, tracked_lengths, within_limits and all_finite against the numpy code they skip."""
    from kinect_ukf_ros.core.chains import CHAINS
    from kinect_ukf_ros.core.limits import chain_bounds, clip_speed, clip_state

    chain = CHAINS["lower"]
    layout = screening.Layout.of_chain(chain)
    rng = np.random.default_rng(8)
    n_j = chain.n_obs
    lo, hi = chain_bounds(chain, load_limits())
    vel_idx = chain.vel_idx[:2].astype(np.int64)
    for trial in range(300):
        mask = rng.random(n_j) > 0.15
        rows = screening.MaskRows.of_mask(layout, mask)
        n = int(mask.sum())
        zpj = rng.normal(scale=0.5, size=(n, 3))
        zj = zpj + rng.normal(scale=0.02 if trial % 2 else 0.4, size=(n, 3))
        if trial % 7 == 0 and n:
            zj[0] = np.nan
        states = rng.integers(0, 3, size=n_j)
        pos = rng.normal(size=(n_j, 3))
        links = (chain.link_parent_obs, chain.link_child_obs)
        x = np.zeros(chain.n)
        x[chain.angle_idx] = rng.uniform(lo.clip(-3, 3), hi.clip(-3, 3)) + (rng.random(len(lo)) < 0.05)
        x[chain.vel_idx] = rng.normal(scale=8.0, size=len(chain.vel_idx))
        P = np.eye(chain.n)
        if trial % 11 == 0:
            P[3, 4] = np.inf
        fast = (
            screening.hinge_jumps(zj, zpj, mask, rows, layout, 1 + trial % 3),
            calibration.tracked_lengths(links, pos, states),
            nb.within_limits(x, chain.angle_idx.astype(np.int64), lo, hi, vel_idx, 15.0),
            chain_filter.ChainFilter._finite(x, P),
        )
        monkeypatch.setattr(screening, "_kernels", None)
        monkeypatch.setattr(calibration, "_kernels", None)
        monkeypatch.setattr(chain_filter, "_kernels", None)
        unchanged = clip_state(chain, x, lo, hi, P)[1] == 0 and clip_speed(x, vel_idx, 15.0)[1] == 0
        ref = (
            screening.hinge_jumps(zj, zpj, mask, rows, layout, 1 + trial % 3),
            calibration.tracked_lengths(links, pos, states),
            unchanged,
            chain_filter.ChainFilter._finite(x, P),
        )
        monkeypatch.undo()
        assert np.array_equal(fast[0], ref[0]), trial
        np.testing.assert_array_equal(fast[1], ref[1])  # the same bits (NaN where untracked)
        assert fast[2:] == ref[2:], trial


@pytest.mark.parametrize("name", ["lower", "upper"])
def test_compiled_screening_decides_as_the_numpy_one(name, monkeypatch):
    """screening.screen with its compiled parts and without, on random frames (joints left out,
    far off, swapped, refused for several frames): the same decisions, the same memory to rounding."""
    from kinect_ukf_ros.core.chains import CHAINS

    chain = CHAINS[name]
    layout = screening.Layout.of_chain(chain)
    rng = np.random.default_rng(9)
    lengths = rng.uniform(0.1, 0.5, size=len(chain.link_parent_obs))
    n_refused = 0
    for trial in range(200):
        mask = rng.random(chain.n_obs) > 0.1
        rows = screening.MaskRows.of_mask(layout, mask)
        n = int(mask.sum())
        zp = rng.normal(scale=0.4, size=3 * n + 6)
        S = _covariance(rng, 3 * n + 6) * rng.choice([1e-4, 1e-3, 1e-2])
        z = zp[: 3 * n] + rng.normal(scale=rng.choice([0.01, 0.05, 0.3]), size=3 * n)
        memory = screening.GateMemory(
            run=rng.integers(0, 8, size=chain.n_obs), level=rng.uniform(1.0, 40.0, size=chain.n_obs)
        )
        kw = dict(chi2=16.0, max_frames=5, length_tol_m=0.05, prediction=(zp, S), frames=1 + trial % 3)
        args = (z, np.full(n, 1e-4), mask, rows, layout, memory, lengths)
        fast = screening.screen(*args, **kw)
        monkeypatch.setattr(screening, "_kernels", None)
        ref = screening.screen(*args, **kw)
        monkeypatch.undo()
        for f in ("keep", "gated_mask", "swapped", "n_gated", "n_swaps", "n_downweighted"):
            assert np.array_equal(getattr(fast, f), getattr(ref, f)), (trial, f)
        assert np.array_equal(fast.z, ref.z)
        assert np.array_equal(fast.memory.run, ref.memory.run)
        np.testing.assert_allclose(fast.memory.level, ref.memory.level, rtol=1e-12)
        assert (fast.extra_cov_m2 is None) == (ref.extra_cov_m2 is None)
        n_refused += ref.n_gated
    assert n_refused > 0


def test_the_frame_kernels_give_the_numpy_expressions_bits():
    """frame_rows, observation and outputs: the chain filter's gathers and its result's SDs."""
    from kinect_ukf_ros.core.chains import CHAINS
    from kinect_ukf_ros.evaluation.synthetic import chain_directions

    chain = CHAINS["upper"]
    rng = np.random.default_rng(10)
    idx = chain.joint_indices.astype(np.int64)
    for trial in range(50):
        positions = rng.normal(size=(25, 3))
        positions[rng.random(25) < 0.1, rng.integers(0, 3)] = np.nan
        states = rng.integers(0, 3, size=25).astype(np.int8 if trial % 2 else np.int64)
        pos, st, mask, usable = nb.frame_rows(positions, states, idx, 0)
        ref_mask = (states[idx] > 0) & np.isfinite(positions[idx]).all(axis=1)
        assert np.array_equal(pos, positions[idx], equal_nan=True) and np.array_equal(st, states[idx])
        assert np.array_equal(mask, ref_mask) and usable == ref_mask.any()
        r_t, r_i = rng.uniform(1e-4, 1e-3, size=len(idx)), rng.uniform(1e-3, 1e-2, size=len(idx))
        z, r, R = nb.observation(pos, st, mask, r_t, r_i, 1)
        ref_r = np.where(st[mask] == 1, r_i[mask], r_t[mask])
        assert np.array_equal(z, pos[mask].ravel()) and np.array_equal(r, ref_r)
        assert np.array_equal(R, np.diag(np.repeat(ref_r, 3)))
    x = rng.normal(scale=0.3, size=chain.n)
    P = _covariance(rng, chain.n)
    P[3, 3], P[4, 4] = -1e-9, np.nan
    d = chain_directions("upper")
    positions, sd = nb.outputs(x, P, *kinematics.kernel_arguments(chain, d))
    assert np.array_equal(positions, kinematics.forward_kinematics(chain, x, d))
    assert np.array_equal(sd, np.sqrt(np.clip(np.diagonal(P), 0.0, None)), equal_nan=True)


def test_hinges_idle_is_no_knee_near_its_bound_and_none_held():
    x = np.array([0.5, -0.1, np.nan, 0.0])
    idx, near = np.array([0, 1], dtype=np.int64), np.array([0.0, 0.0])
    assert not nb.hinges_idle(x, idx, near, np.zeros(2, dtype=np.int64))  # x[1] <= 0
    assert nb.hinges_idle(x, idx, np.array([0.0, -0.2]), np.zeros(2, dtype=np.int64))
    assert not nb.hinges_idle(x, idx, np.array([0.0, -0.2]), np.array([0, 2], dtype=np.int64))
    assert nb.hinges_idle(x, np.array([2, 3], dtype=np.int64), np.array([0.0, -1.0]), np.zeros(2, dtype=np.int64))


def test_the_screening_index_tables_are_what_the_kernels_take():
    """The compiled screening passes Layout's and MaskRows' index arrays as they are (C-contiguous
    int64: the kernels' explicit signatures refuse anything else rather than convert it)."""
    from kinect_ukf_ros.core.chains import CHAINS

    for chain in CHAINS.values():
        layout = screening.Layout.of_chain(chain)
        mask = np.ones(chain.n_obs, bool)
        mask[2] = False
        rows = screening.MaskRows.of_mask(layout, mask)
        for a in (layout.link_parent, layout.link_child, layout.hinges, rows.row, rows.used, rows.swap_a, rows.swap_b):
            assert a.dtype == np.int64 and a.flags.c_contiguous
        assert rows.legs.dtype == np.int64


def test_a_prediction_that_is_not_positive_definite_is_repaired_as_the_numpy_path_does():
    """predict_draw declines a P that is not positive definite; the numpy path repairs and counts it."""
    rng = np.random.default_rng(11)
    n, obs = 8, np.array([0, 1, 2, 4, 5])
    pos, vel = np.array([0, 1, 2], dtype=np.int64), np.array([3, 6, 7], dtype=np.int64)

    def fx(s):
        out = s.copy()
        out[..., pos] += 0.04 * s[..., vel]
        return out

    fx.advance = (pos, vel, 0.04)
    Q = np.zeros((n, n))
    Q[5, 5] = -10.0  # P + Q indefinite
    x, P = rng.normal(size=n), _covariance(rng, n)
    fast, ref = StructuredUKF(x, P, obs), StructuredUKF(x, P, obs)
    ref._nb = None
    fast.predict(fx, Q)
    ref.predict(fx, Q)
    assert fast.repairs == ref.repairs == 1
    assert np.array_equal(fast.P, ref.P) and np.array_equal(fast.x, ref.x)
    np.testing.assert_allclose(fast.sigmas, ref.sigmas, rtol=0, atol=1e-12)


def test_lost_limbs_gives_the_numpy_versions_bits():
    """The lost-limb test (chain_filter.lost_limbs) compiled and in numpy: the same bit mask on random
    frames, about a quarter of them lost, some swapped, some with a stretched link or a joint not tracked."""
    rng = np.random.default_rng(7)
    f = chain_filter.ChainFilter("lower", load_profile("2MS"))
    table, tracked = f._limb_table, int(chain_filter.TrackingState.TRACKED)
    n_joints = len(f.chain.joint_names)
    x = np.zeros(f.chain.n)
    x[f.chain.length_idx] = 0.4
    masks = set()
    for _ in range(2000):
        obs = rng.normal(0.0, 0.3, (n_joints, 3))
        for a, b, c, _, _, _ in table:  # joints 0.4 m apart, give or take a stretch
            obs[b] = obs[a] + rng.choice([0.4, 0.6]) * np.array([0.0, -1.0, 0.0])
            obs[c] = obs[b] + rng.choice([0.4, 0.45]) * np.array([0.0, -1.0, 0.0])
        positions = obs + rng.choice([0.0, 0.3], (n_joints, 1)) * rng.normal(0.0, 1.0, (n_joints, 3))
        if rng.random() < 0.2:
            positions[table[0, 1:3]] = obs[table[1, 1:3]]  # the left leg's state on the right's observation
        states = rng.choice([1, 2, 2, 2], n_joints).astype(np.int64)
        mask = rng.random(n_joints) < 0.95
        args = (np.ascontiguousarray(obs), states, mask, np.ascontiguousarray(positions), x, table, 0.10, 0.15)
        got = nb.lost_limbs(*args, tracked)
        assert got == chain_filter.lost_limbs(*args, tracked)
        masks.add(got)
    assert masks == {0, 1, 2, 3}  # every outcome met
