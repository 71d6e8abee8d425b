"""A limb's angles from its observed joints: the chain's own forward kinematics fitted by Gauss-Newton.

Used to re-anchor a leg or an arm the filter has lost (``ChainFilter``): the rest of the state (root, the other
limbs, the lengths) is held, and the limb's angles are the least-squares fit of its joints' positions,
from each of a few starts, the best kept. Pure numpy on the chain's kinematics; no filter state.
"""

from __future__ import annotations

import numpy as np

from .chains import Chain
from .kinematics import forward_kinematics

#: Gauss-Newton iterations per start, the finite-difference step (rad) and the damping of the normal
#: equations (a leg near straight has a rotation the joints barely see: the damping keeps its step small).
ITERATIONS = 12
STEP_RAD = 1e-6
DAMPING = 1e-6


def fit_limb(
    chain: Chain,
    x: np.ndarray,
    directions: np.ndarray,
    dofs: np.ndarray,
    joints: np.ndarray,
    observed_m: np.ndarray,
    starts: list[np.ndarray],
    lo: np.ndarray | None = None,
    hi: np.ndarray | None = None,
) -> tuple[np.ndarray, float]:
    """The angles of the DOFs ``dofs`` (indices into ``chain.dof_names``) that put the chain joints
    ``joints`` (indices into ``chain.joint_names``) nearest ``observed_m`` (k, 3), the rest of ``x`` held.

    Each start (angles of ``dofs``) is iterated by Gauss-Newton, within ``lo`` / ``hi`` (the DOFs'
    bounds, clipped after each step) where given. Returns ``(angles, rms_m)``: the start's result with
    the smallest RMS of the joints' coordinates from their observations.
    """
    idx = chain.angle_idx[dofs]
    obs = np.asarray(observed_m, dtype=float).reshape(-1)
    n = len(dofs)
    best, best_rms = None, np.inf
    for start in starts:
        a = np.array(start, dtype=float)
        if lo is not None:
            a = np.clip(a, lo, hi)
        for _ in range(ITERATIONS):
            xs = np.repeat(x[None, :], n + 1, axis=0)
            xs[:, idx] = a
            xs[np.arange(1, n + 1), idx] += STEP_RAD
            pts = forward_kinematics(chain, xs, directions)[:, joints, :].reshape(n + 1, -1)
            r = obs - pts[0]
            J = (pts[1:] - pts[0]).T / STEP_RAD  # (3k, n)
            step = np.linalg.solve(J.T @ J + DAMPING * np.eye(n), J.T @ r)
            a = a + step
            if lo is not None:
                a = np.clip(a, lo, hi)
            if float(np.max(np.abs(step))) < 1e-7:
                break
        xa = x.copy()
        xa[idx] = a
        rms = float(np.sqrt(np.mean((forward_kinematics(chain, xa, directions)[joints].reshape(-1) - obs) ** 2)))
        if rms < best_rms:
            best, best_rms = a, rms
    return best, best_rms
