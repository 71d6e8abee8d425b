"""Calibration from the first frames, and the generic initial postures.

As in the paper, link lengths are the average over the first ``calibration_frames``
frames (1 s at 30 Hz) of the observed joint distances, over frames where both joints of
the link are *tracked* (state 2). A link tracked in fewer than half of the window's frames
where both joints are at least inferred falls back to all those frames, and one never
usable to a generic adult length (``DEFAULT_LENGTHS_M``); the source used is recorded.

The lower chain's root-to-hip links have no DOF: their direction in the pelvis frame is
calibrated with the lengths. In each calibration frame the pelvis frame is taken as the
rotation about the camera's vertical axis that turns +X onto the horizontal projection
of the hip line (hip_left -> hip_right); the root-to-hip vectors are expressed in that
frame and averaged, and the unit vector of the mean is the link direction. The same yaw
(from the hips for the lower chain, from the shoulders for the upper chain; circular
mean over the window) initialises the root's rotation DOF, so a person who does not
face the sensor squarely starts close to their real heading. Everything else starts at
the generic posture of the profile: standing (all angles 0) or seated (hips and knees
flexed 90 degrees), zero velocities, root at the first observed spine_base.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .chains import Chain
from .compiled import load_kernels
from .skeleton import JOINT_INDEX, TrackingState

#: Optional: the per-frame tracked lengths compiled (the "fast" extra): ``_structured_numba``, or None (the numpy path).
_kernels = load_kernels().structured

_TRACKED = int(TrackingState.TRACKED)

#: Generic adult link lengths (m), used only for links never observed during calibration.
DEFAULT_LENGTHS_M = {
    "length_spine_base_hip_right": 0.085,
    "length_spine_base_hip_left": 0.085,
    "length_hip_right_knee_right": 0.40,
    "length_hip_left_knee_left": 0.40,
    "length_knee_right_ankle_right": 0.38,
    "length_knee_left_ankle_left": 0.38,
    "length_ankle_right_foot_right": 0.10,
    "length_ankle_left_foot_left": 0.10,
    "length_spine_base_spine_mid": 0.30,
    "length_spine_mid_spine_shoulder": 0.22,
    "length_spine_shoulder_shoulder_left": 0.17,
    "length_spine_shoulder_shoulder_right": 0.17,
    "length_shoulder_left_elbow_left": 0.26,
    "length_shoulder_right_elbow_right": 0.26,
    "length_elbow_left_wrist_left": 0.24,
    "length_elbow_right_wrist_right": 0.24,
    "length_spine_shoulder_neck": 0.07,
    "length_neck_head": 0.14,
}

#: Length re-calibration (:func:`recalibrated_lengths`): the window (s from the first calibration
#: frame), and how far (m) the window's median must be from the calibrated length to replace it.
RECALIBRATION_TIMES_S = (4.0, 8.0, 16.0)
RECALIBRATION_TOL_M = 0.03

#: The joints whose left->right line gives each chain's heading.
HEADING_JOINTS = {"lower": ("hip_left", "hip_right"), "upper": ("shoulder_left", "shoulder_right")}


@dataclass
class Calibration:
    """What a chain learns from its calibration window.

    Attributes
    ----------
    lengths_m : ndarray, shape (n_links,)
    directions : ndarray, shape (n_links, 3)
        Unit link directions at zero angles, calibrated ones filled in.
    yaw_rad : float
        Heading of the person about the camera's vertical axis (0 = facing the sensor).
    root_position_m : ndarray, shape (3,)
        First observed spine_base.
    sources : dict
        Per link: ``"tracked"``, ``"inferred"`` or ``"default"``.
    """

    lengths_m: np.ndarray
    directions: np.ndarray
    yaw_rad: float
    root_position_m: np.ndarray
    sources: dict


def _ok(positions: np.ndarray, states: np.ndarray, j: int, min_state: int) -> np.ndarray:
    return (states[:, j] >= min_state) & np.isfinite(positions[:, j]).all(axis=1)


def yaw_from_line(left_m: np.ndarray, right_m: np.ndarray) -> np.ndarray:
    """Heading (rad) with ``Ry(yaw) @ [1, 0, 0]`` along the horizontal left->right line. Shape (...,)."""
    d = right_m - left_m
    return np.arctan2(-d[..., 2], d[..., 0])


def rot_y(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def calibrate(
    chain: Chain, positions_m: np.ndarray, states: np.ndarray, root_flexion_rad: np.ndarray | None = None
) -> Calibration:
    """Calibrate ``chain`` on a window of frames.

    Parameters
    ----------
    positions_m : ndarray, shape (N, 25, 3)
    states : ndarray, shape (N, 25)
        The calibration window (at least one frame with a usable spine_base).
    """
    positions_m = np.asarray(positions_m, dtype=float)
    states = np.asarray(states)
    lengths = np.empty(len(chain.links))
    sources = {}
    for i, link in enumerate(chain.links):
        p, c = JOINT_INDEX[link.parent_joint], JOINT_INDEX[link.child_joint]
        usable = _ok(positions_m, states, p, TrackingState.INFERRED) & _ok(
            positions_m, states, c, TrackingState.INFERRED
        )
        tracked = _ok(positions_m, states, p, TrackingState.TRACKED) & _ok(
            positions_m, states, c, TrackingState.TRACKED
        )
        # Tracked frames only when they are at least half the usable ones: a link tracked in one
        # frame and inferred in the 29 others (KIMORE NE_ID25: the skeleton's first frame, its
        # shank 0.12 m against 0.33 m in all the inferred frames after it) is not measured by that frame.
        if 2 * tracked.sum() < usable.sum():
            tracked = np.zeros_like(tracked)
        for source, ok in (("tracked", tracked), ("inferred", usable)):
            if ok.any():
                lengths[i] = np.linalg.norm(positions_m[ok, c] - positions_m[ok, p], axis=1).mean()
                sources[link.name] = source
                break
        else:
            lengths[i] = DEFAULT_LENGTHS_M[link.name]
            sources[link.name] = "default"

    jl, jr = (JOINT_INDEX[j] for j in HEADING_JOINTS[chain.name])
    ok = _ok(positions_m, states, jl, TrackingState.INFERRED) & _ok(positions_m, states, jr, TrackingState.INFERRED)
    yaws = yaw_from_line(positions_m[ok, jl], positions_m[ok, jr]) if ok.any() else np.zeros(0)
    yaw = float(np.arctan2(np.sin(yaws).mean(), np.cos(yaws).mean())) if yaws.size else 0.0

    root = JOINT_INDEX["spine_base"]
    root_ok = _ok(positions_m, states, root, TrackingState.INFERRED)
    if not root_ok.any():
        raise ValueError("calibration window has no usable spine_base")
    root_position = positions_m[np.argmax(root_ok), root].copy()

    directions = chain.default_directions()
    for i in np.flatnonzero(chain.fixed_link_mask):
        link = chain.links[i]
        c = JOINT_INDEX[link.child_joint]
        both = ok & root_ok & _ok(positions_m, states, c, TrackingState.INFERRED)
        default = np.array([1.0, 0.0, 0.0]) if link.child_joint.endswith("right") else np.array([-1.0, 0.0, 0.0])
        if both.any():
            vecs = positions_m[both, c] - positions_m[both, root]
            frame_yaws = yaw_from_line(positions_m[both, jl], positions_m[both, jr])
            tilts = np.zeros(len(vecs)) if root_flexion_rad is None else np.asarray(root_flexion_rad)[both]
            # The root's frame R = Rx(-flexion) Ry(yaw) (chains.MIDLINE signs; no abduction): local = R^T v.
            local = np.stack([rot_y(a).T @ (rot_x(-f).T @ v) for a, f, v in zip(frame_yaws, tilts, vecs)])
            mean = local.mean(axis=0)
            norm = np.linalg.norm(mean)
            directions[i] = mean / norm if norm > 1e-9 else default
        else:
            directions[i] = default
    return Calibration(lengths, directions, yaw, root_position, sources)


def initial_state(chain: Chain, calibration: Calibration, posture: str) -> np.ndarray:
    """The generic initial state (n,) for ``posture`` ('standing' or 'seated')."""
    angles = np.zeros(len(chain.dof_names))
    names = {n: i for i, n in enumerate(chain.dof_names)}
    root_rotation = f"{chain.blocks[0].name}_rotation"
    angles[names[root_rotation]] = calibration.yaw_rad
    if posture == "seated":
        for dof in ("hip_left_flexion", "hip_right_flexion", "knee_left_flexion", "knee_right_flexion"):
            if dof in names:
                angles[names[dof]] = np.pi / 2
    return chain.make_state(
        calibration.root_position_m, np.zeros(3), angles, np.zeros_like(angles), calibration.lengths_m
    )


def tracked_lengths(links: tuple[np.ndarray, np.ndarray], positions_m: np.ndarray, states: np.ndarray) -> np.ndarray:
    """Observed length (m) of each link in one frame (joints, 3), given each link's parent and child row
    (``links``, e.g. ``chain.link_parent_obs, chain.link_child_obs`` for the chain's joints); NaN
    where an end is not tracked (state 2)."""
    a, b = links
    if _kernels is not None and np.issubdtype(states.dtype, np.integer):  # the same bits
        c = np.ascontiguousarray
        return _kernels.tracked_lengths(
            c(positions_m, dtype=float), c(states, dtype=np.int64), c(a, dtype=np.int64), c(b, dtype=np.int64), _TRACKED
        )
    ok = (states[a] == TrackingState.TRACKED) & (states[b] == TrackingState.TRACKED)
    lengths = np.linalg.norm(positions_m[b] - positions_m[a], axis=-1)
    return np.where(ok, lengths, np.nan)


def recalibrated_lengths(window_m: np.ndarray, lengths_m: np.ndarray, tol_m: float = RECALIBRATION_TOL_M) -> np.ndarray:
    """The lengths after the re-calibration window: each link's median tracked length over the
    window (``window_m``, (frames, n_links), NaN where untracked) where that median is more than
    ``tol_m`` from ``lengths_m`` and the link was tracked in at least half of the window's frames;
    ``lengths_m`` elsewhere.

    Why: the first second is not always the person's length (KIMORE NE_ID21: the right shank
    0.497 m in it against 0.384 m over the recording, and 0.381 m over the first 3 s); a median
    over a longer window is robust to that second, and a length is moved only where the two
    disagree by more than the raw lengths' own spread could explain, so the constant-length model
    keeps its one value for the rest of the recording."""
    window_m = np.asarray(window_m, dtype=float)
    out = np.array(lengths_m, dtype=float)
    if not len(window_m):
        return out
    n = np.isfinite(window_m).sum(axis=0)
    move = (2 * n >= len(window_m)) & (n > 0)
    med = np.full(len(out), np.nan)
    med[move] = np.nanmedian(window_m[:, move], axis=0)
    move[move] = np.abs(med[move] - out[move]) > tol_m
    out[move] = med[move]
    return out
