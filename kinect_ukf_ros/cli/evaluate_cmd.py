"""``kinect-ukf evaluate``: the UKF against the filters people use instead, on simulated
recordings with known truth; or, with ``--recordings``, a truth-free report on real ones.

Each seed gives one simulated recording per exercise (``kinect-ukf simulate``'s
defaults, or its heavy faults with ``--faults``); every method filters the same frames;
metrics skip the first second (30 frames, the UKF's calibration window) for all methods
and are averaged over the seeds.

``--recordings PATH...`` filters every recording found under the paths (folders searched
recursively; KIMORE raw folders included) with one exercise's profile and reports, per
recording and over all, what can be judged without truth (``evaluation/real.py``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from ..core.profiles import EXERCISES
from . import exercise_choices
from .filter_cmd import _jobs

#: Columns of the printed table: (metric key, header, format).
TABLE = (
    ("rmse_mm", "RMSE mm", "{:8.1f}"),
    ("rmse_trunk_mm", "trunk", "{:6.1f}"),
    ("rmse_arms_mm", "arms", "{:6.1f}"),
    ("rmse_legs_mm", "legs", "{:6.1f}"),
    ("rmse_feet_mm", "feet", "{:6.1f}"),
    ("knee_rmse_deg", "knee deg", "{:8.1f}"),
    ("hip_rmse_deg", "hip deg", "{:7.1f}"),
    ("hip_geom_rmse_deg", "hip geo", "{:7.1f}"),
    ("elbow_rmse_deg", "elbow deg", "{:9.1f}"),
    ("length_sd_mm", "len SD mm", "{:9.1f}"),
    ("shank_sd_mm", "shank SD", "{:8.1f}"),
    ("p99_mm", "p99 mm", "{:7.1f}"),
    ("max_mm", "max mm", "{:7.1f}"),
    ("lag_ms", "lag ms", "{:7.1f}"),
    ("jerk_m2_s6", "jerk m2/s6", "{:10.3g}"),
)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "evaluate",
        help="compare the UKF with raw, Kinect SDK (Holt), One Euro and Butterworth on simulated tests",
        description=__doc__.split("\n\n")[0].split(": ", 1)[1],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument(
        "--exercise",
        nargs="+",
        choices=exercise_choices(),
        default=None,
        help=f"exercises (default, simulated: {' '.join(EXERCISES)}; with --recordings: exactly one)",
    )
    p.add_argument("--seeds", nargs="+", type=int, default=[1, 2, 3], help="simulation seeds")
    p.add_argument("--seconds", type=float, default=30.0, help="length of each recording (s)")
    p.add_argument("--faults", action="store_true", help="simulate with the heavy faults on")
    p.add_argument(
        "--fps",
        nargs="+",
        type=float,
        metavar="HZ",
        help="also keep the same simulated recordings at these input rates (each must divide 30: "
        "every 2nd frame for 15, every 6th for 5), scored against the same truth; results per "
        "exercise and rate",
    )
    p.add_argument(
        "--filterpy",
        action="store_true",
        help="also run the same UKF through stock filterpy (method ukf_filterpy; slow)",
    )
    p.add_argument(
        "--full",
        action="store_true",
        help="also run the same UKF with full-state sigma points (method ukf_full, the batched engine "
        "the structured default is checked against)",
    )
    p.add_argument(
        "--ukf-velocity-scale",
        nargs="+",
        type=float,
        default=[],
        metavar="K",
        help="also run the UKF with every (angular) velocity variance of the paper's profile "
        "multiplied by K (methods ukf_velx<K>; a suggestion, not the default)",
    )
    p.add_argument(
        "--ablation",
        action="store_true",
        help="also run the UKF without its innovation gate (ukf_nogate) and without its anatomical "
        "limits (ukf_nolimits), and check the robustness figures",
    )
    p.add_argument(
        "--smooth",
        action="store_true",
        help="also run the UKF followed by the RTS smoother (method ukf_smooth; offline, not causal; "
        "docs/smoother.md), in the simulated tables and with --uiprmd",
    )
    p.add_argument(
        "--recordings",
        nargs="+",
        type=Path,
        metavar="PATH",
        help="real recordings (files or folders, searched recursively): a truth-free report "
        "with the one --exercise profile given",
    )
    p.add_argument(
        "--uiprmd",
        type=Path,
        metavar="DIR",
        help="UI-PRMD's 'Segmented Movements' folder (or its parent): knee and hip flexion of the raw "
        "Kinect and the filter against Vicon, per movement (profile per movement unless --exercise)",
    )
    p.add_argument(
        "--profiles-file",
        type=Path,
        metavar="YAML",
        default=None,
        help="take the UKF's profiles from this file (e.g. one written by kinect-ukf tune) instead of "
        "config/profiles.yaml: in the simulated tables, with --recordings and with --uiprmd",
    )
    p.add_argument(
        "--jobs",
        type=_jobs,
        default=1,
        metavar="N",
        help="with --recordings or --uiprmd: recordings (takes) filtered at once, each in its own process",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    p.add_argument("--plot", metavar="FILE", help="write a bar-chart summary (PNG/PDF/SVG)")
    p.set_defaults(func=run)


def evaluate(
    exercises,
    seeds,
    seconds,
    faults=False,
    filterpy=False,
    progress=None,
    velocity_scales=(),
    ablation=False,
    full=False,
    fps=None,
    smooth=False,
    profiles_file=None,
) -> dict:
    """``{exercise: {method: averaged metrics}}`` over ``seeds``; with ``fps`` (rates in Hz),
    ``{"<exercise> @<fps> Hz": ...}`` for every exercise and rate (``simulate.at_rate``); the UKF's
    profiles from ``profiles_file`` where given, else config/profiles.yaml."""
    from ..evaluation.compare import ABLATIONS, METHODS, SMOOTHED, average, evaluate_simulation
    from ..evaluation.corruption import CorruptionConfig
    from ..evaluation.simulate import at_rate, simulate

    cfg = CorruptionConfig.faults() if faults else CorruptionConfig.default()
    methods = (
        METHODS
        + (("ukf_full",) if full else ())
        + (("ukf_filterpy",) if filterpy else ())
        + (ABLATIONS if ablation else ())
        + (SMOOTHED if smooth else ())
    )
    rates = list(fps) if fps else [None]
    out = {}
    for ex in exercises:
        runs = {rate: [] for rate in rates}
        for seed in seeds:
            sim = simulate(ex, seconds, seed, cfg)
            for rate in rates:
                runs[rate].append(
                    evaluate_simulation(
                        sim if rate is None else at_rate(sim, rate),
                        methods,
                        velocity_scales=velocity_scales,
                        profiles_file=profiles_file,
                    )
                )
            if progress:
                progress(ex, seed)
        for rate in rates:
            out[ex if rate is None else rate_key(ex, rate)] = average(runs[rate])
    return out


def rate_key(exercise: str, fps: float) -> str:
    """The results key of an exercise kept at ``fps`` (``evaluate(..., fps=...)``)."""
    return f"{exercise} @{fps:g} Hz"


def checks(results: dict, faults: bool = False) -> list[tuple[str, bool, str]]:
    """The issue's acceptance statements, each with pass/fail and the numbers."""
    rows = []
    for ex, r in results.items():
        u = r["ukf"]
        for m in ("raw", "holt", "one_euro"):
            rows.append(
                (
                    f"{ex}: ukf RMSE < {m}",
                    u["rmse_mm"] < r[m]["rmse_mm"],
                    f"{u['rmse_mm']:.1f} vs {r[m]['rmse_mm']:.1f} mm",
                )
            )
            rows.append(
                (
                    f"{ex}: ukf length SD < {m}",
                    u["length_sd_mm"] < r[m]["length_sd_mm"],
                    f"{u['length_sd_mm']:.2f} vs {r[m]['length_sd_mm']:.2f} mm",
                )
            )
        ratio = u["length_sd_mm"] / r["raw"]["length_sd_mm"]
        rows.append((f"{ex}: ukf length SD <= 10% of raw", ratio <= 0.10, f"{100 * ratio:.1f} %"))
        rows.append(
            (f"{ex}: ukf knee flexion RMSE <= 5 deg", u["knee_rmse_deg"] <= 5.0, f"{u['knee_rmse_deg']:.1f} deg")
        )
        rows.append((f"{ex}: ukf hip flexion RMSE <= 5 deg", u["hip_rmse_deg"] <= 5.0, f"{u['hip_rmse_deg']:.1f} deg"))
        rows.append(
            (
                f"{ex}: ukf lag <= one_euro lag",
                u["lag_ms"] <= r["one_euro"]["lag_ms"],
                f"{u['lag_ms']:.1f} vs {r['one_euro']['lag_ms']:.1f} ms",
            )
        )
        rows.append(
            (
                f"{ex}: no ukf frame outside the anatomical ranges",
                u["out_of_range_frames"] == 0,
                f"{u['out_of_range_frames']:g} frames",
            )
        )
        if "ukf_smooth" in r:
            s = r["ukf_smooth"]
            rows.append(
                (
                    f"{ex}: ukf_smooth RMSE <= 0.8x ukf",
                    s["rmse_mm"] <= 0.8 * u["rmse_mm"],
                    f"{s['rmse_mm']:.1f} vs {u['rmse_mm']:.1f} mm ({s['rmse_mm'] / u['rmse_mm']:.2f}x)",
                )
            )
            for k, name in (("knee_rmse_deg", "knee"), ("hip_rmse_deg", "hip")):
                rows.append(
                    (f"{ex}: ukf_smooth {name} flexion RMSE <= 3 deg", s[k] <= 3.0, f"{s[k]:.1f} deg (ukf {u[k]:.1f})")
                )
            frame_ms = 1000.0 / 30.0
            rows.append(
                (
                    f"{ex}: ukf_smooth lag 0 +- 1 frame",
                    abs(s["lag_ms"]) <= frame_ms,
                    f"{s['lag_ms']:.1f} ms (ukf {u['lag_ms']:.1f})",
                )
            )
            rows.append(
                (
                    f"{ex}: ukf_smooth length SD <= ukf",
                    s["length_sd_mm"] <= u["length_sd_mm"],
                    f"{s['length_sd_mm']:.2f} vs {u['length_sd_mm']:.2f} mm",
                )
            )
            rows.append(
                (
                    f"{ex}: no ukf_smooth frame outside the anatomical ranges",
                    s["out_of_range_frames"] == 0,
                    f"{s['out_of_range_frames']:g} frames",
                )
            )
        if ex.endswith(" @15 Hz") and ex.replace("@15 Hz", "@30 Hz") in results:
            full = results[ex.replace("@15 Hz", "@30 Hz")]["ukf"]["rmse_mm"]
            rows.append(
                (
                    f"{ex}: ukf RMSE within 15% of its own at 30 Hz",
                    u["rmse_mm"] <= 1.15 * full,
                    f"{u['rmse_mm']:.1f} vs {full:.1f} mm ({100 * (u['rmse_mm'] / full - 1):+.0f} %)",
                )
            )
        if faults:
            if "recovery_recovered_fraction" in u:
                frac = u["recovery_recovered_fraction"]
                rows.append(
                    (
                        f"{ex}: back within 2x the clean error within 1 s after a fault",
                        frac >= 1.0,
                        f"{100 * frac:.0f}% of {u['recovery_episodes']:g} episodes, median "
                        f"{u['recovery_median_recovery_ms']:.0f} ms (raw: "
                        f"{100 * r['raw'].get('recovery_recovered_fraction', float('nan')):.0f}%)",
                    )
                )
            if "ukf_nogate" in r:
                g, n = u["p99_mm"], r["ukf_nogate"]["p99_mm"]
                rows.append(
                    (
                        f"{ex}: gating cuts p99 error by >= 50%",
                        g <= 0.5 * n,
                        f"{g:.1f} vs {n:.1f} mm ungated ({100 * (1 - g / n):.0f}% lower)",
                    )
                )
                if "recovery_fault_window_p99_mm" in u:
                    g, n = u["recovery_fault_window_p99_mm"], r["ukf_nogate"]["recovery_fault_window_p99_mm"]
                    rows.append(
                        (
                            f"{ex}: gating cuts p99 error by >= 50% in the fault windows",
                            g <= 0.5 * n,
                            f"{g:.1f} vs {n:.1f} mm ungated ({100 * (1 - g / n):.0f}% lower; frames in a "
                            f"jump or swap or within 1 s after)",
                        )
                    )
        else:
            rows.append(
                (
                    f"{ex}: gate rejects <= 1% of joint observations",
                    u["gated_fraction"] <= 0.01,
                    f"{100 * u['gated_fraction']:.2f} %",
                )
            )
            if "ukf_nolimits" in r:
                a, b = u["rmse_mm"], r["ukf_nolimits"]["rmse_mm"]
                rows.append((f"{ex}: limits cost <= 5% RMSE", a <= 1.05 * b, f"{a:.1f} vs {b:.1f} mm without"))
    return rows


def format_table(results: dict, faults: bool = False) -> str:
    lines = []
    head = f"{'method':<15}" + " ".join(h.rjust(len(f.format(0.0))) for _, h, f in TABLE)
    for ex, r in results.items():
        lines.append(f"== {ex}")
        lines.append(head)
        for method, v in r.items():
            if method == "truth":
                continue
            lines.append(f"{method:<15}" + " ".join(f.format(v[k]) for k, _, f in TABLE))
        lines.append(f"{'(truth)':<15}" + " " * (len(head) - 15 - 11) + f"{r['truth']['jerk_m2_s6']:10.3g}")
        lines.append("")
    lines.append(
        "knee/hip deg: the UKF's DOF outputs vs the true DOFs; other methods: vector geometry on "
        "positions vs the same on the truth. hip geo: sagittal hip angle by vector geometry for all."
    )
    lines.append("")
    lines.append("checks (method ukf = the paper's profile):")
    for name, ok, numbers in checks(results, faults):
        lines.append(f"  {'PASS' if ok else 'FAIL'}  {name}: {numbers}")
    return "\n".join(lines)


def plot(results: dict, path: str) -> None:
    """Grouped bars of RMSE, link-length SD, knee/hip angle RMSE and lag per exercise."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    panels = (
        ("rmse_mm", "position RMSE (mm)"),
        ("length_sd_mm", "link-length SD (mm)"),
        ("angle_rmse_deg", "knee+hip flexion RMSE (deg)"),
        ("lag_ms", "lag (ms)"),
    )
    exercises = list(results)
    methods = [m for m in results[exercises[0]] if m != "truth"]
    fig, axes = plt.subplots(2, 2, figsize=(11, 7))
    width = 0.8 / len(methods)
    for ax, (key, title) in zip(axes.ravel(), panels):
        for k, m in enumerate(methods):
            vals = [results[ex][m][key] for ex in exercises]
            ax.bar(np.arange(len(exercises)) + k * width, vals, width, label=m)
        ax.set_xticks(np.arange(len(exercises)) + 0.4 - width / 2, exercises)
        ax.set_title(title)
        if key == "length_sd_mm":
            ax.set_yscale("log")
    axes[0, 0].legend(fontsize=8)
    fig.suptitle("kinect-ukf evaluate: simulated Kinect v2 recordings (first second skipped)")
    fig.tight_layout()
    from ..io.atomic import atomic_path

    fmt = path.rsplit(".", 1)[-1].lower() if "." in path else "png"
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, format=fmt)
    finally:
        plt.close(fig)


#: Columns of the per-recording table of ``--recordings``: (key, header, format).
REAL_TABLE = (
    ("frames", "frames", "{:6d}"),
    ("length_sd_raw_mm", "lenSD raw", "{:9.1f}"),
    ("length_sd_mm", "lenSD ukf", "{:9.2f}"),
    ("dist_median_mm", "dist med", "{:8.1f}"),
    ("dist_p90_mm", "dist p90", "{:8.1f}"),
    ("dist_max_mm", "dist max", "{:8.0f}"),
    ("longest_far_s", "far>15cm s", "{:10.2f}"),
    ("gated_fraction", "gated %", "{:7.2%}"),
    ("nis_per_dof_lower", "NIS/dof lo", "{:10.2f}"),
    ("nis_per_dof_upper", "NIS/dof up", "{:10.2f}"),
    ("restarts_lower", "restarts lo", "{:11d}"),
    ("restarts_upper", "restarts up", "{:11d}"),
)


def evaluate_recording(path: Path, profile, lost_after_s: float = 0.5) -> dict:
    """Read, filter (both chains in this process) and report one real recording
    (:func:`kinect_ukf_ros.evaluation.real.recording_report`); raises UserError for bad input."""
    from ..config import load_limits
    from ..core.errors import UserError
    from ..core.pipeline import filter_recording
    from ..evaluation.real import filtered_positions, recording_report
    from ..io import read_recording

    recording = read_recording(path)
    times_s, positions_m, states = recording.main_participant(lost_after_s=lost_after_s)
    if not (states > 0).any():
        raise UserError(f"{path}: nobody is in view in any frame")
    result = filter_recording(times_s, positions_m, states, profile, parallel=False, limits=load_limits())
    if not len(result.table):
        raise UserError(f"{path}: the filter gave no output (the spine base is never tracked)")
    rep = recording_report(
        times_s,
        positions_m,
        states,
        result.table[:, 0],
        filtered_positions(result.columns, result.table),
        {"lower": result.lower, "upper": result.upper},
    )
    rep["duration_s"] = recording.duration_s
    return rep


def _recording_job(path: Path, profile) -> tuple[bool, object]:
    """Pool worker: ``(True, report)`` or ``(False, one-line error)``."""
    from ..core.errors import UserError

    try:
        return True, evaluate_recording(path, profile)
    except UserError as exc:
        return False, str(exc)
    except Exception as exc:  # a bug: still one line, and the other recordings go on
        return False, f"{path}: internal error: {type(exc).__name__}: {' '.join(str(exc).split())}"


def _labels(files: list[Path]) -> list[str]:
    """Each file's path from the folder all of them share (so KIMORE's person and exercise folders show)."""
    import os

    if len(files) == 1:
        return [files[0].name]
    base = os.path.commonpath([str(f.resolve().parent) for f in files])
    return [os.path.relpath(f.resolve(), base) for f in files]


def evaluate_recordings(paths, profile, jobs: int = 1, progress=None) -> tuple[dict, list[str]]:
    """``({label: report}, [errors])`` over every recording under ``paths`` (in the order found)."""
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    from ..config import load_profile
    from ..io import find_recordings

    profile = load_profile(profile)
    files = find_recordings(paths)
    label = dict(zip(files, _labels(files)))
    reports, errors = {}, []

    def take(path, outcome):
        ok, value = outcome
        if ok:
            reports[label[path]] = value
        else:
            errors.append(value)
        if progress:
            progress(path, ok)

    if jobs <= 1 or len(files) == 1:
        for f in files:
            take(f, _recording_job(f, profile))
    else:
        with ProcessPoolExecutor(max_workers=min(jobs, len(files)), mp_context=get_context("spawn")) as pool:
            futures = [pool.submit(_recording_job, f, profile) for f in files]
            for f, fut in zip(files, futures):
                take(f, fut.result())
    return reports, errors


def format_real(reports: dict, summary: dict, checks_rows) -> str:
    from ..evaluation.real import FAR_M

    width = max([len("recording")] + [len(k) for k in reports])
    head = f"{'recording':<{width}} " + " ".join(h for _, h, _ in REAL_TABLE)
    lines = [head]
    for name, r in reports.items():
        cells = []
        for key, h, f in REAL_TABLE:
            v = r[key]
            cells.append((f.format(v) if v == v else "nan").rjust(len(h)))
        lines.append(f"{name:<{width}} " + " ".join(cells))
    lines.append("")
    lines.append(
        f"over {summary['recordings']} recordings ({summary['frames']} frames scored): "
        f"link-length SD median raw {summary['length_sd_raw_mm']:.1f} -> {summary['length_sd_mm']:.2f} mm; "
        f"distance to tracked raw joints: median of medians {summary['dist_median_mm']:.1f} mm, "
        f"median p90 {summary['dist_p90_mm']:.1f} mm (worst {summary['worst_dist_p90_mm']:.1f}), "
        f"max {summary['dist_max_mm']:.0f} mm; longest run > {100 * FAR_M:g} cm {summary['longest_far_s']:.2f} s; "
        f"gated {summary['gated_fraction']:.2%} (median); NIS/dof median lower "
        f"{summary['nis_per_dof_lower']:.2f}, upper {summary['nis_per_dof_upper']:.2f}; restarts "
        f"lower {summary['restarts_lower']:.0f}, upper {summary['restarts_upper']:.0f}"
    )
    worst = max(reports.items(), key=lambda kv: kv[1]["longest_far_s"])
    if worst[1]["longest_far_s"] > 0:
        lines.append(
            f"longest run > {100 * FAR_M:g} cm: {worst[0]}, {worst[1]['longest_far_joint']} from "
            f"{worst[1]['longest_far_at_s']:.2f} s for {worst[1]['longest_far_s']:.2f} s"
        )
    lines.append("")
    lines.append("targets (issue 12, healthy KIMORE squats with 30SCS):")
    for name, ok, numbers in checks_rows:
        lines.append(f"  {'PASS' if ok else 'FAIL'}  {name}: {numbers}")
    return "\n".join(lines)


def run_recordings(args) -> int:
    from ..core.errors import UserError
    from ..evaluation.real import SKIP_S, checks, summarise

    if args.exercise_default or len(args.exercise) != 1:
        raise UserError("--recordings: give exactly one --exercise (the profile a user would pick)")
    if getattr(args, "smooth", False):
        raise UserError(
            "--smooth: not with --recordings (its report judges the causal filter's NIS and restarts); "
            "use it with the simulated tables or --uiprmd"
        )
    start = time.perf_counter()

    def progress(path, ok):
        if not args.json:
            print(f"  {path}: {'done' if ok else 'FAILED'}", file=sys.stderr)

    from .filter_cmd import site_profile

    profile = site_profile(args.exercise[0], args.profiles_file)
    reports, errors = evaluate_recordings(args.recordings, profile, args.jobs, progress)
    for line in errors:
        print(f"kinect-ukf: error: {line}", file=sys.stderr)
    if not reports:
        raise UserError("no recording could be evaluated")
    summary = summarise(list(reports.values()))
    rows = checks(reports, summary)
    if args.json:
        from ..io.json_safe import json_safe

        print(
            json.dumps(
                json_safe(
                    {
                        "exercise": args.exercise[0],
                        "recordings": reports,
                        "summary": summary,
                        "checks": [{"target": n, "met": ok, "figures": f} for n, ok, f in rows],
                        "errors": errors,
                    }
                ),
                allow_nan=False,
            )
        )
    else:
        print(
            f"profile {args.exercise[0]}; {len(reports)} recordings"
            + (f" ({len(errors)} could not be read)" if errors else "")
            + f"; figures skip the first {SKIP_S:g} s of output; {time.perf_counter() - start:.0f} s "
            f"with {args.jobs} job(s)"
        )
        print(format_real(reports, summary, rows))
    return 1 if errors else 0


#: UI-PRMD movements: name, and the profile a user would pick. Squats and sit-to-stand: the chair
#: stand's (30SCS). Hurdle step and straight-leg raise start and stay standing, one leg lifted
#: high and fast: the step test's (2MS: standing start, loose leg angles), not 30SCS (seated start)
#: nor US (a still leg). Movements not named here get 2MS.
UIPRMD_MOVEMENTS = {
    "m01": ("deep squat", "30SCS"),
    "m02": ("hurdle step", "2MS"),
    "m05": ("sit to stand", "30SCS"),
    "m06": ("straight-leg raise", "2MS"),
}


def uiprmd_takes(folder: Path) -> list[tuple[str, str, list[Path], list[Path]]]:
    """``[(movement, subject, kinect position files, vicon angle files)]`` of a UI-PRMD folder."""
    from ..core.errors import UserError

    folder = Path(folder)
    root = folder if (folder / "Kinect").is_dir() else folder / "Segmented Movements"
    kin, vic = root / "Kinect" / "Positions", root / "Vicon" / "Angles"
    if not kin.is_dir() or not vic.is_dir():
        raise UserError(
            f"{folder}: not a UI-PRMD 'Segmented Movements' folder (no Kinect/Positions and "
            "Vicon/Angles in it or in 'Segmented Movements' under it)"
        )
    groups: dict[tuple[str, str], list[Path]] = {}
    for p in sorted(kin.glob("m*_s*_e*_positions.txt*")):
        m, subj, _ = p.name.split("_", 2)
        groups.setdefault((m, subj), []).append(p)
    if not groups:
        raise UserError(f"{kin}: no episodes (mMM_sSS_eEE_positions.txt[.gz])")
    takes = []
    for (m, subj), files in sorted(groups.items()):
        vicon = []
        for f in files:
            stem = f.name.split("_positions")[0]
            cands = [vic / f"{stem}_angles.txt.gz", vic / f"{stem}_angles.txt"]
            found = [c for c in cands if c.is_file()]
            if not found:
                raise UserError(f"{f}: no Vicon episode {cands[0]} to compare it with")
            vicon.append(found[0])
        takes.append((m, subj, files, vicon))
    return takes


def evaluate_uiprmd_take(kinect_files, vicon_files, profile, smooth: bool = False) -> list[dict]:
    """Filter one subject's episodes of a movement back to back and compare each with Vicon
    (``smooth``: the RTS-smoothed filter too, method ``ukf_smooth``)."""
    from ..config import load_limits
    from ..core.pipeline import filter_recording
    from ..evaluation.metrics import geometric_angles_rad
    from ..evaluation.optical import compare_take
    from ..io.uiprmd import VICON_RATE_HZ, read_episodes, read_vicon_angles

    recording, starts = read_episodes(kinect_files)
    times_s, positions_m, states = recording.main_participant()
    geo = geometric_angles_rad(positions_m)
    names = [f"{a}_{s}_flexion" for a in ("knee", "hip") for s in ("left", "right")]
    methods = {"raw": {n: np.degrees(geo[n]) for n in names}}
    for method in ("ukf", "ukf_smooth") if smooth else ("ukf",):
        result = filter_recording(
            times_s, positions_m, states, profile, parallel=False, limits=load_limits(), smooth=method == "ukf_smooth"
        )
        rows = np.clip(np.searchsorted(result.table[:, 0], times_s), 0, len(result.table) - 1)
        found = np.abs(result.table[rows, 0] - times_s) < 1e-9
        methods[method] = {n: np.where(found, np.degrees(result.column(n)[rows]), np.nan) for n in names}
    return compare_take(methods, [read_vicon_angles(v) for v in vicon_files], starts, vicon_hz=VICON_RATE_HZ)


def _uiprmd_job(m, subj, kinect_files, vicon_files, profile, smooth=False):
    from ..core.errors import UserError

    try:
        return True, evaluate_uiprmd_take(kinect_files, vicon_files, profile, smooth)
    except UserError as exc:
        return False, str(exc)
    except Exception as exc:  # a bug: one line, the other takes go on
        return False, f"{kinect_files[0]}: internal error: {type(exc).__name__}: {' '.join(str(exc).split())}"


def evaluate_uiprmd(
    folder, exercise=None, jobs: int = 1, progress=None, profiles_file=None, smooth: bool = False
) -> tuple[dict, list[str]]:
    """``({movement: {"name", "profile", "subjects": {subject: [episode rows]}, "summary"}}, [errors])``."""
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    from ..config import load_profiles
    from ..core.profiles import get_profile
    from ..evaluation.optical import summarise_movement

    takes = uiprmd_takes(folder)
    table = load_profiles(profiles_file)
    profile_of = {m: exercise or UIPRMD_MOVEMENTS.get(m, ("", "2MS"))[1] for m, _, _, _ in takes}
    resolved = {name: get_profile(name, table) for name in set(profile_of.values())}
    args = [(m, subj, k, v, resolved[profile_of[m]], smooth) for m, subj, k, v in takes]
    if jobs <= 1:
        outcomes = []
        for a in args:
            outcomes.append(_uiprmd_job(*a))
            if progress:
                progress(a[0], a[1], outcomes[-1][0])
    else:
        with ProcessPoolExecutor(max_workers=min(jobs, len(args)), mp_context=get_context("spawn")) as pool:
            futures = [pool.submit(_uiprmd_job, *a) for a in args]
            outcomes = []
            for a, f in zip(args, futures):
                outcomes.append(f.result())
                if progress:
                    progress(a[0], a[1], outcomes[-1][0])
    out: dict = {}
    errors = []
    for (m, subj, _, _, prof, _), (ok, value) in zip(args, outcomes):
        prof = prof.name
        entry = out.setdefault(m, {"name": UIPRMD_MOVEMENTS.get(m, (m, ""))[0], "profile": prof, "subjects": {}})
        if ok:
            entry["subjects"][subj] = value
        else:
            errors.append(value)
    for entry in out.values():
        episodes = [e for rows in entry["subjects"].values() for e in rows]
        entry["summary"] = (
            summarise_movement(episodes, ("raw", "ukf") + (("ukf_smooth",) if smooth else ())) if episodes else {}
        )
    return out, errors


def uiprmd_checks(results: dict) -> list[tuple[str, bool, str]]:
    """The issue's targets per movement: filtered knee RMSE no worse than raw, knee jerk <= 0.5x raw,
    no gross error where raw has none."""
    rows = []
    for m, entry in results.items():
        s = entry["summary"]
        if not s:
            continue
        u, r = s["ukf"]["knee"], s["raw"]["knee"]
        name = entry["name"] or m
        rows.append(
            (
                f"{name}: ukf knee RMSE <= raw",
                u["rmse_deg"] <= r["rmse_deg"],
                f"{u['rmse_deg']:.1f} vs {r['rmse_deg']:.1f} deg",
            )
        )
        rows.append((f"{name}: ukf knee jerk <= 0.5x raw", u["jerk_ratio"] <= 0.5, f"{u['jerk_ratio']:.2f}x"))
        rows.append(
            (
                f"{name}: no ukf gross knee error where raw has none",
                u["gross_where_raw_has_none"] == 0,
                f"{u['gross_where_raw_has_none']} of {s['episodes']} episodes (raw has {r['gross_episodes']})",
            )
        )
        if "ukf_smooth" in s:
            for angle in ("knee", "hip"):
                a, b = s["ukf_smooth"][angle], s["ukf"][angle]
                rows.append(
                    (
                        f"{name}: ukf_smooth {angle} RMSE <= ukf",
                        a["rmse_deg"] <= b["rmse_deg"],
                        f"{a['rmse_deg']:.2f} vs {b['rmse_deg']:.2f} deg (offset-free "
                        f"{a['rmse_offset_free_deg']:.2f} vs {b['rmse_offset_free_deg']:.2f})",
                    )
                )
    return rows


def format_uiprmd(results: dict) -> str:
    lines = []
    head = (
        f"{'movement':<20} {'profile':<7} {'angle':<5} {'method':<10} {'RMSE':>6} {'RMSE-off':>8} {'ROM err':>7} "
        f"{'jerk k/s3':>9} {'jerk/raw':>8} {'gross':>5} {'gross!raw':>9}"
    )
    lines.append(head)
    for m, entry in results.items():
        s = entry["summary"]
        if not s:
            continue
        for angle in ("knee", "hip"):
            for method in ("raw", "ukf", "ukf_smooth"):
                if method not in s:
                    continue
                a = s[method][angle]
                lines.append(
                    f"{(m + ' ' + entry['name']):<20} {entry['profile']:<7} {angle:<5} {method:<10} "
                    f"{a['rmse_deg']:6.1f} {a['rmse_offset_free_deg']:8.1f} {a['rom_error_deg']:7.1f} "
                    f"{a['jerk_deg_s3'] / 1000:9.0f} {a['jerk_ratio']:8.2f} {a['gross_episodes']:5d} "
                    f"{a['gross_where_raw_has_none']:9d}"
                )
        lines.append(
            f"{'':<20} {s['episodes']} episodes; Vicon knee jerk {s['vicon_knee_jerk_deg_s3'] / 1000:.0f} "
            f"k deg/s3; alignment r median {s['alignment_r_median']:.3f}"
        )
    lines.append("")
    lines.append(
        "medians over episodes (deg; jerk in thousand deg/s^3); raw = Kinect geometry (knee: hip-knee-ankle; "
        "hip: thigh against spine_base->spine_mid), ukf = the filter's knee/hip flexion DOF; Vicon = "
        "Plug-in Gait (hip: thigh against pelvis)"
    )
    lines.append("")
    lines.append("targets (issue 12):")
    for name, ok, numbers in uiprmd_checks(results):
        lines.append(f"  {'PASS' if ok else 'FAIL'}  {name}: {numbers}")
    return "\n".join(lines)


def run_uiprmd(args) -> int:
    from ..core.errors import UserError

    if not args.exercise_default and len(args.exercise) != 1:
        raise UserError("--uiprmd: give at most one --exercise (by default each movement has its profile)")
    start = time.perf_counter()

    def progress(m, subj, ok):
        if not args.json:
            print(f"  {m} {subj}: {'done' if ok else 'FAILED'}", file=sys.stderr)

    results, errors = evaluate_uiprmd(
        args.uiprmd,
        None if args.exercise_default else args.exercise[0],
        args.jobs,
        progress,
        profiles_file=args.profiles_file,
        smooth=args.smooth,
    )
    for line in errors:
        print(f"kinect-ukf: error: {line}", file=sys.stderr)
    if args.json:
        from ..io.json_safe import json_safe

        print(
            json.dumps(
                json_safe(
                    {
                        "movements": results,
                        "errors": errors,
                        "checks": [{"target": n, "met": ok, "figures": f} for n, ok, f in uiprmd_checks(results)],
                    }
                ),
                allow_nan=False,
            )
        )
    else:
        print(
            f"UI-PRMD {args.uiprmd}: {sum(len(e['subjects']) for e in results.values())} takes"
            f"{f' ({len(errors)} failed)' if errors else ''}; each subject's episodes of a movement filtered "
            f"back to back; the take's first second left out; {time.perf_counter() - start:.0f} s with "
            f"{args.jobs} job(s)"
        )
        print(format_uiprmd(results))
    return 1 if errors else 0


def run(args) -> int:
    from ..core.errors import UserError

    args.exercise_default = args.exercise is None
    if args.recordings and args.uiprmd:
        raise UserError("--recordings and --uiprmd: one at a time")
    if args.recordings:
        return run_recordings(args)
    if args.uiprmd:
        return run_uiprmd(args)
    if args.exercise_default:
        args.exercise = list(EXERCISES)
    unknown = [e for e in args.exercise if e not in EXERCISES]
    if unknown:
        raise UserError(
            f"--exercise {unknown[0]}: the simulator knows only {', '.join(EXERCISES)} "
            "(a site profile can be evaluated on real recordings with --recordings)"
        )
    if not 3.0 <= args.seconds <= 3600:
        raise UserError(
            f"--seconds {args.seconds}: need at least 3 s (1 s calibration, then the test) and at most 3600 s"
        )
    if args.plot:
        from ..io.paths import output_file

        output_file(args.plot)

    def progress(ex, seed):
        if not args.json:
            print(f"  {ex} seed {seed} done", file=sys.stderr)

    if args.profiles_file is not None:
        from ..config import load_profile

        for ex in args.exercise:
            load_profile(ex, args.profiles_file)  # a bad file or a missing exercise: one line, before any work
    if args.fps:
        from ..evaluation.simulate import frames_per_kept_frame

        for rate in args.fps:
            frames_per_kept_frame(rate)  # a rate that does not divide 30: one line, before any work
    results = evaluate(
        args.exercise,
        args.seeds,
        args.seconds,
        args.faults,
        args.filterpy,
        progress,
        args.ukf_velocity_scale,
        ablation=args.ablation,
        full=args.full,
        fps=args.fps,
        smooth=args.smooth,
        profiles_file=args.profiles_file,
    )
    if args.json:
        from ..io.json_safe import json_safe

        print(json.dumps(json_safe(results), allow_nan=False))
    else:
        from ..config import load_profile

        units = getattr(load_profile(args.exercise[0], args.profiles_file), "velocity_units", None)
        source = "config/profiles.yaml" if args.profiles_file is None else str(args.profiles_file)
        print(
            f"ukf: {'the paper' if args.profiles_file is None else 'the file'}'s profile of each exercise ({source}"
            f"{', velocity variances read ' + units.replace('_', ' ') if units else ''})"
        )
        print(
            f"exercises {' '.join(args.exercise)}; seeds {' '.join(map(str, args.seeds))}; "
            f"{args.seconds:g} s each; {'heavy faults' if args.faults else 'default Kinect corruption'}; "
            "metrics skip the first 30 frames (1 s calibration) for every method; means over seeds"
        )
        print(format_table(results, faults=args.faults))
    if args.plot:
        plot(results, args.plot)
    return 0
