"""The smoother's lag-one cross-covariance and the process noise's smoothed second moments (what the
EM estimate of Q averages) equal those of the joint Gaussian of every state given every observation,
computed by hand on a small linear model."""

from __future__ import annotations

import numpy as np
from filterpy.kalman import KalmanFilter

from kinect_ukf_ros.core.profiles import process_covariance
from kinect_ukf_ros.core.smoother import (
    MomentLog,
    increment_second_moment,
    lag_one_covariance,
    rts_step,
    smooth_increments,
    transition_matrix,
)

PAIRS = (np.array([0, 1]), np.array([2, 3]))
Q_FRAME = np.array([1e-4, 2e-4, 4e-3, 1e-3])
R_VAR = 1e-3


def small_case(seed=7, N=14):
    """A 2-D constant-velocity model (positions observed) with uneven dt (0 to 3 frames): the
    observations, F and Q per step, and filterpy's filtered moments."""
    rng = np.random.default_rng(seed)
    dts = rng.choice([0.0, 1 / 30, 2 / 30, 0.1], size=N)
    Fs = np.array([transition_matrix(4, PAIRS, dt) for dt in dts])
    Qs = np.array([process_covariance(Q_FRAME, PAIRS, dt) for dt in dts])
    zs = rng.normal(0, 0.05, (N, 2)) + np.linspace(0, 0.3, N)[:, None]
    kf = KalmanFilter(dim_x=4, dim_z=2)
    kf.x = np.array([0.0, 0.0, 0.5, -0.2])
    kf.P = np.diag([1e-2, 1e-2, 1.0, 1.0])
    kf.H = np.eye(2, 4)
    kf.R = np.eye(2) * R_VAR
    m0, P0 = kf.x.copy(), kf.P.copy()
    means, covs, _, _ = kf.batch_filter(zs, Fs=list(Fs), Qs=list(Qs))
    return dts, Fs, Qs, zs, m0, P0, means, covs


def joint_posterior(Fs, Qs, zs, m0, P0):
    """Mean (N*4,) and covariance (N*4, N*4) of all states x_0..x_N-1 given all observations, by
    conditioning the stacked Gaussian: x_k = F_k x_k-1 + w_k from x_-1 ~ N(m0, P0), y_k = H x_k + v_k."""
    N, n = len(Fs), 4
    # X = A [x_-1, w_0 .. w_N-1]; Phi(k, j) = F_k ... F_j+1
    A = np.zeros((N * n, (N + 1) * n))
    for k in range(N):
        Phi = np.eye(n)
        for j in range(k, -2, -1):  # j = k .. -1: the noise w_j (column j + 1), then x_-1 (column 0)
            A[k * n : (k + 1) * n, (j + 1) * n : (j + 2) * n] = Phi
            if j >= 0:
                Phi = Phi @ Fs[j]
    B = np.zeros(((N + 1) * n, (N + 1) * n))
    B[:n, :n] = P0
    for k in range(N):
        B[(k + 1) * n : (k + 2) * n, (k + 1) * n : (k + 2) * n] = Qs[k]
    mean = A @ np.concatenate([m0, np.zeros(N * n)])
    S = A @ B @ A.T
    H = np.zeros((N * 2, N * n))
    for k in range(N):
        H[2 * k : 2 * k + 2, k * n : k * n + 2] = np.eye(2)
    G = S @ H.T @ np.linalg.inv(H @ S @ H.T + R_VAR * np.eye(N * 2))
    return mean + G @ (zs.reshape(-1) - H @ mean), S - G @ H @ S


def test_lag_one_covariance_and_increment_moments_are_the_joint_gaussians():
    """P_k+1,k|N = P_k+1|N C_k^T is the cross block of the joint posterior, and the diagonal of
    E[(x_k+1 - F x_k)(...)^T | all data] is what the same posterior gives, at every step (to 1e-10)."""
    _, Fs, Qs, zs, m0, P0, means, covs = small_case()
    mu, Sigma = joint_posterior(Fs, Qs, zs, m0, P0)
    N, n = len(Fs), 4
    blk = lambda i, j: Sigma[i * n : (i + 1) * n, j * n : (j + 1) * n]  # noqa: E731
    x_s, P_s = means[-1], covs[-1]
    for k in range(N - 2, -1, -1):
        x_k, P_k, C = rts_step(means[k], covs[k], Fs[k + 1], Qs[k + 1], x_s, P_s, return_gain=True)
        np.testing.assert_allclose(x_k, mu[k * n : (k + 1) * n], rtol=0, atol=1e-10)
        np.testing.assert_allclose(P_k, blk(k, k), rtol=0, atol=1e-10)
        np.testing.assert_allclose(lag_one_covariance(P_s, C), blk(k + 1, k), rtol=0, atol=1e-10)
        a = np.zeros((n, N * n))  # e = x_k+1 - F x_k as a linear map of the stacked states
        a[:, (k + 1) * n : (k + 2) * n] = np.eye(n)
        a[:, k * n : (k + 1) * n] = -Fs[k + 1]
        e_mean, e_cov = a @ mu, a @ Sigma @ a.T
        np.testing.assert_allclose(
            increment_second_moment(x_k, P_k, x_s, P_s, C, Fs[k + 1]),
            e_mean**2 + np.diagonal(e_cov),
            rtol=1e-9,
            atol=1e-13,
        )
        x_s, P_s = x_k, P_k


def test_smooth_increments_over_a_log_are_the_joint_gaussians_within_segments():
    """Over a MomentLog (float64) with a segment starting at entry 8, ``smooth_increments`` yields
    every step inside a segment and none across the break; each equals the joint posterior of its
    own segment (the segment after the break smoothed as a recording of its own)."""
    dts, Fs, Qs, zs, m0, P0, means, covs = small_case(seed=11)
    log = MomentLog(4, dtype=np.float64)
    for k in range(len(dts)):
        log.append(means[k], covs[k], dts[k], start=k == 8)
    got = {k: (dt, m) for k, dt, m in smooth_increments(log, PAIRS, Q_FRAME)}
    assert sorted(got) == [k for k in range(len(dts) - 1) if k != 7]
    n = 4
    for lo, hi in ((0, 8), (8, len(dts))):
        # the segment's first state is its filtered one; its prior is what the filter had then
        if lo == 0:
            mu, Sigma = joint_posterior(Fs[:hi], Qs[:hi], zs[:hi], m0, P0)
        else:  # a segment start: the filter's posterior there is the segment's "prior + first update"
            mu, Sigma = _segment_posterior(Fs[lo:hi], Qs[lo:hi], zs[lo:hi], means[lo], covs[lo])
        for k in range(lo, hi - 1):
            j = k - lo
            a = np.zeros((n, (hi - lo) * n))
            a[:, (j + 1) * n : (j + 2) * n] = np.eye(n)
            a[:, j * n : (j + 1) * n] = -Fs[k + 1]
            dt, m = got[k]
            assert dt == dts[k + 1]
            np.testing.assert_allclose(m, (a @ mu) ** 2 + np.diagonal(a @ Sigma @ a.T), rtol=1e-9, atol=1e-13)


def _segment_posterior(Fs, Qs, zs, x_first, P_first):
    """Joint posterior of a segment whose first state is N(x_first, P_first) (the forward pass's
    posterior at its start, which holds that frame's observation already), given the later
    observations: what the smoother of a segment computes, since it never crosses into the one before."""
    N, n = len(Fs), 4
    A = np.zeros((N * n, N * n))
    for k in range(N):
        Phi = np.eye(n)
        for j in range(k, -1, -1):  # the noise w_j (j >= 1) or x_first (j = 0), column j
            A[k * n : (k + 1) * n, j * n : (j + 1) * n] = Phi
            Phi = Phi @ Fs[j] if j >= 1 else Phi
    B = np.zeros((N * n, N * n))
    B[:n, :n] = P_first
    for k in range(1, N):
        B[k * n : (k + 1) * n, k * n : (k + 1) * n] = Qs[k]
    mean = A @ np.concatenate([x_first, np.zeros((N - 1) * n)])
    S = A @ B @ A.T
    H = np.zeros(((N - 1) * 2, N * n))
    for k in range(1, N):
        H[2 * (k - 1) : 2 * k, k * n : k * n + 2] = np.eye(2)
    G = S @ H.T @ np.linalg.inv(H @ S @ H.T + R_VAR * np.eye((N - 1) * 2))
    return mean + G @ (zs[1:].reshape(-1) - H @ mean), S - G @ H @ S
