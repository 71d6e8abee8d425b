"""The structured UKF's arithmetic compiled with numba: the numeric core of ``structured_ukf.py``.

Optional: loaded by ``compiled.py`` (with ``_kinematics_numba.py``, both or neither); where numba
is not installed, or cannot serve, ``StructuredUKF`` keeps its numpy path. The same filter as that
path, by the same formulas up to the order of the sums, with one change of method: the gains are
applied through the Cholesky factor ``C`` of the innovation covariance (``S = C C^T``,
``V = C^-1 P_zx``: ``x += V^T C^-1 y``, ``P -= V^T V``) instead of ``K = P_xz S^-1``, which is never formed
(``test_core_structured_numba.py`` states the agreement). Plain loops, no BLAS or LAPACK (numba's
own would import scipy's, 0.2 s of CPU per process); every product is written so that its inner
loop runs along contiguous rows, the large ones (the cross covariance, ``P - W W^T``, S, the
Cholesky factors and the gain's solve) four dot products at a time. Also here: the chain filter's
and screening's per-frame arithmetic (the frame's rows, its observation, the gate and its memory,
the hinge test, the result's outputs), each the numpy code's numbers (where noted, the same bits)
in one call. ``cache=True``: compiled once for given sources and numba, loaded from the cache at
import (the cost per process is in docs/speed.md).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types

from ._kinematics_numba import forward_kinematics_kernel

_f8_1 = types.float64[::1]
_f8_2 = types.float64[:, ::1]
_f8_2_ro = types.Array(types.float64, 2, "C", readonly=True)
_i8_1 = types.int64[::1]
_OPTS = {"cache": True, "nogil": True, "error_model": "numpy"}
#: Where a kernel sums: the compiler may reorder the sums (and fuse multiply-adds) to vectorise
#: them; NaN and Inf keep their meaning (no "nnan"/"ninf").
_SUMS = dict(_OPTS, fastmath={"reassoc", "contract"})


@njit(
    [types.Tuple((_f8_1, _f8_2))(_f8_1, _f8_2, q, _i8_1, _i8_1, types.float64) for q in (_f8_2, _f8_2_ro)],
    **_OPTS,
)
def predict(x, P, Q, pos, vel, dt):
    """``x' = F x``, ``P' = F P F^T + Q`` symmetrised, for the constant-velocity ``F`` that adds
    ``dt`` times the states ``vel`` to the states ``pos``: the numpy path's ``fx(fx(P).T) + Q``
    operation by operation (the same bits)."""
    n, k = x.size, pos.size
    xo = x.copy()
    for j in range(k):
        xo[pos[j]] = x[pos[j]] + dt * x[vel[j]]
    A = P.copy()  # P F^T: the columns pos gain dt times the columns vel
    for i in range(n):
        for j in range(k):
            A[i, pos[j]] = P[i, pos[j]] + dt * P[i, vel[j]]
    B = A.T.copy()  # F A, as the rows of A^T through fx
    for i in range(n):
        for j in range(k):
            B[i, pos[j]] = A[pos[j], i] + dt * A[vel[j], i]
    out = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            out[i, j] = B[i, j] + Q[i, j]
    for i in range(n):
        for j in range(i, n):
            s = 0.5 * (out[i, j] + out[j, i])
            out[i, j] = s
            out[j, i] = s
    return xo, out


@njit(**_SUMS)
def _solve_rows(X, B, C, r0, r1, q):
    """Rows ``r0:r1`` of ``X``, columns ``:q``, with ``X[r, :q] C[:q, :q]^T = B[r, :q]`` (``C``
    lower with a nonzero diagonal; ``X`` may be ``C`` itself where ``r0 >= q``). Four rows at a
    time, so each row of ``C`` is read once per four."""
    r = r0
    while r + 3 < r1:
        X0, X1, X2, X3 = X[r], X[r + 1], X[r + 2], X[r + 3]
        for j in range(q):
            Cj = C[j]
            s0 = B[r, j]
            s1 = B[r + 1, j]
            s2 = B[r + 2, j]
            s3 = B[r + 3, j]
            for k in range(j):
                c = Cj[k]
                s0 -= X0[k] * c
                s1 -= X1[k] * c
                s2 -= X2[k] * c
                s3 -= X3[k] * c
            d = Cj[j]
            X0[j] = s0 / d
            X1[j] = s1 / d
            X2[j] = s2 / d
            X3[j] = s3 / d
        r += 4
    while r < r1:
        Xr = X[r]
        for j in range(q):
            Cj = C[j]
            s = B[r, j]
            for k in range(j):
                s -= Xr[k] * Cj[k]
            Xr[j] = s / Cj[j]
        r += 1


@njit(**_SUMS)
def _cholesky(A):
    """Lower ``L`` with ``L L^T = A`` (from the lower triangle of ``A``, four rows at a time: their
    part left of the diagonal block by :func:`_solve_rows`, then the block row by row), and
    whether ``A`` was positive definite (a pivot not > 0, or infinite, fails; NaN fails)."""
    n = A.shape[0]
    L = np.zeros((n, n))
    for i0 in range(0, n, 4):
        i1 = min(i0 + 4, n)
        _solve_rows(L, A, L, i0, i1, i0)
        for i in range(i0, i1):
            Li = L[i]
            for j in range(i0, i + 1):
                Lj = L[j]
                s = A[i, j]
                for k in range(j):
                    s -= Li[k] * Lj[k]
                if j < i:
                    Li[j] = s / Lj[j]
                elif not (s > 0.0) or s == np.inf:
                    return L, False
                else:
                    Li[i] = math.sqrt(s)
    return L, True


@njit(**_SUMS)
def _dots(A, B, upper):
    """``G[r, c] = A[r] . B[c]`` (``A`` (p, k), ``B`` (q, k)); with ``upper`` only ``c >= r`` is
    set. Four columns at a time, so each row of ``A`` is read once per four dot products (1.5-1.8x
    faster than one at a time at this project's sizes)."""
    p, k = A.shape
    q = B.shape[0]
    G = np.empty((p, q))
    for r in range(p):
        Ar = A[r]
        c = r if upper else 0
        while c + 3 < q:
            B0, B1, B2, B3 = B[c], B[c + 1], B[c + 2], B[c + 3]
            s0 = 0.0
            s1 = 0.0
            s2 = 0.0
            s3 = 0.0
            for j in range(k):
                a = Ar[j]
                s0 += a * B0[j]
                s1 += a * B1[j]
                s2 += a * B2[j]
                s3 += a * B3[j]
            G[r, c] = s0
            G[r, c + 1] = s1
            G[r, c + 2] = s2
            G[r, c + 3] = s3
            c += 4
        while c < q:
            Bc = B[c]
            s = 0.0
            for j in range(k):
                s += Ar[j] * Bc[j]
            G[r, c] = s
            c += 1
    return G


@njit(
    types.Tuple((_f8_2, _f8_2, _f8_2, types.boolean))(_f8_1, _f8_2, _i8_1, _i8_1, _i8_1, types.float64),
    **_OPTS,
)
def draw(x, P, perm, unperm, obs, c):
    """Sigma points of ``(x, P)`` over the ``obs`` states, as ``StructuredUKF.redraw``:
    ``(sigmas (2 n_o + 1, n), U (n_o, n_o), Lx (n, n_o), ok)`` with ``U`` the spread (upper,
    ``U^T U = c^2 P_oo``) and ``Lx`` the first ``n_o`` columns of ``c L`` (``P = L L^T``, observed
    states first), rows in state order; ``ok`` False where P is not positive definite."""
    n, n_o = x.size, obs.size
    Pp = np.empty((n, n))
    for i in range(n):
        for j in range(n):
            Pp[i, j] = P[perm[i], perm[j]]
    L, ok = _cholesky(Pp)
    sig = np.empty((2 * n_o + 1, n))
    U = np.empty((n_o, n_o))
    Lx = np.empty((n, n_o))
    if not ok:
        return sig, U, Lx, False
    for i in range(n_o):
        for j in range(n_o):
            U[i, j] = c * L[j, i]
    for r in range(n):
        for i in range(n_o):
            Lx[r, i] = c * L[unperm[r], i]
    for r in range(2 * n_o + 1):
        sig[r] = x
    for i in range(n_o):
        for j in range(n_o):
            sig[1 + i, obs[j]] += U[i, j]
            sig[1 + n_o + i, obs[j]] -= U[i, j]
    return sig, U, Lx, True


@njit(types.Tuple((_f8_1, _f8_2))(_f8_2, _f8_1, _f8_1, _f8_2), **_SUMS)
def unscented(h, Wm, Wc, R):
    """``ukf.unscented_transform(h, Wm, Wc, R)``, expanded about the centre point likewise."""
    N, m = h.shape
    aT = np.empty((m, N))  # a = h - h_0, transposed
    awT = np.empty((m, N))  # Wc_i a_i, transposed
    for i in range(N):
        for j in range(m):
            v = h[i, j] - h[0, j]
            aT[j, i] = v
            awT[j, i] = Wc[i] * v
    wsum = 0.0
    for i in range(N):
        wsum += Wc[i]
    mean = np.empty(m)
    u = np.empty(m)
    for j in range(m):
        sm = 0.0
        su = 0.0
        for i in range(N):
            sm += Wm[i] * aT[j, i]
            su += awT[j, i]
        mean[j] = sm
        u[j] = su - 0.5 * wsum * sm
    S = np.empty((m, m))
    G = _dots(awT, aT, True)
    for r in range(m):
        for c in range(r, m):
            v = G[r, c] - mean[r] * u[c] - mean[c] * u[r] + R[r, c]
            S[r, c] = v
            S[c, r] = v
    zp = np.empty(m)
    for j in range(m):
        zp[j] = h[0, j] + mean[j]
    return zp, S


@njit(**_SUMS)
def _gain_update(x, P, Pxz, S, y):
    """Kalman update with cross covariance ``Pxz`` (n, m), innovation covariance ``S`` and
    innovation ``y``: ``(x + P_xz S^-1 y, P - P_xz S^-1 P_xz^T (symmetric), y^T S^-1 y, S^-1 y,
    ok)``, through ``S = C C^T`` and ``W = P_xz C^-T``; ``ok`` False where S is not positive definite."""
    n, m = Pxz.shape
    C, ok = _cholesky(S)
    if not ok:
        return x, P, 0.0, y, False
    W = np.empty((n, m))  # W C^T = Pxz
    _solve_rows(W, Pxz, C, 0, n, m)
    e = np.empty(m)  # C e = y
    for j in range(m):
        Cj = C[j]
        s = y[j]
        for k in range(j):
            s -= Cj[k] * e[k]
        e[j] = s / Cj[j]
    nis = 0.0
    for j in range(m):
        nis += e[j] * e[j]
    x1 = np.empty(n)
    for r in range(n):
        Wr = W[r]
        s = 0.0
        for j in range(m):
            s += Wr[j] * e[j]
        x1[r] = x[r] + s
    si_y = np.empty(m)  # C^T si_y = e
    for j in range(m - 1, -1, -1):
        s = e[j]
        for k in range(j + 1, m):
            s -= C[k, j] * si_y[k]
        si_y[j] = s / C[j, j]
    P1 = np.empty((n, n))
    G = _dots(W, W, True)
    for r in range(n):
        for c in range(r, n):
            v = P[r, c] - G[r, c]  # P symmetric: the upper triangle, mirrored
            P1[r, c] = v
            P1[c, r] = v
    return x1, P1, nis, si_y, True


@njit(
    types.Tuple((_f8_1, _f8_2, types.float64, _f8_1, _f8_1, types.boolean))(
        _f8_1, _f8_2, _f8_2, _f8_2, _f8_1, _f8_2, _f8_1, types.float64
    ),
    **_SUMS,
)
def update(x, P, Lx, h, zp, S, z, w):
    """The structured update (``StructuredUKF.update`` without its iteration): the cross covariance
    ``P_xz = L_x D`` from the sigma points' observations ``h`` (``D = w (dz_+ - dz_-)``, ``w`` the
    weight of the non-centre points), then the gain. Returns ``(x, P, nis, S^-1 y, y, ok)``."""
    n, n_o = Lx.shape
    m = zp.size
    DT = np.empty((m, n_o))
    for i in range(n_o):
        for j in range(m):
            DT[j, i] = w * ((h[1 + i, j] - zp[j]) - (h[1 + n_o + i, j] - zp[j]))
    Pxz = _dots(Lx, DT, False)
    y = np.empty(m)
    for j in range(m):
        y[j] = z[j] - zp[j]
    x1, P1, nis, si_y, ok = _gain_update(x, P, Pxz, S, y)
    return x1, P1, nis, si_y, y, ok


@njit(
    types.Tuple((_f8_1, _f8_2, types.boolean))(_f8_1, _f8_2, _i8_1, _f8_1, _f8_1),
    **_SUMS,
)
def linear_update(x, P, idx, z, r):
    """``ukf.linear_update``: the exact update with the observation ``x[idx] = z``, variances ``r``."""
    k, n = idx.size, x.size
    Pxz = np.empty((n, k))
    S = np.empty((k, k))
    y = np.empty(k)
    for i in range(n):
        for a in range(k):
            Pxz[i, a] = P[i, idx[a]]
    for a in range(k):
        y[a] = z[a] - x[idx[a]]
        for b in range(k):
            S[a, b] = Pxz[idx[a], b]
        S[a, a] += r[a]
    x1, P1, _, _, ok = _gain_update(x, P, Pxz, S, y)
    return x1, P1, ok


@njit(types.float64[:, :, ::1](_f8_2, types.int64), **_OPTS)
def block_information(S, n):
    """``screening.block_information``: the inverses (n, 3, 3) of the first ``n`` (3, 3) diagonal
    blocks of ``S``, by the adjugate (non-finite where a block is singular)."""
    out = np.empty((n, 3, 3))
    for j in range(n):
        o = 3 * j
        a, b, c = S[o, o], S[o, o + 1], S[o, o + 2]
        d, e, f = S[o + 1, o], S[o + 1, o + 1], S[o + 1, o + 2]
        g, h, k = S[o + 2, o], S[o + 2, o + 1], S[o + 2, o + 2]
        c00, c01, c02 = e * k - f * h, c * h - b * k, b * f - c * e
        c10, c11, c12 = f * g - d * k, a * k - c * g, c * d - a * f
        c20, c21, c22 = d * h - e * g, b * g - a * h, a * e - b * d
        inv = 1.0 / (a * c00 + b * c10 + c * c20)
        out[j, 0, 0], out[j, 0, 1], out[j, 0, 2] = c00 * inv, c01 * inv, c02 * inv
        out[j, 1, 0], out[j, 1, 1], out[j, 1, 2] = c10 * inv, c11 * inv, c12 * inv
        out[j, 2, 0], out[j, 2, 1], out[j, 2, 2] = c20 * inv, c21 * inv, c22 * inv
    return out


@njit(_f8_1(_f8_2, types.float64[:, :, ::1]), **_OPTS)
def mahalanobis2(y, info):
    """``screening.mahalanobis2``: ``y_j^T info_j y_j`` (n,) of innovations ``y`` (n, 3)."""
    n = y.shape[0]
    out = np.empty(n)
    for j in range(n):
        s = 0.0
        for r in range(3):
            t = 0.0
            for c in range(3):
                t += info[j, r, c] * y[j, c]
            s += y[j, r] * t
        out[j] = s
    return out


@njit(types.Tuple((types.boolean, types.boolean))(_f8_1, _f8_1, _f8_1, types.float64), **_OPTS)
def step_sizes(x1, x_prior, max_step, small):
    """``ukf.iterate_update``'s first test of the one-step posterior ``x1``: ``(some state with a
    finite max_step moved more than small, some state moved more than its max_step)``."""
    moved = False
    too_far = False
    for i in range(x1.size):
        step = abs(x1[i] - x_prior[i])
        if max_step[i] < np.inf and step > small:
            moved = True
        if step > max_step[i]:
            too_far = True
    return moved, too_far


@njit(types.boolean(_f8_1, _f8_1, _f8_2, _f8_1, types.float64), **_OPTS)
def linearisation_holds(z, h1, R, SI_y, sd):
    """``ukf.iterate_update``'s second test: the residual at the one-step posterior ``z - h1`` is
    within ``sd`` observation SDs of the one its linearisation predicts (``R S^-1 y``) in every
    coordinate."""
    m = z.size
    for i in range(m):
        p = 0.0
        for j in range(m):
            p += R[i, j] * SI_y[j]
        if abs((z[i] - h1[i]) - p) > sd * math.sqrt(R[i, i]):
            return False
    return True


@njit(
    types.Tuple((_f8_1, types.boolean[::1], types.boolean))(
        _f8_2, _i8_1, _i8_1, _i8_1, types.boolean[::1], _f8_1, types.float64
    ),
    **_OPTS,
)
def link_errors(zj, row, pa, ch, mask, lengths, tol):
    """``screening.length_outliers``'s first part, the same bits: per link, whether both its ends
    are usable and how far their distance in ``zj`` (rows ``row`` of the chain joints) is from its
    length (inf where not finite, 0 where not both usable), and whether any such link is broken
    (error not <= ``tol``)."""
    n_l = pa.size
    err = np.zeros(n_l)
    both = np.zeros(n_l, dtype=np.bool_)
    broken = False
    for li in range(n_l):
        if mask[pa[li]] and mask[ch[li]]:
            both[li] = True
            c, p = row[ch[li]], row[pa[li]]
            d0, d1, d2 = zj[c, 0] - zj[p, 0], zj[c, 1] - zj[p, 1], zj[c, 2] - zj[p, 2]
            e = abs(math.sqrt(d0 * d0 + d1 * d1 + d2 * d2) - lengths[li])
            if not math.isfinite(e):
                e = np.inf
            err[li] = e
            if not (e <= tol):
                broken = True
    return err, both, broken


@njit(types.float64(_f8_2, types.int64, types.int64, _i8_1, _i8_1, _i8_1), **_OPTS)
def leg_side(zj, hip_left, hip_right, swap_a, swap_b, legs):
    """``screening.leg_side`` with both hips and at least one leg pair usable."""
    l0, l1, l2 = (
        zj[hip_left, 0] - zj[hip_right, 0],
        zj[hip_left, 1] - zj[hip_right, 1],
        zj[hip_left, 2] - zj[hip_right, 2],
    )
    norm = math.sqrt(l0 * l0 + l1 * l1 + l2 * l2)
    if not norm > 0:
        return 0.0
    u0, u1, u2 = l0 / norm, l1 / norm, l2 / norm
    s = 0.0
    for k in range(legs.size):
        a, b = swap_a[legs[k]], swap_b[legs[k]]
        s += (zj[a, 0] - zj[b, 0]) * u0 + (zj[a, 1] - zj[b, 1]) * u1 + (zj[a, 2] - zj[b, 2]) * u2
    return s


@njit(
    types.Tuple((types.boolean, _f8_1))(_f8_2, _f8_2, types.float64[:, :, ::1], _f8_1, _i8_1, _i8_1, types.float64),
    **_OPTS,
)
def swap_test(zj, zpj, info, d2, ra, rb, min_offset):
    """``screening.unswap``'s prediction test of the pairs (rows ``ra``, ``rb``): whether they fit the
    prediction far better exchanged, and the exchanged rows' squared Mahalanobis distances (rows
    ``ra`` then ``rb``, each with the other's observation)."""
    k = ra.size
    d2s = np.empty(2 * k)
    d2s_sum, d2_sum, e_ex, e_un = 0.0, 0.0, 0.0, 0.0
    for half in range(2):
        for i in range(k):
            r = ra[i] if half == 0 else rb[i]
            o = rb[i] if half == 0 else ra[i]
            s = 0.0
            for a in range(3):
                t = 0.0
                for b in range(3):
                    t += info[r, a, b] * (zj[o, b] - zpj[r, b])
                ea = zj[o, a] - zpj[r, a]
                ua = zj[r, a] - zpj[r, a]
                s += ea * t
                e_ex += ea * ea
                e_un += ua * ua
            d2s[half * k + i] = s
            d2s_sum += s
            d2_sum += d2[r]
    swap = d2s_sum < 0.25 * d2_sum
    if not swap:
        swap = e_ex < 0.25 * e_un and e_un > 2 * k * min_offset * min_offset
    return swap, d2s


# -- The step's kernels fused: one call each for the prediction and its sigma points, the observation of
# the sigma points and its unscented transform, and the update with iterate_update's two tests. Each is
# the kernels above in sequence (the same bits as calling them one by one from Python).

#: The types of ``kinematics.kernel_arguments``, as ``forward_kinematics_kernel`` takes them.
_FK_TABLES = (types.int64[:, ::1], _f8_2, _i8_1, _i8_1, _f8_2, _i8_1, _f8_2)


@njit(
    [
        types.Tuple((_f8_1, _f8_2, _f8_2, _f8_2, _f8_2, types.boolean))(
            _f8_1, _f8_2, q, _i8_1, _i8_1, types.float64, _i8_1, _i8_1, _i8_1, types.float64
        )
        for q in (_f8_2, _f8_2_ro)
    ],
    **_OPTS,
)
def predict_draw(x, P, Q, pos, vel, dt, perm, unperm, obs, c):
    """:func:`predict`, then :func:`draw` of its result: ``(x, P, sigmas, U, Lx, ok)``."""
    x1, P1 = predict(x, P, Q, pos, vel, dt)
    sig, U, Lx, ok = draw(x1, P1, perm, unperm, obs, c)
    return x1, P1, sig, U, Lx, ok


@njit(cache=True, nogil=True)
def _joint_rows(pos, joints):
    """Rows ``joints`` of joint positions ``pos`` (S, O, 3), flattened: (S, 3 len(joints)), the
    observation function's layout (``ChainFilter._hx``)."""
    n_s, k = pos.shape[0], joints.size
    h = np.empty((n_s, 3 * k))
    for s in range(n_s):
        for a in range(k):
            for i in range(3):
                h[s, 3 * a + i] = pos[s, joints[a], i]
    return h


@njit(
    types.Tuple((_f8_2, _f8_1, _f8_2))(_f8_2, *_FK_TABLES, _i8_1, _f8_1, _f8_1, _f8_2),
    **_OPTS,
)
def observe(sig, axis_index, axis_sign, block_parent, link_block, directions, length_idx, path, joints, Wm, Wc, R):
    """The sigma points ``sig`` through the forward kinematics of the chain joints ``joints``, and
    their :func:`unscented` transform: ``(h, z_pred, S)``."""
    pos = forward_kinematics_kernel(sig, axis_index, axis_sign, block_parent, link_block, directions, length_idx, path)
    h = _joint_rows(pos, joints)
    zp, S = unscented(h, Wm, Wc, R)
    return h, zp, S


@njit(
    types.Tuple((_f8_1, _f8_2, types.float64, _f8_1, _f8_1, types.boolean, types.boolean))(
        _f8_1,
        _f8_2,
        _f8_2,
        _f8_2,
        _f8_1,
        _f8_2,
        _f8_1,
        types.float64,
        _f8_1,
        types.float64,
        _f8_2,
        types.float64,
        *_FK_TABLES,
        _i8_1,
    ),
    **_OPTS,
)
def update_check(
    x,
    P,
    Lx,
    h,
    zp,
    S,
    z,
    w,
    max_step,
    small,
    R,
    sd,
    axis_index,
    axis_sign,
    block_parent,
    link_block,
    directions,
    length_idx,
    path,
    joints,
):
    """:func:`update`, then ``StructuredUKF._one_step_holds`` on its posterior (:func:`step_sizes`;
    where a rotation moved but none too far, :func:`linearisation_holds` at the forward kinematics
    of the joints ``joints``): ``(x, P, nis, S^-1 y, y, ok, holds)``."""
    x1, P1, nis, si_y, y, ok = update(x, P, Lx, h, zp, S, z, w)
    holds = False
    if ok:
        moved, too_far = step_sizes(x1, x, max_step, small)
        if not moved:
            holds = True
        elif not too_far:
            x2 = np.empty((1, x1.size))
            x2[0] = x1
            pos = forward_kinematics_kernel(
                x2, axis_index, axis_sign, block_parent, link_block, directions, length_idx, path
            )
            holds = linearisation_holds(z, _joint_rows(pos, joints)[0], R, si_y, sd)
    return x1, P1, nis, si_y, y, ok, holds


# -- Screening and the chain filter's per-frame arithmetic.


@njit(cache=True, nogil=True)
def _flexion(p, ra, rb, rc):
    """``limits.observed_flexion`` of rows ``ra``, ``rb``, ``rc`` of ``p`` (n, 3)."""
    u0, u1, u2 = p[ra, 0] - p[rb, 0], p[ra, 1] - p[rb, 1], p[ra, 2] - p[rb, 2]
    v0, v1, v2 = p[rc, 0] - p[rb, 0], p[rc, 1] - p[rb, 1], p[rc, 2] - p[rb, 2]
    nu = math.sqrt(u0 * u0 + u1 * u1 + u2 * u2)
    nv = math.sqrt(v0 * v0 + v1 * v1 + v2 * v2)
    if not (math.isfinite(nu) and math.isfinite(nv) and nu > 0 and nv > 0):
        return np.nan
    cos = (u0 * v0 + u1 * v1 + u2 * v2) / (nu * nv)
    if cos > 1.0:
        cos = 1.0
    elif cos < -1.0:
        cos = -1.0
    return np.pi - math.acos(cos)


@njit(cache=True, nogil=True)
def _offset(zj, zpj, r):
    """The distance of row ``r`` of ``zj`` from its prediction ``zpj``."""
    d0, d1, d2 = zj[r, 0] - zpj[r, 0], zj[r, 1] - zpj[r, 1], zj[r, 2] - zpj[r, 2]
    return math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)


@njit(types.boolean[::1](_f8_2, _f8_2, types.boolean[::1], _i8_1, types.int64[:, ::1], types.float64), **_OPTS)
def hinge_jumps(zj, zpj, mask, row, hinges, limit):
    """``screening.hinge_jumps``: the rows refused for a knee whose observed flexion (``zj``) is
    more than ``limit`` from the predicted joints' (``zpj``), the farther of its knee and ankle;
    ``hinges`` (k, 3) the (hip, knee, ankle) chain joints, ``row`` each chain joint's row."""
    out = np.zeros(zj.shape[0], dtype=np.bool_)
    for k in range(hinges.shape[0]):
        a, b, c = hinges[k, 0], hinges[k, 1], hinges[k, 2]
        if not (mask[a] and mask[b] and mask[c]):
            continue
        ra, rb, rc = row[a], row[b], row[c]
        jump = abs(_flexion(zj, ra, rb, rc) - _flexion(zpj, ra, rb, rc))
        if jump > limit:  # NaN (coincident points) never refuses
            out[rc if _offset(zj, zpj, rc) >= _offset(zj, zpj, rb) else rb] = True
    return out


@njit(_f8_1(_f8_2, _i8_1, _i8_1, _i8_1, types.int64), **_OPTS)
def tracked_lengths(positions, states, a, b, tracked):
    """``calibration.tracked_lengths``: the distance of rows ``b`` from rows ``a`` of ``positions``
    (n, 3) where both ends have the state ``tracked``, NaN elsewhere."""
    out = np.empty(a.size)
    for li in range(a.size):
        p, c = a[li], b[li]
        if states[p] == tracked and states[c] == tracked:
            d0 = positions[c, 0] - positions[p, 0]
            d1 = positions[c, 1] - positions[p, 1]
            d2 = positions[c, 2] - positions[p, 2]
            out[li] = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        else:
            out[li] = np.nan
    return out


@njit(types.boolean(_f8_1, _i8_1, _f8_1, _f8_1, _i8_1, types.float64), **_OPTS)
def within_limits(x, angle_idx, lo, hi, vel_idx, max_speed):
    """No angle of ``x`` below ``lo`` or above ``hi`` and no velocity ``vel_idx`` beyond
    ``max_speed`` in size: ``limits.clip_state`` and ``clip_speed`` would change nothing."""
    for i in range(angle_idx.size):
        a = x[angle_idx[i]]
        if a < lo[i] or a > hi[i]:
            return False
    for i in range(vel_idx.size):
        if abs(x[vel_idx[i]]) > max_speed:
            return False
    return True


@njit(types.boolean(_f8_1, _f8_2), **_OPTS)
def all_finite(x, P):
    """Every entry of ``x`` and ``P`` finite."""
    for i in range(x.size):
        if not math.isfinite(x[i]):
            return False
    for i in range(P.shape[0]):
        for j in range(P.shape[1]):
            if not math.isfinite(P[i, j]):
                return False
    return True


@njit(
    types.boolean[::1](
        _f8_1, _f8_1, types.float64, _f8_2, _f8_2, types.boolean[::1], _i8_1, types.int64[:, ::1], types.float64
    ),
    **_OPTS,
)
def gate(d2, level, chi2, zj, zpj, mask, row, hinges, hinge_limit):
    """``screening.innovation_gate(d2, level, chi2) | screening.hinge_jumps(...)`` (rows)."""
    out = hinge_jumps(zj, zpj, mask, row, hinges, hinge_limit)
    for i in range(d2.size):
        t = level[i] / 3.0
        t = t if (t > 1.0 or t != t) else 1.0  # np.maximum(1.0, t): NaN stays NaN
        if not (d2[i] <= chi2 * t):
            out[i] = True
    return out


@njit(
    types.Tuple((types.boolean[::1], _i8_1, _f8_1, types.int64, types.int64))(
        types.boolean[::1], _f8_1, _i8_1, _f8_1, _i8_1, types.boolean[::1], types.int64, types.int64, types.float64
    ),
    **_OPTS,
)
def gate_memory(gated, d2, run, level, used, off, max_frames, frames, gain):
    """``screening.screen``'s end, from the rows ``gated`` (after the limb below): the release of
    persistent refusals, the gate's next memory of every chain joint (``run``, ``level``: the
    chain's, ``used`` the chain joints of the rows) and the frame's bits. Returns ``(keep, run,
    level, n_gated, gated_mask)``: ``keep`` the rows kept, ``gated_mask`` the bits of the joints
    refused or down-weighted (``off``)."""
    n = gated.size
    keep = np.empty(n, dtype=np.bool_)
    new_run = run.copy()
    new_level = level.copy()
    n_gated = 0
    bits = 0
    for i in range(n):
        j = used[i]
        finite = math.isfinite(d2[i])
        g = gated[i] and not (run[j] >= max_frames and finite)  # release_persistent
        keep[i] = not g
        new_run[j] = 0 if not gated[i] else run[j] + frames  # passed on its own: the run ends
        if not g and finite:
            lv = level[j]
            new_level[j] = lv + (min(d2[i], 1e6) - lv) * gain
        if g:
            n_gated += 1
        if g or off[i]:
            bits |= 1 << j
    return keep, new_run, new_level, n_gated, bits


@njit(
    types.Tuple((_f8_1, _f8_1, _f8_2))(_f8_2, _i8_1, types.boolean[::1], _f8_1, _f8_1, types.int64),
    **_OPTS,
)
def observation(obs_pos, obs_state, mask, r_tracked, r_inferred, inferred):
    """``ChainFilter._update``'s observation of the usable joints ``mask``: ``(z (3 k,), r (k,), R
    (3 k, 3 k))``, the positions, each joint's variance (``r_inferred`` where its state is
    ``inferred``) and their diagonal covariance."""
    k = 0
    for j in range(mask.size):
        if mask[j]:
            k += 1
    z = np.empty(3 * k)
    r = np.empty(k)
    R = np.zeros((3 * k, 3 * k))
    a = 0
    for j in range(mask.size):
        if not mask[j]:
            continue
        r[a] = r_inferred[j] if obs_state[j] == inferred else r_tracked[j]
        for i in range(3):
            z[3 * a + i] = obs_pos[j, i]
            R[3 * a + i, 3 * a + i] = r[a]
        a += 1
    return z, r, R


@njit(
    types.Tuple((_f8_2, _f8_1))(_f8_1, _f8_2, *_FK_TABLES),
    **_OPTS,
)
def outputs(x, P, axis_index, axis_sign, block_parent, link_block, directions, length_idx, path):
    """``ChainFilter._result``'s arithmetic: the joint positions (n_obs, 3) of ``x`` and the square
    roots of ``P``'s diagonal (negative entries as 0)."""
    x2 = np.empty((1, x.size))
    x2[0] = x
    pos = forward_kinematics_kernel(x2, axis_index, axis_sign, block_parent, link_block, directions, length_idx, path)
    sd = np.empty(x.size)
    for i in range(x.size):
        v = P[i, i]
        sd[i] = math.sqrt(0.0 if v < 0.0 else v)  # np.clip(v, 0, None): NaN and -0.0 kept
    return pos[0].copy(), sd


@njit(types.Tuple((types.float64[:, :, ::1], _f8_1))(_f8_2, _f8_2, _f8_2), **_OPTS)
def block_distances(S, zj, zpj):
    """:func:`block_information` of the rows of ``zj`` (n, 3) and :func:`mahalanobis2` of their
    innovations ``zj - zpj``: ``(info (n, 3, 3), d2 (n,))``."""
    n = zj.shape[0]
    info = block_information(S, n)
    y = np.empty((n, 3))
    for j in range(n):
        for i in range(3):
            y[j, i] = zj[j, i] - zpj[j, i]
    return info, mahalanobis2(y, info)


@njit(
    [
        types.Tuple((_f8_2, _i8_1, types.boolean[::1], types.boolean))(_f8_2, s, _i8_1, types.int64)
        for s in (types.int8[::1], types.int64[::1])
    ],
    **_OPTS,
)
def frame_rows(positions, states, joints, not_tracked):
    """A chain's rows of one frame (``ChainFilter._step``): the positions (k, 3) and states (k,) of
    the body joints ``joints``, which of them are usable (a state above ``not_tracked``, finite
    coordinates), and whether any is."""
    k = joints.size
    pos = np.empty((k, 3))
    st = np.empty(k, dtype=np.int64)
    mask = np.empty(k, dtype=np.bool_)
    usable = False
    for a in range(k):
        j = joints[a]
        pos[a, 0], pos[a, 1], pos[a, 2] = positions[j, 0], positions[j, 1], positions[j, 2]
        st[a] = states[j]
        mask[a] = (
            st[a] > not_tracked and math.isfinite(pos[a, 0]) and math.isfinite(pos[a, 1]) and math.isfinite(pos[a, 2])
        )
        usable = usable or mask[a]
    return pos, st, mask, usable


@njit(types.boolean(_f8_1, _i8_1, _f8_1, _i8_1), **_OPTS)
def hinges_idle(x, angle_idx, near, held):
    """No hinge angle ``x[angle_idx]`` at or below its ``near`` bound and no ``held`` count above 0
    (``ChainFilter._reanchor_held_hinges`` would change nothing)."""
    for i in range(angle_idx.size):
        if x[angle_idx[i]] <= near[i] or held[i] != 0:
            return False
    return True


@njit(types.float64(_f8_2, types.int64, _f8_2, types.int64), **_OPTS)
def _dist(p, i, q, j):
    """The distance of row ``i`` of ``p`` from row ``j`` of ``q`` (3-vectors)."""
    d0 = p[i, 0] - q[j, 0]
    d1 = p[i, 1] - q[j, 1]
    d2 = p[i, 2] - q[j, 2]
    return math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)


@njit(
    types.int64(
        _f8_2, _i8_1, types.boolean[::1], _f8_2, _f8_1, types.int64[:, ::1], types.float64, types.float64, types.int64
    ),
    **_OPTS,
)
def lost_limbs(obs_pos, obs_state, mask, positions, x, limbs, tol, lost_m, tracked):
    """``chain_filter.lost_limbs`` as a bit mask (bit i: limb i): per limb, a row ``(a, b, c, ab, bc, other)``
    of ``limbs`` (the rows of its root, middle and end joint, the state indices of its two lengths in ``x``,
    the other side's limb), whether its three joints are tracked and agree with its lengths within ``tol``
    while the state's middle or end joint (``positions``) is more than ``lost_m`` from them and from the
    other side's observed ones (where those are usable)."""
    n = limbs.shape[0]
    seen = np.empty(n, dtype=np.bool_)
    for i in range(n):
        a, b, c = limbs[i, 0], limbs[i, 1], limbs[i, 2]
        seen[i] = (
            mask[a] and mask[b] and mask[c]
            and obs_state[a] == tracked and obs_state[b] == tracked and obs_state[c] == tracked
        )  # fmt: skip
    out = 0
    for i in range(n):
        if not seen[i]:
            continue
        a, b, c, o = limbs[i, 0], limbs[i, 1], limbs[i, 2], limbs[i, 5]
        if abs(_dist(obs_pos, a, obs_pos, b) - x[limbs[i, 3]]) >= tol:
            continue
        if abs(_dist(obs_pos, b, obs_pos, c) - x[limbs[i, 4]]) >= tol:
            continue
        if max(_dist(positions, b, obs_pos, b), _dist(positions, c, obs_pos, c)) <= lost_m:
            continue
        ob, oc = limbs[o, 1], limbs[o, 2]
        if mask[ob] and mask[oc] and max(_dist(positions, b, obs_pos, ob), _dist(positions, c, obs_pos, oc)) <= lost_m:
            continue
        out |= 1 << i
    return out
