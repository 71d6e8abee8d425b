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

* Means are taken relative to the centre sigma point
  (``m = X_0 + sum_i Wm_i (X_i - X_0)``): with alpha 1e-3 the centre weight is about
  -1e6 and a plain weighted sum loses ~6 digits to cancellation.
* P is symmetrised, ``(P + P^T) / 2``, after every update.
* When the Cholesky factorisation fails, :func:`safe_cholesky` repairs the matrix by
  clipping its eigenvalues at ``1e-12 * max eigenvalue`` (the nearest positive-definite
  matrix in Frobenius norm, up to that floor) and factors again; each repair is counted.

The fast path pushes all ``2n + 1`` sigma points through F and H as one numpy
computation; :class:`FilterpyUKF` runs the same model through stock
``filterpy.kalman.UnscentedKalmanFilter`` with per-sigma-point ``fx``/``hx`` and is the
reference the fast path is tested against.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.linalg

ALPHA, BETA, KAPPA = 1e-3, 2.0, 0.0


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


def centred_mean(sigmas: np.ndarray, Wm: np.ndarray) -> np.ndarray:
    """Weighted mean of sigma points (2n+1, m) taken relative to the centre point."""
    return sigmas[0] + Wm @ (sigmas - sigmas[0])


class CholeskyRepair:
    """Cholesky square root that repairs a non-positive-definite matrix and counts repairs."""

    def __init__(self) -> None:
        self.count = 0

    def __call__(self, a: np.ndarray) -> np.ndarray:
        """Upper factor ``U`` with ``U^T U = a`` (scipy's default, as filterpy uses)."""
        try:
            return scipy.linalg.cholesky(a)
        except (np.linalg.LinAlgError, ValueError):
            self.count += 1
            return scipy.linalg.cholesky(nearest_positive_definite(a))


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


class BatchedUKF:
    """The fast UKF: every sigma point goes through F and H in one numpy call.

    Parameters
    ----------
    x0 : ndarray, shape (n,)
    P0 : ndarray, shape (n, n)
    """

    def __init__(self, x0: np.ndarray, P0: np.ndarray) -> None:
        self.x = np.array(x0, dtype=float)
        self.P = np.array(P0, dtype=float)
        self.w = MerweWeights(self.x.size)
        self._Wm, self._Wc = self.w.Wm, self.w.Wc
        self.sqrt = CholeskyRepair()
        self.sigmas = None

    @property
    def repairs(self) -> int:
        return self.sqrt.count

    def predict(self, F: np.ndarray, Q: np.ndarray) -> None:
        """Prior through the linear process model ``F`` (n, n) with process covariance ``Q``."""
        sig = sigma_points(self.x, self.P, self.w, self.sqrt) @ F.T
        self.x = centred_mean(sig, self._Wm)
        d = sig - self.x
        self.P = d.T @ (self._Wc[:, None] * d) + Q
        self.sigmas = sigma_points(self.x, self.P, self.w, self.sqrt)

    def update(self, z: np.ndarray, R: np.ndarray, hx: Callable[[np.ndarray], np.ndarray]) -> float:
        """Posterior given observation ``z`` (m,), covariance ``R`` (m, m) and a batched
        ``hx(sigmas (S, n)) -> (S, m)``. Returns the normalised innovation squared."""
        h = hx(self.sigmas)
        zp = centred_mean(h, self._Wm)
        dz = h - zp
        S = dz.T @ (self._Wc[:, None] * dz) + R
        SI = np.linalg.inv(S)
        dx = self.sigmas - self.x
        Pxz = dx.T @ (self._Wc[:, None] * dz)
        K = Pxz @ SI
        y = z - zp
        self.x = self.x + K @ y
        P = self.P - K @ (S @ K.T)
        self.P = 0.5 * (P + P.T)
        self.y, self.S = y, S
        return float(y @ SI @ y)


class FilterpyUKF:
    """The same model through stock ``filterpy.kalman.UnscentedKalmanFilter`` (reference path).

    ``fx`` and ``hx`` are called once per sigma point, as filterpy does. Only the
    documented hooks are used: ``x_mean_fn``/``z_mean_fn`` (centred mean), ``sqrt_fn``
    (:class:`CholeskyRepair`) and a symmetrised P after each update.
    """

    def __init__(self, x0: np.ndarray, P0: np.ndarray) -> None:
        from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

        n = np.size(x0)
        self.sqrt = CholeskyRepair()
        points = MerweScaledSigmaPoints(n, alpha=ALPHA, beta=BETA, kappa=KAPPA, sqrt_method=self.sqrt)
        self._F = np.eye(n)
        self.ukf = UnscentedKalmanFilter(
            dim_x=n, dim_z=1, dt=1.0, hx=None, fx=lambda x, dt: self._F @ x, points=points,
            x_mean_fn=centred_mean, z_mean_fn=centred_mean,
        )
        self.ukf.x = np.array(x0, dtype=float)
        self.ukf.P = np.array(P0, dtype=float)

    @property
    def x(self) -> np.ndarray:
        return self.ukf.x

    @property
    def P(self) -> np.ndarray:
        return self.ukf.P

    @property
    def repairs(self) -> int:
        return self.sqrt.count

    def predict(self, F: np.ndarray, Q: np.ndarray) -> None:
        self._F = F
        self.ukf.Q = Q
        self.ukf.predict()

    def update(self, z: np.ndarray, R: np.ndarray, hx_single: Callable[[np.ndarray], np.ndarray]) -> float:
        self.ukf.update(z, R=R, hx=hx_single)
        self.ukf.P = 0.5 * (self.ukf.P + self.ukf.P.T)
        self.y, self.S = self.ukf.y, self.ukf.S
        return float(self.y @ self.ukf.SI @ self.y)
