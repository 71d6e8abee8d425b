"""Exercise profiles: the paper's per-exercise covariances, kept as data in config/profiles.yaml.

A profile is a plain dict (so the ROS nodes can expose it as parameters) validated into
a :class:`Profile`. ``Profile.process_variance(chain)`` gives the diagonal of the tables'
per-frame Q, :func:`process_covariance` the Q of any elapsed time derived from it. Reading
the file is :mod:`kinect_ukf_ros.config`'s job; this module only validates and interprets.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .chains import CHAIN_NAMES, Chain
from .errors import ProfileError
from .skeleton import FRAME_RATE_HZ, JOINT_NAMES

#: The paper's four exercises (Appendix A.4).
EXERCISES = ("2MS", "30SCS", "8FUAG", "US")
POSTURES = ("standing", "seated")

#: Variance groups per chain; each gives ``<group>_angle`` and ``<group>_angular_velocity``
#: keys, besides root_position, root_velocity and link_length.
CHAIN_GROUPS = {
    "lower": ("root", "hip", "knee", "ankle"),
    "upper": ("root", "spine", "neck", "shoulder_center", "shoulder", "elbow"),
}
#: How the tables' velocity variances are read. The paper states every covariance "per
#: frame" and steps its constant-velocity model once per frame, so its velocity states are
#: per frame (rad/frame, m/frame). This project's states are SI (rad/s, m/s), and the same
#: filter in SI units has the velocity variances multiplied by (frames per second)^2.
VELOCITY_UNITS = ("per_frame", "per_second")


def joint_kind(joint: str) -> str:
    """A joint's name without its side: ``ankle_left`` -> ``ankle``, ``spine_base`` -> ``spine_base``."""
    return joint.rsplit("_", 1)[0] if joint.endswith(("_left", "_right")) else joint


#: The joint kinds ``joint_variance_scale`` may name.
JOINT_KINDS = tuple(dict.fromkeys(joint_kind(j) for j in JOINT_NAMES))

SCALAR_KEYS = (
    "observation_variance_m2",
    "inferred_variance_scale",
    "reinit_after_s",
    "angle_prior_sd_rad",
    "pelvis_tilt_prior_sd_rad",
    "twist_prior_sd_rad",
    "gate_chi2",
)


def chain_keys(chain_name: str) -> tuple[str, ...]:
    """The variance keys a profile must give for one chain."""
    keys = ["root_position", "root_velocity"]
    for group in CHAIN_GROUPS[chain_name]:
        keys += [f"{group}_angle", f"{group}_angular_velocity"]
    keys.append("link_length")
    return tuple(keys)


@dataclass(frozen=True)
class Profile:
    """A validated exercise profile.

    Attributes
    ----------
    name : str
    initial_posture : {'standing', 'seated'}
    observation_variance_m2 : float
        Per-coordinate observation variance R (m^2) of a tracked joint.
    inferred_variance_scale : float
        Multiplier on R for inferred joints.
    calibration_frames : int
        The calibration window, in frames at 30 Hz (a time: 1 s for 30, whatever the input rate).
    reinit_after_s : float
        A body unseen this long re-initialises on its return.
    angle_prior_sd_rad : float
        SD of the weak neutral-posture pseudo-observation on every angle (see chain_filter).
    pelvis_tilt_prior_sd_rad : float
        The same prior's SD for pelvis flexion and abduction (nearly unobservable).
    twist_prior_sd_rad : float
        The same for the spine, neck and clavicle spins (``chain_filter.TWIST_DOFS``).
    gate_chi2 : float
        Innovation gate per joint (squared Mahalanobis distance, 3 dof).
    divergence_frames : int
        Consecutive bad frames that re-initialise the chain (frames received, at any rate).
    gate_max_frames : int
        A joint gated this long in a row passes the gate again (frames at 30 Hz: a time).
    variances : dict
        ``{chain: {key: per-frame variance}}``, as tabled.
    velocity_units : {'per_frame', 'per_second'}
        Units of the tabled velocity variances (see ``VELOCITY_UNITS``).
    joint_variance_scale : dict
        ``{joint kind: multiplier of R}`` (``ankle``, ``foot``, ...; kinds not named: 1).
    gate_length_m : float
        A link whose observed length is this far (m) from its calibrated length marks its
        joints as outliers (``ChainFilter._length_outliers``).
    pelvis_tilt_trunk_share : float
        The pelvis tilt prior's mean, as a share of the frame's trunk lean (spine_base -> spine_mid
        from the vertical); 0: upright, as the prior was before this key (see ``chain_filter``).
    """

    name: str
    initial_posture: str
    observation_variance_m2: float
    inferred_variance_scale: float
    calibration_frames: int
    reinit_after_s: float
    angle_prior_sd_rad: float
    pelvis_tilt_prior_sd_rad: float
    twist_prior_sd_rad: float
    gate_chi2: float
    divergence_frames: int
    gate_max_frames: int
    variances: Mapping[str, Mapping[str, float]]
    description: str = ""
    velocity_units: str = "per_frame"
    joint_variance_scale: Mapping[str, float] = field(default_factory=dict)
    gate_length_m: float = 0.10
    pelvis_tilt_trunk_share: float = 0.0

    def observation_scale(self, chain: Chain) -> np.ndarray:
        """Per-joint multiplier of the observation variance, in ``chain.joint_names`` order (n_joints,):
        ``joint_variance_scale[kind]`` for a joint of that kind (its name without the side), else 1."""
        return np.array([float(self.joint_variance_scale.get(joint_kind(j), 1.0)) for j in chain.joint_names])

    def process_variance(self, chain: Chain) -> np.ndarray:
        """Diagonal of the per-frame process covariance Q for ``chain`` in SI state units
        (m^2, (m/s)^2, rad^2, (rad/s)^2, m^2), shape (n,)."""
        v = self.variances[chain.name]
        to_si = FRAME_RATE_HZ**2 if self.velocity_units == "per_frame" else 1.0
        q = np.empty(chain.n)
        value_idx, velocity_idx = chain_value_velocity_idx(chain)
        value_keys, velocity_keys = chain_value_velocity_keys(chain)
        q[value_idx] = [v[k] for k in value_keys]
        q[velocity_idx] = [v[k] * to_si for k in velocity_keys]
        q[chain.length_idx] = v["link_length"]
        return q

    def process_covariance(self, chain: Chain, dt_s: float) -> np.ndarray:
        """Process covariance Q(dt) (n, n) of ``chain`` over an elapsed time ``dt_s`` in SI
        units: :func:`process_covariance` of this profile's per-frame table."""
        return process_covariance(self.process_variance(chain), chain_value_velocity_idx(chain), dt_s)

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "description": self.description,
            "initial_posture": self.initial_posture,
            "observation_variance_m2": self.observation_variance_m2,
            "inferred_variance_scale": self.inferred_variance_scale,
            "calibration_frames": self.calibration_frames,
            "reinit_after_s": self.reinit_after_s,
            "angle_prior_sd_rad": self.angle_prior_sd_rad,
            "pelvis_tilt_prior_sd_rad": self.pelvis_tilt_prior_sd_rad,
            "twist_prior_sd_rad": self.twist_prior_sd_rad,
            "gate_chi2": self.gate_chi2,
            "divergence_frames": self.divergence_frames,
            "gate_max_frames": self.gate_max_frames,
            "gate_length_m": self.gate_length_m,
            "pelvis_tilt_trunk_share": self.pelvis_tilt_trunk_share,
            "velocity_units": self.velocity_units,
        }
        if self.joint_variance_scale:
            d["joint_variance_scale"] = dict(self.joint_variance_scale)
        for c in CHAIN_NAMES:
            d[c] = dict(self.variances[c])
        return d


def chain_value_velocity_idx(chain: Chain) -> tuple[np.ndarray, np.ndarray]:
    """State indices of the (value, velocity) pairs of ``chain``'s constant-velocity model:
    root position and velocity, then every angle and its angular velocity."""
    return (np.concatenate([np.arange(3), chain.angle_idx]), np.concatenate([np.arange(3, 6), chain.vel_idx]))


def chain_value_velocity_keys(chain: Chain) -> tuple[list[str], list[str]]:
    """The variance key of each state of :func:`chain_value_velocity_idx`, in its order: ``root_position``
    / ``<group>_angle`` for the values, ``root_velocity`` / ``<group>_angular_velocity`` for the velocities."""
    groups = chain.dof_groups()
    return (
        ["root_position"] * 3 + [f"{g}_angle" for g in groups],
        ["root_velocity"] * 3 + [f"{g}_angular_velocity" for g in groups],
    )


def process_covariance(q_frame: np.ndarray, pairs: tuple[np.ndarray, np.ndarray], dt_s: float) -> np.ndarray:
    """Process covariance Q(dt) (n, n) over an elapsed time ``dt_s`` from the per-frame table.

    The tables are the per-frame Q of the paper's discrete constant-velocity model at
    30 Hz (period T): each frame ``value += T * velocity + w_x`` then ``velocity += w_v``,
    with independent ``w_x ~ (0, q_x)``, ``w_v ~ (0, q_v)`` (diagonal ``q_frame`` (n,), SI
    units). ``s = dt_s / T`` such frames with no observation between them accumulate, for
    each (value, velocity) pair of ``pairs = (value_idx, velocity_idx)``,

        var(value)           = s q_x + T^2 q_v (s - 1) s (2 s - 1) / 6
        cov(value, velocity) = T q_v s (s - 1) / 2
        var(velocity)        = s q_v

    (the sums over the frames of ``i^2`` and ``i``), and ``s q`` for the other states (link
    lengths). So Q(T) is the table exactly, Q(k T) is exactly what k per-frame predictions
    give, and for large s it tends to the continuous white-noise-acceleration model of
    spectral density ``q_v / T`` (var(value) ~ (q_v / T) dt^3 / 3). It is positive
    semi-definite for every s >= 1 (the determinant of each pair's block is
    ``s^2 q_x q_v + T^2 q_v^2 s^2 (s^2 - 1) / 12``). Below one frame (timestamp jitter) it
    is ``s`` times the table: the sums mean nothing there, and would go indefinite.
    """
    s = float(dt_s) * FRAME_RATE_HZ
    if not s > 1.0:
        return np.diag(max(s, 0.0) * q_frame)
    Q = np.diag(s * q_frame)
    pos, vel = pairs
    T = 1.0 / FRAME_RATE_HZ
    qv = q_frame[vel]
    Q[pos, pos] += T * T * qv * (s - 1.0) * s * (2.0 * s - 1.0) / 6.0
    Q[pos, vel] = Q[vel, pos] = T * qv * s * (s - 1.0) / 2.0
    return Q


class ProcessCovariance:
    """:func:`process_covariance` of one ``(q_frame, pairs)`` as a function of ``dt_s``: the same
    matrix, bit for bit, for every ``dt_s``.

    The chain filter builds Q(dt) every frame (a recording's jittered stamps seldom repeat a
    ``dt``), and :func:`process_covariance`'s time there is mostly numpy's per-call overhead
    (docs/speed.md, "2026-12-22, offline throughput"). Here what does not depend on
    ``dt`` is computed once (the velocity noises, ``T * T`` and ``T`` times them, the flat
    positions written), and each call does the same floating-point operations in the same order
    on the same values, then writes them into a zero matrix.
    """

    def __init__(self, q_frame: np.ndarray, pairs: tuple[np.ndarray, np.ndarray]) -> None:
        self.q_frame = np.array(q_frame, dtype=float)
        pos, vel = (np.asarray(i, dtype=np.intp) for i in pairs)
        n = len(self.q_frame)
        T = 1.0 / FRAME_RATE_HZ
        qv = self.q_frame[vel]
        self._n, self._pos = n, pos
        self._ttqv = T * T * qv  # the first product of process_covariance's variance term
        self._tqv = T * qv  # and of its covariance term
        self._diag = np.arange(n) * (n + 1)
        self._pos_vel = pos * n + vel
        self._vel_pos = vel * n + pos

    def __call__(self, dt_s: float) -> np.ndarray:
        s = float(dt_s) * FRAME_RATE_HZ
        if not s > 1.0:
            return np.diag(max(s, 0.0) * self.q_frame)
        d = s * self.q_frame
        d[self._pos] += self._ttqv * (s - 1.0) * s * (2.0 * s - 1.0) / 6.0
        off = self._tqv * s * (s - 1.0) / 2.0
        Q = np.zeros(self._n * self._n)
        Q[self._diag] = d
        Q[self._pos_vel] = off
        Q[self._vel_pos] = off
        return Q.reshape(self._n, self._n)


def _number(name: str, key: str, value: Any) -> float:
    """``value`` as a float if it is an int or a float (True, a string or None is a ProfileError)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ProfileError(f"profile {name!r}: {key} must be a number, got {value!r}")
    return float(value)


def _positive(name: str, key: str, value: Any) -> float:
    value = _number(name, key, value)
    if not math.isfinite(value) or value <= 0.0:
        raise ProfileError(f"profile {name!r}: {key} must be a positive finite number, got {value!r}")
    return value


def _share(name: str, key: str, value: Any) -> float:
    """A fraction from 0 to 1 (a number; NaN, inf or True is a ProfileError)."""
    value = _number(name, key, value)
    if not 0.0 <= value <= 1.0:
        raise ProfileError(f"profile {name!r}: {key} must be from 0 to 1, got {value!r}")
    return value


#: Largest frame count a profile may give (one hour at 30 Hz): beyond it a calibration window
#: would buffer frames without end.
MAX_FRAME_COUNT = 108_000


def _count(name: str, key: str, value: Any) -> int:
    """A whole number of frames, 1 to MAX_FRAME_COUNT; NaN, inf, 2.5, True or a string is a ProfileError."""
    if (
        isinstance(value, bool)
        or not isinstance(value, numbers.Real)
        or not math.isfinite(float(value))
        or float(value) != math.floor(float(value))
        or not 1 <= float(value) <= MAX_FRAME_COUNT
    ):
        raise ProfileError(
            f"profile {name!r}: {key} must be a positive integer (frames, at most {MAX_FRAME_COUNT}), got {value!r}"
        )
    return int(value)


def profile_from_dict(name: str, d: Mapping[str, Any]) -> Profile:
    """Validate a plain-dict profile; raises :class:`ProfileError` naming the bad key."""
    if not isinstance(d, Mapping):
        raise ProfileError(f"profile {name!r}: expected a mapping, got {type(d).__name__}")
    posture = d.get("initial_posture", "standing")
    if posture not in POSTURES:
        raise ProfileError(f"profile {name!r}: initial_posture must be one of {POSTURES}, got {posture!r}")
    scalars = {}
    for key in SCALAR_KEYS:
        if key not in d:
            raise ProfileError(f"profile {name!r}: missing {key}")
        scalars[key] = _positive(name, key, d[key])
    units = d.get("velocity_units", "per_frame")
    if units not in VELOCITY_UNITS:
        raise ProfileError(f"profile {name!r}: velocity_units must be one of {VELOCITY_UNITS}, got {units!r}")
    ints = {}
    for key, default in (("calibration_frames", 30), ("divergence_frames", 10), ("gate_max_frames", 5)):
        ints[key] = _count(name, key, d.get(key, default))
    gate_length = _positive(name, "gate_length_m", d.get("gate_length_m", 0.10))
    trunk_share = _share(name, "pelvis_tilt_trunk_share", d.get("pelvis_tilt_trunk_share", 0.0))
    scale = d.get("joint_variance_scale", {}) or {}
    if not isinstance(scale, Mapping):
        raise ProfileError(f"profile {name!r}: joint_variance_scale must be a mapping of joint kind to a number")
    unknown = sorted(set(map(str, scale)) - set(JOINT_KINDS))
    if unknown:
        raise ProfileError(
            f"profile {name!r}: joint_variance_scale: unknown joint kind {unknown[0]!r} "
            f"(expected one of {', '.join(JOINT_KINDS)})"
        )
    joint_scale = {str(k): _positive(name, f"joint_variance_scale.{k}", v) for k, v in scale.items()}
    variances: dict[str, dict[str, float]] = {}
    for chain_name in CHAIN_NAMES:
        block = d.get(chain_name)
        if not isinstance(block, Mapping):
            raise ProfileError(f"profile {name!r}: missing the '{chain_name}' variances")
        keys = chain_keys(chain_name)
        unknown = sorted(set(block) - set(keys))
        if unknown:
            raise ProfileError(f"profile {name!r}: unknown {chain_name} key {unknown[0]!r}")
        variances[chain_name] = {}
        for key in keys:
            if key not in block:
                raise ProfileError(f"profile {name!r}: missing {chain_name}.{key}")
            variances[chain_name][key] = _positive(name, f"{chain_name}.{key}", block[key])
    return Profile(
        name=name,
        initial_posture=posture,
        calibration_frames=ints["calibration_frames"],
        divergence_frames=ints["divergence_frames"],
        gate_max_frames=ints["gate_max_frames"],
        gate_length_m=gate_length,
        pelvis_tilt_trunk_share=trunk_share,
        variances=variances,
        description=str(d.get("description", "")),
        velocity_units=units,
        joint_variance_scale=joint_scale,
        **scalars,
    )


def get_profile(
    name_or_profile: str | Profile | Mapping[str, Any], profiles: Mapping[str, Mapping[str, Any]] | None = None
) -> Profile:
    """Resolve an exercise name (looked up in ``profiles``: ``{name: profile_dict}``), a
    profile dict, or a :class:`Profile` into a validated :class:`Profile`.

    A name without ``profiles`` is a TypeError: the core reads no file
    (:func:`kinect_ukf_ros.config.load_profile` looks names up in config/profiles.yaml).
    """
    if isinstance(name_or_profile, Profile):
        return name_or_profile
    if isinstance(name_or_profile, Mapping):
        return profile_from_dict(str(name_or_profile.get("name", "custom")), name_or_profile)
    if profiles is None:
        raise TypeError(
            f"exercise name {name_or_profile!r} given without a profiles table: "
            "resolve it with kinect_ukf_ros.config.load_profile"
        )
    if name_or_profile not in profiles:
        raise ProfileError(f"unknown exercise {name_or_profile!r}: expected one of {', '.join(sorted(profiles))}")
    return profile_from_dict(name_or_profile, profiles[name_or_profile])
