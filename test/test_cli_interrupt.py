"""Ctrl-C at any moment of ``filter``: one line, exit 130, no output and no process left behind.

Real SIGINTs go to the command's whole process group, as a terminal sends them, at moments from
start-up (imports, the chain workers being spawned) to the middle of filtering and writing.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from kinect_ukf_ros.io import read_table_csv

REPO = Path(__file__).resolve().parents[1]
SAMPLE = REPO / "data" / "Ges01_wavehand.csv"
CLI = [sys.executable, "-c", "import sys; from kinect_ukf_ros.cli import main; sys.exit(main(sys.argv[1:]))"]


def long_recording(folder: Path, repeats: int = 8) -> Path:
    """The sample played ``repeats`` times in a row (a Kinect SDK dump: times from ticks)."""
    lines = SAMPLE.read_text().splitlines()
    ticks = [int(ln.split(",", 1)[0]) for ln in lines]
    step = ticks[-1] - ticks[0] + 333_333
    out = [f"{t + r * step},{ln.split(',', 1)[1]}" for r in range(repeats) for t, ln in zip(ticks, lines)]
    path = folder / "long.csv"
    path.write_text("\n".join(out) + "\n")
    return path


def messages(stderr: str) -> list[str]:
    """The lines of stderr but the progress lines a slow run prints (stderr is not a terminal)."""
    return [ln for ln in stderr.splitlines() if not re.match(r"^.*: \d+ of \d+ chain-frames \(\d+ %\)", ln)]


def default_sigint() -> None:
    """In the command's process: SIGINT as a terminal's shell leaves it (a test run in the background
    inherits it ignored, and Python then never raises KeyboardInterrupt)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def group_running(pgid: int) -> list[int]:
    """The processes of group ``pgid`` that have not exited (a zombie has: it only waits to be reaped,
    which for an orphan is up to init, and some inits take seconds)."""
    running = []
    for entry in os.scandir("/proc"):
        if not entry.name.isdigit():
            continue
        try:
            with open(f"/proc/{entry.name}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()  # after "pid (comm)": state ppid pgrp ...
        except OSError:
            continue  # gone meanwhile
        if int(fields[2]) == pgid and fields[0] not in ("Z", "X"):
            running.append(int(entry.name))
    return running


def group_gone(pgid: int, timeout_s: float = 20.0) -> bool:
    """Whether every process of the group has exited (within ``timeout_s``)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if not group_running(pgid):
            return True
        time.sleep(0.05)
    return False


def interrupt(args: list, delay_s: float, cwd: Path) -> subprocess.CompletedProcess:
    proc = subprocess.Popen(
        CLI + [str(a) for a in args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=cwd,
        start_new_session=True,
        preexec_fn=default_sigint,
    )
    try:
        proc.wait(timeout=delay_s)  # it finished first: no Ctrl-C
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGINT)
    try:
        out, err = proc.communicate(timeout=120)
    finally:
        alive = not group_gone(proc.pid)
        if alive:
            os.killpg(proc.pid, signal.SIGKILL)
    assert not alive, "a worker process outlived the command"
    return subprocess.CompletedProcess(proc.args, proc.returncode, out, err)


def run_child(code: str, args: list, env: dict | None = None) -> tuple[subprocess.Popen, str]:
    """Run Python ``code`` (which sends its own Ctrl-C) with ``args`` as its argv, in a group of its own
    (``env``: its environment); return the finished process and its stderr, once no process of the group
    is left."""
    proc = subprocess.Popen(
        [sys.executable, "-c", code, *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
        preexec_fn=default_sigint,
        env=env,
    )
    _, err = proc.communicate(timeout=120)
    assert group_gone(proc.pid)
    return proc, err


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    folder = tmp_path_factory.mktemp("interrupt")
    return long_recording(folder)


@pytest.mark.parametrize("delay_s", [0.4, 0.9, 1.5, 2.5, 4.0, 7.0])
def test_ctrl_c_during_filter(tmp_path, recording, delay_s):
    out = tmp_path / "out.csv"
    out.write_text("previous\n")
    proc = interrupt(["filter", recording, "--exercise", "US", "-o", out], delay_s, tmp_path)
    assert "Traceback" not in proc.stderr and "Error" not in proc.stderr, proc.stderr
    if proc.returncode == 0:  # finished first: then its output is whole
        assert len(read_table_csv(out)[1]) == 8 * 154
    else:
        assert proc.returncode in (130, -signal.SIGINT), proc
        # -SIGINT: the interpreter had not started yet, and the default action ended it silently
        assert messages(proc.stderr) == (["kinect-ukf: interrupted"] if proc.returncode == 130 else []), proc.stderr
        assert out.read_text() == "previous\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.csv"]  # no temporary left


def test_ctrl_c_while_the_chain_workers_start(tmp_path, recording):
    """A SIGINT to the whole group the moment both workers are forked, while they still import and
    unpickle (where a child died with an UnpicklingError before): sent from inside the run, no timing guess."""
    out = tmp_path / "out.csv"
    code = (
        "import contextlib, os, signal, sys\n"
        "import kinect_ukf_ros.core.pipeline as pl\n"
        "window = pl.children_ignore_sigint\n"
        "@contextlib.contextmanager\n"
        "def then_interrupt():\n"
        "    with window():\n"
        "        yield\n"
        "    os.killpg(os.getpgid(0), signal.SIGINT)\n"
        "pl.children_ignore_sigint = then_interrupt\n"
        "import kinect_ukf_ros.cli.filter_cmd as fc\n"
        "fc.idle_core = lambda: True  # a chain worker whatever the machine's load and the length\n"
        "fc.PARALLEL_MIN_FRAMES = 1\n"
        "from kinect_ukf_ros.cli import main\n"
        "sys.exit(main(sys.argv[1:]))\n"
    )
    proc, err = run_child(code, ["filter", recording, "--exercise", "US", "-o", out])
    assert proc.returncode == 130 and messages(err) == ["kinect-ukf: interrupted"], err
    assert not out.exists() and list(tmp_path.iterdir()) == []


#: Child code: Ctrl-C to the whole group from inside the final write, at a chosen point of it.
AT_WRITE = (
    "import os, signal, sys\n"
    "real_fsync, real_replace = os.fsync, os.replace\n"
    "def ctrl_c():\n"
    "    os.killpg(os.getpgid(0), signal.SIGINT)\n"
    "def fsync(fd):\n"
    "    if WHEN == 'during':\n"
    "        ctrl_c()\n"
    "    real_fsync(fd)\n"
    "def replace(a, b):\n"
    "    if WHEN == 'failing':\n"
    "        ctrl_c()\n"
    "        raise OSError(28, 'No space left on device')\n"
    "    real_replace(a, b)\n"
    "    if WHEN == 'after':\n"
    "        ctrl_c()\n"
    "os.fsync, os.replace = fsync, replace\n"
    "from kinect_ukf_ros.cli import main\n"
    "sys.exit(main(sys.argv[1:]))\n"
)


@pytest.mark.parametrize("command", ["filter", "score"])
@pytest.mark.parametrize("when", ["during", "after", "failing"])
def test_ctrl_c_at_the_last_write(tmp_path, when, command):
    """Exit 0 means the output is whole, exit 130 that it was not written, whatever the moment of the
    Ctrl-C around the final write: during it (held, then dropped: the output is in place), just after
    the rename (dropped), or while the write fails (the held Ctrl-C wins: 130, nothing written)."""
    out = tmp_path / "out.csv"
    out.write_text("previous\n")
    args = [command, SAMPLE, "--exercise", "US", "-o", out]
    proc, err = run_child(f"WHEN = {when!r}\n" + AT_WRITE, args)
    if when == "failing":
        assert proc.returncode == 130 and messages(err) == ["kinect-ukf: interrupted"], err
        assert out.read_text() == "previous\n"
    else:
        assert proc.returncode == 0 and "interrupted" not in err, err
        if command == "filter":
            assert len(read_table_csv(out)[1]) == 154
        else:
            assert json.loads(out.read_text())["input"] == str(SAMPLE)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.csv"]


def test_ctrl_c_during_a_folder_batch(tmp_path, recording):
    inputs = tmp_path / "in"
    inputs.mkdir()
    for name in "abc":
        (inputs / f"{name}.csv").write_bytes(recording.read_bytes())
    out = tmp_path / "out"
    proc = interrupt(["filter", inputs, "--exercise", "US", "-o", out, "--jobs", "2"], 3.0, tmp_path)
    assert proc.returncode == 130 and proc.stderr.splitlines()[-1] == "kinect-ukf: interrupted", proc.stderr
    assert "Traceback" not in proc.stderr
    for path in out.iterdir():  # whatever was written is whole; nothing half-written remains
        if path.name.endswith("_filtered.csv"):
            assert len(read_table_csv(path)[1]) == 8 * 154
        else:  # the run's manifest (whole, written on the way out) and its lock
            assert path.name in ("kinect-ukf-manifest.json", ".kinect-ukf-manifest.json.lock"), path
    manifest = out / "kinect-ukf-manifest.json"
    if manifest.exists():  # (it is not if the Ctrl-C came before the run had listed the folder)
        assert json.loads(manifest.read_text())["run"]["state"] == "interrupted"


def test_ctrl_c_in_the_backward_pass_leaves_no_moment_file(tmp_path, recording):
    """``filter --smooth`` interrupted while the lower chain reads its moments back from its temporary
    file (the upper chain's worker is then stopped with its own): exit 130, no output, and nothing in
    TMPDIR, where both chains' moment files were."""
    out = tmp_path / "out.csv"
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    code = (
        "import os, signal, sys\n"
        "from kinect_ukf_ros.io import moment_file\n"
        "real_get = moment_file.FileBlocks.get\n"
        "def get(self, i):\n"
        "    os.killpg(os.getpgid(0), signal.SIGINT)\n"
        "    return real_get(self, i)\n"
        "moment_file.FileBlocks.get = get\n"
        "from kinect_ukf_ros.cli import main\n"
        "sys.exit(main(sys.argv[1:]))\n"
    )
    args = ["filter", recording, "--exercise", "US", "--smooth", "-o", out]
    proc, err = run_child(code, args, env=os.environ | {"TMPDIR": str(tmp)})
    assert proc.returncode == 130 and messages(err) == ["kinect-ukf: interrupted"], err
    assert not out.exists() and list(tmp.iterdir()) == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tmp"]


def test_ctrl_c_inside_a_compiled_kernel_is_an_interrupt(monkeypatch, capsys):
    """A Ctrl-C in a Python function that a numba kernel calls comes out as a SystemError raised from
    the KeyboardInterrupt: one line and exit 130 as for any Ctrl-C; another SystemError is not hidden."""
    import kinect_ukf_ros.cli as cli

    def compiled_kernel(args):
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as exc:
            raise SystemError("CPUDispatcher(<function observation>) returned a result with an exception set") from exc

    monkeypatch.setattr(cli, "build_parser", lambda: _parser_for(compiled_kernel))
    assert cli.main(["x"]) == 130
    assert capsys.readouterr().err == "kinect-ukf: interrupted\n"

    def bug(args):
        raise SystemError("something else")

    monkeypatch.setattr(cli, "build_parser", lambda: _parser_for(bug))
    with pytest.raises(SystemError, match="something else"):
        cli.main(["x"])


def _parser_for(func):
    import argparse

    parser = argparse.ArgumentParser()
    parser.add_argument("x")
    parser.set_defaults(func=func)
    return parser
