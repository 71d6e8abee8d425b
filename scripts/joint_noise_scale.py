#!/usr/bin/env python3
"""A profile's observation variance per joint kind, tried on the simulator (docs/evaluation.md, "Trusting
the trunk joints more"): prints figures, asserts nothing.

    python scripts/joint_noise_scale.py '{"spine_base": 0.1, "hip": 0.25}' 30SCS 8FUAG --fps 30 5

Per exercise and rate, over the seeds: position RMSE of raw, of the exercise's profile and of the same
profile with the given ``{joint kind: scale}`` merged into its ``joint_variance_scale``, and for both
filters the RMSE per group (trunk, arms, legs, feet, mm) and of knee and hip flexion (deg), scored as
``kinect-ukf evaluate`` scores them (the first second left out).
"""

from __future__ import annotations

import argparse
import json

import numpy as np


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("scales", help="JSON object {joint kind: multiplier of R}, e.g. '{\"spine_base\": 0.1}'")
    parser.add_argument("exercises", nargs="+")
    parser.add_argument("--fps", type=float, nargs="+", default=[30.0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    parser.add_argument("--seconds", type=float, default=30.0)
    args = parser.parse_args()

    from kinect_ukf_ros.config import load_profile
    from kinect_ukf_ros.evaluation import metrics
    from kinect_ukf_ros.evaluation.compare import run_ukf
    from kinect_ukf_ros.evaluation.simulate import at_rate, simulate

    scales = json.loads(args.scales)
    columns = ("rmse_trunk_mm", "rmse_arms_mm", "rmse_legs_mm", "rmse_feet_mm", "knee_rmse_deg", "hip_rmse_deg")
    print("exercise @rate: raw RMSE | profile RMSE [trunk arms legs feet mm, knee hip deg] | variant, the same")
    for exercise in args.exercises:
        base = load_profile(exercise).to_dict() | {"name": exercise}
        variant = json.loads(json.dumps(base))
        variant["joint_variance_scale"] = dict(variant.get("joint_variance_scale", {})) | scales
        for fps in args.fps:
            raw, rmse, groups = [], {"profile": [], "variant": []}, {"profile": [], "variant": []}
            for seed in args.seeds:
                sim = at_rate(simulate(exercise, args.seconds, seed), fps)
                obs, idx = sim.observed, sim.observed.frame_index
                truth_m = sim.truth.positions_m[idx]
                skip = int(np.searchsorted(idx, metrics.SKIP_FRAMES))
                raw.append(1e3 * metrics.rmse(metrics.position_errors_m(obs.positions_m, truth_m, skip_frames=skip)))
                truth_dof = {k: sim.truth.angles_rad[k][idx] for k in metrics.ANGLE_MEASURES}
                for key, profile in (("profile", base), ("variant", variant)):
                    est, dof = run_ukf(sim, profile=profile)
                    s = metrics.summarise(
                        obs.times_s, est, truth_m, {k: dof[k] for k in metrics.ANGLE_MEASURES}, truth_dof, skip
                    )
                    rmse[key].append(s["rmse_mm"])
                    groups[key].append([s[c] for c in columns])
            parts = [f"{exercise:6s} @{fps:g}: raw {np.mean(raw):.1f}"]
            for key in ("profile", "variant"):
                parts.append(f"{key} {np.mean(rmse[key]):.1f} {np.round(np.mean(groups[key], axis=0), 1)}")
            print(" | ".join(parts), flush=True)


if __name__ == "__main__":
    main()
