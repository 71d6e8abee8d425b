"""Anatomical ranges of motion (the table of config/limits.yaml) and their application to a chain's state."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from .chains import CHAINS, Chain
from .errors import UserError


def limits_from_degrees(table: Mapping[str, Any], source: str) -> dict[str, tuple[float, float]]:
    """Ranges ``{dof: (min_rad, max_rad)}`` (unbounded sides as -inf/inf) from a table
    ``{dof: [min_deg, max_deg]}`` (None for an unbounded side), as limits.yaml gives it.

    Every DOF of both chains must be listed, with min < max; a problem is a UserError
    naming ``source`` (the file the table came from).
    """
    out: dict[str, tuple[float, float]] = {}
    for chain in CHAINS.values():
        for dof in chain.dof_names:
            pair = table.get(dof)
            if not (isinstance(pair, list) and len(pair) == 2):
                raise UserError(f"{source}: {dof}: expected [min, max] in degrees")
            lo = -np.inf if pair[0] is None else np.radians(float(pair[0]))
            hi = np.inf if pair[1] is None else np.radians(float(pair[1]))
            if not lo < hi:
                raise UserError(f"{source}: {dof}: min must be below max, got {pair}")
            out[dof] = (float(lo), float(hi))
    return out


def chain_bounds(chain: Chain, limits: dict[str, tuple[float, float]]) -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bounds (n_dof,) in ``chain.dof_names`` order (rad)."""
    lo = np.array([limits[d][0] for d in chain.dof_names])
    hi = np.array([limits[d][1] for d in chain.dof_names])
    return lo, hi


def clip_state(
    chain: Chain, x: np.ndarray, lo: np.ndarray, hi: np.ndarray, P: np.ndarray | None = None
) -> tuple[np.ndarray, int]:
    """Bring the angles of state ``x`` (n,) into [lo, hi]; returns the new state and the
    number of DOFs that were out of range.

    With the state covariance ``P`` (n, n), each angle out of range is brought to its bound
    together with its angular velocity, as the estimate projection of constrained Kalman
    filtering does for the pair (Simon & Chia 2002): ``velocity -= P_va / P_aa * (angle -
    bound)``. After a prediction carried an angle out of range, that takes off the velocity
    that carried it there (P_va / P_aa is about 1 / dt). Clipping the angle alone left that
    velocity in the state, the next prediction carried the angle out again, and the joint
    stayed at its bound, or went round a limit cycle, while the observations had left it.
    (Projecting the whole state with P instead moved the root and the other limb by
    metres under the loose 2MS table.) Without ``P``, an angular velocity pointing further
    out of a clipped bound is set to 0. In both cases the angles end exactly within their
    bounds and no velocity points further out of a bound it sits on."""
    ang = x[chain.angle_idx]
    below, above = ang < lo, ang > hi
    out = below | above
    n = int(out.sum())
    if not n:
        return x, 0
    target = np.clip(ang, lo, hi)
    x = x.copy()
    x[chain.angle_idx] = target
    vel = x[chain.vel_idx]
    if P is not None:
        a, v = chain.angle_idx[out], chain.vel_idx[out]
        with np.errstate(all="ignore"):
            shift = P[v, a] / P[a, a] * (ang[out] - target[out])
        vel[out] -= np.where(np.isfinite(shift), shift, 0.0)
    vel[(below & (vel < 0)) | (above & (vel > 0))] = 0.0
    x[chain.vel_idx] = vel
    return x, n


#: The knees' angular speed bound (rad/s, 860 deg/s): above the simulator's fastest knee (2MS, 14.7 rad/s;
#: 10 rad/s clipped it and made two simulated fault recordings' worst errors 800 mm) and 2.5x the fastest
#: knee Vicon saw in UI-PRMD (346 deg/s, hurdle step; deep squat 303, straight-leg raise 337).
HINGE_MAX_SPEED_RAD_S = 15.0


def clip_speed(x: np.ndarray, vel_idx: np.ndarray, max_speed: float) -> tuple[np.ndarray, int]:
    """State ``x`` (n,) with the angular velocities at ``vel_idx`` brought within +-``max_speed``, and
    how many were beyond it (``x`` itself when none was).

    Why: a one-frame Kinect glitch that the update follows leaves the knee a velocity no knee has
    (UI-PRMD straight-leg raise: 18 -> 82 deg in a frame, about 2000 deg/s); the next predictions carry
    the knee on past 140 deg or to its other bound while the person's knee has not moved."""
    v = x[vel_idx]
    fast = np.abs(v) > max_speed
    n = int(fast.sum())
    if not n:
        return x, 0
    x = x.copy()
    x[vel_idx] = np.clip(v, -max_speed, max_speed)
    return x, n


#: Hinges whose flexion can sit at its hyperextension bound in the mirror posture: (DOF, the three
#: joints whose angle it is, the prefixes of the limb's DOFs re-anchored with it). The knees only: the
#: elbows have the same fold, but re-anchoring them (shoulder rotation to 0 with the arms stretched
#: forward) made a KIMORE wrist worse and no elbow was found held (docs/evaluation.md).
HINGES = tuple(
    (
        f"knee_{side}_flexion",
        (f"hip_{side}", f"knee_{side}", f"ankle_{side}"),
        (f"hip_{side}_", f"knee_{side}_", f"ankle_{side}_"),
    )
    for side in ("left", "right")
)
#: A hinge within ``REANCHOR_NEAR_RAD`` of its lower bound this many frames (at 30 Hz) in a row while
#: the observed joints show it bent by more than ``REANCHOR_MIN_FLEXION_RAD`` is re-anchored: 50 deg
#: or more between the hinge and its joints, which no hyperextension or Kinect knee noise reads.
REANCHOR_FRAMES = 3
REANCHOR_MIN_FLEXION_RAD = float(np.radians(45.0))
REANCHOR_NEAR_RAD = float(np.radians(5.0))


def observed_flexion(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> float:
    """The unsigned flexion (rad) of the hinge at ``b`` between ``a`` and ``c`` (3,): pi minus the
    angle a-b-c (0 straight); NaN where a point is not finite or two coincide."""
    u, v = a - b, c - b
    nu, nv = math.sqrt(u.dot(u)), math.sqrt(v.dot(v))  # np.linalg.norm's bits, without its wrapper
    if not (np.isfinite(nu) and np.isfinite(nv) and nu > 0 and nv > 0):
        return float("nan")
    return float(np.pi - np.arccos(np.clip(u @ v / (nu * nv), -1.0, 1.0)))
