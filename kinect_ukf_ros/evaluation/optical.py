"""Knee and hip flexion of the Kinect (raw geometry and the filter) against an optical reference.

Built for UI-PRMD (Kinect v2 and Vicon recording the same episodes, not synchronised sample
by sample), as pure functions over arrays:

* the reference (Vicon, 100 Hz) is resampled to the Kinect's 30 Hz by linear interpolation;
* each episode is aligned in time by the cross-correlation of the knee angle: the resampled
  Vicon episode slides over the Kinect take (the episodes of a take are contiguous) within
  :data:`SEARCH_S` of where its Kinect episode starts, and the lag with the highest Pearson
  correlation of the mean of both knees' flexion (raw Kinect geometry against Vicon) is taken;
  raw and filtered angles are then compared on the same frames;
* per episode and angle (left and right pooled): ``rmse_deg``, ``rmse_offset_free_deg`` (the
  mean difference removed), ``rom_error_deg`` (range of motion, Kinect minus Vicon, per side,
  then the mean of the sides' absolute errors), ``jerk_deg_s3`` (RMS of the third difference
  times the rate cubed, per side then averaged) and ``gross`` (some frame run of at least
  :data:`GROSS_FRAMES` frames more than :data:`GROSS_DEG` off).

Angle definitions (docs/evaluation.md says more): Plug-in Gait's hip flexion is the thigh
against the pelvis, whose tilt Vicon measures; the Kinect's raw hip angle here is the thigh
against the trunk line spine_base -> spine_mid (``metrics.geometric_angles_rad``), and the
filter's ``hip_<side>_flexion`` is the thigh against its pelvis frame, whose own tilt (which the
joints barely see) a prior holds near a share of the trunk's lean (``pelvis_tilt_trunk_share``).
Knee flexion means the same in all three (0 straight, positive flexed), up to where each system
puts the joint centres.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

#: How far (s) an episode's Vicon start may lie from its Kinect start.
SEARCH_S = 1.0
#: Fewest frames of overlap a lag may leave, as a share of the Vicon episode.
MIN_OVERLAP = 0.7
#: A gross error: more than this many degrees off ...
GROSS_DEG = 45.0
#: ... for at least this many consecutive frames.
GROSS_FRAMES = 3

SIDES = ("left", "right")


def resample(values: np.ndarray, from_hz: float, to_hz: float) -> np.ndarray:
    """Linear resampling of a series starting at t = 0, shape (N,) -> (M,), M covering the same span."""
    values = np.asarray(values, dtype=float)
    t_from = np.arange(len(values)) / from_hz
    n = int(np.floor(t_from[-1] * to_hz + 1e-9)) + 1 if len(values) else 0
    return np.interp(np.arange(n) / to_hz, t_from, values)


def align(
    take: np.ndarray, reference: np.ndarray, expected_start: int, search_frames: int, min_overlap: float = MIN_OVERLAP
) -> tuple[int, float]:
    """Where ``reference`` lies in ``take`` by the highest Pearson correlation.

    Parameters
    ----------
    take : ndarray, shape (N,)
        The Kinect signal over the whole take (NaN allowed: left out).
    reference : ndarray, shape (M,)
        The reference episode, at the take's rate.
    expected_start : int
        The take frame where the episode starts by the Kinect's own segmentation.
    search_frames : int
        Lags tried: ``expected_start +- search_frames``.

    Returns
    -------
    start : int
        Take frame of the reference's first sample (may be negative or leave part of the
        reference past the take's end, within ``min_overlap``).
    r : float
        The correlation there (NaN if no lag left enough overlap).
    """
    best, best_r = expected_start, -np.inf
    m = len(reference)
    for start in range(expected_start - search_frames, expected_start + search_frames + 1):
        lo, hi = max(start, 0), min(start + m, len(take))
        if hi - lo < min_overlap * m:
            continue
        a = take[lo:hi]
        b = reference[lo - start : hi - start]
        ok = np.isfinite(a) & np.isfinite(b)
        if ok.sum() < 3 or np.std(a[ok]) == 0 or np.std(b[ok]) == 0:
            continue
        r = float(np.corrcoef(a[ok], b[ok])[0, 1])
        if r > best_r:
            best, best_r = start, r
    return best, (best_r if np.isfinite(best_r) else float("nan"))


def jerk_rms(series_deg: np.ndarray, rate_hz: float) -> float:
    """RMS of the third difference times ``rate_hz**3`` (deg/s^3) over the finite samples."""
    d3 = np.diff(np.asarray(series_deg, dtype=float), 3) * rate_hz**3
    d3 = d3[np.isfinite(d3)]
    return float(np.sqrt(np.mean(d3**2))) if d3.size else float("nan")


def has_gross_error(
    est_deg: np.ndarray, ref_deg: np.ndarray, limit_deg: float = GROSS_DEG, frames: int = GROSS_FRAMES
) -> bool:
    """Whether ``est`` is more than ``limit_deg`` from ``ref`` for ``frames`` consecutive frames or more."""
    with np.errstate(invalid="ignore"):
        off = np.abs(np.asarray(est_deg) - np.asarray(ref_deg)) > limit_deg
    run = 0
    for flag in off:
        run = run + 1 if flag else 0
        if run >= frames:
            return True
    return False


def compare_angle(est: dict[str, np.ndarray], ref: dict[str, np.ndarray], rate_hz: float) -> dict:
    """Compare one angle, both sides pooled.

    Parameters
    ----------
    est, ref : dict side -> ndarray (M,) in degrees, on the same frames (NaN: left out)

    Returns
    -------
    dict
        ``rmse_deg``, ``rmse_offset_free_deg``, ``rom_error_deg``, ``jerk_deg_s3``, ``gross``.
    """
    diffs, roms, jerks, gross = [], [], [], False
    for side in SIDES:
        e, r = np.asarray(est[side], float), np.asarray(ref[side], float)
        ok = np.isfinite(e) & np.isfinite(r)
        if ok.sum() < 2:
            continue
        diffs.append(e[ok] - r[ok])
        roms.append(abs((e[ok].max() - e[ok].min()) - (r[ok].max() - r[ok].min())))
        jerks.append(jerk_rms(e, rate_hz))
        gross |= has_gross_error(e, r)
    if not diffs:
        return {
            "rmse_deg": float("nan"),
            "rmse_offset_free_deg": float("nan"),
            "rom_error_deg": float("nan"),
            "jerk_deg_s3": float("nan"),
            "gross": False,
        }
    d = np.concatenate(diffs)
    free = np.concatenate([x - x.mean() for x in diffs])
    return {
        "rmse_deg": float(np.sqrt(np.mean(d**2))),
        "rmse_offset_free_deg": float(np.sqrt(np.mean(free**2))),
        "rom_error_deg": float(np.mean(roms)),
        "jerk_deg_s3": float(np.nanmean(jerks)),
        "gross": bool(gross),
    }


def compare_take(
    methods: dict[str, dict[str, np.ndarray]],
    vicon_episodes: Sequence[dict[str, np.ndarray]],
    starts: Sequence[int],
    rate_hz: float = 30.0,
    vicon_hz: float = 100.0,
    skip_frames: int = 30,
    search_s: float = SEARCH_S,
) -> list[dict]:
    """Every episode of one take against its Vicon episode.

    Parameters
    ----------
    methods : dict
        ``{method: {angle: series over the take (deg)}}`` with angles ``knee_<side>_flexion`` and
        ``hip_<side>_flexion``; method ``raw`` is what the alignment uses.
    vicon_episodes : sequence of dict
        Per episode, ``{angle: series at vicon_hz (deg)}`` (``io.uiprmd.read_vicon_angles``).
    starts : sequence of int
        Take frame of each episode's start, and the total frame count last (``read_episodes``).
    skip_frames : int
        The take's first frames (the filter's calibration window) are left out.

    Returns
    -------
    list of dict
        Per episode: ``episode`` (1-based), ``lag_frames`` (Vicon start minus the Kinect episode's),
        ``r`` (the alignment's correlation), ``frames`` compared, ``vicon`` (its knee jerk and ranges),
        and per method ``{knee: compare_angle(...), hip: compare_angle(...)}``.
    """
    raw = methods["raw"]
    knee_take = np.nanmean(np.stack([raw[f"knee_{s}_flexion"] for s in SIDES]), axis=0)
    n_take = len(knee_take)
    out = []
    for e, vic in enumerate(vicon_episodes):
        ref = {k: resample(v, vicon_hz, rate_hz) for k, v in vic.items()}
        ref_knee = np.mean([ref[f"knee_{s}_flexion"] for s in SIDES], axis=0)
        start, r = align(knee_take, ref_knee, int(starts[e]), int(round(search_s * rate_hz)))
        m = len(ref_knee)
        take_idx = np.arange(start, start + m)
        inside = (take_idx >= max(skip_frames, 0)) & (take_idx < n_take)
        ti, ri = take_idx[inside], np.flatnonzero(inside)
        row = {"episode": e + 1, "lag_frames": int(start - starts[e]), "r": r, "frames": int(inside.sum())}
        ref_sides = {a: {s: ref[f"{a}_{s}_flexion"][ri] for s in SIDES} for a in ("knee", "hip")}
        row["vicon"] = {
            "knee_jerk_deg_s3": float(np.mean([jerk_rms(ref_sides["knee"][s], rate_hz) for s in SIDES])),
            "knee_rom_deg": float(np.mean([np.ptp(ref_sides["knee"][s]) if len(ti) else np.nan for s in SIDES])),
        }
        for method, angles in methods.items():
            row[method] = {
                a: compare_angle({s: angles[f"{a}_{s}_flexion"][ti] for s in SIDES}, ref_sides[a], rate_hz)
                for a in ("knee", "hip")
            }
        out.append(row)
    return out


#: Figures summarised per movement, per method and angle (median over episodes).
FIGURES = ("rmse_deg", "rmse_offset_free_deg", "rom_error_deg", "jerk_deg_s3")


def summarise_movement(episodes: Sequence[dict], methods: Sequence[str]) -> dict:
    """Median over the episodes of each figure, per method and angle; ``gross_episodes`` (count),
    ``gross_where_raw_has_none`` (episodes where the method has a gross error and raw has none),
    ``jerk_ratio`` (median of the method's knee jerk over raw's, per episode), and Vicon's knee jerk."""
    out: dict = {
        "episodes": len(episodes),
        "vicon_knee_jerk_deg_s3": float(np.nanmedian([e["vicon"]["knee_jerk_deg_s3"] for e in episodes])),
        "alignment_r_median": float(np.nanmedian([e["r"] for e in episodes])),
    }
    for method in methods:
        m: dict = {}
        for angle in ("knee", "hip"):
            a = {f: float(np.nanmedian([e[method][angle][f] for e in episodes])) for f in FIGURES}
            a["gross_episodes"] = int(sum(e[method][angle]["gross"] for e in episodes))
            a["gross_where_raw_has_none"] = int(
                sum(e[method][angle]["gross"] and not e["raw"][angle]["gross"] for e in episodes)
            )
            a["jerk_ratio"] = float(
                np.nanmedian([e[method][angle]["jerk_deg_s3"] / e["raw"][angle]["jerk_deg_s3"] for e in episodes])
            )
            m[angle] = a
        out[method] = m
    return out
