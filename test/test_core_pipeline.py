"""The two-process pipeline: the same numbers as one process, and a chain worker that dies is an error, not a hang."""

from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import signal
from pathlib import Path

import numpy as np
import pytest

import kinect_ukf_ros.core.pipeline as pipeline
from kinect_ukf_ros.config import load_limits, load_profile
from kinect_ukf_ros.io import read_recording

SAMPLE = Path(__file__).resolve().parents[1] / "data" / "Ges01_wavehand.csv"


@pytest.fixture(scope="module")
def recording():
    return read_recording(SAMPLE).main_participant()


def run(recording, parallel: bool):
    t, p, s = recording
    return pipeline.filter_recording(t, p, s, load_profile("US"), parallel=parallel, limits=load_limits())


def test_two_processes_give_the_numbers_of_one(recording):
    a, b = run(recording, True), run(recording, False)
    assert a.columns == b.columns
    np.testing.assert_array_equal(a.table, b.table)


@pytest.mark.parametrize("when", ["at_start", "mid_run"])
def test_a_chain_worker_killed_is_an_error_not_a_hang(monkeypatch, recording, when):
    """SIGKILL to the upper chain's process as soon as it is forked (before it read its job) or at the
    lower chain's first progress: the parent raises, names the exit code, and leaves no process."""
    real = pipeline.children_ignore_sigint

    def kill_workers():
        for child in mp.active_children():
            os.kill(child.pid, signal.SIGKILL)

    @contextlib.contextmanager
    def then_kill():
        with real():
            yield
        if when == "at_start":
            kill_workers()

    monkeypatch.setattr(pipeline, "children_ignore_sigint", then_kill)
    progress = (lambda n: kill_workers()) if when == "mid_run" else None
    t, p, s = recording
    with pytest.raises(RuntimeError, match=r"a chain filter process died \(exit code -9\)"):
        pipeline.filter_recording(t, p, s, load_profile("US"), parallel=True, limits=load_limits(), progress=progress)
    assert mp.active_children() == []


def test_nothing_for_the_resource_tracker_to_report(monkeypatch, recording):
    """No named semaphore (a multiprocessing queue's locks) is created: one not finalised when a Ctrl-C
    ends the run makes the resource tracker print a "leaked semaphore" warning on the user's terminal."""
    from multiprocessing import resource_tracker

    registered = []
    real = resource_tracker.register
    monkeypatch.setattr(resource_tracker, "register", lambda name, rtype: (registered.append(rtype), real(name, rtype)))
    run(recording, True)
    assert registered == []


@pytest.fixture(scope="module")
def chains(recording):
    from kinect_ukf_ros.core.chain_filter import filter_chain

    t, p, s = recording
    return {c: filter_chain(c, load_profile("US"), t, p, s, limits=load_limits()) for c in ("lower", "upper")}


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


@pytest.mark.parametrize("case", ["paired", "some_unpaired", "lower_only", "upper_only", "empty"])
def test_the_merged_table_is_the_per_frame_merge_bit_for_bit(chains, case):
    """``assemble`` merges many frames at once (``merge.merge_rows``): the same bytes as one
    ``merge_step(...).row()`` per frame, NaN columns of a missing chain and the row order included."""
    lower, upper = chains["lower"], chains["upper"]
    if case == "some_unpaired":  # frames only one chain has, at the start, in the middle and at the end
        lower = lower[5:60] + lower[70:150]
        upper = upper[:40] + upper[50:]
    elif case == "lower_only":
        upper = []
    elif case == "upper_only":
        lower = []
    elif case == "empty":
        lower = upper = []
    table = pipeline.assemble(lower, upper, "US").table
    assert same_bits(table, pipeline.assemble_rows(lower, upper))
    if case == "some_unpaired":
        assert np.isnan(table).any(axis=1).sum() == 5 + 10 + 10 + 4


def _merge_step_by_name(lower, upper):
    """``merge.merge_step`` as it was written before its layouts were precomputed: joint by joint,
    by name (the definition the precomputed one must reproduce)."""
    from kinect_ukf_ros.core.chains import CHAINS
    from kinect_ukf_ros.core.merge import MODELLED_JOINTS

    results = {c: r for c, r in (("lower", lower), ("upper", upper)) if r is not None}
    root = np.mean([r.positions_m[0] for r in results.values()], axis=0)
    pos = {}
    for c, r in results.items():
        shifted = r.positions_m + (root - r.positions_m[0])
        for name, p in zip(CHAINS[c].joint_names, shifted):
            pos.setdefault(name, p)
    pos["spine_base"] = root
    joint_names = tuple(j for j in MODELLED_JOINTS if j in pos)
    chains = tuple(results)
    return {
        "joint_names": joint_names,
        "positions_m": np.array([pos[j] for j in joint_names]),
        "dof_names": tuple(d for c in chains for d in CHAINS[c].dof_names),
        "link_names": tuple(k for c in chains for k in CHAINS[c].link_names),
        "root_velocity_m_s": np.mean([r.root_velocity_m_s for r in results.values()], axis=0),
    }


@pytest.mark.parametrize("present", ["both", "lower", "upper"])
def test_the_merge_of_a_frame_is_the_merge_by_joint_name_bit_for_bit(chains, present):
    """``merge_step`` (a few numpy calls over layouts precomputed per set of chains, what the merger
    node runs per frame) gives the same names and the same bits as merging joint by joint by name, and
    its ``row()`` puts every value in the column of its name."""
    from kinect_ukf_ros.core.merge import merge_step, output_columns

    cols = {c: i for i, c in enumerate(output_columns())}
    for lo, up in list(zip(chains["lower"], chains["upper"]))[::7]:
        lo, up = (lo if present != "upper" else None), (up if present != "lower" else None)
        merged, want = merge_step(lo, up), _merge_step_by_name(lo, up)
        for field, value in want.items():
            got = getattr(merged, field)
            assert same_bits(got, value) if isinstance(value, np.ndarray) else got == value, field
        row = merged.row()
        for j, name in enumerate(merged.joint_names):
            assert same_bits(row[cols[f"{name}_x"] : cols[f"{name}_x"] + 3], merged.positions_m[j])
        for d, name in enumerate(merged.dof_names):
            assert (row[cols[name]], row[cols[f"{name}_vel"]]) == (merged.angles_rad[d], merged.velocities_rad_s[d])
        for k, name in enumerate(merged.link_names):
            assert row[cols[name]] == merged.lengths_m[k]
        filled = 1 + 3 * len(merged.joint_names) + 2 * len(merged.dof_names) + 3 + len(merged.link_names)
        assert np.isfinite(row).sum() == filled + 3 * len(merged.chains)


def test_packed_results_come_back_the_same(chains):
    """What the upper chain's process sends (``pack_results``) unpacks to results equal field by
    field, with the same types, and the same bytes in every array."""
    import dataclasses

    results = list(chains["upper"])
    results[3] = dataclasses.replace(results[3], angle_sd_rad=None, velocity_sd_rad_s=None)  # a mixed field
    back = pipeline.unpack_results(pipeline.pack_results(results))
    assert len(back) == len(results)
    for a, b in zip(results, back):
        for f in dataclasses.fields(a):
            x, y = getattr(a, f.name), getattr(b, f.name)
            assert type(x) is type(y), f.name
            if isinstance(x, np.ndarray):
                assert same_bits(x, y), f.name
            else:
                assert x == y, f.name
    assert pipeline.unpack_results(pipeline.pack_results([])) == []


def test_a_worker_started_early_is_used_and_stopped(recording):
    """A ``ChainWorker`` started before the job (``kinect-ukf filter`` starts it before importing the
    chain filter) gives the numbers of one process; one never used is stopped by ``close``."""
    t, p, s = recording
    worker = pipeline.ChainWorker()
    a = pipeline.filter_recording(t, p, s, load_profile("US"), limits=load_limits(), worker=worker)
    assert not worker.proc.is_alive()
    assert same_bits(a.table, run(recording, False).table)
    unused = pipeline.ChainWorker()
    unused.close()
    unused.close()  # a second time: nothing
    assert mp.active_children() == []
