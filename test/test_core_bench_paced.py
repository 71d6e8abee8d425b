"""`kinect-ukf bench --paced`: the paced timing pushes the same frames to the same estimates; only the
timing differs (figures are printed by the command, never asserted here)."""

import numpy as np

from kinect_ukf_ros.benchmarks import ESTIMATES, _time_chain, format_core_bench
from kinect_ukf_ros.evaluation.synthetic import sinusoidal_recording


def test_paced_pushes_give_the_same_estimates_and_one_timing_per_frame():
    rec = sinusoidal_recording(2.0, seed=0, noise_m=0.01, inferred_fraction=0.05, missing_fraction=0.02)
    times, results, cpu = _time_chain("lower", "2MS", rec, "structured", 4)
    p_times, p_results, p_cpu = _time_chain("lower", "2MS", rec, "structured", 4, pause_s=0.01)
    assert len(p_times) == len(p_cpu) == 4 and (p_cpu >= 0).all()
    assert len(p_results) == len(results) > 4
    for a, b in zip(results, p_results):
        for k in ESTIMATES:
            np.testing.assert_array_equal(getattr(a, k), getattr(b, k))


def test_the_table_prints_the_paced_line_only_when_measured():
    chain = {
        "state_dim": 44,
        "ms_per_step": 0.2,
        "p99_ms": 0.3,
        "cpu_ms_per_step": 0.2,
        "cpu_p99_ms": 0.3,
        "iterated_updates": 0,
        "full_ms_per_step": 0.6,
        "filterpy_ms_per_step": 4.0,
        "speedup": 20.0,
        "speedup_vs_full": 3.0,
        "max_abs_diff": 1e-8,
    }
    r = {
        "exercise": "2MS",
        "frames": 4,
        "filterpy_frames": 4,
        "cpu": 0,
        "backend": "numpy",
        "lower": dict(chain),
        "upper": dict(chain),
    }
    assert "paced" not in format_core_bench(r)
    for c in ("lower", "upper"):
        r[c].update(paced_cpu_ms_per_step=0.5, paced_ratio=2.5)
    assert "lower 0.500 ms (2.50x back-to-back)" in format_core_bench(r)
