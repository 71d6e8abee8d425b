#!/usr/bin/env python3
"""Where the filtered knee's jerk comes from, on UI-PRMD (Kinect v2 against Vicon).

Filters each subject's episodes of a movement back to back with the lower chain only (the knee
flexion is the lower chain's), as ``kinect-ukf evaluate --uiprmd`` does, and prints per movement:

* the medians ``evaluate --uiprmd`` gives for the knee (RMSE against Vicon, jerk over raw's, gross
  episodes where raw has none), for each variant asked for (``--variant``, below);
* with ``--attribute``: where the filtered knee's jerk lies, as shares of the sum over the compared
  frames of the squared third difference (the jerk figure is its root mean): frames whose third
  difference spans a frame where the filter did something other than a plain update to that leg
  (its hip, knee or ankle gated, a joint down-weighted for its link lengths, a swap undone, an
  angle or speed clipped, an iterated update, a length re-calibration, a re-anchor), and the
  "plain" rest; and the same shares for raw's jerk, for comparison;
* with ``--sides``: per take and side, the raw knee's range and the raw and filtered knee jerk (the
  standing leg of a hurdle step or leg raise is the side with the small range);
* with ``--bias``: how far the update's predicted observation (the unscented mean of the joint
  positions over the prior) lies from the joint positions of the prior mean, per joint;
* with ``--frames N``: the N frames with the largest filtered third difference of one take
  (``--take m02 s01``), with the prior and posterior knee angle and velocity and their SDs.

Variants (``--variant NAME``, several allowed; ``base`` = the filter as shipped):
``nogate`` (innovation gate off: gate_chi2 infinite), ``nohinge`` (no hinge-jump screen),
``nolength`` (no link-length screen), ``noiterate`` (one-step updates only), ``nolimits`` (no
anatomical clip, speed bound or re-anchor), ``nospeed`` (no knee speed bound), ``norecal`` (no
length re-calibration), ``qK`` (every leg DOF's angular-velocity variance of the profile times K,
e.g. ``q0.1``; a diagnosis of Q, not a profile), ``kneeqK``, ``hipqK``, ``ankleqK`` (that DOF's
only), ``nofoot`` (the feet left out of the observations), ``footrK`` (the feet's R multiplier K, 10 in
the shipped profiles).

    python scripts/knee_jerk.py ../shared/data/uiprmd-dev --movements m02 m06 --attribute
    python scripts/knee_jerk.py ../shared/data/uiprmd-dev --variant base nogate noiterate q0.1 q0.01
    python scripts/knee_jerk.py ../shared/data/uiprmd-dev --take m02 s01 --frames 10

docs/evaluation.md ("Why the filtered knee was rougher than raw") has what it measured.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

LEG_GROUPS = ("hip", "knee", "ankle")
EVENTS = ("gated", "downweighted", "swap", "clipped", "iterated", "recalibrated", "reanchored")


def _variant_setup(variant: str, profile):
    """(profile, ChainFilter keyword changes, patches applied for the run) of a variant."""
    from kinect_ukf_ros.core import chain_filter, screening

    kwargs: dict = {}
    patches: list = []
    if variant == "base":
        pass
    elif variant == "nogate":
        profile = dataclasses.replace(profile, gate_chi2=float("inf"))
    elif variant == "nolength":
        profile = dataclasses.replace(profile, gate_length_m=float("inf"))
    elif variant == "nohinge":
        patches.append((screening, "hinge_jumps", lambda zj, zpj, mask, *a, **k: np.zeros(len(mask), bool)))
    elif variant == "nolimits":
        kwargs["limits"] = None
    elif variant == "nospeed":
        patches.append((chain_filter, "HINGE_MAX_SPEED_RAD_S", float("inf")))
    elif variant == "norecal":
        patches.append((chain_filter.ChainFilter, "_recalibrate_lengths", lambda self, *a: None))
    elif variant == "noiterate":
        from kinect_ukf_ros.core.structured_ukf import StructuredUKF, observed_state_idx

        class OneStep(StructuredUKF):
            iterate = property(lambda self: False, lambda self, value: None)

        engines = dict(chain_filter.ENGINES)
        engines["structured"] = lambda chain, x0, P0, repairs: OneStep(x0, P0, observed_state_idx(chain), repairs)
        patches.append((chain_filter, "ENGINES", engines))
    elif variant.startswith("footr"):
        scale = {**profile.joint_variance_scale, "foot": float(variant[5:])}
        profile = dataclasses.replace(profile, joint_variance_scale=scale)
    elif variant == "meanobs":
        from kinect_ukf_ros.core.structured_ukf import StructuredUKF

        orig = StructuredUKF.predict_observation

        def predict_observation(self, R, hx):
            h, zp, S = orig(self, R, hx)
            return h, np.array(h[0]), S

        patches.append((StructuredUKF, "predict_observation", predict_observation))
    elif variant == "nofoot":
        kwargs["drop_joints"] = ("foot_left", "foot_right")
    elif variant.startswith(("q", "kneeq", "ankleq", "hipq")):
        group = variant.split("q")[0]
        k = float(variant[len(group) + 1 :])
        lower = dict(profile.variances["lower"])
        for g in (group,) if group else LEG_GROUPS:
            lower[f"{g}_angular_velocity"] *= k
        profile = dataclasses.replace(profile, variances={**profile.variances, "lower": lower})
    else:
        raise SystemExit(f"unknown variant {variant!r}")
    return profile, kwargs, patches


def run_take(kinect_files, vicon_files, profile, variant: str, detail: bool = False):
    """Filter one take's lower chain with a variant; (episode rows of compare_take, per-frame extras)."""
    from kinect_ukf_ros.config import load_limits
    from kinect_ukf_ros.core.chain_filter import ChainFilter
    from kinect_ukf_ros.core.structured_ukf import StructuredUKF
    from kinect_ukf_ros.evaluation.metrics import geometric_angles_rad
    from kinect_ukf_ros.evaluation.optical import compare_take
    from kinect_ukf_ros.io.uiprmd import VICON_RATE_HZ, read_episodes, read_vicon_angles

    profile, kwargs, patches = _variant_setup(variant, profile)
    bias: list[np.ndarray] = []  # |unscented mean of the observation - kinematics of the prior mean| per joint
    inner_predict_observation = StructuredUKF.predict_observation
    for obj, name, value in patches:
        if obj is StructuredUKF and name == "predict_observation":
            inner_predict_observation = value

    def predict_observation(self, R, hx):
        h, zp, S = inner_predict_observation(self, R, hx)
        if zp.size == 27:  # all nine joints of the lower chain
            bias.append(np.linalg.norm((zp - h[0]).reshape(-1, 3), axis=1))
        return h, zp, S

    patches = [p for p in patches if not (p[0] is StructuredUKF and p[1] == "predict_observation")]
    patches.append((StructuredUKF, "predict_observation", predict_observation))
    saved = [(obj, name, getattr(obj, name)) for obj, name, _ in patches]
    log: list[dict] = []
    if detail:
        orig_predict, orig_update = StructuredUKF.predict, StructuredUKF.update

        def predict(self, fx, Q):
            orig_predict(self, fx, Q)
            log.append({"prior": self.x.copy(), "prior_sd": np.sqrt(np.diagonal(self.P)).copy()})

        def update(self, z, R, hx=None, predicted=None):
            nis = orig_update(self, z, R, hx, predicted)
            log[-1]["post"] = self.x.copy()
            return nis

        patches = patches + [(StructuredUKF, "predict", predict), (StructuredUKF, "update", update)]
        saved = [(obj, name, getattr(obj, name)) for obj, name, _ in patches]
    try:
        for obj, name, value in patches:
            setattr(obj, name, value)
        recording, starts = read_episodes(kinect_files)
        times, pos, states = recording.main_participant()
        if kwargs.get("drop_joints"):
            from kinect_ukf_ros.core.skeleton import JOINT_INDEX

            states = states.copy()
            states[:, [JOINT_INDEX[j] for j in kwargs["drop_joints"]]] = 0
        f = ChainFilter("lower", profile, limits=kwargs.get("limits", load_limits()))
        res = []
        for i in range(len(times)):
            res.extend(f.push(float(times[i]), pos[i], states[i]))
        res.extend(f.flush())
    finally:
        for obj, name, value in saved:
            setattr(obj, name, value)
    chain = f.chain
    geo = geometric_angles_rad(pos)
    index = {r.time_s: i for i, r in enumerate(res)}
    rows = np.array([index.get(float(t), -1) for t in times])
    names = [f"{a}_{s}_flexion" for a in ("knee", "hip") for s in ("left", "right")]
    raw = {n: np.degrees(geo[n]) for n in names}
    ukf = {}
    for n in names:
        k = chain.dof_names.index(n)
        col = np.array([r.angles_rad[k] for r in res])
        ukf[n] = np.where(rows >= 0, np.degrees(col[rows]), np.nan)
    episodes = compare_take(
        {"raw": raw, "ukf": ukf}, [read_vicon_angles(v) for v in vicon_files], starts, vicon_hz=VICON_RATE_HZ
    )
    extras = {"raw": raw, "ukf": ukf, "starts": starts, "events": _events(chain, res, rows)}
    extras["bias"] = (chain.joint_names, np.median(bias[30:], axis=0) if len(bias) > 30 else None)
    if detail:
        extras["log"] = [log[i] if i >= 0 else None for i in rows]
        extras["chain"] = chain
        extras["results"] = [res[i] if i >= 0 else None for i in rows]
    return episodes, extras


def _events(chain, res, rows) -> dict[str, dict[str, np.ndarray]]:
    """Per side, per event kind, a boolean per take frame (see the module docstring)."""
    n = len(rows)
    out = {}
    counters = {
        "downweighted": "downweighted_total",
        "swap": "swaps_total",
        "clipped": "clipped_total",
        "iterated": "iterated_updates",
        "recalibrated": "length_recalibrations",
        "reanchored": "reanchors",
    }
    deltas = {}
    for ev, name in counters.items():
        c = np.array([getattr(r, name) for r in res])
        d = np.diff(np.concatenate([[0], c])) > 0
        deltas[ev] = np.where(rows >= 0, d[np.maximum(rows, 0)], False)
    gm = np.array([r.gated_mask for r in res])
    for side in ("left", "right"):
        bits = sum(1 << chain.joint_names.index(f"{j}_{side}") for j in LEG_GROUPS)
        g = (gm & bits) != 0
        ev = {"gated": np.where(rows >= 0, g[np.maximum(rows, 0)], False)}
        ev.update(deltas)
        out[side] = {k: v[:n] for k, v in ev.items()}
    return out


def attribute(episodes, extras) -> tuple[dict, dict]:
    """Shares of the summed squared third difference (ukf, raw) by the event its span touches."""
    tot = {m: dict.fromkeys((*EVENTS, "plain"), 0.0) for m in ("ukf", "raw")}
    for e in episodes:
        start, length = e["episode_start"], e["episode_frames"]
        for side in ("left", "right"):
            ev = extras["events"][side]
            for method in ("ukf", "raw"):
                x = extras[method][f"knee_{side}_flexion"]
                lo = max(start, 30)
                hi = lo + length
                d3 = np.diff(x[lo:hi], 3) ** 2
                for j, v in enumerate(d3):
                    if not np.isfinite(v):
                        continue
                    span = slice(lo + j, lo + j + 4)
                    for name in EVENTS:
                        if ev[name][span].any():
                            tot[method][name] += v
                            break
                    else:
                        tot[method]["plain"] += v
    return tot["ukf"], tot["raw"]


MOVEMENTS = {
    "m01": ("deep squat", "30SCS"),
    "m02": ("hurdle step", "2MS"),
    "m05": ("sit to stand", "30SCS"),
    "m06": ("straight-leg raise", "2MS"),
}


def _jerk(x: np.ndarray) -> float:
    d3 = np.diff(x, 3) * 27.0  # thousand deg/s^3 at 30 Hz
    return float(np.sqrt(np.nanmean(d3**2)))


def _job(args):
    m, subj, k, v, prof, variant, detail = args
    from kinect_ukf_ros.config import load_profiles
    from kinect_ukf_ros.core.profiles import get_profile

    profile = get_profile(prof, load_profiles())
    episodes, extras = run_take(k, v, profile, variant, detail)
    for e in episodes:  # where each compared episode lies in the take (for attribute)
        e["episode_start"] = int(extras["starts"][e["episode"] - 1] + e["lag_frames"])
        e["episode_frames"] = int(round(e["frames"]))
    shares = attribute(episodes, extras)
    sides = {}
    for side in ("left", "right"):
        r, u = extras["raw"][f"knee_{side}_flexion"][30:], extras["ukf"][f"knee_{side}_flexion"][30:]
        sides[side] = (float(np.nanpercentile(r, 95) - np.nanpercentile(r, 5)), _jerk(r), _jerk(u))
    episodes[0]["sides"] = sides
    episodes[0]["bias"] = extras["bias"]
    keep = {kk: extras[kk] for kk in ("raw", "ukf")} if detail else None
    if detail:
        keep.update(log=extras["log"], results=extras["results"], chain=extras["chain"])
    return m, subj, variant, episodes, shares, keep


def main(argv=None) -> int:
    from kinect_ukf_ros.cli.evaluate_cmd import uiprmd_takes

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("uiprmd", type=Path)
    p.add_argument("--movements", nargs="+", default=list(MOVEMENTS))
    p.add_argument("--variant", nargs="+", default=["base"])
    p.add_argument("--profile", help="one profile for every movement (default: evaluate --uiprmd's choice)")
    p.add_argument("--attribute", action="store_true")
    p.add_argument(
        "--bias", action="store_true", help="the unscented predicted observation's offset from H(prior mean)"
    )
    p.add_argument("--sides", action="store_true", help="per take and side: the raw knee's range and both jerks")
    p.add_argument("--take", nargs=2, metavar=("MOVEMENT", "SUBJECT"))
    p.add_argument("--frames", type=int, default=0)
    p.add_argument("--side", default=None, help="--frames: left or right (default: the side with more jerk)")
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--plot", type=Path, help="write the knee RMSE against jerk/raw of every variant, per movement")
    a = p.parse_args(argv)
    takes = [t for t in uiprmd_takes(a.uiprmd) if t[0] in a.movements]
    if a.take:
        takes = [t for t in takes if (t[0], t[1]) == tuple(a.take)]
    jobs = [
        (m, s, k, v, a.profile or MOVEMENTS[m][1], var, bool(a.frames)) for m, s, k, v in takes for var in a.variant
    ]
    if a.jobs > 1:
        with ProcessPoolExecutor(a.jobs) as pool:
            out = list(pool.map(_job, jobs))
    else:
        out = [_job(j) for j in jobs]
    print(f"{'movement':22s} {'variant':10s} {'knee RMSE':>9s} {'raw':>5s} {'jerk/raw':>8s} {'gross!raw':>9s}")
    curves: dict = {}
    for m in a.movements:
        for var in a.variant:
            eps = [e for mm, _, vv, es, _, _ in out if mm == m and vv == var for e in es]
            if not eps:
                continue
            rm = np.median([e["ukf"]["knee"]["rmse_deg"] for e in eps])
            rr = np.median([e["raw"]["knee"]["rmse_deg"] for e in eps])
            jr = np.median([e["ukf"]["knee"]["jerk_deg_s3"] / e["raw"]["knee"]["jerk_deg_s3"] for e in eps])
            g = sum(e["ukf"]["knee"]["gross"] and not e["raw"]["knee"]["gross"] for e in eps)
            curves.setdefault(m, {"raw": rr, "points": []})["points"].append((var, jr, rm))
            print(f"{m + ' ' + MOVEMENTS[m][0]:22s} {var:10s} {rm:9.2f} {rr:5.2f} {jr:8.2f} {g:9d}")
            if a.attribute:
                su = {
                    k: sum(sh[0][k] for mm, _, vv, _, sh, _ in out if mm == m and vv == var) for k in (*EVENTS, "plain")
                }
                sr = {
                    k: sum(sh[1][k] for mm, _, vv, _, sh, _ in out if mm == m and vv == var) for k in (*EVENTS, "plain")
                }
                tu, tr = sum(su.values()), sum(sr.values())
                print(
                    "    share of summed squared jerk by the event its frames touch (ukf | raw); ukf/raw sum "
                    f"{tu / tr:.2f}"
                )
                print("    " + "  ".join(f"{k} {su[k] / tu:.2f}|{sr[k] / tr:.2f}" for k in (*EVENTS, "plain")))
    if a.bias:
        print("\nmedian per take of |unscented predicted observation - H(prior mean)| (mm), frames with all")
        print("nine joints, after the first 30; then the median over the takes")
        for m in a.movements:
            for var in a.variant:
                got = [
                    eps[0]["bias"]
                    for mm, _, vv, eps, _, _ in out
                    if mm == m and vv == var and eps[0]["bias"][1] is not None
                ]
                if got:
                    med = np.median([b for _, b in got], axis=0)
                    print(f"  {m} {var:10s} " + "  ".join(f"{n} {1000 * v:.1f}" for n, v in zip(got[0][0], med)))
    if a.sides:
        print("\nper take and side: raw knee range (p5-p95, deg), knee jerk raw -> ukf (k deg/s^3, the take after 1 s)")
        for m, subj, var, eps, _, _ in out:
            sd = eps[0]["sides"]
            print(
                f"  {m} {subj} {var:10s} "
                + "  ".join(
                    f"{s} range {v[0]:5.1f} jerk {v[1]:5.0f} -> {v[2]:5.0f} ({v[2] / v[1]:.2f})" for s, v in sd.items()
                )
            )
    if a.plot:
        _plot(curves, a.plot, a.profile)
    if a.frames:
        for m, s, var, _eps, _, keep in out:
            _print_frames(m, s, var, keep, a.frames, a.side)
    return 0


def _plot(curves: dict, path: Path, profile: str | None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(curves), figsize=(4.2 * len(curves), 3.8), squeeze=False)
    for ax, (m, c) in zip(axes[0], curves.items()):
        pts = c["points"]
        ax.plot([p[1] for p in pts], [p[2] for p in pts], "o-", color="tab:blue")
        for var, x, y in pts:
            ax.annotate(var, (x, y), textcoords="offset points", xytext=(3, 4), fontsize=7)
        ax.axhline(c["raw"], color="grey", ls="--", lw=1, label="raw RMSE")
        ax.axvline(0.5, color="tab:red", ls=":", lw=1, label="target jerk 0.5x raw")
        ax.set_title(f"{m} {MOVEMENTS[m][0]} ({profile or MOVEMENTS[m][1]})", fontsize=9)
        ax.set_xlabel("knee jerk / raw (median over episodes)")
        ax.set_ylabel("knee RMSE against Vicon (deg, median)")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def _print_frames(m, s, var, keep, n, side):
    chain = keep["chain"]
    if side is None:
        side = max(("left", "right"), key=lambda sd: np.nansum(np.diff(keep["ukf"][f"knee_{sd}_flexion"][30:], 3) ** 2))
    name = f"knee_{side}_flexion"
    k = chain.dof_names.index(name)
    ai, vi = chain.angle_idx[k], chain.vel_idx[k]
    ukf, raw = keep["ukf"][name], keep["raw"][name]
    d3 = np.diff(ukf, 3) * 27000.0
    d3[:30] = 0
    print(f"\n{m} {s} {var} {name}: the {n} largest filtered third differences (k deg/s^3), frames j..j+3")
    for j in sorted(np.argsort(-np.nan_to_num(np.abs(d3)))[:n]):
        print(f"  frames {j}-{j + 3}: d3 ukf {d3[j] / 1000:7.0f} raw {np.diff(raw[j : j + 4], 3)[0] * 27:7.0f}")
        for i in range(j, j + 4):
            L, r = keep["log"][i], keep["results"][i]
            if L is None or r is None:
                continue
            d = np.degrees
            post = d(L["post"][ai]) if "post" in L else np.nan
            print(
                f"    {i}: raw {raw[i]:6.1f}  prior {d(L['prior'][ai]):6.1f} (sd {d(L['prior_sd'][ai]):5.1f}) "
                f"v {d(L['prior'][vi]):7.0f} (sd {d(L['prior_sd'][vi]):5.0f})  update {post:6.1f}  "
                f"out {ukf[i]:6.1f} v {d(r.velocities_rad_s[k]):7.0f}  gated {r.gated_mask:09b} n_obs {r.n_observed}"
            )


if __name__ == "__main__":
    sys.exit(main())
