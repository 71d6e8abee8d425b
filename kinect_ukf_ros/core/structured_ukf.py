"""The structured UKF: exact linear prediction, sigma points over the observed states only.

The same filter as :class:`~kinect_ukf_ros.core.ukf.BatchedUKF` (and the stock-filterpy
reference path), computed by a cheaper but equivalent algorithm that uses two facts of
this model:

* The process model is linear (constant velocity: ``x' = F x``). The unscented transform
  of a linear function is exact, so the prediction is ``x' = F x``, ``P' = F P F^T + Q``,
  with no sigma points. ``F`` is never formed: the process function ``fx`` is applied to
  the rows of ``P`` and then to the rows of the result (``fx(fx(P)^T) = F P F^T``), so any
  linear ``fx`` works unchanged.
* The joint positions depend on the root position, the angles and the link lengths
  (``obs_idx``), not on a velocity. The update draws its ``2 n_o + 1`` sigma points from
  the marginal ``(x_o, P_oo)`` of those states only (the other states held at their mean,
  so ``hx`` still takes full state vectors), and the cross covariance of every state with
  the observation follows from the Gaussian prior's linear regression on the observed
  states: ``P_xz = P_xo P_oo^-1 P_oz``; for the observed rows this is ``P_oz`` itself.
  The gain, ``x += K y`` and ``P -= K S K^T`` are the standard UKF's.

The sigma-point spread is matched to the full-state filter's: the offsets are
``sqrt(alpha^2 n) * U`` with ``n`` the full dimension, i.e. alpha ``alpha * sqrt(n / n_o)``
in dimension ``n_o``. Both filters then agree to second order in the spread (the
unscented mean ``h(x) + tr(H P) / 2`` and covariance do not depend on which square root
of ``P`` spans them) and differ only by higher-order terms and rounding, a small fraction of
the observation noise over whole recordings (``test/test_core_structured_ukf.py``). With the
plain ``alpha`` in ``n_o`` dimensions the spread would be ``sqrt(n_o / n)`` times smaller and
the two would differ, early on under a loose prior, by more.

Where numba is installed (the ``fast`` extra) the arithmetic of ``predict``, ``redraw``, the
unscented transform, ``update`` and ``linear_update`` runs compiled (``_structured_numba.py``; the
same formulas, the gain applied through the Cholesky factor of S), else in numpy; the two agree
to rounding (``test/test_core_structured_numba.py``). A step is then four compiled calls: the
prediction with its sigma points, the sigma points' forward kinematics with their unscented
transform (where ``hx`` carries its compiled kinematics, ``hx.kinematics``), the update with
``iterate_update``'s two tests, and the linear update.

Numerical safety as in ``ukf.py``: the unscented transform is expanded about the centre
point, P is symmetrised after each step, and when the Cholesky factorisation of P fails, P is
repaired (eigenvalues clipped) and the repair counted.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .compiled import load_kernels
from .ukf import (
    ALPHA,
    BETA,
    ITERATE_SD,
    KAPPA,
    SMALL_STEP_RAD,
    CholeskyRepair,
    MerweWeights,
    iterate_update,
    linear_update,
    nearest_positive_definite,
    unscented_transform,
)

#: Optional, the compiled arithmetic (the "fast" extra): ``_structured_numba``, or None (the numpy path).
_kernels = load_kernels().structured

#: Which arithmetic a new StructuredUKF runs: "numba" or "numpy".
BACKEND = load_kernels().backend


class StructuredUKF:
    """UKF with an exact linear predict and an update whose sigma points span ``obs_idx``.

    Same methods as :class:`~kinect_ukf_ros.core.ukf.BatchedUKF` (``predict``, ``redraw``,
    ``predict_observation``, ``update``, ``linear_update``, ``x``, ``P``, ``repairs``), so a
    caller does not branch on the engine.

    Parameters
    ----------
    x0 : ndarray, shape (n,)
    P0 : ndarray, shape (n, n)
    obs_idx : ndarray of int, shape (n_o,)
        The states the observation function depends on; ``hx`` must not read the others.
    repairs : int
        The repair count to continue from (a re-initialised filter keeps its count).
    """

    def __init__(self, x0: np.ndarray, P0: np.ndarray, obs_idx: np.ndarray, repairs: int = 0) -> None:
        self.x = np.array(x0, dtype=float)
        self.P = np.array(P0, dtype=float)
        self.obs_idx = np.asarray(obs_idx, dtype=int)
        n, n_o = self.x.size, self.obs_idx.size
        # Spread of the full-state filter: (lambda + n) = alpha^2 (n + kappa), in n_o dimensions.
        self.w = MerweWeights(n_o, alpha=ALPHA * np.sqrt((n + KAPPA) / (n_o + KAPPA)), beta=BETA, kappa=KAPPA)
        self._Wm, self._Wc = self.w.Wm, self.w.Wc
        self._w1 = float(self._Wc[1])  # the weight of every non-centre point
        self._c2 = self.w.lambda_ + n_o  # squared spread: offsets are sqrt(c2) * rows of chol(P_oo)
        self._spread = float(np.sqrt(self._c2))
        self.sqrt = CholeskyRepair()  # its count: repairs of P (see redraw)
        self.sqrt.count = repairs
        self._perm = np.concatenate([self.obs_idx, np.setdiff1d(np.arange(n), self.obs_idx)]).astype(np.int64)
        self._unperm = np.argsort(self._perm).astype(np.int64)
        self._nb = _kernels  # the compiled arithmetic, or None: numpy
        self._obs64 = self.obs_idx.astype(np.int64)
        self._perm_ix, self._unperm_ix = np.ix_(self._perm, self._perm), np.ix_(self._unperm, self._unperm)
        self.sigmas = None
        self._U = None
        self.iterate = True  # iterate_update where one linearisation does not hold (set by the caller)
        self.max_step = None
        self.iterations = self.iterated_updates = 0

    @property
    def repairs(self) -> int:
        return self.sqrt.count

    def predict(self, fx: Callable[[np.ndarray], np.ndarray], Q: np.ndarray) -> None:
        """Exact prior of the linear process function ``fx`` (elementwise over the last axis):
        ``x = fx(x)``, ``P = F P F^T + Q``; then the update's sigma points are drawn.
        Compiled where ``fx`` has an ``advance`` attribute ``(pos, vel, dt)``: ``fx`` adds ``dt``
        times the states ``vel`` to the states ``pos`` (``ChainFilter._transition``'s)."""
        advance = getattr(fx, "advance", None)
        if self._nb is not None and advance is not None:
            pos, vel, dt = advance
            x, P, sig, U, Lx, ok = self._nb.predict_draw(
                _c(self.x), _c(self.P), _c(Q), pos, vel, dt, self._perm, self._unperm, self._obs64, self._spread
            )
            self.x, self.P = x, P
            if ok:
                self.sigmas, self._U, self._Lx = sig, U, Lx
            else:
                self._redraw_numpy()
            return
        self.x = fx(self.x)
        P = fx(fx(self.P).T) + Q
        self.P = 0.5 * (P + P.T)
        self.redraw()

    def redraw(self) -> None:
        """Sigma points of the current (x, P) over the observed states, shape (2 n_o + 1, n):
        the other states sit at their mean in every point.

        The whole of P is factored, observed states first: the leading block of that factor
        is the one of ``P_oo`` the sigma points need, and the factorisation checks that all of
        P is positive definite (the velocity block is never in a sigma point). If it is not,
        P itself is replaced by its repaired version (:func:`~.ukf.nearest_positive_definite`)
        and the repair counted."""
        if self._nb is not None and self._redraw_compiled():
            return
        self._redraw_numpy()

    def _redraw_numpy(self) -> None:
        """:meth:`redraw` in numpy (and where the compiled kernel found P not positive definite)."""
        o, n_o = self.obs_idx, self.obs_idx.size
        Pp = self.P[self._perm_ix]
        L = None
        try:
            L = np.linalg.cholesky(Pp)
            if not np.isfinite(L[-1, -1]):  # NaN anywhere in P reaches the last pivot
                L = None
        except np.linalg.LinAlgError:
            pass
        if L is None:
            self.sqrt.count += 1
            Pp = nearest_positive_definite(Pp)
            self.P = Pp[self._unperm_ix]
            L = np.linalg.cholesky(Pp)
        c = np.sqrt(self._c2)
        U = c * L[:n_o, :n_o].T  # upper, U^T U = c2 P_oo
        sig = np.repeat(self.x[None, :], 2 * n_o + 1, axis=0)
        sig[1 : n_o + 1, o] += U
        sig[n_o + 1 :, o] -= U
        self._U = U
        self._Lx = c * L[self._unperm, :n_o]  # for P_xz (see _cross), rows in state order
        self.sigmas = sig

    def _redraw_compiled(self) -> bool:
        """:meth:`redraw` by the compiled kernel; False (nothing changed) where P is not positive
        definite, for the numpy path to repair and count it as it would."""
        self.x, self.P = _c(self.x), _c(self.P)
        sig, U, Lx, ok = self._nb.draw(self.x, self.P, self._perm, self._unperm, self._obs64, self._spread)
        if ok:
            self.sigmas, self._U, self._Lx = sig, U, Lx
        return ok

    def predict_observation(self, R: np.ndarray, hx: Callable[[np.ndarray], np.ndarray]):
        """The sigma points through ``hx`` (batched, full state vectors) and their unscented
        transform. Returns ``(h (2 n_o + 1, m), z_pred (m,), S (m, m))``, S including ``R``."""
        kinematics = getattr(hx, "kinematics", None)
        if self._nb is not None and kinematics is not None:
            return self._nb.observe(self.sigmas, *kinematics, self._Wm, self._Wc, _c(R))
        h = hx(self.sigmas)
        if self._nb is not None:
            h = _c(h)
            zp, S = self._nb.unscented(h, self._Wm, self._Wc, _c(R))
            return h, zp, S
        zp, S = unscented_transform(h, self._Wm, self._Wc, R)
        return h, zp, S

    def update(
        self, z: np.ndarray, R: np.ndarray, hx: Callable[[np.ndarray], np.ndarray] | None = None, predicted=None
    ) -> float:
        """Posterior given observation ``z`` (m,), covariance ``R`` (m, m) and a batched ``hx``,
        or the ``predict_observation`` result for the same ``R``. Returns the normalised
        innovation squared ``y^T S^-1 y``."""
        h, zp, S = predicted if predicted is not None else self.predict_observation(R, hx)
        if self._nb is not None and self._update_compiled(z, R, hx, h, zp, S):
            return self._nis
        SI = np.linalg.inv(S)
        Pxz = self._cross(h, zp)
        K = Pxz @ SI
        y = z - zp
        x = self.x + K @ y
        nis = float(y @ SI @ y)
        k = 0
        if self.iterate and hx is not None:
            x, K, S, nis, k = iterate_update(
                self.x, self.P, z, R, hx, self._lineariser(R, hx), (x, K, S, y, nis), self.max_step, SI=SI
            )
            self.iterations += k
            self.iterated_updates += int(k > 0)
        self.x = x
        P = self.P - (K @ (S @ K.T) if k else K @ Pxz.T)  # K S K^T = Pxz S^-1 Pxz^T
        self.P = 0.5 * (P + P.T)
        self.y, self.S = y, S
        return nis

    def _update_compiled(self, z, R, hx, h, zp, S) -> bool:
        """:meth:`update` by the compiled kernel; False (nothing changed) where S is not positive
        definite, for the numpy path to take the step as it would."""
        kinematics = getattr(hx, "kinematics", None)
        x_prior, P_prior = _c(self.x), _c(self.P)
        if kinematics is not None and self.max_step is not None:  # the update and _one_step_holds in one call
            R = _c(R)
            x1, P1, nis, SI_y, y, ok, holds = self._nb.update_check(
                x_prior,
                P_prior,
                self._Lx,  # from draw or redraw: C-contiguous float
                _c(h),
                _c(zp),
                _c(S),
                _c(z),
                self._w1,
                _c(self.max_step),
                SMALL_STEP_RAD,
                R,
                ITERATE_SD,
                *kinematics,
            )
        else:
            x1, P1, nis, SI_y, y, ok = self._nb.update(
                x_prior, P_prior, _c(self._Lx), _c(h), _c(zp), _c(S), _c(z), self._w1
            )
            holds = None
        if not ok:
            return False
        x, k = x1, 0
        if holds is None and self.iterate and hx is not None:
            holds = self._one_step_holds(x1, z, R, hx, SI_y)
        if self.iterate and hx is not None and not holds:
            x, K, S_k, nis_k, k = iterate_update(
                self.x, self.P, z, R, hx, self._lineariser(R, hx), (x1, None, S, y, nis), self.max_step, SI_y=SI_y
            )
            self.iterations += k
            self.iterated_updates += int(k > 0)
            if k:
                P1 = self.P - K @ (S_k @ K.T)
                P1 = 0.5 * (P1 + P1.T)
                nis, S = nis_k, S_k
        self.x, self.P = x, P1
        self.y, self.S, self._nis = y, S, nis
        return True

    def _one_step_holds(self, x1, z, R, hx, SI_y) -> bool:
        """:func:`~.ukf.iterate_update`'s tests of the one-step posterior ``x1``, compiled: True where
        it would return the one step unchanged without iterating (no rotation moved more than
        ``SMALL_STEP_RAD``; or none beyond ``max_step`` and the linearisation holds at ``x1``)."""
        if self.max_step is None:
            return False
        moved, too_far = self._nb.step_sizes(x1, _c(self.x), _c(self.max_step), SMALL_STEP_RAD)
        if not moved:
            return True
        if too_far:
            return False
        h1 = _c(hx(x1[None, :])[0])
        return self._nb.linearisation_holds(_c(z), h1, _c(R), SI_y, ITERATE_SD)

    def _cross(self, h: np.ndarray, zp: np.ndarray) -> np.ndarray:
        """The cross covariance ``P_xz`` (n, m) from the sigma points' observations ``h`` (the
        current spread ``U`` and factor ``L`` of P, from :meth:`redraw`)."""
        n_o = self.obs_idx.size
        dz = h - zp
        # P_oz = sum_i Wc_i (X_i - x)_o dz_i^T; the offsets are +-U rows, the two halves share a weight.
        D = self._Wc[1] * (dz[1 : n_o + 1] - dz[n_o + 1 :])  # (n_o, m), so P_oz = U^T D
        # P_xz = P_xo P_oo^-1 P_oz. With P = L L^T (observed states first), P_xo = L_x1 L_11^T and
        # U = sqrt(c2) L_11^T, this is sqrt(c2) L_x1 D: no solve (L_x1 the first n_o columns of L).
        return self._Lx @ D

    def _lineariser(self, R: np.ndarray, hx: Callable[[np.ndarray], np.ndarray]):
        """:func:`~.ukf.iterate_update`'s ``linearise``: this engine's sigma points about ``x_i``
        (the prior's spread over the observed states) and its gain."""
        o, n_o, U = self.obs_idx, self.obs_idx.size, self._U

        def linearise(xi):
            sig = np.repeat(xi[None, :], 2 * n_o + 1, axis=0)
            sig[1 : n_o + 1, o] += U
            sig[n_o + 1 :, o] -= U
            h = hx(sig)
            zpi, Si = unscented_transform(h, self._Wm, self._Wc, R)
            return h[0], zpi, Si, self._cross(h, zpi) @ np.linalg.inv(Si)

        return linearise

    def linear_update(self, idx: np.ndarray, z: np.ndarray, r: np.ndarray) -> None:
        """A linear observation ``x[idx] = z`` after :meth:`update` (see :func:`~.ukf.linear_update`)."""
        if self._nb is not None:
            x, P, ok = self._nb.linear_update(_c(self.x), _c(self.P), _c(idx, np.int64), _c(z), _c(r))
            if ok:
                self.x, self.P = x, P
                return
        self.x, self.P = linear_update(self.x, self.P, idx, z, r)


def _c(a: np.ndarray, dtype=float) -> np.ndarray:
    """``a`` as a C-contiguous array of ``dtype`` (itself where it is one already), as the kernels take it."""
    return np.ascontiguousarray(a, dtype=dtype)


def observed_state_idx(chain) -> np.ndarray:
    """The states a chain's forward kinematics reads: root position, angles, link lengths."""
    return np.concatenate([np.arange(3), chain.angle_idx, chain.length_idx])
