"""One chain's filter: calibrate, initialise, then one UKF step per frame.

The same object serves a live node (one ``push`` per message) and an offline run (a
loop over the recording, then ``flush``), so the two give the same numbers.

Frame handling
--------------
* Frames before the body's spine_base has been usable once are ignored (nothing to
  anchor the root): both chains start on the same frame.
* The frames of the first ``calibration_frames / 30`` s after that (the window is a time:
  30 frames at 30 Hz, 16 at 15 Hz, 6 at 5 Hz) are buffered; when the window is full the
  chain is calibrated (``calibration.py``) and all buffered frames are filtered at once,
  so their results come out together. ``flush`` does the same for a recording shorter
  than the window.
* Each frame: predict over the elapsed time ``dt`` (F with ``dt``; Q(dt) from the
  profile's per-frame tables, ``profiles.process_covariance``: exactly the per-frame Q
  at 30 Hz, what k per-frame steps accumulate over k frames); screen the usable joints
  (``screening.py``); update with those kept: tracked joints with variance
  ``observation_variance_m2`` (times the profile's ``joint_variance_scale`` for the
  joint's kind: ankles and feet 10 in 2MS, 30SCS, US), inferred ones with that times
  ``inferred_variance_scale``, not-tracked (or non-finite) joints left out, so the
  observation vector shrinks. A frame with no usable joint of the chain is predict-only.
  Once the state has settled, an update whose linearisation does not hold at its
  posterior (a wide prior: a low frame rate, a gap) is iterated (``ukf.iterate_update``).
* Durations counted in frames (the settling window, ``gate_max_frames``, the gate's
  running level) are frames at 30 Hz, so they mean the same time at any input rate;
  ``divergence_frames`` counts frames received (evidence, not time).
* A frame whose stamp is not after the previous one is dropped and counted.
* When the body has not been seen for longer than ``reinit_after_s``, its next
  observation re-initialises the state: root at the observed spine_base, the last
  posture and lengths, zero velocities, P0; counted in ``reinits``.
* If an update yields a non-finite state, it is discarded (the prior is kept) and
  counted in ``rejected_updates``: no NaN or Inf ever leaves the filter.

Screening (``screening.screen``, with ``gating``): left/right swaps undone (``swapped``);
joints that break their calibrated link lengths by more than ``gate_length_m``
down-weighted to a variance of at least their length error squared along the broken link (flagged in
``gated_mask``, counted in ``downweighted_total``, not in ``n_gated``); the innovation gate
(``gate_chi2``, relative to each joint's recent typical distance) and the hinge-jump test (a knee
bending faster than any knee: ``screening.hinge_jumps``), with the limb below a
refused joint and the release after ``gate_max_frames`` refusals in a row; refused joints
leave the update (``gated_mask``, ``n_gated``). Until ``calibration_frames`` updates after
a (re)initialisation the state is settling from a generic posture, not predicting: only
the side test for leg swaps runs, and no divergence is counted.

* Divergence: ``divergence_frames`` consecutive frames that ``screening.diverging`` calls
  bad re-initialise the chain at the current observation: generic posture at the observed
  root, lengths kept, P0 (``divergences``, ``diverged``).
* Anatomical limits (config/limits.yaml): after every step an angle out of its range of
  motion is brought to its bound together with its angular velocity (``limits.clip_state``:
  the estimate projection of the pair with P, which takes off the velocity that carried it
  out; the covariance is left as it is). So no output frame leaves the ranges;
  ``clipped_total`` counts the clips. The knees' angular velocities are held within
  ``limits.HINGE_MAX_SPEED_RAD_S`` (counted with the clips). A knee held at its lower
  (hyperextension) bound while the observed joints show it bent is re-anchored
  (``_reanchor_held_hinges``, ``reanchors``).
* Link lengths: at each of ``calibration.RECALIBRATION_TIMES_S`` after the first calibration frame,
  a length that the median of the tracked lengths so far contradicts is replaced by it
  (``_recalibrate_lengths``, ``length_recalibrations``); constant in between.

Why each of these is as it is, with its measurement: docs/decisions.md.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from . import screening
from .calibration import (
    RECALIBRATION_TIMES_S,
    Calibration,
    calibrate,
    initial_state,
    recalibrated_lengths,
    tracked_lengths,
)
from .chains import Chain, get_chain
from .compiled import load_kernels
from .counters import ChainCounters
from .kinematics import forward_kinematics, kernel_arguments
from .limb_ik import fit_limb
from .limits import (
    HINGE_MAX_SPEED_RAD_S,
    HINGES,
    REANCHOR_FRAMES,
    REANCHOR_MIN_FLEXION_RAD,
    REANCHOR_NEAR_RAD,
    chain_bounds,
    clip_speed,
    clip_state,
    observed_flexion,
)
from .profiles import ProcessCovariance, Profile, get_profile
from .skeleton import FRAME_PERIOD_S, JOINT_INDEX, TrackingState
from .smoother import MomentLog, smooth_results
from .step_result import StepResult
from .structured_ukf import StructuredUKF, observed_state_idx
from .ukf import BatchedUKF, Engine, FilterpyUKF

#: Optional: the per-frame checks compiled (the "fast" extra): ``_structured_numba``, or None (the numpy path).
_kernels = load_kernels().structured

#: UKF engines by name, each a factory ``(chain, x0, P0, repairs) -> Engine`` (``ukf.Engine``): the
#: structured one (exact linear predict, sigma points over the observed states), the full-state
#: batched one, and the stock-filterpy reference.
ENGINES: dict[str, Callable[[Chain, np.ndarray, np.ndarray, int], Engine]] = {
    "structured": lambda chain, x0, P0, repairs: StructuredUKF(x0, P0, observed_state_idx(chain), repairs=repairs),
    "fast": lambda chain, x0, P0, repairs: BatchedUKF(x0, P0, repairs=repairs),
    "filterpy": lambda chain, x0, P0, repairs: FilterpyUKF(x0, P0, repairs=repairs),
}

ROOT = JOINT_INDEX["spine_base"]
_SPINE_MID = JOINT_INDEX["spine_mid"]
#: The tracking states as plain ints (an enum member's attribute look-up is a Python call per frame).
_NOT_TRACKED, _INFERRED, _TRACKED = (
    int(TrackingState.NOT_TRACKED),
    int(TrackingState.INFERRED),
    int(TrackingState.TRACKED),
)
#: A limb (``LIMBS``) is lost when its middle or end joint is this far (m) from tracked joints that agree
#: with its lengths for the profile's ``gate_max_frames`` (at 30 Hz) in a row, the time the gate gives a
#: refused joint before it lets it pass; its fit must come this close (RMS over its joints' coordinates, m)
#: to be taken (``ChainFilter._reanchor_lost_limbs``).
LOST_LIMB_M = 0.15
LOST_LIMB_FIT_M = 0.05
#: The limbs re-anchored when lost, per side: (root, middle, end joint, a further joint the fit takes where
#: tracked or None, the DOF prefixes of the limb).
LIMBS = tuple(
    (f"{r}_{side}", f"{m}_{side}", f"{e}_{side}", f"{f}_{side}" if f else None, tuple(f"{d}_{side}_" for d in dofs))
    for r, m, e, f, dofs in (
        ("hip", "knee", "ankle", "foot", ("hip", "knee", "ankle")),
        ("shoulder", "elbow", "wrist", None, ("shoulder", "elbow")),
    )
    for side in ("left", "right")
)
#: DOFs the joint positions barely observe (see ``_set_noise``).
PELVIS_TILT_DOFS = ("pelvis_flexion", "pelvis_abduction")
TWIST_DOFS = (
    "spine_mid_rotation",
    "spine_shoulder_rotation",
    "neck_rotation",
    "sternoclavicular_left_flexion",
    "sternoclavicular_right_flexion",
    "sternoclavicular_left_rotation",
    "sternoclavicular_right_rotation",
)


class _Update(NamedTuple):
    """What one update did: its NIS and joints used (0, 0 when none was made), the joints
    screened out (``StepResult.gated_mask``, ``n_gated``) and whether a swap was undone."""

    nis: float = 0.0
    n_used: int = 0
    gated_mask: int = 0
    n_gated: int = 0
    swapped: bool = False


class ChainFilter:
    """Kinematic UKF of one chain.

    Parameters
    ----------
    chain : str or Chain
        ``"lower"`` or ``"upper"``.
    profile : dict or Profile
        Exercise profile (``kinect_ukf_ros.config.load_profile`` reads one by name).
    calibration_frames : int, optional
        Overrides the profile's calibration window.
    engine : {'structured', 'fast', 'filterpy'}
        The structured UKF (default: exact linear predict, sigma points over the observed
        states only, ``structured_ukf.py``), the full-state batched UKF, or the stock-filterpy
        reference path (full-state sigma points, one ``fx``/``hx`` call per point).
    gating : bool
        Innovation gating per joint (threshold ``gate_chi2`` of the profile).
    limits : dict, optional
        Anatomical ranges ``{dof: (min_rad, max_rad)}`` the state is clipped into
        (``kinect_ukf_ros.config.load_limits()`` reads config/limits.yaml); None: no clipping.
    record_moments : bool
        Keep every result's filtered moments in ``moments`` (a :class:`~.smoother.MomentLog`,
        since the last reset), for :meth:`smoothed`. Recording changes no result.
    moment_log : callable, optional
        Makes that log from the state dimension (default :class:`~.smoother.MomentLog`, in
        memory; the shell passes one whose blocks go to a file, ``io.moment_file``).
    """

    def __init__(
        self,
        chain: str | Chain,
        profile: dict | Profile,
        calibration_frames: int | None = None,
        engine: str = "structured",
        gating: bool = True,
        limits: dict | None = None,
        record_moments: bool = False,
        moment_log: Callable[[int], MomentLog] | None = None,
    ) -> None:
        self.chain = get_chain(chain) if isinstance(chain, str) else chain
        self._record_moments = bool(record_moments)
        self._moment_log = MomentLog if moment_log is None else moment_log
        self.gating = bool(gating)
        self._layout = screening.Layout.of_chain(self.chain)
        self._mask_rows: dict[bytes, screening.MaskRows] = {}  # per usable-joint mask
        self._bounds = chain_bounds(self.chain, limits) if limits else None
        names, dofs = self.chain.joint_names, self.chain.dof_names
        # (hinge DOF, its three joints, the limb's DOFs) for the knees of this chain (limits.HINGES).
        self._hinges = [
            (
                dofs.index(d),
                tuple(names.index(j) for j in joints),
                np.array([i for i, n in enumerate(dofs) if n.startswith(limb)]),
            )
            for d, joints, limb in HINGES
            if d in dofs
        ]
        self._hinge_vel_idx = self.chain.vel_idx[[k for k, _, _ in self._hinges]].astype(np.int64)
        self._angle_idx = self.chain.angle_idx.astype(np.int64)
        self._joint_indices = self.chain.joint_indices.astype(np.int64)
        # Each knee's angle state and the angle at or below which it is "at its bound" (_reanchor_held_hinges).
        self._hinge_angle_idx = self.chain.angle_idx[[k for k, _, _ in self._hinges]].astype(np.int64)
        lo = self._bounds[0] if self._bounds is not None else np.full(len(dofs), -np.inf)
        self._hinge_near = np.array([lo[k] + REANCHOR_NEAR_RAD for k, _, _ in self._hinges], dtype=float)
        # The chain's limbs (LIMBS) for _reanchor_lost_limbs: (root, middle, end, extra joint or -1, the
        # limb's DOFs, its two links), rows of obs_pos and indices of dof_names / link_names.
        links = self.chain.link_names
        self._limbs = [
            (
                names.index(r),
                names.index(m),
                names.index(e),
                names.index(f) if f in names else -1,
                np.array([i for i, d in enumerate(dofs) if d.startswith(prefixes)]),
                links.index(f"length_{r}_{m}"),
                links.index(f"length_{m}_{e}"),
            )
            for r, m, e, f, prefixes in LIMBS
            if r in names and m in names and e in names
        ]
        # (root, middle, end row, state index of each length, the other side's limb) per limb, for lost_limbs;
        # LIMBS lists each kind left, then right.
        self._limb_table = np.array(
            [
                (a, b, c, self.chain.length_idx[ab], self.chain.length_idx[bc], i ^ 1)
                for i, (a, b, c, _, _, ab, bc) in enumerate(self._limbs)
            ],
            dtype=np.int64,
        ).reshape(-1, 6)
        self._advance_idx = (
            np.concatenate([np.arange(3), self.chain.angle_idx]).astype(np.int64),
            np.concatenate([np.arange(3, 6), self.chain.vel_idx]).astype(np.int64),
        )
        self._link_joints = (self.chain.link_parent_obs, self.chain.link_child_obs)  # rows of obs_pos
        self.profile = get_profile(profile)
        if engine not in ENGINES:
            raise ValueError(f"unknown engine {engine!r}: expected one of {', '.join(map(repr, ENGINES))}")
        self.engine = engine
        self._calibration_frames_override = calibration_frames
        self.reset()

    # -- public API ---------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the person: the next frames calibrate again."""
        self._buffer: list[tuple[float, np.ndarray, np.ndarray]] = []
        self.ukf: Engine | None = None
        self.calibration: Calibration | None = None
        self._last_time: float | None = None
        self._last_seen: float | None = None
        self._directions: np.ndarray | None = None  # fixed-link directions, from the calibration
        self._fk_args: tuple | None = None  # the compiled forward kinematics' arguments (kinematics.kernel_arguments)
        self._hx_by_mask: dict[bytes, Callable] = {}  # the observation function per joint mask, for these directions
        self._updates_since_init = 0
        self._gate_memory = screening.GateMemory.fresh(self.chain.n_obs)
        self._bad_run = 0  # consecutive diverging frames
        self._held = np.zeros(len(self._hinges), dtype=int)  # frames (30 Hz) each hinge sat held at its bound
        self._lost = np.zeros(len(self._limbs), dtype=np.int64)  # frames (30 Hz) each limb has been lost
        self._any_lost = False
        self._window_start: float | None = None  # time of the first calibration frame
        self._length_window: list[np.ndarray] | None = []  # tracked link lengths until the last re-calibration
        self._recalibrations_done = 0
        self.counters = ChainCounters()
        if getattr(self, "moments", None) is not None:
            self.moments.close()
        self.moments: MomentLog | None = None
        self._segment_start = True  # the next result's state was not predicted from the previous one
        self._set_noise()

    def set_profile(self, profile: dict | Profile) -> None:
        """Switch the exercise profile from the next frame on, keeping the state."""
        self.profile = get_profile(profile)
        self._set_noise()

    @property
    def calibrated(self) -> bool:
        return self.ukf is not None

    @property
    def calibration_frames(self) -> int:
        return self._calibration_frames_override or self.profile.calibration_frames

    def push(self, time_s: float, positions_m: np.ndarray, states: np.ndarray) -> list[StepResult]:
        """Feed one frame of the followed body (25 joints; absent body: all states 0).

        Returns the results now available: none while calibrating, all buffered frames
        when calibration completes, one per frame afterwards (none for a dropped frame).
        """
        positions_m = np.asarray(positions_m, dtype=float).reshape(-1, 3)
        states = np.asarray(states).reshape(-1)
        if self.ukf is None:
            if not self._buffer and not self._usable_root(positions_m, states):
                self.counters.ignored += 1
                return []
            if self._buffer and time_s <= self._buffer[-1][0]:
                self.counters.dropped += 1
                return []
            self._buffer.append((float(time_s), positions_m.copy(), states.copy()))
            # The window is a time, calibration_frames at 30 Hz (the paper's first second, while
            # the person stands still): 30 frames at 30 Hz, 16 at 15 Hz, 6 at 5 Hz.
            if time_s - self._buffer[0][0] < (self.calibration_frames - 1.5) * FRAME_PERIOD_S:
                return []
            return self._start()
        result = self._step(float(time_s), positions_m, states)
        return [] if result is None else [result]

    def flush(self) -> list[StepResult]:
        """End of input: filter a calibration window that never filled."""
        return self._start() if self.ukf is None and self._buffer else []

    # -- internals ----------------------------------------------------------------------
    @staticmethod
    def _usable_root(positions_m: np.ndarray, states: np.ndarray) -> bool:
        return bool(states[ROOT] > _NOT_TRACKED and np.isfinite(positions_m[ROOT]).all())

    def _set_noise(self) -> None:
        self._q = self.profile.process_variance(self.chain)
        self._q_by_dt: dict[float, np.ndarray] = {}  # Q(dt) of the elapsed times met (see _process_covariance)
        self._q_of_dt = ProcessCovariance(self._q, self._advance_idx)  # process_covariance's bits, faster
        scale = self.profile.observation_scale(self.chain)
        self._r_tracked = self.profile.observation_variance_m2 * scale
        self._r_inferred = self._r_tracked * self.profile.inferred_variance_scale
        # The neutral-posture prior: every angle but the root's heading (free: a person may
        # face any way); tighter on the DOFs the joint positions barely see: the pelvis tilt
        # (the hips lie almost on its axis, so hip flexion would absorb it) and the twists
        # (spine, neck and clavicle spins, which trade with the root's heading and each other).
        names = self.chain.dof_names
        prior = [i for i, d in enumerate(names) if d != f"{self.chain.blocks[0].name}_rotation"]
        sd = np.array(
            [
                self.profile.pelvis_tilt_prior_sd_rad
                if names[i] in PELVIS_TILT_DOFS
                else self.profile.twist_prior_sd_rad
                if names[i] in TWIST_DOFS
                else self.profile.angle_prior_sd_rad
                for i in prior
            ]
        )
        # A knee (limits.HINGES, self._hinges) whose three joints the frame uses is seen: the distance of hip and
        # ankle fixes a hinge's angle, and the prior would only pull it towards straight (noise-free simulated
        # 8FUAG joints: the knee 1.2-1.9 deg low on average). A frame that misses one of them keeps the knee's
        # prior (nothing else holds it then). Not the elbows: simulated 8FUAG's elbow RMSE rose 2.3 -> 2.6 deg
        # without their prior (docs/evaluation.md).
        self._hinge_priors = [(prior.index(k), joints) for k, joints, _ in self._hinges]
        self._prior_by_seen: dict[int, tuple] = {}  # bits of the hinges seen -> (idx, mean, var) of the prior applied
        self._prior_idx = self.chain.angle_idx[prior]
        self._prior_mean = np.zeros(len(prior))
        self._prior_var = sd**2
        # The pelvis tilt's prior follows a share of the trunk's lean (lumbopelvic rhythm: the pelvis tilts
        # forward with the trunk), which the frame's spine_base -> spine_mid shows and the chain's joints do
        # not; upright where that share is 0 or the frame lacks either joint (_trunk_lean).
        share = self.profile.pelvis_tilt_trunk_share
        self._trunk_share = share if share > 0.0 and "pelvis_flexion" in names else 0.0
        tilt_dof = names.index("pelvis_flexion") if self._trunk_share else -1
        self._tilt_prior_pos = prior.index(tilt_dof) if self._trunk_share else -1  # its place in the prior
        self._tilt_state_idx = int(self.chain.angle_idx[tilt_dof]) if self._trunk_share else -1  # in the state
        self._trunk_tilt: float | None = None

    def _prior_for(self, used: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The neutral-posture prior ``(idx, mean, var)`` for a frame that uses the joints ``used`` (a mask):
        without the hinges whose three joints are all used."""
        seen = 0  # bit h: hinge h seen whole (a small int key: cheaper than a tuple per frame)
        for h, (_, (a, b, c)) in enumerate(self._hinge_priors):
            if used[a] and used[b] and used[c]:
                seen |= 1 << h
        got = self._prior_by_seen.get(seen)
        if got is None:
            keep = np.ones(len(self._prior_idx), dtype=bool)
            for h, (k, _) in enumerate(self._hinge_priors):
                keep[k] = not seen >> h & 1
            got = self._prior_by_seen[seen] = (
                np.ascontiguousarray(self._prior_idx[keep]),
                np.ascontiguousarray(self._prior_mean[keep]),
                np.ascontiguousarray(self._prior_var[keep]),
            )
        if self._trunk_share:  # this frame's tilt mean, written into the cached array (the pelvis is never a hinge)
            tilt = self._trunk_tilt
            got[1][self._tilt_prior_pos] = 0.0 if tilt is None else self._trunk_share * tilt
        return got

    def _trunk_lean(self, positions_m: np.ndarray, states: np.ndarray) -> float | None:
        """The trunk's forward lean (rad, the pelvis_flexion sense: forward positive, about the camera's x
        as the root's flexion is) from this frame's spine_base -> spine_mid, or None without both joints."""
        if not self._trunk_share or states[_SPINE_MID] <= _NOT_TRACKED or states[ROOT] <= _NOT_TRACKED:
            return None
        _, my, mz = positions_m[_SPINE_MID].tolist()  # plain floats: a few numpy scalar operations cost more
        _, by, bz = positions_m[ROOT].tolist()
        dy, dz = my - by, mz - bz
        if not (dy > 0.0 and math.isfinite(dy) and math.isfinite(dz)):  # NaN fails dy > 0 too
            return None
        # The pelvis frame's up axis is (sin a, cos a cos f, -cos a sin f) for flexion f and abduction a
        # (chains.MIDLINE signs), whatever the heading: f = atan2(-u_z, u_y) of the trunk's direction u.
        return math.atan2(-dz, dy)

    def _start(self) -> list[StepResult]:
        buf = self._buffer
        self._buffer = []
        pos = np.stack([b[1] for b in buf])
        st = np.stack([b[2] for b in buf])
        tilts = None
        if self._trunk_share:  # the root-to-hip directions in the pelvis frame the prior will hold
            leans = [self._trunk_lean(p, s) for _, p, s in buf]
            tilts = np.array([0.0 if v is None else self._trunk_share * v for v in leans])
        self.calibration = calibrate(self.chain, pos, st, tilts)
        self._window_start = buf[0][0]
        self._directions = self.calibration.directions
        self._fk_args = kernel_arguments(self.chain, self._directions)
        self._hx_by_mask = {}
        x0 = initial_state(self.chain, self.calibration, self.profile.initial_posture)
        if tilts is not None:
            x0[self._tilt_state_idx] = float(np.median(tilts))
        self._new_ukf(x0)
        out = []
        for t, p, s in buf:
            r = self._step(t, p, s)
            if r is not None:
                out.append(r)
        return out

    def _new_ukf(self, x0: np.ndarray) -> None:
        self._updates_since_init = 0
        self._gate_memory = screening.GateMemory.fresh(self.chain.n_obs)
        P0 = np.diag(100.0 * self._q)
        repairs = self.ukf.repairs if self.ukf is not None else 0
        self.ukf = ENGINES[self.engine](self.chain, x0, P0, repairs)
        self._segment_start = True
        if self._record_moments and self.moments is None:
            self.moments = self._moment_log(len(x0))
        max_step = np.full(len(x0), np.inf)
        max_step[self.chain.angle_idx] = np.pi
        self.ukf.max_step = max_step

    def smoothed(self, results: list[StepResult], release: bool = False, in_place: bool = False) -> list[StepResult]:
        """``results`` (every result since the last reset, in order) with the RTS-smoothed
        estimate in place of the filtered one (:func:`~.smoother.smooth_results`: the same
        anatomical limits, the forward pass's screening decisions and segments). Needs
        ``record_moments``. ``release``: the log's memory is freed as the backward pass goes,
        and the log is gone after (``moments`` None). ``in_place``: the list ``results`` itself
        gets the smoothed entries."""
        if self.moments is None:
            if not results:
                return []
            raise ValueError("smoothed() needs a ChainFilter made with record_moments=True")
        try:
            return smooth_results(
                results, self.moments, self.chain, self._q, self._directions, self._bounds, release, in_place
            )
        finally:
            if release:
                self.close_moments()

    def close_moments(self) -> None:
        """Drop the moment log and release its store (a file's: closed and gone); ``moments`` None."""
        if self.moments is not None:
            self.moments, log = None, self.moments
            log.close()

    @property
    def state(self) -> np.ndarray:
        """Current state estimate (n,) (m, m/s, rad, rad/s, m)."""
        return np.array(self.ukf.x)

    @property
    def covariance(self) -> np.ndarray:
        """Current state covariance (n, n)."""
        return np.array(self.ukf.P)

    def _transition(self, dt: float):
        """The constant-velocity model over ``dt``: positions and angles advance by
        ``dt`` times their velocities, velocities and lengths are carried unchanged.
        Elementwise, so one sigma point or all of them give the same bits."""
        pos, vel = self._advance_idx

        def fx(x: np.ndarray) -> np.ndarray:
            out = x.copy()
            out[..., pos] += dt * x[..., vel]
            return out

        fx.advance = (pos, vel, float(dt))  # what it does, for an engine that computes F P F^T itself
        return fx

    def _process_covariance(self, dt: float) -> np.ndarray:
        """``profiles.process_covariance`` of this chain over ``dt``, kept (read-only) for the next
        frame with the same elapsed time: a recording's frame times give a handful of distinct
        ``dt`` values, and building Q is one of the step's larger numpy costs."""
        Q = self._q_by_dt.get(dt)
        if Q is None:
            if len(self._q_by_dt) >= 32:
                self._q_by_dt.clear()
            Q = self._q_of_dt(dt)
            Q.flags.writeable = False
            self._q_by_dt[dt] = Q
        return Q

    def _reinit(self, positions_m: np.ndarray, generic: bool = False) -> None:
        """Restart at the observed root with zero velocities and P0, keeping the lengths and
        either the last posture (a person back in view) or the generic one (after divergence,
        when the last posture is what went wrong)."""
        if generic:
            x0 = initial_state(self.chain, self.calibration, self.profile.initial_posture)
            x0[self.chain.length_idx] = self.state[self.chain.length_idx]
        else:
            x0 = self.state.copy()
            x0[3:6] = 0.0
            x0[self.chain.vel_idx] = 0.0
        x0[0:3] = positions_m[ROOT]
        self._new_ukf(x0)
        self.counters.reinits += 1

    def _model_dt(self, time_s: float, dt: float) -> float:
        """The part of ``dt`` the model predicts across: none beyond ``reinit_after_s`` after the
        body was last seen. Past that horizon the state is held until the body returns (and is
        re-initialised), so a time gap of any size (1e5 s, 1e12 s) never carries the
        constant-velocity model, or its covariance, metres and radians away."""
        if self._last_seen is None or self._last_time is None:
            return dt
        horizon = self._last_seen + self.profile.reinit_after_s
        return max(0.0, min(time_s, horizon) - min(self._last_time, horizon))

    def _step(self, time_s: float, positions_m: np.ndarray, states: np.ndarray) -> StepResult | None:
        chain = self.chain
        if self._last_time is None:
            dt = FRAME_PERIOD_S
        else:
            dt = time_s - self._last_time
            if dt <= 0.0:
                self.counters.dropped += 1
                return None
        if _kernels is not None and states.dtype in (np.int8, np.int64) and positions_m.flags.c_contiguous:
            obs_pos, obs_state, mask, usable = _kernels.frame_rows(
                positions_m, np.ascontiguousarray(states), self._joint_indices, _NOT_TRACKED
            )
        else:
            obs_pos = positions_m[chain.joint_indices]
            obs_state = states[chain.joint_indices]
            mask = (obs_state > _NOT_TRACKED) & np.isfinite(obs_pos).all(axis=1)
            usable = mask.any()
        dt = self._model_dt(time_s, dt)
        if (
            usable
            and self._last_seen is not None
            and time_s - self._last_seen > self.profile.reinit_after_s
            and self._usable_root(positions_m, states)
        ):
            self._reinit(positions_m)
            dt = FRAME_PERIOD_S  # the new state is this frame's: nothing to predict across
        self._last_time = time_s

        # Q(dt) from the per-frame tables; a held state (dt 0, see _model_dt) gets no Q.
        repairs = self.ukf.repairs
        self.ukf.predict(self._transition(dt), self._process_covariance(dt))
        repaired_prior = np.array(self.ukf.P) if self.moments is not None and self.ukf.repairs != repairs else None
        # Run lengths (gate, divergence, settling) and the gate's running level count time in
        # frames at 30 Hz, so they mean the same duration at any input rate.
        self._frames = max(1, int(round(dt / FRAME_PERIOD_S))) if dt > 0 else 0
        update, diverged = _Update(), False
        if usable:
            self._last_seen = time_s
            self._trunk_tilt = self._trunk_lean(positions_m, states)
            update = self._update(obs_pos, obs_state, mask)
            settled = self._updates_since_init > self.calibration_frames
            bad = settled and screening.diverging(update.n_used, update.n_gated, update.nis)
            self._bad_run = self._bad_run + 1 if bad else 0
            if self._bad_run >= self.profile.divergence_frames and self._usable_root(positions_m, states):
                self._reinit(positions_m, generic=True)
                self.counters.divergences += 1
                self._bad_run = 0
                diverged = True
                self.ukf.redraw()
                update = self._update(obs_pos, obs_state, mask)
        if self._bounds is not None:
            if not self._within_limits():
                x, n_clipped = clip_state(self.chain, np.array(self.ukf.x), *self._bounds, self.ukf.P)
                x, n_fast = clip_speed(x, self._hinge_vel_idx, HINGE_MAX_SPEED_RAD_S)
                n_clipped += n_fast
                if n_clipped:
                    self._restore(x, np.array(self.ukf.P))
                    self.counters.clipped_total += n_clipped
            self._reanchor_held_hinges(obs_pos, mask, update)
        if self._length_window is not None:
            self._recalibrate_lengths(time_s, obs_pos, obs_state)
        outputs = self._outputs()
        if (
            self._bounds is not None
            and usable
            and self._reanchor_lost_limbs(obs_pos, obs_state, mask, update, outputs[0])
        ):
            outputs = self._outputs()
        if self.moments is not None:
            self.moments.append(self.ukf.x, self.ukf.P, dt, self._segment_start, repaired_prior)
        self._segment_start = False
        return self._result(time_s, update, diverged, outputs)

    def _within_limits(self) -> bool:
        """True where the state is within its limits, so that ``clip_state`` and ``clip_speed`` would
        change nothing (compiled: one call instead of their numpy work); False: clip (also without numba)."""
        if _kernels is None:
            return False
        lo, hi = self._bounds
        x = np.ascontiguousarray(self.ukf.x, dtype=float)
        return _kernels.within_limits(x, self._angle_idx, lo, hi, self._hinge_vel_idx, HINGE_MAX_SPEED_RAD_S)

    def _recalibrate_lengths(self, time_s: float, obs_pos: np.ndarray, obs_state: np.ndarray) -> None:
        """Collect this frame's tracked link lengths; at each of ``RECALIBRATION_TIMES_S`` after the
        first calibration frame, replace the lengths that the median of every frame so far contradicts
        (``calibration.recalibrated_lengths``; ``length_recalibrations`` counts the links moved)."""
        self._length_window.append(tracked_lengths(self._link_joints, obs_pos, obs_state))
        k = self._recalibrations_done
        if time_s - self._window_start < RECALIBRATION_TIMES_S[k] - 0.5 * FRAME_PERIOD_S:
            return
        self._recalibrations_done = k + 1
        window = np.array(self._length_window)
        if self._recalibrations_done == len(RECALIBRATION_TIMES_S):
            self._length_window = None
        x = np.array(self.ukf.x)
        idx = self.chain.length_idx
        new = recalibrated_lengths(window, x[idx])
        moved = new != x[idx]
        if moved.any():
            x[idx] = new
            self._restore(x, np.array(self.ukf.P))
            self.counters.length_recalibrations += int(moved.sum())
            self._segment_start = True  # not a Kalman update: the smoother starts afresh here

    def _reanchor_held_hinges(self, obs_pos: np.ndarray, mask: np.ndarray, update: _Update | None = None) -> None:
        """Re-anchor a leg whose knee (``limits.HINGES``) sits at its lower (hyperextension) bound while
        the observed joints show it bent by more than ``REANCHOR_MIN_FLEXION_RAD``, for
        ``REANCHOR_FRAMES`` frames (at 30 Hz) in a row.

        Why: a straight limb's rotation about its own axis is barely observed (KIMORE's feet are
        inferred), so it wanders; when the limb then bends, the filter can fit the observed joints
        with the hinge bent the wrong way, the rotation at its bound, and the limits hold both
        there while the person's knee goes to 110 deg (KIMORE E_ID9, 0.7 s).
        The limb's state then restarts from the observation's side of the fold:
        the hinge at its observed flexion, the limb's rotations at 0 (neutral), its angular
        velocities 0, and the limb's rows of P at their initial values, uncorrelated, so the next
        updates fit it afresh; the rest of the chain keeps its state. "At its bound": within
        ``REANCHOR_NEAR_RAD`` of it (the clip's projection leaves it hovering there). The joints
        count whether or not the gate refused them (in that fold the gate refuses the knee and
        ankle the person shows: the lost limb itself), not in a frame whose swap was undone
        (``update``, the frame's screening; None: no swap)."""
        if self._bounds is None or not self._hinges:
            return
        if _kernels is not None and _kernels.hinges_idle(
            np.ascontiguousarray(self.ukf.x, dtype=float), self._hinge_angle_idx, self._hinge_near, self._held
        ):
            return  # no knee near its bound and none held: the loop below would change nothing
        lo = self._bounds[0]
        chain = self.chain
        x = None
        for h, (k, (a, b, c), limb) in enumerate(self._hinges):
            angle = float(self.ukf.x[chain.angle_idx[k]])
            bent = float("nan")
            near = angle <= lo[k] + REANCHOR_NEAR_RAD
            if near and mask[a] and mask[b] and mask[c] and not (update is not None and update.swapped):
                bent = observed_flexion(obs_pos[a], obs_pos[b], obs_pos[c])
            held = near and bent > REANCHOR_MIN_FLEXION_RAD
            self._held[h] = self._held[h] + self._frames if held else 0
            if self._held[h] < REANCHOR_FRAMES:
                continue
            self._held[h] = 0
            if x is None:
                x, P = np.array(self.ukf.x), np.array(self.ukf.P)
            names = chain.dof_names
            angles = np.where([names[i].endswith("_rotation") for i in limb], 0.0, x[chain.angle_idx[limb]])
            angles[list(limb).index(k)] = bent
            self._restart_limb(x, P, limb, angles)
        if x is not None:
            self._restore(x, P)
            self._segment_start = True  # not a Kalman update of the prediction: the smoother starts afresh here

    def _restart_limb(self, x: np.ndarray, P: np.ndarray, limb: np.ndarray, angles: np.ndarray) -> None:
        """Restart the DOFs ``limb`` of ``x`` and ``P`` in place (a re-anchor, counted): their angles
        ``angles``, their angular velocities 0, their rows of P at their initial values, uncorrelated."""
        ang, vel = self.chain.angle_idx[limb], self.chain.vel_idx[limb]
        x[ang] = angles
        x[vel] = 0.0
        rows = np.concatenate([ang, vel])
        P[rows, :] = 0.0
        P[:, rows] = 0.0
        P[rows, rows] = 100.0 * self._q[rows]
        self.counters.reanchors += 1

    def _reanchor_lost_limbs(
        self, obs_pos: np.ndarray, obs_state: np.ndarray, mask: np.ndarray, update: _Update, positions: np.ndarray
    ) -> bool:
        """Re-anchor a limb (``LIMBS``: a leg, an arm) whose middle or end joint the filter holds more
        than ``LOST_LIMB_M`` from tracked joints that agree with the limb's two lengths (within
        ``gate_length_m``), for ``gate_max_frames`` (at 30 Hz) in a row: its angles become the fit
        of its observed joints by the chain's kinematics (``limb_ik.fit_limb``, from the state's angles
        and from a neutral limb bent as observed, within the limits), its angular velocities 0 and its
        rows of P their initial values; the rest of the chain keeps its state.

        Why: a wide prior (a low frame rate under a loose table) can land the update on a folded leg
        that the next predictions keep (simulated 2MS at 5 Hz: a knee at 150 deg, the hip at 133, while
        the person stands), and the gate then refuses the joints that show the person. Joints that agree
        with the lengths are the person, not a jump: a jumped middle joint stretches a link. Not in a
        frame whose swap was undone, nor where the other side's observed joints lie on this limb's (the
        legs exchanged: a swap the screening refused). ``positions``: the current state's joints.
        Returns whether a limb was re-anchored."""
        if not self._limbs or update.swapped:
            return False
        chain = self.chain
        x = np.ascontiguousarray(self.ukf.x, dtype=float)
        args = (obs_pos, obs_state, mask, positions, x, self._limb_table, self.profile.gate_length_m, LOST_LIMB_M)
        if _kernels is not None and obs_state.dtype == np.int64 and obs_pos.flags.c_contiguous:
            lost_now = _kernels.lost_limbs(*args, _TRACKED)
        else:
            lost_now = lost_limbs(*args, _TRACKED)
        if not lost_now and not self._any_lost:
            return False
        x, P = np.array(x), None
        for h, (a, b, c, extra, limb, _, _) in enumerate(self._limbs):
            lost = bool(lost_now >> h & 1)
            self._lost[h] = self._lost[h] + self._frames if lost else 0
            if self._lost[h] < self.profile.gate_max_frames:
                continue
            self._lost[h] = 0
            joints = np.array([b, c] + ([extra] if extra >= 0 and mask[extra] and obs_state[extra] == _TRACKED else []))
            hinge = [chain.dof_names[d] for d in limb].index(f"{chain.joint_names[b]}_flexion")
            neutral = np.zeros(len(limb))
            neutral[hinge] = observed_flexion(obs_pos[a], obs_pos[b], obs_pos[c])
            lo, hi = self._bounds
            angles, rms = fit_limb(
                chain, x, self._directions, limb, joints, obs_pos[joints],
                [x[chain.angle_idx[limb]], neutral], lo[limb], hi[limb],
            )  # fmt: skip
            if rms > LOST_LIMB_FIT_M:
                continue
            if P is None:
                P = np.array(self.ukf.P)
            self._restart_limb(x, P, limb, angles)
        self._any_lost = bool(self._lost.any())
        if P is None:
            return False
        # No smoother segment starts here (unlike the held-hinge re-anchor): the backward pass then carries the
        # re-anchored limb back over the frames it was lost; a new segment left those frames as the forward
        # pass had them and spread them (simulated US under faults: smoothed worst error 148 mm, 66 without).
        self._restore(x, P)
        return True

    def _update(self, obs_pos: np.ndarray, obs_state: np.ndarray, mask: np.ndarray) -> _Update:
        """Screen the usable joints (``mask``) and update with those kept."""
        chain = self.chain
        # No gate while the state is still settling from a (re)initialisation: its prior is a
        # generic posture, not a prediction.
        settled = self._updates_since_init >= self.calibration_frames
        gate = self.gating and settled
        self._updates_since_init += self._frames
        # The joint positions through the UKF; the neutral-posture pseudo-observation of the
        # angles (linear: x[prior_idx] = 0) follows as an exact linear Kalman update, which is
        # the same posterior as one joint update (the unscented transform of a linear function
        # is exact), with a smaller innovation covariance to invert.
        if _kernels is not None and obs_state.dtype == np.int64:  # the same numbers, one call (frame_rows' states)
            z, r, R = _kernels.observation(
                obs_pos,
                np.ascontiguousarray(obs_state, dtype=np.int64),
                mask,
                self._r_tracked,
                self._r_inferred,
                _INFERRED,
            )
        else:
            r = np.where(obs_state[mask] == _INFERRED, self._r_inferred[mask], self._r_tracked[mask])
            z = obs_pos[mask].ravel()
            R = np.diag(np.repeat(r, 3))
        n_obs = len(r)
        m = 3 * n_obs
        x_prior, P_prior = self.ukf.x.copy(), self.ukf.P.copy()
        hx = self._hx(mask)
        gated_mask, n_gated, swapped = 0, 0, False
        used = mask  # the joints the update takes (less those the screening refuses)
        with np.errstate(all="ignore"):  # non-finite results are caught below
            predicted = self.ukf.predict_observation(R, hx)
            if self.gating:
                rows = self._rows(mask)
                s = screening.screen(
                    z,
                    r,
                    mask,
                    rows,
                    self._layout,
                    self._gate_memory,
                    self.ukf.x[chain.length_idx],
                    chi2=self.profile.gate_chi2,
                    max_frames=self.profile.gate_max_frames,
                    length_tol_m=self.profile.gate_length_m,
                    prediction=predicted[1:] if gate else None,
                    frames=self._frames,
                    # Over more than one frame the hinge test takes the predicted state's own joints (h of
                    # the prior mean; screening.screen); over one, the unscented mean as the gate does (on
                    # UI-PRMD's straight-leg raises it refused one more glitch episode of 50).
                    predicted_joints=predicted[0][0] if gate and self._frames > 1 else None,
                )
                self._gate_memory = s.memory
                self.counters.swaps_total += s.n_swaps
                self.counters.downweighted_total += s.n_downweighted
                self.counters.gated_total += s.n_gated
                z, gated_mask, n_gated, swapped = s.z, s.gated_mask, s.n_gated, s.swapped
                if s.extra_cov_m2 is not None:
                    extra = _block_diagonal(s.extra_cov_m2)
                    R = R + extra
                    h, zp, S = predicted
                    S = S.copy()
                    S[:m, :m] += extra
                    predicted = (h, zp, S)
                if n_gated == n_obs:
                    return _Update(0.0, 0, gated_mask, n_gated, swapped)
                if n_gated:
                    keep_joint = mask.copy()
                    keep_joint[rows.used[~s.keep]] = False
                    used = keep_joint
                    keep = np.repeat(s.keep, 3)
                    z, R = z[keep], R[np.ix_(keep, keep)]
                    hx, predicted, n_obs = self._hx(keep_joint), None, n_obs - n_gated
            # Iterated (re-linearised) updates once settled: while settling from the generic
            # posture, iterating to the observation's posterior drives the velocities far past it.
            self.ukf.iterate = settled
            iterated = self.ukf.iterated_updates
            nis = self.ukf.update(z, R, hx, predicted=predicted)  # NIS of the joint observations
            self.counters.iterated_updates += self.ukf.iterated_updates - iterated
            self.ukf.linear_update(*self._prior_for(used))
        if not (self._finite(self.ukf.x, self.ukf.P) and np.isfinite(nis)):
            self._restore(x_prior, P_prior)
            self.counters.rejected_updates += 1
            return _Update(0.0, 0, gated_mask, n_gated, swapped)
        return _Update(nis, n_obs, gated_mask, n_gated, swapped)

    @staticmethod
    def _finite(x: np.ndarray, P: np.ndarray) -> bool:
        """Every entry of the state ``x`` and its covariance ``P`` finite."""
        if _kernels is not None:
            return _kernels.all_finite(np.ascontiguousarray(x, dtype=float), np.ascontiguousarray(P, dtype=float))
        return bool(np.isfinite(x).all() and np.isfinite(P).all())

    def _hx(self, joints: np.ndarray):
        """The observation function of the ``joints`` (a mask): states (..., n) -> their
        positions, flattened (..., 3 n_joints) (the engines' ``hx``; kept per mask). Where the forward kinematics
        is compiled, ``hx.kinematics`` holds its arguments after the states and the joints' indices,
        for an engine that runs it within its own compiled step (the same numbers)."""
        key = joints.tobytes()
        hx = self._hx_by_mask.get(key)
        if hx is not None:
            return hx
        chain, directions, joints = self.chain, self._directions, joints.copy()

        def hx(x):
            return forward_kinematics(chain, x, directions)[..., joints, :].reshape(*x.shape[:-1], -1)

        if self._fk_args is not None:
            hx.kinematics = (*self._fk_args, np.flatnonzero(joints))
        if len(self._hx_by_mask) >= 256:
            self._hx_by_mask.clear()
        self._hx_by_mask[key] = hx
        return hx

    def _rows(self, mask: np.ndarray) -> screening.MaskRows:
        """The rows of a usable-joint mask (cached: a chain meets few masks)."""
        key = mask.tobytes()
        rows = self._mask_rows.get(key)
        if rows is None:
            rows = self._mask_rows[key] = screening.MaskRows.of_mask(self._layout, mask)
        return rows

    def _restore(self, x: np.ndarray, P: np.ndarray) -> None:
        self.ukf.x, self.ukf.P = x, P

    def _outputs(self) -> tuple[np.ndarray, np.ndarray]:
        """``(positions (n_joints, 3), sd (n,))`` of the current state: its joints and its states' SDs."""
        x = np.ascontiguousarray(self.ukf.x, dtype=float)  # read only: no copy
        if _kernels is not None and self._fk_args is not None:  # the same numbers, one call
            return _kernels.outputs(x, np.ascontiguousarray(self.ukf.P, dtype=float), *self._fk_args)
        positions = forward_kinematics(self.chain, x, self._directions)
        return positions, np.sqrt(np.clip(np.diagonal(np.asarray(self.ukf.P)), 0.0, None))

    def _result(self, time_s: float, update: _Update, diverged: bool, outputs=None) -> StepResult:
        """The frame's result; ``outputs``: :meth:`_outputs` of the current state where the caller has it."""
        self.counters.repairs = self.ukf.repairs  # the engine counts them (carried across re-initialisations)
        x = np.array(self.ukf.x)
        chain = self.chain
        positions, sd = self._outputs() if outputs is None else outputs
        return StepResult(
            chain=chain.name,
            time_s=time_s,
            positions_m=positions,
            angles_rad=x[chain.angle_idx],
            velocities_rad_s=x[chain.vel_idx],
            lengths_m=x[chain.length_idx],
            root_velocity_m_s=x[3:6],
            nis=float(update.nis),
            n_observed=update.n_used,
            predict_only=update.n_used == 0,
            profile=self.profile.name,
            gated_mask=update.gated_mask,
            n_gated=update.n_gated,
            diverged=diverged,
            swapped=update.swapped,
            angle_sd_rad=sd[chain.angle_idx],
            velocity_sd_rad_s=sd[chain.vel_idx],
            **self.counters.counts(),
        )


def lost_limbs(obs_pos, obs_state, mask, positions, x, limbs, tol, lost_m, tracked) -> int:
    """Per limb, a row ``(a, b, c, ab, bc, other)`` of ``limbs`` (the rows of its root, middle and end joint
    in ``obs_pos`` and ``positions``, the state indices of its two lengths in ``x``, the other side's limb):
    whether its three joints are ``tracked`` and agree with its lengths within ``tol`` while the state's
    middle or end joint (``positions``) is more than ``lost_m`` from them, and from the other side's observed
    ones where those are usable (``ChainFilter._reanchor_lost_limbs``). Returns a bit mask (bit i: limb i)."""
    a, b, c, ab, bc, other = limbs.T
    seen = (
        mask[a] & mask[b] & mask[c] & (obs_state[a] == tracked) & (obs_state[b] == tracked) & (obs_state[c] == tracked)
    )
    if not seen.any():
        return 0

    def dist(p, i, q, j):
        return np.linalg.norm(p[i] - q[j], axis=1)

    lost = seen & (np.abs(dist(obs_pos, a, obs_pos, b) - x[ab]) < tol)
    lost &= np.abs(dist(obs_pos, b, obs_pos, c) - x[bc]) < tol
    lost &= np.maximum(dist(positions, b, obs_pos, b), dist(positions, c, obs_pos, c)) > lost_m
    swap = np.maximum(dist(positions, b, obs_pos, b[other]), dist(positions, c, obs_pos, c[other]))
    lost &= (swap > lost_m) | ~(mask[b[other]] & mask[c[other]])
    return int(sum(1 << i for i in np.flatnonzero(lost)))


def _block_diagonal(blocks: np.ndarray) -> np.ndarray:
    """The (3 n, 3 n) block-diagonal matrix of ``n`` (3, 3) blocks."""
    n = len(blocks)
    out = np.zeros((3 * n, 3 * n))
    idx = np.arange(3 * n).reshape(n, 3)
    out[idx[:, :, None], idx[:, None, :]] = blocks
    return out


def filter_chain(
    chain: str,
    profile,
    times_s: np.ndarray,
    positions_m: np.ndarray,
    states: np.ndarray,
    engine: str = "structured",
    calibration_frames: int | None = None,
    progress=None,
    gating: bool = True,
    limits: dict | None = None,
    smooth: bool = False,
    moment_log: Callable[[int], MomentLog] | None = None,
) -> list[StepResult]:
    """Run one chain over a whole recording (N frames of the followed body).

    ``progress``, if given, is called with the number of frames consumed so far
    (about every 100 frames and at the end). ``smooth``: the RTS-smoothed results
    (:meth:`ChainFilter.smoothed`) instead of the filtered ones, the forward pass's moments
    kept by ``moment_log`` (:class:`ChainFilter`), released however the run ends.
    """
    f = ChainFilter(
        chain,
        profile,
        calibration_frames=calibration_frames,
        engine=engine,
        gating=gating,
        limits=limits,
        record_moments=smooth,
        moment_log=moment_log,
    )
    out: list[StepResult] = []
    n = len(times_s)
    try:
        for i in range(n):
            out.extend(f.push(float(times_s[i]), positions_m[i], states[i]))
            if progress is not None and (i + 1) % 100 == 0:
                progress(i + 1)
        out.extend(f.flush())
        if smooth:
            out = f.smoothed(out, release=True, in_place=True)
    finally:
        f.close_moments()
    if progress is not None:
        progress(n)
    return out
