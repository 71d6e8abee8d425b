"""The unscented Kalman filter step, batched, and the stock-filterpy reference path.

The algorithm is the standard UKF of Wan and van der Merwe (2000), as filterpy implements
it and as the paper's equations (3)-(16) intend (its eq. 8 and 11 slips are not copied:
means use the W^(m) weights of the propagated points):

* Merwe scaled sigma points, alpha 1e-3, beta 2, kappa 0, square root by Cholesky
  (upper factor, rows used as in filterpy);
* predict: sigma points through F, unscented transform + Q, then sigma points redrawn
  from the prior (filterpy's ``predict``);
* update: sigma points through H, unscented transform + R, cross covariance, gain
  ``K = Pxz S^-1``, ``x += K (z - z_pred)``, ``P -= K S K^T``.

Numerical safety (this project's additions, identical in both paths):

* The unscented transform (:func:`unscented_transform`, passed to filterpy through its
  ``UT`` argument) is expanded about the centre sigma point: with alpha 1e-3 the centre
  weights are about -1e6, and the textbook sums cancel terms of that size.
* Both paths use the same elementwise process function and the same unscented
  transform, so from the same state their priors agree to the last bit: with alpha 1e-3
  the sigma points carry weights of about 1e4, so a one-ulp difference in a propagated
  sigma point would reach the predicted observation amplified about as much. What still
  differs is the summation order of the cross covariance (filterpy loops over sigma
  points, the fast path multiplies matrices), so whole trajectories drift slightly apart
  (docs/decisions.md has the figures).
* P is symmetrised, ``(P + P^T) / 2``, after every update.
* When the Cholesky factorisation fails, :class:`CholeskyRepair` repairs the matrix by
  clipping its eigenvalues at ``1e-12 * max eigenvalue`` (the nearest positive-definite
  matrix in Frobenius norm, up to that floor) and factors again; each repair is counted.

The fast path (:class:`BatchedUKF`) pushes all ``2n + 1`` sigma points through F and H as
one numpy computation; :class:`FilterpyUKF` runs the same model through stock
``filterpy.kalman.UnscentedKalmanFilter`` with per-sigma-point ``fx``/``hx`` and is the
reference the fast path is tested against. Both, and ``structured_ukf.StructuredUKF``, have the
interface of :class:`Engine` (``chain_filter.ENGINES`` by name), so their caller never asks which
one it has.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

ALPHA, BETA, KAPPA = 1e-3, 2.0, 0.0
#: Re-linearisations of one update at most (:func:`iterate_update`).
MAX_ITERATIONS = 10
#: An update is iterated when its linearisation misses the posterior's observation by more than
#: this many observation SDs in some coordinate (:func:`iterate_update`).
ITERATE_SD = 3.0
#: A one-step update that turns no rotation by more than this (rad) is not checked (:func:`iterate_update`).
SMALL_STEP_RAD = 0.1


@dataclass(frozen=True)
class MerweWeights:
    """Scaled sigma-point parameters and weights for dimension ``n`` (eq. 4-6)."""

    n: int
    alpha: float = ALPHA
    beta: float = BETA
    kappa: float = KAPPA

    @property
    def lambda_(self) -> float:
        return self.alpha**2 * (self.n + self.kappa) - self.n

    @property
    def Wm(self) -> np.ndarray:
        w = np.full(2 * self.n + 1, 0.5 / (self.n + self.lambda_))
        w[0] = self.lambda_ / (self.n + self.lambda_)
        return w

    @property
    def Wc(self) -> np.ndarray:
        w = self.Wm
        w[0] += 1.0 - self.alpha**2 + self.beta
        return w


def unscented_transform(
    sigmas: np.ndarray,
    Wm: np.ndarray,
    Wc: np.ndarray,
    noise_cov: np.ndarray | None = None,
    mean_fn=None,
    residual_fn=None,
) -> tuple[np.ndarray, np.ndarray]:
    """Mean and covariance of transformed sigma points, expanded about the centre point.

    Same signature and result as ``filterpy.kalman.unscented_transform`` (``mean_fn`` and
    ``residual_fn`` are ignored: states and observations here are plain vectors). With
    ``a_i = Y_i - Y_0``, ``m = sum Wm_i a_i`` and ``s = sum Wc_i a_i``:
    ``mean = Y_0 + m`` and
    ``P = sum Wc_i a_i a_i^T - m s^T - s m^T + (sum Wc_i) m m^T + noise_cov``,
    which equals ``sum Wc_i (Y_i - mean)(Y_i - mean)^T + noise_cov`` exactly; as
    ``a_0 = 0`` the -1e6 centre weight multiplies nothing.

    Parameters
    ----------
    sigmas : ndarray, shape (2n+1, m)
    Wm, Wc : ndarray, shape (2n+1,)
    noise_cov : ndarray, shape (m, m), optional
    """
    a = sigmas - sigmas[0]
    m = Wm @ a
    u = Wc @ a - (0.5 * Wc.sum()) * m  # so that -m s^T - s m^T + (sum Wc) m m^T = -m u^T - u m^T
    mu = m[:, None] * u
    P = (a.T * Wc) @ a - mu - mu.T
    if noise_cov is not None:
        P += noise_cov
    return sigmas[0] + m, P


class CholeskyRepair:
    """Cholesky square root that repairs a non-positive-definite matrix and counts repairs."""

    def __init__(self) -> None:
        self.count = 0

    def __call__(self, a: np.ndarray) -> np.ndarray:
        """Upper factor ``U`` with ``U^T U = a`` (the form filterpy's sigma points use)."""
        try:
            u = np.linalg.cholesky(a).T
            if np.isfinite(u[-1, -1]):  # NaN anywhere in a reaches the last pivot
                return u
        except np.linalg.LinAlgError:
            pass
        self.count += 1
        return np.linalg.cholesky(nearest_positive_definite(a)).T


def nearest_positive_definite(a: np.ndarray, floor: float = 1e-12) -> np.ndarray:
    """Symmetrise ``a`` and clip its eigenvalues at ``floor * max(|eig|)`` (NaN/Inf -> identity scale)."""
    a = np.where(np.isfinite(a), a, 0.0)
    a = 0.5 * (a + a.T)
    w, v = np.linalg.eigh(a)
    top = max(float(np.max(np.abs(w))), 1e-300)
    w = np.maximum(w, floor * top)
    out = (v * w) @ v.T
    return 0.5 * (out + out.T)


def sigma_points(x: np.ndarray, P: np.ndarray, w: MerweWeights, sqrt: Callable) -> np.ndarray:
    """Merwe scaled sigma points, shape (2n+1, n), ordered as filterpy orders them."""
    U = sqrt((w.lambda_ + w.n) * P)
    return np.concatenate([x[None, :], x + U, x - U], axis=0)


def linear_update(
    x: np.ndarray, P: np.ndarray, idx: np.ndarray, z: np.ndarray, r: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Exact Kalman update with the linear observation ``x[idx]`` of ``z`` (k,), variances ``r`` (k,).

    ``K = P H^T (H P H^T + R)^-1``, ``x += K (z - x[idx])``, ``P -= K H P``, symmetrised.
    """
    PHt = P[:, idx]
    S = PHt[idx] + np.diag(r)
    K = PHt @ np.linalg.inv(S)
    x = x + K @ (z - x[idx])
    P = P - K @ PHt.T
    return x, 0.5 * (P + P.T)


def iterate_update(
    x_prior: np.ndarray,
    P: np.ndarray,
    z: np.ndarray,
    R: np.ndarray,
    hx: Callable[[np.ndarray], np.ndarray],
    linearise: Callable,
    first: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float],
    max_step: np.ndarray | None = None,
    max_iter: int = MAX_ITERATIONS,
    SI: np.ndarray | None = None,
    SI_y: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, int]:
    """Iterate a UKF update whose one linearisation did not hold (Gauss-Newton on the posterior).

    With alpha 1e-3 the sigma points lie within about 1e-3 standard deviations of the
    prior mean, so the unscented update is a linearisation about it. When the prior is
    wide (a long elapsed time under the tables' loose velocity variances) the forward
    kinematics at the one-step posterior differ from that linearisation: the posterior
    overshoots, or bends a knee backwards. The iterated update (the iterated EKF's
    Gauss-Newton step, the unscented transform about the current iterate ``x_i`` as its
    linearisation) re-linearises: the engine's sigma points about ``x_i`` with the prior's
    spread give the gain ``K_i`` and predicted observation ``zp_i``, and

        x_{i+1} = x_prior + K_i (z - zp_i - H_i (x_prior - x_i))

    (``H_i (x_prior - x_i)`` by a directional difference of ``hx``). A step that raises the
    MAP cost ``|z - h(x)|^2_R + |x - x_prior|^2_P``, or moves a state further from the prior
    than ``max_step``, is halved (up to 6 times), so the result is never worse by that cost
    than the one-step update. Iterates only when the one-step posterior's residual
    ``z - h(x_1)`` differs from the one its linearisation predicts (``R S^-1 y``) by more than
    ``ITERATE_SD`` observation SDs in some coordinate, or the one step moved a state beyond
    ``max_step``; otherwise returns the one-step update unchanged. Stops when the iterate
    moves less than 1e-6 in every state, or after ``max_iter`` re-linearisations.

    Parameters
    ----------
    x_prior : ndarray (n,); P : ndarray (n, n)
        The prior.
    z : ndarray (m,); R : ndarray (m, m)
    hx : batched observation function, (k, n) -> (k, m)
    linearise : callable ``x_i -> (h(x_i) (m,), zp_i (m,), S_i (m, m), K_i (n, m))``
        The engine's unscented transform about ``x_i`` (its own sigma points and gain).
    first : ``(x_1, K, S, y, nis)`` of the one-step update (``y = z - zp``, ``nis = y^T S^-1 y``).
    max_step : ndarray (n,), optional
        Largest move from the prior per state (pi for angles: a rotation beyond it is the same
        observation again, so the cost cannot tell it; inf for the others). The states with a
        finite entry are taken for the rotations: when none of them moved more than
        ``SMALL_STEP_RAD``, the one step is kept without a check.
    SI : ndarray (m, m), optional
        ``S^-1`` where the caller has it already (the same bits as inverting ``S`` here).
    SI_y : ndarray (m,), optional
        ``S^-1 y`` where the caller has it instead (then ``SI`` is not needed, and ``first``'s
        gain may be None: it is returned only with 0 iterations, when the caller does not use it).

    Returns
    -------
    ``(x, K, S, nis, iterations)``: the posterior mean, the gain and innovation covariance
    of its last linearisation (for ``P = P_prior - K S K^T``), the normalised innovation
    squared under that linearisation, and the number of re-linearisations (0: the one
    step held).
    """
    x1, K, S, y, nis = first
    step = np.abs(x1 - x_prior)
    if max_step is not None and not (step[np.isfinite(max_step)] > SMALL_STEP_RAD).any():
        # Rotations that small bend the kinematics by less than 1 m x SMALL_STEP_RAD^2 / 2 (5 mm),
        # far under ITERATE_SD observation SDs; translations and lengths enter almost linearly.
        return x1, K, S, nis, 0
    if SI_y is None:
        SI_y = (np.linalg.inv(S) if SI is None else SI) @ y
    h1 = hx(x1[None, :])[0]
    too_far = max_step is not None and bool((step > max_step).any())
    if not too_far and not (np.abs((z - h1) - R @ SI_y) > ITERATE_SD * np.sqrt(np.diag(R))).any():
        return x1, K, S, nis, 0
    try:
        L = np.linalg.cholesky(P)  # lower: d^T P^-1 d = |L^-1 d|^2
    except np.linalg.LinAlgError:
        return x1, K, S, nis, 0
    RI = np.linalg.inv(R)

    def cost(x, hxx):
        if max_step is not None and (np.abs(x - x_prior) > max_step).any():
            return np.inf
        r = z - hxx
        d = x - x_prior
        v = np.linalg.solve(L, d)
        return float(r @ RI @ r) + float(v @ v)

    best_x, best_cost = x_prior, cost(x_prior, hx(x_prior[None, :])[0])
    step_x, step_cost = x1, cost(x1, h1)
    iterations = 0
    for _ in range(max_iter):
        for _halving in range(6):
            if step_cost <= best_cost:
                break
            step_x = 0.5 * (best_x + step_x)
            step_cost = cost(step_x, hx(step_x[None, :])[0])
        if not step_cost <= best_cost:
            if iterations == 0:  # no descent from the prior at all: keep the one-step update
                return x1, first[1], first[2], nis, 0
            break
        moved = float(np.max(np.abs(step_x - best_x)))
        best_x, best_cost = step_x, step_cost
        if moved < 1e-6:
            break
        xi = best_x
        h0, zpi, Si, Ki = linearise(xi)
        d = x_prior - xi
        scale = float(np.max(np.abs(d)))
        Hd = (hx((xi + (1e-6 / scale) * d)[None, :])[0] - h0) * (scale / 1e-6) if scale > 0 else 0.0 * z
        yi = z - zpi - Hd
        iterations += 1
        K, S, nis = Ki, Si, float(yi @ np.linalg.solve(Si, yi))
        step_x = x_prior + Ki @ yi
        step_cost = cost(step_x, hx(step_x[None, :])[0])
    return best_x, K, S, nis, iterations


def full_state_lineariser(sigmas: np.ndarray, w: MerweWeights, R: np.ndarray, hx: Callable[[np.ndarray], np.ndarray]):
    """:func:`iterate_update`'s ``linearise`` for full-state sigma points: ``x_i +- rows of U``
    with the prior's spread ``U`` (rows 1..n of ``sigmas`` minus row 0)."""
    n = w.n
    U = sigmas[1 : n + 1] - sigmas[0]
    Wm, Wc = w.Wm, w.Wc

    def linearise(xi):
        sig = np.concatenate([xi[None, :], xi + U, xi - U], axis=0)
        h = hx(sig)
        zpi, Si = unscented_transform(h, Wm, Wc, R)
        Ki = ((sig - xi).T @ (Wc[:, None] * (h - zpi))) @ np.linalg.inv(Si)
        return h[0], zpi, Si, Ki

    return linearise


class Engine(Protocol):
    """What :class:`~kinect_ukf_ros.core.chain_filter.ChainFilter` asks of a UKF engine.

    ``x`` (n,) and ``P`` (n, n) are the current estimate and can be set (a restored prior, a
    clipped mean). ``repairs`` counts the Cholesky repairs, starting from the ``repairs``
    given to the constructor ``(x0, P0, repairs=0)``, so a re-initialised filter keeps its
    count. ``fx`` and ``hx`` are elementwise over leading axes: ``fx`` maps states
    ``(..., n)`` to states, ``hx`` maps states ``(..., n)`` to observations ``(..., m)``; an
    engine may call them with all sigma points at once or with one state at a time, and gets
    the same numbers either way.
    """

    x: np.ndarray
    P: np.ndarray
    #: :func:`iterate_update` where one linearisation does not hold (set by the caller); the
    #: largest move per state it allows; the re-linearisations and iterated updates so far.
    iterate: bool
    max_step: np.ndarray | None
    iterations: int
    iterated_updates: int

    @property
    def repairs(self) -> int: ...

    def predict(self, fx: Callable[[np.ndarray], np.ndarray], Q: np.ndarray) -> None: ...

    def redraw(self) -> None: ...

    def predict_observation(self, R: np.ndarray, hx: Callable[[np.ndarray], np.ndarray]): ...

    def update(
        self, z: np.ndarray, R: np.ndarray, hx: Callable[[np.ndarray], np.ndarray] | None = None, predicted=None
    ) -> float: ...

    def linear_update(self, idx: np.ndarray, z: np.ndarray, r: np.ndarray) -> None: ...


class BatchedUKF:
    """The fast UKF: every sigma point goes through F and H in one numpy call.

    Parameters
    ----------
    x0 : ndarray, shape (n,)
    P0 : ndarray, shape (n, n)
    """

    def __init__(self, x0: np.ndarray, P0: np.ndarray, repairs: int = 0) -> None:
        self.x = np.array(x0, dtype=float)
        self.P = np.array(P0, dtype=float)
        self.w = MerweWeights(self.x.size)
        self._Wm, self._Wc = self.w.Wm, self.w.Wc
        self._sqrt = CholeskyRepair()
        self._sqrt.count = repairs
        self.sigmas = None
        self.iterate = True
        self.max_step = None
        self.iterations = self.iterated_updates = 0
        self.y = self.S = None

    @property
    def repairs(self) -> int:
        """Cholesky repairs so far, counting from the ``repairs`` given at construction."""
        return self._sqrt.count

    def predict(self, fx: Callable[[np.ndarray], np.ndarray], Q: np.ndarray) -> None:
        """Prior through the process model ``fx`` (elementwise, applied to all sigma
        points (2n+1, n) at once) with process covariance ``Q`` (n, n)."""
        sig = fx(sigma_points(self.x, self.P, self.w, self._sqrt))
        self.x, self.P = unscented_transform(sig, self._Wm, self._Wc, Q)
        self.sigmas = sigma_points(self.x, self.P, self.w, self._sqrt)

    def redraw(self) -> None:
        """Sigma points of the current (x, P), for an update without a predict first."""
        self.sigmas = sigma_points(self.x, self.P, self.w, self._sqrt)

    def predict_observation(self, R: np.ndarray, hx: Callable[[np.ndarray], np.ndarray]):
        """The prior sigma points through ``hx`` (all of them in one call) and their unscented transform.

        Returns ``(h (2n+1, m), z_pred (m,), S (m, m))``, S including ``R``."""
        h = hx(self.sigmas)
        zp, S = unscented_transform(h, self._Wm, self._Wc, R)
        return h, zp, S

    def update(
        self, z: np.ndarray, R: np.ndarray, hx: Callable[[np.ndarray], np.ndarray] | None = None, predicted=None
    ) -> float:
        """Posterior given observation ``z`` (m,), covariance ``R`` (m, m) and ``hx`` (see
        :class:`Engine`), or the ``predict_observation`` result for the same ``R``. Returns the
        normalised innovation squared."""
        h, zp, S = predicted if predicted is not None else self.predict_observation(R, hx)
        dz = h - zp
        SI = np.linalg.inv(S)
        dx = self.sigmas - self.x
        Pxz = dx.T @ (self._Wc[:, None] * dz)
        K = Pxz @ SI
        y = z - zp
        x = self.x + K @ y
        nis = float(y @ SI @ y)
        if self.iterate and hx is not None:
            x, K, S, nis, k = iterate_update(
                self.x,
                self.P,
                z,
                R,
                hx,
                full_state_lineariser(self.sigmas, self.w, R, hx),
                (x, K, S, y, nis),
                self.max_step,
                SI=SI,
            )
            self.iterations += k
            self.iterated_updates += int(k > 0)
        self.x = x
        P = self.P - K @ (S @ K.T)
        self.P = 0.5 * (P + P.T)
        self.y, self.S = y, S
        return nis

    def linear_update(self, idx: np.ndarray, z: np.ndarray, r: np.ndarray) -> None:
        """A linear observation ``x[idx] = z`` after :meth:`update` (see :func:`linear_update`)."""
        self.x, self.P = linear_update(self.x, self.P, idx, z, r)


class FilterpyUKF:
    """The same model through stock ``filterpy.kalman.UnscentedKalmanFilter`` (reference path).

    ``fx`` and ``hx`` are called once per sigma point, as filterpy does. Only the
    documented hooks are used: the ``UT`` argument of ``predict``/``update``
    (:func:`unscented_transform`), ``sqrt_method`` (:class:`CholeskyRepair`), and a
    symmetrised P after each update.
    """

    def __init__(self, x0: np.ndarray, P0: np.ndarray, repairs: int = 0) -> None:
        from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

        n = np.size(x0)
        self._sqrt = CholeskyRepair()
        self._sqrt.count = repairs
        points = MerweScaledSigmaPoints(n, alpha=ALPHA, beta=BETA, kappa=KAPPA, sqrt_method=self._sqrt)
        self._fx = None
        self._ukf = UnscentedKalmanFilter(
            dim_x=n,
            dim_z=1,
            dt=1.0,
            hx=None,
            fx=lambda x, dt: self._fx(x),
            points=points,
        )
        self._ukf.x = np.array(x0, dtype=float)
        self._ukf.P = np.array(P0, dtype=float)
        self.w = MerweWeights(n)
        self.iterate = True
        self.max_step = None
        self.iterations = self.iterated_updates = 0
        self.y = self.S = None

    @property
    def x(self) -> np.ndarray:
        return self._ukf.x

    @x.setter
    def x(self, value: np.ndarray) -> None:
        self._ukf.x = value

    @property
    def P(self) -> np.ndarray:
        return self._ukf.P

    @P.setter
    def P(self, value: np.ndarray) -> None:
        self._ukf.P = value

    @property
    def repairs(self) -> int:
        """Cholesky repairs so far, counting from the ``repairs`` given at construction."""
        return self._sqrt.count

    def predict(self, fx: Callable[[np.ndarray], np.ndarray], Q: np.ndarray) -> None:
        self._fx = fx
        self._ukf.Q = Q
        self._ukf.predict(UT=unscented_transform)

    def redraw(self) -> None:
        self._ukf.sigmas_f = self._ukf.points_fn.sigma_points(self._ukf.x, self._ukf.P)

    def predict_observation(self, R: np.ndarray, hx: Callable[[np.ndarray], np.ndarray]):
        """As :meth:`BatchedUKF.predict_observation`, one ``hx`` call per sigma point."""
        h = np.atleast_2d([hx(s) for s in self._ukf.sigmas_f])
        zp, S = unscented_transform(h, self._ukf.Wm, self._ukf.Wc, R)
        return h, zp, S

    def update(
        self, z: np.ndarray, R: np.ndarray, hx: Callable[[np.ndarray], np.ndarray] | None = None, predicted=None
    ) -> float:
        """filterpy's update, one ``hx`` call per sigma point (``predicted`` is ignored: filterpy
        recomputes it from ``R``, which therefore must hold everything ``predicted`` did), then,
        as the fast path, :func:`iterate_update` where the one step's linearisation did not hold."""
        x_prior, P_prior, sigmas = self._ukf.x.copy(), self._ukf.P.copy(), self._ukf.sigmas_f.copy()
        self._ukf.update(z, R=R, hx=hx, UT=unscented_transform)
        self.y, self.S = self._ukf.y, self._ukf.S
        nis = float(self.y @ self._ukf.SI @ self.y)
        if self.iterate:
            hx_single = hx

            def hx_rows(X):
                return np.atleast_2d([hx_single(row) for row in X])

            x, K, S, nis, k = iterate_update(
                x_prior,
                P_prior,
                z,
                R,
                hx_rows,
                full_state_lineariser(sigmas, self.w, R, hx_rows),
                (self._ukf.x, self._ukf.K, self._ukf.S, self.y, nis),
                self.max_step,
            )
            if k:
                self._ukf.x, self._ukf.P = x, P_prior - K @ (S @ K.T)
                self.iterations += k
                self.iterated_updates += 1
        self._ukf.P = 0.5 * (self._ukf.P + self._ukf.P.T)
        return nis

    def linear_update(self, idx: np.ndarray, z: np.ndarray, r: np.ndarray) -> None:
        self._ukf.x, self._ukf.P = linear_update(self._ukf.x, self._ukf.P, idx, z, r)
