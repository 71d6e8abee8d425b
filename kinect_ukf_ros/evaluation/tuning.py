"""Observation noise learned from real recordings (``kinect-ukf tune``).

Method: the Desroziers et al. (2005) consistency relations, iterated to their fixed point.
With ``d_b = z - H(x_prior)`` (the innovation) and ``d_a = z - H(x_post)`` (the residual
after the update), a Kalman update gives ``d_a = R S^-1 d_b``, so ``E[d_a d_b^T] = R_used
S_used^-1 S_true``: equal to the true R when the filter's R and its innovation covariance are
right, and otherwise a step towards it. So: filter the recordings with a profile, estimate each
kind of joint's variance as the mean of ``d_a . d_b / 3`` over its tracked, accepted
observations (and the inferred joints' variance over the tracked one's as the inferred
scale), put those into the profile, and repeat until the estimates settle.

``x_prior`` is the posterior of the previous frame advanced by the constant-velocity model
(positions and angles by ``dt`` times their velocities), ``H`` the chain's forward kinematics
with its calibrated link directions; the filter's own predicted observation is the unscented
mean of H over sigma points of that prior, which for alpha = 1e-3 is H of the mean to well
under a millimetre. Frames that re-initialise, restart, undo a swap, and joints the gate left
out or down-weighted are not used, nor the first ``skip_s`` seconds after the start.

Q, two ways (``tune(q=...)``). ``"nis"``: after the R iterations the normalised innovation per
degree of freedom is measured; the issue asks for a Q scale "if the data say so", and
:func:`q_scale_from_nis` gives the factor that brings it to 1 under the approximation that the
innovation covariance is dominated by the predicted part, applied only when it is outside
``NIS_BAND``. ``"em"``: the velocity variances per profile key by expectation-maximisation
(Shumway and Stoffer 1982) over the RTS smoother's moments. The model's velocity noise is
``v_k+1 = v_k + w_v``, ``var(w_v) = s q_v`` over ``s = dt * 30`` frames, so the M-step is
``q_v = mean_k E[(v_k+1 - v_k)^2 | all data] / s_k`` (``smoother.smooth_increments``), pooled
over the DOFs of a key (``knee_angular_velocity``: both knees) and the used steps (not the
first ``skip_s`` seconds of a segment, i.e. after the start or a re-initialisation; no step
across a segment break, none the model held, ``dt`` 0). Each pass filters with the last R and Q,
smooths, and re-estimates both, so R and Q reach their fixed point together. The angle, root
position and link-length variances (the discrete model's ``w_x``) are kept: their M-step
(:data:`Samples.angle_sum`, reported) is not identified apart from ``q_v`` by joint positions
(an angle's per-frame wander and its velocity's are the same motion seen at two frequencies),
and it absorbs what the constant-velocity model does not have (the anatomical clip, re-anchoring,
length re-calibration), docs/evaluation.md.
"""

from __future__ import annotations

import copy
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from ..core.chain_filter import ChainFilter
from ..core.chains import CHAIN_NAMES, Chain
from ..core.kinematics import forward_kinematics
from ..core.profiles import Profile, chain_value_velocity_idx, chain_value_velocity_keys, get_profile, joint_kind
from ..core.skeleton import FRAME_RATE_HZ, TrackingState
from ..core.smoother import MomentLog, smooth_increments

#: Seconds after a chain's first output not used (calibration and settling).
SKIP_S = 2.0
#: Fewest samples for an estimate of a kind (fewer: the profile's value is kept).
MIN_SAMPLES = 200
#: Smallest variance written (m^2; 1 mm SD).
MIN_VARIANCE_M2 = 1e-6
#: NIS per degree of freedom inside this band: no Q scale.
NIS_BAND = (0.5, 2.0)
#: How ``tune`` sets Q: the EM estimate of the velocity variances, the NIS scale per chain, or none.
Q_METHODS = ("em", "nis", "none")
#: Smallest velocity variance written (per-frame table units; a key whose DOFs never move).
MIN_PROCESS_VARIANCE = 1e-12
#: Steps longer than this many frames do not enter the angle-variance diagnostic (their angle
#: increment carries the velocity noise's ``T^2 q_v (s-1) s (2s-1) / 6``).
ANGLE_STEP_MAX_FRAMES = 1.5


@dataclass
class Samples:
    """Desroziers products per joint kind: ``tracked[kind]`` and ``inferred[kind]`` are lists of
    ``d_a . d_b / 3`` (m^2); ``nis`` and ``dof`` summed per chain. With the EM statistics
    (``chain_samples(em=True)``): ``velocity_sum[(chain, key)]`` the sum over used steps and DOFs
    of ``E[(v_k+1 - v_k)^2 | all data] / s_k`` (SI units, (rad/s)^2 or (m/s)^2) and
    ``velocity_n`` their count; ``angle_sum`` / ``angle_n`` the same of the angle's (and root
    position's) ``E[(x_k+1 - x_k - dt v_k)^2] / s_k`` (rad^2, m^2) over steps of at most
    :data:`ANGLE_STEP_MAX_FRAMES` frames, the keys ``<group>_angle`` and ``root_position``."""

    tracked: dict = field(default_factory=dict)
    inferred: dict = field(default_factory=dict)
    nis: dict = field(default_factory=lambda: {c: 0.0 for c in CHAIN_NAMES})
    dof: dict = field(default_factory=lambda: {c: 0 for c in CHAIN_NAMES})
    velocity_sum: dict = field(default_factory=dict)
    velocity_n: dict = field(default_factory=dict)
    angle_sum: dict = field(default_factory=dict)
    angle_n: dict = field(default_factory=dict)

    def merge(self, other: Samples) -> None:
        for mine, theirs in ((self.tracked, other.tracked), (self.inferred, other.inferred)):
            for k, v in theirs.items():
                mine.setdefault(k, []).extend(v)
        for c in CHAIN_NAMES:
            self.nis[c] += other.nis[c]
            self.dof[c] += other.dof[c]
        for name in ("velocity_sum", "velocity_n", "angle_sum", "angle_n"):
            mine = getattr(self, name)
            for k, v in getattr(other, name).items():
                mine[k] = mine.get(k, 0) + v


def process_noise_statistics(
    log: MomentLog, chain: Chain, q_frame: np.ndarray, times_s, skip_s: float = SKIP_S
) -> tuple[dict, dict, dict, dict]:
    """The EM statistics of one chain's forward pass (:class:`Samples`' ``velocity_*`` and ``angle_*``).

    Parameters
    ----------
    log : MomentLog
        The forward pass's moments (``ChainFilter(record_moments=True).moments``).
    chain : Chain
    q_frame : ndarray, shape (n,)
        The per-frame process variances the forward pass used (SI; ``Profile.process_variance``).
    times_s : sequence of float
        The time of each log entry (its result's ``time_s``).
    skip_s : float
        Steps that begin within this long of their segment's first entry are not used.

    Returns
    -------
    velocity_sum, velocity_n, angle_sum, angle_n : dict
        Keyed ``(chain.name, key)``.
    """
    times_s = np.asarray(times_s, dtype=float)
    if len(times_s) != len(log):
        raise ValueError(f"{len(times_s)} times but {len(log)} logged moments")
    seg_start = np.empty(len(log))
    for k in range(len(log)):
        seg_start[k] = times_s[k] if log.starts_segment(k) else seg_start[k - 1]
    pos_idx, vel_idx = chain_value_velocity_idx(chain)
    val_keys, vel_keys = chain_value_velocity_keys(chain)
    v_sum = np.zeros(len(vel_idx))
    a_sum = np.zeros(len(pos_idx))
    n_v = n_a = 0
    for k, dt_s, m in smooth_increments(log, (pos_idx, vel_idx), q_frame):
        s = dt_s * FRAME_RATE_HZ
        if not s > 0.0 or times_s[k] < seg_start[k] + skip_s:
            continue
        v_sum += m[vel_idx] / s
        n_v += 1
        if s <= ANGLE_STEP_MAX_FRAMES:
            a_sum += m[pos_idx] / s
            n_a += 1
    out = ({}, {}, {}, {})
    for keys, total, n, (sums, counts) in ((vel_keys, v_sum, n_v, out[:2]), (val_keys, a_sum, n_a, out[2:])):
        for key, value in zip(keys, total):
            sums[(chain.name, key)] = sums.get((chain.name, key), 0.0) + float(value)
            counts[(chain.name, key)] = counts.get((chain.name, key), 0) + n
    return out


def chain_samples(
    chain: str,
    profile: Profile,
    times_s: np.ndarray,
    positions_m: np.ndarray,
    states: np.ndarray,
    limits: dict | None = None,
    skip_s: float = SKIP_S,
    em: bool = False,
    moment_log=None,
) -> Samples:
    """Run one chain over a recording and collect its Desroziers products (module docstring),
    and with ``em`` the EM statistics of its smoothed moments (:func:`process_noise_statistics`).

    Parameters
    ----------
    chain : {'lower', 'upper'}
    profile : Profile
    times_s : ndarray, shape (N,)
    positions_m : ndarray, shape (N, 25, 3)
    states : ndarray, shape (N, 25)
    limits : dict or None
        As :class:`ChainFilter` (``config.load_limits()``: the ranges the filter applies; None: none).
    em : bool
        Also the EM statistics (the forward pass keeps its moments and is smoothed once).
    moment_log : callable, optional
        Makes the moment log, as :class:`ChainFilter`'s (the shell passes one on a file,
        ``io.moment_file.file_moment_log``, so a long recording's moments are not held in memory).
    """
    f = ChainFilter(chain, profile, limits=limits, record_moments=em, moment_log=moment_log)
    try:
        return _chain_samples(f, times_s, positions_m, states, skip_s, em)
    finally:
        f.close_moments()


def _chain_samples(f: ChainFilter, times_s, positions_m, states, skip_s: float, em: bool) -> Samples:
    """:func:`chain_samples`' loop over the frames with the filter ``f`` it made."""
    chain = f.chain.name
    ch = f.chain
    pos_idx, vel_idx = chain_value_velocity_idx(ch)
    kinds = [joint_kind(j) for j in ch.joint_names]
    out = Samples()
    last_t = None
    first_out = None
    counts = None
    result_times = []
    for t, p, s in zip(times_s, positions_m, states):
        prior = None
        if f.calibrated and last_t is not None and t > last_t:
            x = f.state
            x[pos_idx] += (t - last_t) * x[vel_idx]
            prior = forward_kinematics(ch, x, f.calibration.directions)
        results = f.push(float(t), p, s)
        result_times += [r.time_s for r in results]
        if results:
            last_t = results[-1].time_s
            if first_out is None:
                first_out = results[0].time_s
        if prior is None or len(results) != 1:
            counts = None if not results else (results[-1].reinits, results[-1].divergences)
            continue
        r = results[0]
        now = (r.reinits, r.divergences)
        changed = counts is not None and now != counts
        counts = now
        if changed or r.diverged or r.swapped or r.predict_only or t < first_out + skip_s:
            continue
        z = p[ch.joint_indices]
        st = s[ch.joint_indices]
        used = (st > TrackingState.NOT_TRACKED) & np.isfinite(z).all(axis=1)
        used &= np.array([not (r.gated_mask >> i) & 1 for i in range(len(kinds))])
        if not used.any():
            continue
        d_b = z - prior
        d_a = z - r.positions_m
        prod = np.sum(d_a * d_b, axis=1) / 3.0
        for i in np.flatnonzero(used):
            target = out.inferred if st[i] == TrackingState.INFERRED else out.tracked
            target.setdefault(kinds[i], []).append(float(prod[i]))
        out.nis[chain] += r.nis
        out.dof[chain] += 3 * r.n_observed
    if em and f.moments is not None:
        stats = process_noise_statistics(f.moments, ch, f.profile.process_variance(ch), result_times, skip_s)
        out.velocity_sum, out.velocity_n, out.angle_sum, out.angle_n = stats
    return out


def recording_samples(
    profile: Profile, times_s, positions_m, states, limits: dict | None = None, em: bool = False, moment_log=None
) -> Samples:
    """Both chains' samples of one recording (``em``: with the EM statistics; ``moment_log`` as
    :func:`chain_samples`)."""
    out = Samples()
    for chain in CHAIN_NAMES:
        out.merge(
            chain_samples(chain, profile, times_s, positions_m, states, limits=limits, em=em, moment_log=moment_log)
        )
    return out


def estimate(samples: Samples, profile: Profile) -> dict:
    """Variance estimates from samples.

    Returns
    -------
    dict
        ``variance_m2 {kind: R}`` (tracked joints; kinds with fewer than :data:`MIN_SAMPLES`
        keep the profile's), ``samples {kind: n}``, ``inferred_variance_scale`` (pooled
        inferred estimate over the tracked estimates of the same kinds; the profile's when too
        few), ``nis_per_dof {chain: value}``; ``process_variance {chain: {key: q}}`` the EM
        velocity variances in the profile's table units (per frame at 30 Hz, ``velocity_units``;
        keys with fewer than :data:`MIN_SAMPLES` steps keep the profile's; empty without EM
        statistics), ``process_samples {chain: {key: n}}`` (steps times DOFs), and
        ``angle_variance {chain: {key: q}}`` the angle and root-position M-step (rad^2, m^2:
        reported, not written; see the module docstring).
    """
    base = profile.observation_variance_m2
    used = {
        k: base * float(profile.joint_variance_scale.get(k, 1.0)) for k in set(samples.tracked) | set(samples.inferred)
    }
    var, n = {}, {}
    for k, v in samples.tracked.items():
        n[k] = len(v)
        var[k] = max(float(np.mean(v)), MIN_VARIANCE_M2) if len(v) >= MIN_SAMPLES else used[k]
    inf_num = inf_den = 0.0
    n_inf = 0
    for k, v in samples.inferred.items():
        if k in var:
            inf_num += float(np.sum(v))
            inf_den += len(v) * var[k]
            n_inf += len(v)
    scale = max(inf_num / inf_den, 1.0) if n_inf >= MIN_SAMPLES and inf_den > 0 else profile.inferred_variance_scale
    nis = {c: samples.nis[c] / samples.dof[c] if samples.dof[c] else float("nan") for c in CHAIN_NAMES}
    to_table = 1.0 / FRAME_RATE_HZ**2 if profile.velocity_units == "per_frame" else 1.0
    q, q_n, q_angle = {}, {}, {}
    for (chain, key), total in sorted(samples.velocity_sum.items()):
        count = samples.velocity_n[(chain, key)]
        q_n.setdefault(chain, {})[key] = count
        value = total / count * to_table if count >= MIN_SAMPLES else profile.variances[chain][key]
        q.setdefault(chain, {})[key] = max(float(value), MIN_PROCESS_VARIANCE)
    for (chain, key), total in sorted(samples.angle_sum.items()):
        count = samples.angle_n[(chain, key)]
        if count >= MIN_SAMPLES:
            q_angle.setdefault(chain, {})[key] = float(total / count)
    return {
        "variance_m2": var,
        "samples": n,
        "inferred_samples": n_inf,
        "inferred_variance_scale": float(scale),
        "nis_per_dof": nis,
        "process_variance": q,
        "process_samples": q_n,
        "angle_variance": q_angle,
    }


def profile_with(
    profile: Profile,
    variance_m2: dict | None,
    inferred_scale: float | None,
    q_scale: dict | None = None,
    name: str | None = None,
    description: str | None = None,
    process_variance: dict | None = None,
) -> dict:
    """A profile dict: ``profile`` with the tracked variances per kind (written as the median as
    ``observation_variance_m2`` and every kind's ratio to it in ``joint_variance_scale``), the inferred
    scale, the process variances ``process_variance {chain: {key: value}}`` in place of the
    profile's (table units; keys not named keep theirs), and each chain's process variances times
    ``q_scale[chain]``. ``variance_m2`` and ``inferred_scale`` None: the profile's R as it is."""
    d = copy.deepcopy(profile.to_dict())
    if variance_m2 is not None:
        base = float(np.median(list(variance_m2.values())))
        d["observation_variance_m2"] = float(f"{base:.4g}")
        d["joint_variance_scale"] = {k: float(f"{v / base:.4g}") for k, v in sorted(variance_m2.items())}
    if inferred_scale is not None:
        d["inferred_variance_scale"] = float(f"{inferred_scale:.4g}")
    for chain, values in (process_variance or {}).items():
        d[chain].update({k: float(f"{v:.4g}") for k, v in values.items()})
    for chain, s in (q_scale or {}).items():
        d[chain] = {k: float(f"{v * s:.4g}") for k, v in d[chain].items()}
    if description is not None:
        d["description"] = description
    d.pop("name", None)
    return d


def over_relaxed(profile: Profile, estimate_q: dict, step: float) -> dict:
    """The EM estimate ``estimate_q {chain: {key: q}}`` taken ``step`` times as far from ``profile``'s
    values in log space: ``q_old (q_em / q_old)^step`` (over-relaxed EM, Salakhutdinov and Roweis
    2003: the same fixed point; ``step`` 1 is plain EM)."""
    return {
        chain: {k: float(profile.variances[chain][k] * (v / profile.variances[chain][k]) ** step) for k, v in d.items()}
        for chain, d in estimate_q.items()
    }


def q_scale_from_nis(nis_per_dof: float) -> float:
    """The Q factor that would bring a NIS per degree of freedom to 1 if the innovation covariance
    were all predicted covariance (an upper bound on the change needed); 1 inside :data:`NIS_BAND`."""
    if not np.isfinite(nis_per_dof) or NIS_BAND[0] <= nis_per_dof <= NIS_BAND[1]:
        return 1.0
    return float(nis_per_dof)


def tune(
    recordings: Iterable[tuple],
    profile,
    iterations: int = 3,
    limits: dict | None = None,
    samples_fn=None,
    progress=None,
    q: str = "nis",
    em_step: float = 2.0,
    tune_r: bool = True,
) -> tuple[dict, list[dict]]:
    """Iterate the estimates over the recordings.

    Parameters
    ----------
    recordings : iterable of (times_s, positions_m, states)
        Materialised once (a list).
    profile : Profile or dict
        The starting profile (the exercise's).
    iterations : int
        Passes of estimation (each re-filters every recording with the last estimates).
    samples_fn : callable, optional
        ``samples_fn(profile_dict, recordings) -> Samples`` (the command passes a parallel one;
        with ``q="em"`` its samples must hold the EM statistics, ``recording_samples(em=True)``);
        default: :func:`recording_samples` over each recording in turn.
    q : {'em', 'nis', 'none'}
        How Q is set (:data:`Q_METHODS`, module docstring): ``"em"`` re-estimates the velocity
        variances in every pass beside R; ``"nis"`` scales each chain's Q after the R passes
        where the last pass's NIS per dof is outside :data:`NIS_BAND`; ``"none"`` keeps Q.
    em_step : float
        The EM update's over-relaxation (:func:`over_relaxed`; 1: plain EM). Plain EM closes
        about 30 % of the distance in log q per pass from the paper's tables (a known-noise
        simulation: docs/evaluation.md); 2 closes about 60 %, and is stable while a pass
        closes any part of it.
    tune_r : bool
        Estimate R (Desroziers) in every pass; False keeps the start's R (with ``q="em"``: Q
        alone, against the start's R).

    Returns
    -------
    profile_dict : dict
        The tuned profile (:func:`profile_with`): with ``"em"`` the velocity variances of the
        last update, with ``"nis"`` Q scaled per chain where the last pass's NIS says so.
    history : list of dict
        Per pass: the :func:`estimate` result of the profile filtered in that pass.
    """
    if q not in Q_METHODS:
        raise ValueError(f"unknown Q method {q!r}: expected one of {', '.join(Q_METHODS)}")
    recordings = list(recordings)
    start = get_profile(profile)
    current = start
    history = []

    def default_samples(prof, recs):
        total = Samples()
        for rec in recs:
            total.merge(recording_samples(get_profile(prof), *rec, limits=limits, em=q == "em"))
        return total

    samples_fn = samples_fn or default_samples
    for k in range(iterations):
        est = estimate(samples_fn(current.to_dict() | {"name": current.name}, recordings), current)
        history.append(est)
        if progress:
            progress(k + 1, est)
        current = get_profile(
            dict(
                profile_with(
                    current,
                    est["variance_m2"] if tune_r else None,
                    est["inferred_variance_scale"] if tune_r else None,
                    process_variance=over_relaxed(current, est["process_variance"], em_step) if q == "em" else None,
                ),
                name=start.name,
            )
        )
    # The last pass measured the profile before the last update; measure the tuned one once more
    # for its NIS and the Q scale.
    est = estimate(samples_fn(current.to_dict() | {"name": current.name}, recordings), current)
    history.append(est)
    if progress:
        progress(iterations + 1, est)
    scale = {c: q_scale_from_nis(est["nis_per_dof"][c]) if q == "nis" else 1.0 for c in CHAIN_NAMES}
    tuned = profile_with(
        current,
        {
            k: current.observation_variance_m2 * float(current.joint_variance_scale.get(k, 1.0))
            for k in est["variance_m2"]
        }
        if tune_r
        else None,
        current.inferred_variance_scale if tune_r else None,
        q_scale={c: s for c, s in scale.items() if s != 1.0},
    )
    return tuned, history
