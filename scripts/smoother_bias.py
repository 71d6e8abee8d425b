#!/usr/bin/env python3
"""Where the smoother's knee and hip differ from the forward filter's (docs/evaluation.md, "Why the
smoothed sit-to-stand knee is further from Vicon"): prints figures, asserts nothing.

    python scripts/smoother_bias.py sim 30SCS 8FUAG --seeds 1 2 3
    python scripts/smoother_bias.py uiprmd ../shared/data/uiprmd-dev --movement m05

``sim``: per exercise and seed (30 s, default corruption; ``--without PART``, ``--clean``; ``--no-priors``:
the three neutral-posture priors made negligible), for raw geometry, the filter and the smoother: knee
flexion RMSE and mean error (bias) against the truth, over all frames, where the true knee is below 20 deg
(standing), and where it accelerates into flexion or out of it (beyond 200 deg/s^2: a constant-velocity
filter lags a curve on its outer side, so there the two signs split a dynamic bias from a static one);
hip flexion RMSE (the
pelvis-relative DOF, as ``evaluate`` scores it), the pelvis tilt's RMSE (``pelvis_flexion``), and
the RMSE of ``hip - pelvis_flexion`` (the thigh against the vertical, which the joints see). Means
over both sides.

``uiprmd``: per subject, for raw, the filter and the smoother: the median over episodes (both sides)
of the knee's RMSE and mean error against Vicon, over all frames and where Vicon's knee is below
20 deg, aligned as ``evaluate --uiprmd`` aligns them; and the smoothed knee minus the filter's over
the take, while flexing, extending and below 20 deg. ``--no-limits``, ``--no-prior``: the same
without the anatomical limits, or with the neutral-posture prior made negligible.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

SIDES = ("left", "right")


def rms(a: np.ndarray) -> float:
    a = a[np.isfinite(a)]
    return float(np.sqrt(np.mean(a**2))) if len(a) else float("nan")


def mean(a: np.ndarray) -> float:
    a = a[np.isfinite(a)]
    return float(np.mean(a)) if len(a) else float("nan")


#: angle_prior_sd_rad, pelvis_tilt_prior_sd_rad, twist_prior_sd_rad made negligible (``--no-priors``)
NO_PRIORS = {"angle_prior_sd_rad": 100.0, "pelvis_tilt_prior_sd_rad": 100.0, "twist_prior_sd_rad": 100.0}
ACCELERATION_DEG_S2 = 200.0


def sim(exercises, seeds, without=(), clean: bool = False, priors: bool = True) -> None:
    from kinect_ukf_ros.config import load_profile
    from kinect_ukf_ros.core.profiles import get_profile
    from kinect_ukf_ros.evaluation import metrics
    from kinect_ukf_ros.evaluation.compare import run_ukf
    from kinect_ukf_ros.evaluation.corruption import CorruptionConfig
    from kinect_ukf_ros.evaluation.simulate import simulate

    config = CorruptionConfig.clean() if clean else CorruptionConfig.default().without(*without)

    print(
        "exercise seed method | knee RMSE, bias, bias <20 deg, bias accelerating + / - | hip RMSE | "
        "pelvis tilt RMSE | hip - tilt RMSE (deg)"
    )
    for ex in exercises:
        profile = load_profile(ex)
        if not priors:
            profile = get_profile(profile.to_dict() | {"name": profile.name, **NO_PRIORS})
        for seed in seeds:
            s = simulate(ex, seconds=30, seed=seed, config=config)
            idx = s.observed.frame_index
            skip = int(np.searchsorted(idx, metrics.SKIP_FRAMES))
            truth = {k: np.degrees(v[idx][skip:]) for k, v in s.truth.angles_rad.items()}
            geo = metrics.geometric_angles_rad(s.observed.positions_m)
            runs = {"raw": {k: np.degrees(v[skip:]) for k, v in geo.items()}}
            for method, smooth in (("ukf", False), ("smooth", True)):
                _, angles = run_ukf(s, profile=profile, smooth=smooth)
                runs[method] = {k: np.degrees(v[skip:]) for k, v in angles.items()}
            for method, a in runs.items():
                knee = [a[f"knee_{d}_flexion"] - truth[f"knee_{d}_flexion"] for d in SIDES]
                low = [truth[f"knee_{d}_flexion"] < 20 for d in SIDES]
                acc = [np.gradient(np.gradient(truth[f"knee_{d}_flexion"])) * 900.0 for d in SIDES]
                line = (
                    f"{ex:6s} {seed:3d} {method:7s} | {np.mean([rms(e) for e in knee]):5.2f} "
                    f"{np.mean([mean(e) for e in knee]):+6.2f} "
                    f"{np.mean([mean(e[m]) for e, m in zip(knee, low)]):+6.2f} "
                    f"{np.mean([mean(e[c > ACCELERATION_DEG_S2]) for e, c in zip(knee, acc)]):+6.2f} "
                    f"{np.mean([mean(e[c < -ACCELERATION_DEG_S2]) for e, c in zip(knee, acc)]):+6.2f}"
                )
                if method != "raw":
                    tilt = a["pelvis_flexion"] - truth["pelvis_flexion"]
                    hip = [a[f"hip_{d}_flexion"] - truth[f"hip_{d}_flexion"] for d in SIDES]
                    line += (
                        f" | {np.mean([rms(e) for e in hip]):5.2f} | {rms(tilt):5.2f} | "
                        f"{np.mean([rms(e - tilt) for e in hip]):5.2f}"
                    )
                print(line, flush=True)


def uiprmd(folder: Path, movement: str, subjects=None, limits: bool = True, prior: bool = True) -> None:
    from kinect_ukf_ros.cli.evaluate_cmd import UIPRMD_MOVEMENTS, uiprmd_takes
    from kinect_ukf_ros.config import load_limits, load_profile
    from kinect_ukf_ros.core.pipeline import filter_recording
    from kinect_ukf_ros.evaluation.metrics import geometric_angles_rad
    from kinect_ukf_ros.evaluation.optical import SEARCH_S, align, resample
    from kinect_ukf_ros.io.uiprmd import VICON_RATE_HZ, read_episodes, read_vicon_angles

    profile = load_profile(UIPRMD_MOVEMENTS[movement][1])
    if not prior:  # the neutral-posture pseudo-observation made negligible
        from kinect_ukf_ros.core.profiles import get_profile

        profile = get_profile(profile.to_dict() | {"name": profile.name, "angle_prior_sd_rad": 100.0})
    names = [f"knee_{d}_flexion" for d in SIDES]
    print("subject method | knee RMSE, bias, bias where Vicon < 20 deg (medians over episodes and sides)")
    every: dict[str, list] = {}
    for m, subject, kinect_files, vicon_files in uiprmd_takes(folder):
        if m != movement or (subjects and subject not in subjects):
            continue
        recording, starts = read_episodes(kinect_files)
        times_s, positions_m, states = recording.main_participant()
        geo = geometric_angles_rad(positions_m)
        runs = {"raw": {n: np.degrees(geo[n]) for n in names}}
        for method, smooth in (("ukf", False), ("smooth", True)):
            r = filter_recording(
                times_s,
                positions_m,
                states,
                profile,
                parallel=False,
                limits=load_limits() if limits else None,
                smooth=smooth,
            )
            rows = np.clip(np.searchsorted(r.table[:, 0], times_s), 0, len(r.table) - 1)
            runs[method] = {n: np.degrees(r.column(n)[rows]) for n in names}
        knee_take = np.nanmean(np.stack([runs["raw"][n] for n in names]), axis=0)
        rows_of = {method: [] for method in runs}
        for e, path in enumerate(vicon_files):
            ref = {k: resample(v, VICON_RATE_HZ, 30.0) for k, v in read_vicon_angles(path).items()}
            ref_knee = np.mean([ref[n] for n in names], axis=0)
            start, _ = align(knee_take, ref_knee, int(starts[e]), int(round(SEARCH_S * 30)))
            ti = np.arange(start, start + len(ref_knee))
            inside = (ti >= 30) & (ti < len(knee_take))
            ti, ri = ti[inside], np.flatnonzero(inside)
            for method, a in runs.items():
                for n in names:
                    err = a[n][ti] - ref[n][ri]
                    low = ref[n][ri] < 20
                    rows_of[method].append((rms(err), mean(err), mean(err[low])))
        for method, rows in rows_of.items():
            med = np.nanmedian(np.array(rows), axis=0)
            print(f"{subject:7s} {method:7s} | {med[0]:5.2f} {med[1]:+6.2f} {med[2]:+6.2f}", flush=True)
            every.setdefault(method, []).extend(rows)
        # smooth - ukf over the take (after the calibration second), by phase of the smoothed knee
        phases = []
        for n in names:
            d, k = runs["smooth"][n][30:] - runs["ukf"][n][30:], runs["smooth"][n][30:]
            v = np.gradient(k) * 30.0
            phases.append([mean(d), mean(d[v > 10]), mean(d[v < -10]), mean(d[k < 20])])
        ph = np.mean(phases, axis=0)
        print(
            f"{subject:7s} smooth - ukf: take {ph[0]:+.2f}, flexing (> 10 deg/s) {ph[1]:+.2f}, "
            f"extending {ph[2]:+.2f}, below 20 deg {ph[3]:+.2f}",
            flush=True,
        )
    for method, rows in every.items():
        med = np.nanmedian(np.array(rows), axis=0)
        print(f"{'all':7s} {method:7s} | {med[0]:5.2f} {med[1]:+6.2f} {med[2]:+6.2f}")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="what", required=True)
    s = sub.add_parser("sim")
    s.add_argument("exercises", nargs="+")
    s.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    s.add_argument("--without", nargs="+", default=[], help="corruption parts off (length, inferred, jitter ...)")
    s.add_argument("--clean", action="store_true", help="no corruption: the Kinect sees the truth")
    s.add_argument("--no-priors", action="store_true", help="the three neutral-posture priors' SDs 100")
    u = sub.add_parser("uiprmd")
    u.add_argument("folder", type=Path)
    u.add_argument("--movement", default="m05")
    u.add_argument("--subjects", nargs="+", help="only these (s01 ...)")
    u.add_argument("--no-limits", action="store_true", help="no anatomical limits (the knee may fold)")
    u.add_argument("--no-prior", action="store_true", help="angle_prior_sd_rad 100: no neutral-posture pull")
    args = p.parse_args()
    if args.what == "sim":
        sim(args.exercises, args.seeds, args.without, args.clean, not args.no_priors)
    else:
        uiprmd(args.folder, args.movement, args.subjects, not args.no_limits, not args.no_prior)


if __name__ == "__main__":
    main()
