"""The smoother's moments in temporary files (``io.moment_file``): the same bits as in memory, the
same smoothed output byte for byte, and no file left, none held open after success or failure."""

from __future__ import annotations

import functools
import os
import tempfile
from pathlib import Path

import numpy as np
import pytest

from kinect_ukf_ros.config import load_limits, load_profile
from kinect_ukf_ros.core.chain_filter import ChainFilter, filter_chain
from kinect_ukf_ros.core.pipeline import filter_recording
from kinect_ukf_ros.core.smoother import MomentLog, smooth_moments
from kinect_ukf_ros.io import read_recording, write_table_csv
from kinect_ukf_ros.io.moment_file import FileBlocks, file_moment_log

REPO = Path(__file__).resolve().parents[1]
TIMES, POSITIONS, STATES = read_recording(REPO / "data" / "Ges01_wavehand.csv").main_participant()
LIMITS = load_limits()
PROFILE = load_profile("US")


def files_open_in(folder: Path) -> list[str]:
    """What this process holds open in ``folder`` (an anonymous file shows as ``folder/#ino (deleted)``)."""
    links = []
    for fd in os.listdir("/proc/self/fd"):
        try:
            links.append(os.readlink(f"/proc/self/fd/{fd}"))
        except OSError:
            pass
    return [ln for ln in links if ln.startswith(str(folder))]


@pytest.fixture
def tmpdir_env(tmp_path, monkeypatch):
    """TMPDIR (and tempfile's cached default) an empty folder of the test's own, for this process
    and the spawned chain worker."""
    folder = tmp_path / "tmp"
    folder.mkdir()
    monkeypatch.setenv("TMPDIR", str(folder))
    monkeypatch.setattr(tempfile, "tempdir", str(folder))
    return folder


def test_blocks_read_back_with_their_bits_and_discarding_cuts_the_file(tmpdir_env):
    rng = np.random.default_rng(0)
    blocks = [
        (rng.normal(size=(4, 3)), rng.normal(size=(4, 6)).astype(np.float32), rng.random(4), rng.random(4) > 0.5)
        for _ in range(3)
    ]
    store = FileBlocks()
    assert len(files_open_in(tmpdir_env)) == 1
    for b in blocks:
        store.put(b)
    assert store.file_bytes == 3 * sum(a.nbytes for a in blocks[0])
    for i in (2, 0, 1):
        for got, want in zip(store.get(i), blocks[i]):
            assert got.dtype == want.dtype and got.shape == want.shape
            np.testing.assert_array_equal(got, want)
    store.discard_from(1)
    assert store.file_bytes == sum(a.nbytes for a in blocks[0])
    np.testing.assert_array_equal(store.get(0)[1], blocks[0][1])
    assert list(tmpdir_env.iterdir()) == []  # anonymous: never a name in the folder
    store.close()
    assert files_open_in(tmpdir_env) == []


@pytest.mark.parametrize("chain", ["lower", "upper"])
def test_a_file_backed_log_smooths_bit_for_bit_as_in_memory(chain, tmpdir_env):
    f = ChainFilter(chain, PROFILE, limits=LIMITS, record_moments=True)
    out = []
    for t, p, s in zip(TIMES, POSITIONS, STATES):
        out.extend(f.push(float(t), p, s))
    log = f.moments
    n = log.n
    memory, on_file = MomentLog(n, chunk=16), file_moment_log(n, chunk=16)
    for k in range(len(log)):
        for target in (memory, on_file):
            target.append(log.state(k), log.covariance(k), log.dt(k), log.starts_segment(k))
    assert on_file.nbytes < memory.nbytes / 4  # the file holds all but two blocks
    want = list(smooth_moments(log, f.chain, f._q))
    got = list(smooth_moments(on_file, f.chain, f._q, release=True))
    assert [k for k, _, _ in got] == [k for k, _, _ in want]
    for (_, xa, Pa), (_, xb, Pb) in zip(want, got):
        np.testing.assert_array_equal(xa, xb)
        np.testing.assert_array_equal(Pa, Pb)
    on_file.close()


def test_the_smoothed_output_on_files_is_byte_for_byte_the_in_memory_one(tmp_path, tmpdir_env):
    """Both chains (the upper in its spawned worker), moments on files in 50-frame blocks, against
    the default in-memory log in one process: the same CSV bytes; no file left, none held open."""
    memory = filter_recording(TIMES, POSITIONS, STATES, PROFILE, parallel=False, limits=LIMITS, smooth=True)
    on_files = filter_recording(
        TIMES,
        POSITIONS,
        STATES,
        PROFILE,
        parallel=True,
        limits=LIMITS,
        smooth=True,
        moment_log=functools.partial(file_moment_log, chunk=50),
    )
    assert len(memory.table) > 2 * 50
    paths = []
    for name, result in (("memory", memory), ("files", on_files)):
        paths.append(tmp_path / f"{name}.csv")
        write_table_csv(paths[-1], list(result.columns), result.table)
    assert paths[0].read_bytes() == paths[1].read_bytes()
    assert list(tmpdir_env.iterdir()) == [] and files_open_in(tmpdir_env) == []


def test_a_failing_run_closes_its_moment_files(tmpdir_env):
    """An exception in the middle of the forward pass (here from the progress callback): the log's
    file is closed."""
    made: list[MomentLog] = []

    def log_of(n):
        made.append(file_moment_log(n, chunk=16))
        return made[-1]

    def fail(done):
        if done >= 100:
            raise RuntimeError("stop")

    with pytest.raises(RuntimeError, match="stop"):
        filter_chain(
            "lower", PROFILE, TIMES, POSITIONS, STATES, limits=LIMITS, progress=fail, smooth=True, moment_log=log_of
        )
    assert len(made) == 1 and made[0]._store._file.closed
    assert files_open_in(tmpdir_env) == [] and list(tmpdir_env.iterdir()) == []
