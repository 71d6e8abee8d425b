"""``kinect-ukf filter``: output equals the pipeline, atomic output, one-line errors, folders."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from kinect_ukf_ros.cli import main
from kinect_ukf_ros.config import load_limits, load_profile
from kinect_ukf_ros.core.pipeline import filter_recording
from kinect_ukf_ros.io import read_recording, read_table_csv
from kinect_ukf_ros.io.atomic import atomic_open

LIMITS = load_limits()

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "data" / "Ges01_wavehand.csv"
#: ``python -m kinect_ukf_ros.cli`` needs a cli/__main__.py, which the package lacks; this is the same.
CLI = [sys.executable, "-c", "import sys; from kinect_ukf_ros.cli import main; sys.exit(main(sys.argv[1:]))"]


def run_cli(*args: str | Path, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(CLI + [str(a) for a in args], capture_output=True, text=True, cwd=cwd, timeout=120)


def short_copy(tmp_path: Path, name: str, n_lines: int) -> Path:
    lines = SAMPLE.read_text().splitlines()[:n_lines]
    path = tmp_path / name
    path.write_text("\n".join(lines) + "\n")
    return path


def expected(path: Path, exercise: str):
    times, pos, states = read_recording(path).main_participant()
    return filter_recording(times, pos, states, load_profile(exercise), parallel=False, limits=LIMITS)


def test_output_equals_pipeline_exactly(tmp_path, capsys):
    out = tmp_path / "out.csv"
    assert main(["filter", str(SAMPLE), "--exercise", "US", "-o", str(out)]) == 0
    summary = capsys.readouterr().out.strip()
    assert summary.startswith(f"{SAMPLE}: 154 frames, 5.2 s recorded, filtered in ")
    assert summary.endswith(f"real time -> {out}")
    columns, table = read_table_csv(out)
    ref = expected(SAMPLE, "US")
    assert columns == list(ref.columns)
    assert table.shape == (154, len(ref.columns))
    np.testing.assert_array_equal(table, ref.table)  # exact, bit for bit
    assert [p.name for p in tmp_path.iterdir()] == ["out.csv"]  # no temporary left behind


def test_failed_run_leaves_existing_output_untouched(tmp_path, monkeypatch, capsys):
    out = tmp_path / "out.csv"
    out.write_text("previous result\n")
    bad = tmp_path / "bad.csv"
    lines = SAMPLE.read_text().splitlines()
    bad.write_text("\n".join([lines[0], lines[2], lines[1]]) + "\n")  # time goes backwards at line 3
    assert main(["filter", str(bad), "--exercise", "US", "-o", str(out)]) == 2
    t0, t1, t2 = (int(ln.split(",")[0]) for ln in lines[:3])
    assert (
        capsys.readouterr().err == f"kinect-ukf: error: {bad}: line 3: time goes backwards "
        f"({(t1 - t0) * 1e-7:.9g} s after {(t2 - t0) * 1e-7:.9g} s)\n"
    )
    # interrupted while filtering: still untouched, and nothing half-written
    import kinect_ukf_ros.core.pipeline as pipeline

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(pipeline, "filter_recording", interrupted)
    assert main(["filter", str(SAMPLE), "--exercise", "US", "-o", str(out)]) == 130
    assert out.read_text() == "previous result\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.csv", "out.csv"]


def test_atomic_open_is_all_or_nothing(tmp_path):
    out = tmp_path / "x.csv"
    out.write_text("old\n")
    with pytest.raises(RuntimeError):
        with atomic_open(out) as handle:
            handle.write("half of a new fi")
            raise RuntimeError("disk on fire")
    assert out.read_text() == "old\n" and [p.name for p in tmp_path.iterdir()] == ["x.csv"]
    with atomic_open(out) as handle:
        handle.write("new\n")
    assert out.read_text() == "new\n" and [p.name for p in tmp_path.iterdir()] == ["x.csv"]


@pytest.mark.parametrize("case", ["missing", "empty", "bad_exercise", "empty_folder", "onto_input", "no_output_folder"])
def test_bad_input_is_one_line_exit_2(tmp_path, case):
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    folder = tmp_path / "nothing"
    folder.mkdir()
    args, message = {
        "missing": (
            [tmp_path / "nope.csv", "--exercise", "US", "-o", tmp_path / "o.csv"],
            f"kinect-ukf: error: {tmp_path / 'nope.csv'}: no such file or folder",
        ),
        "empty": ([empty, "--exercise", "US", "-o", tmp_path / "o.csv"], f"kinect-ukf: error: {empty}: empty file"),
        "bad_exercise": (
            [SAMPLE, "--exercise", "YOGA", "-o", tmp_path / "o.csv"],
            "kinect-ukf filter: error: argument --exercise: invalid choice: 'YOGA' (choose from "
            "'2MS', '30SCS', '8FUAG', 'US') (see --help)",
        ),
        "empty_folder": (
            [folder, "--exercise", "US", "-o", tmp_path / "out"],
            f"kinect-ukf: error: {folder}: folder with no recordings (no *.csv, *.skeleton, *.txt files)",
        ),
        "onto_input": (
            [SAMPLE, "--exercise", "US", "-o", SAMPLE],
            f"kinect-ukf: error: {SAMPLE}: the output would overwrite the input",
        ),
        "no_output_folder": (
            [SAMPLE, "--exercise", "US", "-o", tmp_path / "no" / "o.csv"],
            f"kinect-ukf: error: {tmp_path / 'no' / 'o.csv'}: cannot write: folder {tmp_path / 'no'} does not exist",
        ),
    }[case]
    before = SAMPLE.read_bytes()
    proc = run_cli("filter", *args)
    assert proc.returncode == 2
    assert proc.stderr == message + "\n"
    assert "Traceback" not in proc.stderr and proc.stdout == ""
    assert SAMPLE.read_bytes() == before


def test_folder_batch(tmp_path):
    inputs = tmp_path / "in"
    inputs.mkdir()
    a = short_copy(inputs, "a.csv", 60)
    short_copy(inputs, "b.csv", 45)
    bad = inputs / "c.csv"
    bad.write_text("time,oops\n")
    (inputs / "old_filtered.csv").write_text("skipped: an earlier output\n")
    out = tmp_path / "out" / "deeper"
    proc = run_cli("filter", inputs, "--exercise", "2MS", "-o", out, "--jobs", "2")
    assert proc.returncode == 1
    # stderr is not a terminal: progress comes as plain lines every few seconds (a slow machine shows some)
    progress = re.compile(rf"^{re.escape(str(inputs))}: \d of 3 files \(\d+ %\), \d+ s(, about \d+ s left)?$")
    assert [ln for ln in proc.stderr.splitlines() if not progress.match(ln)] == [
        f"kinect-ukf: error: {bad}: line 1: header lacks column 'spine_base_x' (and 99 more)"
    ]
    assert sorted(p.name for p in out.iterdir()) == [
        ".kinect-ukf-manifest.json.lock",
        "a_filtered.csv",
        "b_filtered.csv",
        "kinect-ukf-manifest.json",
    ]
    assert re.fullmatch(
        rf"{re.escape(str(inputs))}: filtered 2 of 3 recordings into {re.escape(str(out))} in "
        r"[\d.]+ s with 2 jobs \([\d.]+ files/s, \d+ frames/s\); 1 failed; "
        rf"manifest {re.escape(str(out / 'kinect-ukf-manifest.json'))}",
        proc.stdout.splitlines()[-1],
    )
    columns, table = read_table_csv(out / "a_filtered.csv")
    ref = expected(a, "2MS")
    assert columns == list(ref.columns)
    np.testing.assert_array_equal(table, ref.table)
    assert len(read_table_csv(out / "b_filtered.csv")[1]) == 45


@pytest.mark.parametrize(
    "value, message",
    [
        ("nan", "must be a finite number of seconds, 0 or more, not nan"),
        ("-1", "must be a finite number of seconds, 0 or more, not -1"),
        ("inf", "must be a finite number of seconds, 0 or more, not inf"),
        ("soon", "not a number: 'soon'"),
    ],
)
def test_lost_after_must_be_finite_and_not_negative(tmp_path, capsys, value, message):
    with pytest.raises(SystemExit) as exit_:
        main(["filter", str(SAMPLE), "--exercise", "US", "-o", str(tmp_path / "o.csv"), f"--lost-after={value}"])
    assert exit_.value.code == 2
    assert capsys.readouterr().err == f"kinect-ukf filter: error: argument --lost-after: {message} (see --help)\n"
    assert list(tmp_path.iterdir()) == []


def test_a_short_recording_is_filtered_in_one_process(tmp_path, monkeypatch):
    """Below ``PARALLEL_MIN_FRAMES`` no second process is started (its start costs more than it saves)."""
    import kinect_ukf_ros.cli.filter_cmd as filter_cmd
    import kinect_ukf_ros.core.pipeline as pipeline

    assert 154 < filter_cmd.PARALLEL_MIN_FRAMES

    def refuse():
        raise AssertionError("a chain worker was started for a short recording")

    monkeypatch.setattr(pipeline, "ChainWorker", refuse)
    assert main(["filter", str(SAMPLE), "--exercise", "US", "-o", str(tmp_path / "out.csv")]) == 0


def test_two_processes_write_the_bytes_of_one(tmp_path, monkeypatch):
    """At or above ``PARALLEL_MIN_FRAMES``, with a core free, one chain runs in a worker started
    before the chain filter is imported: the output file is byte for byte the one-process one."""
    import kinect_ukf_ros.cli.filter_cmd as filter_cmd
    import kinect_ukf_ros.core.pipeline as pipeline

    started = []
    real = pipeline.ChainWorker
    monkeypatch.setattr(pipeline, "ChainWorker", lambda: started.append(1) or real())
    one, two = tmp_path / "one.csv", tmp_path / "two.csv"
    filter_cmd.filter_file(SAMPLE, one, "US", parallel=False)
    assert started == []
    monkeypatch.setattr(filter_cmd, "PARALLEL_MIN_FRAMES", 154)
    monkeypatch.setattr(filter_cmd, "idle_core", lambda: False)  # a busy machine: one process
    filter_cmd.filter_file(SAMPLE, two, "US", parallel=True)
    assert started == []
    monkeypatch.setattr(filter_cmd, "idle_core", lambda: True)
    filter_cmd.filter_file(SAMPLE, two, "US", parallel=True)
    assert started == [1]
    assert one.read_bytes() == two.read_bytes()


def test_a_worker_started_for_a_run_that_fails_is_stopped(tmp_path, monkeypatch):
    """An error between the worker's start and the filtering (here: the limits file) leaves no process."""
    import multiprocessing as mp

    import kinect_ukf_ros.cli.filter_cmd as filter_cmd
    import kinect_ukf_ros.config as config
    from kinect_ukf_ros.core.errors import UserError

    def broken():
        raise UserError("limits.yaml: cannot read")

    monkeypatch.setattr(filter_cmd, "PARALLEL_MIN_FRAMES", 1)
    monkeypatch.setattr(filter_cmd, "idle_core", lambda: True)
    monkeypatch.setattr(config, "load_limits", broken)
    with pytest.raises(UserError, match="limits.yaml"):
        filter_cmd.filter_file(SAMPLE, tmp_path / "out.csv", "US", parallel=True)
    assert mp.active_children() == []
    assert not (tmp_path / "out.csv").exists()


def test_idle_core_reads_the_load(monkeypatch):
    import os

    import kinect_ukf_ros.cli.filter_cmd as filter_cmd

    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1}, raising=False)
    monkeypatch.setattr(os, "getloadavg", lambda: (0.9, 0.0, 0.0))
    assert filter_cmd.idle_core()
    monkeypatch.setattr(os, "getloadavg", lambda: (1.2, 0.0, 0.0))
    assert not filter_cmd.idle_core()
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0}, raising=False)
    monkeypatch.setattr(os, "getloadavg", lambda: (0.0, 0.0, 0.0))
    assert not filter_cmd.idle_core()
