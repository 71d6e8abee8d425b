"""Small deterministic synthetic recordings made with the chains' own forward kinematics.

For tests and benchmarks that need known truth without the full simulator
(:mod:`.simulate`): smooth sinusoidal joint angles around a posture, positions by
forward kinematics, optional Gaussian jitter, inferred and not-tracked joints.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..core.calibration import DEFAULT_LENGTHS_M
from ..core.chains import CHAIN_NAMES, CHAINS
from ..core.kinematics import forward_kinematics
from ..core.skeleton import FRAME_PERIOD_S, N_JOINTS, TrackingState

#: Root-to-hip directions in the pelvis frame used by the synthetic person (unit vectors).
HIP_DIRECTIONS = {
    "right": np.array([0.9, -0.1, -0.3]) / np.linalg.norm([0.9, -0.1, -0.3]),
    "left": np.array([-0.9, -0.1, -0.3]) / np.linalg.norm([0.9, -0.1, -0.3]),
}


def chain_directions(chain_name: str) -> np.ndarray:
    """The synthetic person's link directions (n_links, 3)."""
    chain = CHAINS[chain_name]
    d = chain.default_directions()
    for i in np.flatnonzero(chain.fixed_link_mask):
        d[i] = HIP_DIRECTIONS["right" if chain.links[i].child_joint.endswith("right") else "left"]
    return d


@dataclass
class SyntheticRecording:
    """Frames plus truth. Arrays: times_s (N,), positions_m (N,25,3), states (N,25),
    truth_positions_m {chain: (N, n_obs, 3)}, truth_angles_rad {chain: (N, n_dof)}."""

    times_s: np.ndarray
    positions_m: np.ndarray
    states: np.ndarray
    truth_positions_m: dict
    truth_angles_rad: dict
    lengths_m: dict


def posture(chain_name: str, seated: bool = False) -> np.ndarray:
    """A mildly flexed posture (n_dof,) in which every DOF of the chain is observable."""
    chain = CHAINS[chain_name]
    a = np.zeros(len(chain.dof_names))
    for i, name in enumerate(chain.dof_names):
        if name.startswith("knee"):
            a[i] = np.radians(90 if seated else 25)
        elif name.startswith("hip") and name.endswith("flexion"):
            a[i] = np.radians(90 if seated else 15)
        elif name.startswith("elbow"):
            a[i] = np.radians(40)
        elif name.startswith("shoulder") and name.endswith("abduction"):
            a[i] = np.radians(15)
    return a


#: Where the synthetic recordings' spine_base stands (camera space, m).
_ROOT_M = np.array([0.05, -0.35, 2.4])


def _empty_frames(seconds: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(times (n,), positions (n, 25, 3) all NaN, states (n, 25) all NOT_TRACKED)`` of ``seconds`` at 30 Hz,
    for :func:`_chain_truth` to fill."""
    n = int(round(seconds / FRAME_PERIOD_S))
    return np.arange(n) * FRAME_PERIOD_S, np.full((n, N_JOINTS, 3), np.nan), np.zeros((n, N_JOINTS), dtype=np.int8)


def _chain_truth(name: str, root, ang: np.ndarray, vel: np.ndarray, positions: np.ndarray, states: np.ndarray):
    """Chain ``name`` standing on ``root`` with the default link lengths and the angles ``ang`` (n, n_dof)
    and rates ``vel``: its true joint positions, written into ``positions`` (tracked in ``states``), and
    ``(positions of its joints, ang, lengths)`` for the truth."""
    chain = CHAINS[name]
    L = np.array([DEFAULT_LENGTHS_M[k] for k in chain.link_names])
    X = np.stack([chain.make_state(root, np.zeros(3), a, v, L) for a, v in zip(ang, vel)])
    p = forward_kinematics(chain, X, chain_directions(name))
    positions[:, chain.joint_indices] = p
    states[:, chain.joint_indices] = TrackingState.TRACKED
    return p, ang, L


def sinusoidal_recording(
    seconds: float = 10.0,
    seed: int = 0,
    amplitude_rad: float = 0.15,
    frequency_hz: float = 0.4,
    noise_m: float = 0.0,
    inferred_fraction: float = 0.0,
    missing_fraction: float = 0.0,
    seated: bool = False,
) -> SyntheticRecording:
    """Both chains moving sinusoidally around :func:`posture`; pelvis and lumbar segment
    kept at zero tilt so the calibrated frames match the truth's. Not-tracked joints get
    NaN positions; inferred ones keep their noisy position."""
    rng = np.random.default_rng(seed)
    t, positions, states = _empty_frames(seconds)
    truth_p, truth_a, lengths = {}, {}, {}
    root = _ROOT_M
    for name in CHAIN_NAMES:
        chain = CHAINS[name]
        nd = len(chain.dof_names)
        amp = amplitude_rad * rng.uniform(0.3, 1.0, nd)
        phase = rng.uniform(0, 2 * np.pi, nd)
        for i, dof in enumerate(chain.dof_names):
            if dof.startswith(chain.blocks[0].name):
                amp[i] = 0.0  # root orientation fixed (the calibration assumes an upright root)
        w = 2 * np.pi * frequency_hz
        ang = posture(name, seated) + amp * (np.sin(w * t[:, None] + phase) - np.sin(phase))
        vel = amp * w * np.cos(w * t[:, None] + phase)
        truth_p[name], truth_a[name], lengths[name] = _chain_truth(name, root, ang, vel, positions, states)
    positions += rng.normal(0.0, noise_m, positions.shape) if noise_m > 0 else 0.0
    u = rng.random(states.shape)
    modelled = states > 0
    states[modelled & (u < inferred_fraction)] = TrackingState.INFERRED
    gone = modelled & (u > 1.0 - missing_fraction)
    gone[:, 0] = False  # keep the root, so both chains start on frame 0
    states[gone] = TrackingState.NOT_TRACKED
    positions[gone] = np.nan
    return SyntheticRecording(t, positions, states, truth_p, truth_a, lengths)


def random_acceleration_recording(
    seconds: float,
    seed: int,
    velocity_variance: dict,
    noise_m: float,
    natural_hz: float = 1.0,
    damping: float = 0.5,
) -> SyntheticRecording:
    """Both chains standing at :func:`posture`, the DOFs of the named groups driven by random
    accelerations: a known process noise for ``tune``'s EM estimate of Q.

    Each DOF of group ``g`` (``chains.Chain.dof_groups``: ``hip``, ``knee``, ...) follows, per
    frame, the constant-velocity model's own recursion ``x += v``, ``v += w - (2 pi f T)^2 (x - x0)
    - 2 zeta (2 pi f T) v`` in rad and rad/frame, ``w ~ N(0, velocity_variance[g])``
    ((rad/frame)^2), with a weak spring to the posture ``x0`` (``natural_hz`` f, ``damping`` zeta)
    so it stays in its anatomical range. The per-frame velocity change, whose variance the EM
    estimates, is the second difference of ``truth_angles_rad``. The root and the groups not named
    stay still; white noise of ``noise_m`` SD on every coordinate of every joint, all tracked.
    """
    rng = np.random.default_rng(seed)
    t, positions, states = _empty_frames(seconds)
    n = len(t)
    truth_p, truth_a, lengths = {}, {}, {}
    root = _ROOT_M
    wt = 2 * np.pi * natural_hz * FRAME_PERIOD_S
    for name in CHAIN_NAMES:
        chain = CHAINS[name]
        x0 = posture(name)
        sd = np.sqrt([float(velocity_variance.get(g, 0.0)) for g in chain.dof_groups()])
        ang = np.empty((n, len(x0)))
        x, v = x0.copy(), np.zeros(len(x0))
        for k in range(n):
            ang[k] = x
            x = x + v
            v = v + sd * rng.standard_normal(len(x0)) - wt * wt * (x - x0) - 2 * damping * wt * v
        vel = np.gradient(ang, FRAME_PERIOD_S, axis=0)
        truth_p[name], truth_a[name], lengths[name] = _chain_truth(name, root, ang, vel, positions, states)
    modelled = states > 0
    positions[modelled] += rng.normal(0.0, noise_m, (int(modelled.sum()), 3))
    return SyntheticRecording(t, positions, states, truth_p, truth_a, lengths)
