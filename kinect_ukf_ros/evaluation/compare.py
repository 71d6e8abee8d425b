"""Filter simulated recordings with the UKF and the baselines, and score them all.

Every method sees the same delivered frames (``Simulation.observed``) and is scored
against the truth at those frames (dropped frames are left out for all), with the first
:data:`~.metrics.SKIP_FRAMES` frames (1 s, the UKF's calibration window) skipped.

Methods: ``raw``, ``holt`` (Kinect SDK joint filter), ``one_euro`` (Pose2Sim's defaults),
``one_euro_tuned`` (:data:`~.baselines.ONE_EURO_TUNED`), ``butterworth`` (6 Hz zero lag,
offline), ``ukf`` (this project: ``core.pipeline.filter_recording``, the paper's profile
of the exercise, structured engine) and optionally ``ukf_full`` (the same filter with
full-state sigma points, the batched engine) and ``ukf_filterpy`` (full-state, through stock
filterpy, the core's reference engine; slow, so off by default) and ``ukf_smooth`` (the same
filter followed by the RTS smoother, ``core/smoother.py``; offline, so not causal).
"""

from __future__ import annotations

import numpy as np

from ..core.skeleton import JOINT_NAMES, N_JOINTS
from . import baselines, metrics
from .simulate import Simulation

METHODS = ("raw", "holt", "one_euro", "one_euro_tuned", "butterworth", "ukf")
#: The UKF with one of this project's robustness additions switched off (``--ablation``).
ABLATIONS = ("ukf_nogate", "ukf_nolimits")
#: The UKF's forward pass RTS-smoothed (``--smooth``).
SMOOTHED = ("ukf_smooth",)
#: The engine of each UKF method (``core.chain_filter.ENGINES``); any other ukf method: structured.
UKF_ENGINES = {"ukf_full": "fast", "ukf_filterpy": "filterpy"}


def _baseline(name: str):
    return {
        "raw": baselines.raw_filter,
        "holt": baselines.holt_filter,
        "one_euro": baselines.one_euro_filter,
        "one_euro_tuned": lambda t, p, s: baselines.one_euro_filter(t, p, s, baselines.ONE_EURO_TUNED),
        "butterworth": baselines.butterworth_filter,
    }[name]


def run_ukf(
    sim: Simulation,
    parallel: bool = False,
    engine: str = "structured",
    profile=None,
    gating: bool = True,
    limits: bool = True,
    smooth: bool = False,
) -> tuple[np.ndarray, dict]:
    """Filter the delivered frames with the project's UKF (``smooth``: then RTS-smooth them).

    ``profile`` (name, dict or Profile) defaults to the paper's profile of the
    simulation's exercise.

    Returns
    -------
    positions_m : ndarray, shape (M, 25, 3)
        Merged estimate at each delivered frame (NaN for unmodelled joints).
    angles_rad : dict of str -> ndarray (M,)
        Every DOF of both chains.
    """
    from ..config import load_limits, load_profile
    from ..core.pipeline import filter_recording

    obs = sim.observed
    result = filter_recording(
        obs.times_s,
        obs.positions_m,
        obs.states,
        load_profile(profile or sim.exercise),
        parallel=parallel,
        engine=engine,
        gating=gating,
        limits=load_limits() if limits else None,
        smooth=smooth,
    )
    cols = {c: i for i, c in enumerate(result.columns)}
    table = result.table
    m = len(obs.times_s)
    if len(table) != m or not np.allclose(table[:, 0], obs.times_s):
        # align by time (the pipeline returns one row per frame it filtered)
        rows = np.searchsorted(table[:, 0], obs.times_s)
        rows = np.clip(rows, 0, len(table) - 1)
        table = table[rows]
    pos = np.full((m, N_JOINTS, 3), np.nan)
    for j, name in enumerate(JOINT_NAMES):
        if f"{name}_x" in cols:
            i = cols[f"{name}_x"]
            pos[:, j] = table[:, i : i + 3]
    angles = {name: table[:, cols[name]] for name in sim.truth.angles_rad if name in cols}
    run_ukf.last_stats = robustness_stats(result)
    return pos, angles


def robustness_stats(result) -> dict:
    """Gate and limit figures of one filtered recording: ``gated_fraction`` (joint
    observations the gate left out, over those offered to it), ``out_of_range_frames``
    (frames with any DOF outside config/limits.yaml)."""
    from ..config import load_limits
    from ..core.chains import CHAINS
    from ..core.limits import chain_bounds

    cols = {c: i for i, c in enumerate(result.columns)}
    table = result.table
    gated = offered = 0
    outside = np.zeros(len(table), bool)
    limits = load_limits()
    for chain in ("lower", "upper"):
        masks = np.nan_to_num(table[:, cols[f"gated_{chain}"]]).astype(np.int64)
        n_gated = np.array([bin(int(m)).count("1") for m in masks])
        gated += int(n_gated.sum())
        offered += int(np.nan_to_num(table[:, cols[f"observed_{chain}"]]).sum() + n_gated.sum())
        lo, hi = chain_bounds(CHAINS[chain], limits)
        A = table[:, [cols[d] for d in CHAINS[chain].dof_names]]
        outside |= ((A < lo - 1e-9) | (A > hi + 1e-9)).any(axis=1)
    return {"gated_fraction": gated / max(offered, 1), "out_of_range_frames": int(outside.sum())}


def scaled_profile(exercise: str, velocity_variance_scale: float, profiles_file=None) -> dict:
    """The paper's profile of ``exercise`` (or ``profiles_file``'s) with every velocity and angular-velocity
    variance (both chains) multiplied by ``velocity_variance_scale``: a suggestion to try,
    not a default."""
    import copy

    from ..config import load_profiles

    prof = copy.deepcopy(load_profiles(profiles_file)[exercise])
    prof["name"] = f"{exercise}_velx{velocity_variance_scale:g}"
    for chain in ("lower", "upper"):
        for key in prof[chain]:
            if key.endswith("velocity"):
                prof[chain][key] *= velocity_variance_scale
    return prof


def evaluate_simulation(
    sim: Simulation, methods=METHODS, parallel: bool = False, velocity_scales=(), profiles_file=None
) -> dict[str, dict]:
    """Metrics of every method on one simulation: ``{method: metrics.summarise(...)}``.

    Angle measures: ``knee_rmse_deg``/``hip_rmse_deg``/``angle_rmse_deg`` are, for the
    UKF, its own DOF outputs against the truth's DOF angles, and for the position-only
    methods the angles by vector geometry (``metrics.geometric_angles_rad``) against the
    same geometry on the true positions. ``*_geom_rmse_deg`` are the geometric ones for
    every method (the UKF's from its filtered positions).

    ``velocity_scales``: extra UKF runs ``ukf_velx<K>`` with :func:`scaled_profile`. ``profiles_file``: the
    UKF's profile of the exercise from that file instead of config/profiles.yaml (a site's or a tuned one).
    """
    from ..config import load_profile

    obs = sim.observed
    idx = obs.frame_index
    truth_m = sim.truth.positions_m[idx]
    truth_geom = metrics.geometric_angles_rad(truth_m)
    truth_dof = {k: v[idx] for k, v in sim.truth.angles_rad.items()}
    # The skipped calibration window is a time (the first SKIP_FRAMES truth frames, 1 s), so
    # a recording kept at a lower rate (simulate.at_rate) is scored over the same truth.
    skip = int(np.searchsorted(idx, metrics.SKIP_FRAMES))
    runs = [(m, None) for m in methods] + [(f"ukf_velx{k:g}", k) for k in velocity_scales]
    out: dict[str, dict] = {}
    for method, scale in runs:
        if method.startswith("ukf"):
            if scale is not None:
                profile = scaled_profile(sim.exercise, scale, profiles_file)
            else:
                profile = None if profiles_file is None else load_profile(sim.exercise, profiles_file)
            engine = UKF_ENGINES.get(method, "structured")
            est, dof = run_ukf(
                sim,
                parallel=parallel,
                engine=engine,
                profile=profile,
                gating=method != "ukf_nogate",
                limits=method != "ukf_nolimits",
                smooth=method in SMOOTHED,
            )
            res = metrics.summarise(
                obs.times_s,
                est,
                truth_m,
                {k: dof[k] for k in metrics.ANGLE_MEASURES},
                {k: truth_dof[k] for k in metrics.ANGLE_MEASURES},
                skip,
            )
            res.update(run_ukf.last_stats)
            geom = metrics.summarise(obs.times_s, est, truth_m, metrics.geometric_angles_rad(est), truth_geom, skip)
        else:
            est = _baseline(method)(obs.times_s, obs.positions_m, obs.states)
            res = geom = metrics.summarise(
                obs.times_s, est, truth_m, metrics.geometric_angles_rad(est), truth_geom, skip
            )
        for key in ("angle", "knee", "hip", "elbow"):
            res[f"{key}_geom_rmse_deg"] = geom[f"{key}_rmse_deg"]
        if obs.fault_frames is not None and obs.fault_frames.any():
            rec = metrics.recovery_after_faults(est, truth_m, obs.times_s, idx, obs.fault_frames)
            res.update({f"recovery_{k}": v for k, v in rec.items()})
        out[method] = res
    out["truth"] = {"jerk_m2_s6": metrics.mean_squared_jerk(truth_m, obs.times_s)}
    return out


def average(results: list[dict[str, dict]]) -> dict[str, dict]:
    """Mean of each metric over several simulations (same methods)."""
    out: dict[str, dict] = {}
    for method in results[0]:
        keys = dict.fromkeys(k for r in results for k in r[method])
        with np.errstate(all="ignore"):
            out[method] = {k: float(np.nanmean([r[method].get(k, np.nan) for r in results])) for k in keys}
    return out


def tune_one_euro(
    sims: list[Simulation], min_cutoffs_hz=(0.5, 1.0, 2.0, 4.0, 6.0, 8.0), betas=(0.0, 1.5, 5.0, 20.0, 50.0, 100.0)
) -> tuple[baselines.OneEuroParams, float]:
    """Grid search of the One Euro parameters minimising mean position RMSE (mm) over
    ``sims`` (use seeds that are not evaluation seeds). Returns (params, rmse_mm)."""
    best = (None, np.inf)
    for fc in min_cutoffs_hz:
        for beta in betas:
            p = baselines.OneEuroParams(fc, beta, 1.0)
            errs = []
            for sim in sims:
                obs = sim.observed
                est = baselines.one_euro_filter(obs.times_s, obs.positions_m, obs.states, p)
                errs.append(metrics.rmse(metrics.position_errors_m(est, sim.truth.positions_m[obs.frame_index])))
            score = 1e3 * float(np.mean(errs))
            if score < best[1]:
                best = (p, score)
    return best
