#!/usr/bin/env python3
"""``kinect-ukf tune`` on UI-PRMD takes: each subject's episodes of a movement joined back to back.

A UI-PRMD episode is 1.6-2.5 s, shorter than the calibration and the 2 s that ``tune`` leaves out
after a start, so ``kinect-ukf tune`` on the episode files learns nothing; this joins them per
take as ``kinect-ukf evaluate --uiprmd`` does (``io.uiprmd.read_episodes``) and runs the same
estimator (``evaluation.tuning.tune``) on the takes of the subjects and movements given, writing
a complete profiles file as ``kinect-ukf tune`` does. Judge the result on other subjects
(``evaluate --uiprmd`` on a folder holding only theirs: docs/evaluation.md).

``--vicon``: instead, what the EM velocity variance estimates, from the optical truth: per movement
and Plug-in Gait angle, the mean over the episodes' frames of the squared per-frame velocity change
at 30 Hz (the second difference, rad/frame^2, of the Vicon angle resampled as ``evaluate --uiprmd``
does), and the share of it in the tenth of frames where it is largest.

    python scripts/tune_uiprmd.py ../shared/data/uiprmd-dev --subjects s01 s02 s03 --movements m02 m06 \\
        --exercise 2MS --q em --r keep -o /tmp/site_2ms.yaml
    python scripts/tune_uiprmd.py ../shared/data/uiprmd-dev --subjects s01 s02 s03 s04 s05 \\
        --movements m01 m02 m05 m06 --vicon
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import yaml


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("folder", type=Path, help="the UI-PRMD folder (holding 'Segmented Movements')")
    p.add_argument("--subjects", nargs="+", required=True, metavar="sNN")
    p.add_argument("--movements", nargs="+", required=True, metavar="mNN")
    p.add_argument("--exercise", help="the profile to start from")
    p.add_argument("--vicon", action="store_true", help="the Vicon angles' velocity changes instead (above)")
    p.add_argument("--q", choices=("em", "nis", "none"), default="em")
    p.add_argument("--r", choices=("desroziers", "keep"), default="desroziers")
    p.add_argument("--iterations", type=int, default=5)
    p.add_argument("-o", "--output", type=Path)
    args = p.parse_args(argv)
    if args.vicon:
        return vicon_increments(args.folder, args.subjects, args.movements)
    if not (args.exercise and args.output):
        p.error("--exercise and -o are needed to tune")

    from kinect_ukf_ros.cli.evaluate_cmd import uiprmd_takes
    from kinect_ukf_ros.config import load_limits, load_profiles
    from kinect_ukf_ros.core.profiles import get_profile
    from kinect_ukf_ros.evaluation.tuning import tune
    from kinect_ukf_ros.io.uiprmd import read_episodes

    takes = [t for t in uiprmd_takes(args.folder) if t[0] in args.movements and t[1] in args.subjects]
    if not takes:
        raise SystemExit("no takes of those subjects and movements")
    recordings = [read_episodes(files)[0].main_participant() for _, _, files, _ in takes]
    table = load_profiles()
    start = get_profile(args.exercise, table)

    def progress(k, est):
        q = est["process_variance"].get("lower", {})
        print(
            f"  pass {k}: NIS/dof lower {est['nis_per_dof']['lower']:.2f}, upper {est['nis_per_dof']['upper']:.2f}; "
            + ", ".join(f"{key.removesuffix('_angular_velocity')} {v:.3g}" for key, v in q.items()),
            file=sys.stderr,
        )

    tuned, _ = tune(
        recordings,
        start,
        iterations=args.iterations,
        limits=load_limits(),
        progress=progress,
        q=args.q,
        tune_r=args.r == "desroziers",
    )
    tuned["description"] = (
        f"{start.description}, tuned by scripts/tune_uiprmd.py on UI-PRMD {' '.join(args.movements)} of "
        f"{' '.join(args.subjects)} (--q {args.q} --r {args.r}, {args.iterations} passes)"
    )
    table = dict(table)
    table[args.exercise] = tuned
    get_profile(args.exercise, table)
    args.output.write_text(f"# {tuned['description']}\n" + yaml.safe_dump({"profiles": table}, sort_keys=False))
    print(f"{args.output}: {len(takes)} takes")
    return 0


def vicon_increments(folder: Path, subjects, movements) -> int:
    """Print the ``--vicon`` figures (module docstring)."""
    import numpy as np

    from kinect_ukf_ros.cli.evaluate_cmd import uiprmd_takes
    from kinect_ukf_ros.evaluation.optical import resample
    from kinect_ukf_ros.io.uiprmd import VICON_COLUMNS, VICON_RATE_HZ, read_vicon_angles

    takes = [t for t in uiprmd_takes(folder) if t[0] in movements and t[1] in subjects]
    for m in movements:
        files = [f for t in takes if t[0] == m for f in t[3]]
        cells = []
        for key in VICON_COLUMNS:
            sq = np.concatenate(
                [np.diff(np.radians(resample(read_vicon_angles(f)[key], VICON_RATE_HZ, 30.0)), 2) ** 2 for f in files]
            )
            top = np.sort(sq)[::-1][: len(sq) // 10]
            cells.append(f"{key} {sq.mean():.2g} ({top.sum() / sq.sum():.2f})")
        print(f"{m} ({len(files)} episodes): " + ", ".join(cells))
    return 0


if __name__ == "__main__":
    sys.exit(main())
