"""Speed of the core UKF step: the structured engine, the full-state batched one and stock filterpy.

Both run the same frames side by side in one process pinned to one core, so the
ratio is measured under the same load. Figures are printed, never asserted in tests.
"""

from __future__ import annotations

import os
import time

import numpy as np

from .config import load_limits, load_profile
from .core.chain_filter import ChainFilter
from .core.chains import CHAIN_NAMES
from .core.skeleton import FRAME_PERIOD_S
from .core.structured_ukf import BACKEND as STEP_BACKEND
from .evaluation.synthetic import sinusoidal_recording

ESTIMATES = ("positions_m", "angles_rad", "velocities_rad_s", "lengths_m")


def pin_to_one_core() -> int | None:
    """Restrict this process to one CPU (Linux), and numpy's OpenBLAS to one thread (its pool,
    sized for every core when numpy loaded, would otherwise share the one core: the full-state
    engine's upper-chain products then took 15-50 ms instead of 1.5); returns the CPU or None
    where unsupported."""
    one_blas_thread()
    try:
        cpu = sorted(os.sched_getaffinity(0))[-1]
        os.sched_setaffinity(0, {cpu})
        return cpu
    except (AttributeError, OSError):
        return None


def one_blas_thread() -> bool:
    """Set numpy's bundled OpenBLAS to one thread where it is the wheels' scipy-openblas (found by
    its file and entry point); False where it is not found (another BLAS: left as it is)."""
    import ctypes
    from pathlib import Path

    libs = Path(np.__file__).resolve().parent.parent / "numpy.libs"
    for lib in sorted(libs.glob("libscipy_openblas*.so*")) if libs.is_dir() else []:
        for name in ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads"):
            fn = getattr(ctypes.CDLL(str(lib)), name, None)
            if fn is not None:
                fn(1)
                return True
    return False


def _time_chain(chain: str, exercise: str, rec, engine: str, frames: int, pause_s: float = 0.0):
    """Push ``frames`` frames after calibration, timing each; ``pause_s`` > 0 sleeps that long before each
    timed push (outside the timing), as a live node waits for its next frame."""
    f = ChainFilter(chain, load_profile(exercise), engine=engine, limits=load_limits())
    cal = f.calibration_frames
    results = []
    for i in range(cal):
        results += f.push(rec.times_s[i], rec.positions_m[i], rec.states[i])
    times, cpu = [], []
    for i in range(cal, cal + frames):
        if pause_s > 0:
            time.sleep(pause_s)
        c0, t0 = time.thread_time(), time.perf_counter()
        results += f.push(rec.times_s[i], rec.positions_m[i], rec.states[i])
        t1, c1 = time.perf_counter(), time.thread_time()
        times.append(t1 - t0)
        cpu.append(c1 - c0)
    # The wall time includes whatever else ran on the core meanwhile; the thread's CPU time does not.
    return np.array(times), results, np.array(cpu)


def run_core_bench(
    frames: int = 300, filterpy_frames: int | None = None, exercise: str = "2MS", seed: int = 0, paced: bool = False
) -> dict:
    """Time one predict+update (``ChainFilter.push`` after calibration) per chain and engine.

    Returns ``{"lower": {...}, "upper": {...}, "max_abs_diff": float, ...}`` with, per
    chain, ``ms_per_step`` (median, the default structured engine), ``p99_ms``,
    ``cpu_ms_per_step`` and ``cpu_p99_ms`` (the same in the thread's CPU time, which leaves out
    what else ran on the core), ``iterated_updates`` (the structured engine's, over its run: each
    costs several steps, they make the p99), ``full_ms_per_step`` (median, the full-state batched
    engine), ``filterpy_ms_per_step``
    (median, stock filterpy path on the same frames), ``speedup`` (filterpy / structured),
    ``speedup_vs_full``, ``max_abs_diff`` (largest difference of any estimate, structured vs
    filterpy) and ``full_max_abs_diff`` (full-state batched vs filterpy). With ``paced``, also
    ``paced_cpu_ms_per_step``: the structured engine's median CPU per push when each push follows a sleep of
    one frame period (33 ms), as in a live node, where caches and the core have gone to other work between
    frames; ``paced_ratio`` is it over ``cpu_ms_per_step`` (the back-to-back figure).
    """
    filterpy_frames = frames if filterpy_frames is None else filterpy_frames
    cpu = pin_to_one_core()
    seconds = (30 + max(frames, filterpy_frames)) / 30.0 + 1.0
    rec = sinusoidal_recording(seconds, seed=seed, noise_m=0.01, inferred_fraction=0.05, missing_fraction=0.02)
    out: dict = {
        "exercise": exercise,
        "frames": frames,
        "filterpy_frames": filterpy_frames,
        "cpu": cpu,
        "backend": STEP_BACKEND,
    }
    worst = 0.0

    def max_diff(ra, rb):
        return max(float(np.abs(getattr(a, k) - getattr(b, k)).max()) for a, b in zip(ra, rb) for k in ESTIMATES)

    for chain in CHAIN_NAMES:
        _time_chain(chain, exercise, rec, "structured", 20)  # warm-up
        _time_chain(chain, exercise, rec, "fast", 20)
        st_t, st_r, st_cpu = _time_chain(chain, exercise, rec, "structured", frames)
        full_t, full_r, _ = _time_chain(chain, exercise, rec, "fast", frames)
        ref_t, ref_r, _ = _time_chain(chain, exercise, rec, "filterpy", filterpy_frames)
        if paced:
            _, _, paced_cpu = _time_chain(chain, exercise, rec, "structured", frames, pause_s=FRAME_PERIOD_S)
        iterated = st_r[-1].iterated_updates if st_r else 0
        diff = max_diff(st_r, ref_r)
        worst = max(worst, diff)
        ms, full_ms, ref_ms = (1e3 * float(np.median(t)) for t in (st_t, full_t, ref_t))
        out[chain] = {
            "state_dim": ChainFilter(chain, load_profile(exercise)).chain.n,
            "ms_per_step": ms,
            "p99_ms": 1e3 * float(np.percentile(st_t, 99)),
            "cpu_ms_per_step": 1e3 * float(np.median(st_cpu)),
            "cpu_p99_ms": 1e3 * float(np.percentile(st_cpu, 99)),
            "iterated_updates": int(iterated),
            "full_ms_per_step": full_ms,
            "filterpy_ms_per_step": ref_ms,
            "speedup": ref_ms / ms,
            "speedup_vs_full": full_ms / ms,
            "max_abs_diff": diff,
            "full_max_abs_diff": max_diff(full_r, ref_r),
        }
        if paced:
            out[chain]["paced_cpu_ms_per_step"] = 1e3 * float(np.median(paced_cpu))
            out[chain]["paced_ratio"] = out[chain]["paced_cpu_ms_per_step"] / out[chain]["cpu_ms_per_step"]
    out["max_abs_diff"] = worst
    return out


def format_core_bench(r: dict) -> str:
    lines = [
        f"kinect-ukf bench: one predict+update per frame, profile {r['exercise']}, "
        f"{r['frames']} frames (filterpy path: {r['filterpy_frames']}), pinned to CPU {r['cpu']}, "
        f"structured step arithmetic: {r['backend']}",
        "structured: the default engine; full: full-state sigma points, batched; filterpy: stock filterpy "
        "(reference); medians, ms",
        f"{'chain':<6} {'states':>6} {'structured':>10} {'p99':>6} {'cpu':>6} {'cpu p99':>7} {'full':>6} "
        f"{'filterpy':>9} {'vs filterpy':>11} {'vs full':>8} {'max|diff|':>10}",
    ]
    for c in CHAIN_NAMES:
        v = r[c]
        lines.append(
            f"{c:<6} {v['state_dim']:>6} {v['ms_per_step']:>10.3f} {v['p99_ms']:>6.3f} "
            f"{v['cpu_ms_per_step']:>6.3f} {v['cpu_p99_ms']:>7.3f} "
            f"{v['full_ms_per_step']:>6.3f} {v['filterpy_ms_per_step']:>9.2f} {v['speedup']:>10.1f}x "
            f"{v['speedup_vs_full']:>7.2f}x {v['max_abs_diff']:>10.1e}"
        )
    lines.append("max|diff|: largest difference of any estimate, structured vs filterpy, over the timed frames")
    lines.append(
        "cpu: the thread's CPU time per push (wall time less what else ran on the core); the p99 is the "
        f"iterated updates' (lower {r['lower']['iterated_updates']}, upper {r['upper']['iterated_updates']} "
        f"of {r['frames']} frames)"
    )
    if "paced_cpu_ms_per_step" in r["lower"]:
        lines.append(
            "paced: CPU per push when each follows a 33 ms sleep, as in a live node: "
            + ", ".join(
                f"{c} {r[c]['paced_cpu_ms_per_step']:.3f} ms ({r[c]['paced_ratio']:.2f}x back-to-back)"
                for c in CHAIN_NAMES
            )
        )
    lines.append("frame budget at 30 Hz: 33.3 ms")
    return "\n".join(lines)
