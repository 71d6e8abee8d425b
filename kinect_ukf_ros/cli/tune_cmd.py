"""``kinect-ukf tune``: learn a site's observation and process noise from its own recordings; write a profiles file.

Examples
--------
::

    kinect-ukf tune recordings/ --exercise 30SCS -o site_profile.yaml --jobs 2
    kinect-ukf tune recordings/ --exercise 30SCS --q em --r keep -o site_q.yaml --jobs 2   # Q alone
    kinect-ukf filter new.csv --exercise 30SCS --profiles-file site_profile.yaml -o new_filtered.csv

The methods (R: Desroziers' consistency relations, iterated; Q: a NIS scale per chain, or each
velocity variance by EM over the RTS smoother's moments) are in ``evaluation/tuning.py`` and
docs/evaluation.md. ``--q nis`` is the default: R tuned with EM's Q beside it reached a fixed
point that was further from Vicon and from the held-out raw joints than the paper's profile
(docs/evaluation.md, "Q by EM"). The file written is a complete profiles file: every profile of the one it
started from, the tuned one under the exercise's name (replacing the paper's), so ``filter``,
``evaluate``, the nodes (``profiles_file`` parameter) and ``launch`` (through a node parameter
file setting ``profiles_file``) take it as they take config/profiles.yaml.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from . import exercise_choices
from .filter_cmd import _jobs


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "tune",
        help="estimate the observation noise per kind of joint from real recordings; write a profiles file",
        description=__doc__.split("\n\n")[0].split(": ", 1)[1],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument(
        "recordings",
        nargs="+",
        type=Path,
        metavar="RECORDINGS",
        help="recordings (files or folders, searched recursively)",
    )
    p.add_argument("--exercise", required=True, choices=exercise_choices(), help="the profile to start from")
    p.add_argument("-o", "--output", required=True, type=Path, metavar="YAML", help="profiles file to write")
    p.add_argument(
        "--profiles-file",
        type=Path,
        metavar="YAML",
        default=None,
        help="start from this profiles file (default: config/profiles.yaml)",
    )
    p.add_argument(
        "--iterations",
        type=_jobs,
        default=None,
        metavar="N",
        help="estimation passes (default: 10 with --q em, which moves Q step by step; 2 otherwise)",
    )
    p.add_argument(
        "--q",
        choices=("em", "nis", "none"),
        default="nis",
        help="process noise: em = each velocity variance by EM over the RTS smoother's moments, "
        "beside R in every pass; nis = each chain's Q scaled where its NIS per dof is outside 0.5-2; "
        "none = the profile's Q",
    )
    p.add_argument("--no-q-scale", action="store_true", help="the same as --q none (tune R only)")
    p.add_argument(
        "--r",
        choices=("desroziers", "keep"),
        default="desroziers",
        help="observation noise: desroziers = per kind of joint from the innovations, in every pass; "
        "keep = the start profile's (with --q em: Q alone)",
    )
    p.add_argument("--jobs", type=_jobs, default=1, metavar="N", help="recordings filtered at once")
    p.set_defaults(func=run)


def _samples_job(profile: dict, path: Path, em: bool = False):
    """Pool worker: one recording's samples (``em``: with the EM statistics), or a one-line error."""
    from ..core.errors import UserError
    from ..evaluation.tuning import recording_samples
    from ..io import read_recording

    try:
        times_s, positions_m, states = read_recording(path).main_participant()
        from ..config import load_limits
        from ..core.profiles import get_profile
        from ..io.moment_file import file_moment_log

        return True, recording_samples(
            get_profile(profile), times_s, positions_m, states, load_limits(), em=em, moment_log=file_moment_log
        )
    except UserError as exc:
        return False, str(exc)


def run(args) -> int:
    import yaml

    from ..config import load_profiles
    from ..core.errors import ProfileError, UserError
    from ..core.profiles import get_profile
    from ..evaluation.tuning import Samples, tune
    from ..io import find_recordings
    from ..io.atomic import atomic_open
    from ..io.paths import output_file

    try:
        table = load_profiles(args.profiles_file)
    except ProfileError as exc:
        raise UserError(str(exc)) from None
    if args.exercise not in table:
        raise UserError(f"{args.profiles_file}: no profile {args.exercise!r}")
    start_profile = get_profile(args.exercise, table)
    files = find_recordings(args.recordings)
    output_file(args.output, inputs=files + ([args.profiles_file] if args.profiles_file else []))
    errors: list[str] = []
    started = time.perf_counter()
    q = "none" if args.no_q_scale else args.q
    iterations = args.iterations or (10 if q == "em" else 2)
    em = q == "em"

    def samples_fn(profile: dict, _recs) -> Samples:
        total = Samples()
        if args.jobs <= 1:
            outcomes = [_samples_job(profile, f, em) for f in files]
        else:
            from concurrent.futures import ProcessPoolExecutor
            from multiprocessing import get_context

            with ProcessPoolExecutor(max_workers=min(args.jobs, len(files)), mp_context=get_context("spawn")) as pool:
                outcomes = list(pool.map(_samples_job, [profile] * len(files), files, [em] * len(files)))
        for ok, value in outcomes:
            if ok:
                total.merge(value)
            elif value not in errors:
                errors.append(value)
                print(f"kinect-ukf: error: {value}", file=sys.stderr)
        return total

    def progress(k, est):
        sds = ", ".join(f"{kind} {1000 * v**0.5:.1f}" for kind, v in sorted(est["variance_m2"].items()))
        print(
            f"  pass {k}: SD (mm) {sds}; inferred x{est['inferred_variance_scale']:.2f}; NIS/dof lower "
            f"{est['nis_per_dof']['lower']:.2f}, upper {est['nis_per_dof']['upper']:.2f}",
            file=sys.stderr,
        )
        if est["process_variance"]:
            print(
                "    EM velocity variances (per frame): "
                + "; ".join(
                    f"{chain} " + ", ".join(f"{key.removesuffix('_angular_velocity')} {v:.3g}" for key, v in d.items())
                    for chain, d in est["process_variance"].items()
                ),
                file=sys.stderr,
            )

    tune_r = args.r == "desroziers"
    if q == "none" and not tune_r:
        raise UserError("--q none with --r keep would tune nothing")
    tuned, history = tune(
        files, start_profile, iterations=iterations, samples_fn=samples_fn, progress=progress, q=q, tune_r=tune_r
    )
    if not history[-1]["samples"]:
        raise UserError("no usable observations in " + ", ".join(map(str, args.recordings)))
    n_ok = len(files) - len(errors)
    what = (
        " and ".join((["observation noise"] if tune_r else []) + (["velocity variances (EM)"] if em else []))
        or "observation noise"
    )
    tuned["description"] = (
        f"{start_profile.description or args.exercise}, {what} tuned by kinect-ukf tune "
        f"on {n_ok} recordings ({iterations} passes)"
    )
    table = dict(table)
    table[args.exercise] = tuned
    get_profile(args.exercise, table)  # validate before writing
    last = history[-1]
    header = (
        f"# Written by kinect-ukf tune --exercise {args.exercise} from {n_ok} recordings "
        f"({', '.join(map(str, args.recordings))}).\n"
        + (
            f"# Profile {args.exercise}: tracked observation SD per kind (mm): "
            + ", ".join(
                f"{k} {1000 * (tuned['observation_variance_m2'] * s) ** 0.5:.1f}"
                for k, s in sorted(tuned["joint_variance_scale"].items())
            )
            + f"; inferred x{tuned['inferred_variance_scale']:g}.\n"
            if tune_r
            else f"# Profile {args.exercise}: observation noise kept as it was (--r keep).\n"
        )
        + f"# NIS per degree of freedom with it: lower {last['nis_per_dof']['lower']:.2f}, "
        f"upper {last['nis_per_dof']['upper']:.2f}. Method: docs/evaluation.md (Real recordings).\n"
        + (
            "# Velocity variances by EM (per frame at 30 Hz; the start's in brackets): "
            + "; ".join(
                f"{chain} "
                + ", ".join(
                    f"{key.removesuffix('_angular_velocity')} {tuned[chain][key]:.3g} "
                    f"({start_profile.variances[chain][key]:.3g})"
                    for key in tuned[chain]
                    if key.endswith("velocity")
                )
                for chain in ("lower", "upper")
            )
            + ".\n"
            if em
            else ""
        )
    )
    with atomic_open(args.output) as f:
        f.write(header + yaml.safe_dump({"profiles": table}, sort_keys=False))
    print(
        f"{args.output}: profile {args.exercise} tuned on {n_ok} recordings in "
        f"{time.perf_counter() - started:.0f} s" + (f"; {len(errors)} could not be read" if errors else "")
    )
    return 1 if errors else 0
