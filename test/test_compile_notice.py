"""What a user sees of the compiled kernels' load, and Ctrl-C during it (compile_notice.py), without numba.

The observer is driven here by hand, as core/compiled.py drives it; test_compiled_load.py drives
it through numba itself (the compiled path's run, test_compiled_path.py).
"""

from __future__ import annotations

import io
import os
import signal
import subprocess
import sys

import pytest

from kinect_ukf_ros.compile_notice import CompileNotice
from kinect_ukf_ros.core.compiled import Kernels

LOADED = Kernels(kinematics=object(), structured=object(), compiled=0, cache_dir="/cache")


@pytest.fixture
def default_sigint():
    """SIGINT with Python's handler, as in a terminal (a run in the background inherits it ignored)."""
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, old)


def test_a_compile_is_announced_once_and_its_end_with_the_time_and_the_cache():
    out = io.StringIO()
    n = CompileNotice("prog", out)
    n.load_started()
    n.compile_started("predict")
    n.compile_started("draw")
    n.load_finished(Kernels(object(), object(), compiled=2, cache_dir="/cache"))
    lines = out.getvalue().splitlines()
    assert len(lines) == 2, lines
    assert lines[0].startswith("prog: compiling the filter's numba kernels") and "`kinect-ukf warmup`" in lines[0]
    assert lines[1].startswith("prog: compiled 2 numba kernels in ") and lines[1].endswith(" s, cached in /cache")


def test_a_load_from_the_cache_says_nothing():
    out = io.StringIO()
    n = CompileNotice("prog", out)
    n.load_started()
    n.load_finished(LOADED)
    assert out.getvalue() == ""


def test_a_numba_that_cannot_serve_is_one_line_and_the_numpy_path_runs():
    out = io.StringIO()
    n = CompileNotice("prog", out)
    n.load_started()
    n.load_finished(Kernels(problem="cannot cache function 'predict': no locator available"))
    assert out.getvalue().splitlines() == [
        "prog: numba is installed but cannot serve the compiled kernels (cannot cache function 'predict': "
        "no locator available); the numpy path runs (slower, the same filter to rounding)"
    ]


def test_sigint_during_the_load_is_held_and_raised_when_it_ends(default_sigint):
    n = CompileNotice("prog", io.StringIO())
    n.load_started()
    assert signal.getsignal(signal.SIGINT) == n._hold
    os.kill(os.getpid(), signal.SIGINT)  # held: no KeyboardInterrupt here
    assert n.pending
    with pytest.raises(KeyboardInterrupt):
        n.load_finished(LOADED)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler and not n.pending


def test_sigint_held_is_raised_before_the_next_kernel_compiles(default_sigint):
    out = io.StringIO()
    n = CompileNotice("prog", out)
    n.load_started()
    n.compile_started("predict")
    os.kill(os.getpid(), signal.SIGINT)
    with pytest.raises(KeyboardInterrupt):
        n.compile_started("draw")
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    n.load_finished(Kernels())  # as compiled.py calls it after the interrupt: nothing more is raised
    assert len(out.getvalue().splitlines()) == 1


def test_a_process_that_set_its_own_sigint_handler_keeps_it():
    mine = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        n = CompileNotice("prog", io.StringIO())
        n.load_started()
        assert signal.getsignal(signal.SIGINT) == signal.SIG_IGN
        n.load_finished(LOADED)
    finally:
        signal.signal(signal.SIGINT, mine)


def test_the_nodes_and_the_command_install_the_notice_before_the_core_loads():
    code = (
        "import sys, kinect_ukf_ros.ros; from kinect_ukf_ros.core import compiled; "
        "from kinect_ukf_ros.cli import main; main(['warmup']); "
        "print([type(o).__name__ for o in compiled.OBSERVERS], compiled.load_kernels().backend)"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    warmed, observers = p.stdout.splitlines()
    assert observers in ("['CompileNotice'] numpy", "['CompileNotice'] numba")  # numba hidden or visible
    if observers.endswith("numpy"):
        assert warmed == "numba is not installed (the `fast` extra): the numpy path has nothing to compile"


def test_ctrl_c_that_a_compiled_kernel_turned_into_a_system_error_is_an_interrupt(capsys, monkeypatch):
    """numba's compiled code boxes a kernel's result through Python (``_numba_unpickle``); a Ctrl-C
    handled in there came out of the kernel as "SystemError: ... returned a result with an exception
    set", the KeyboardInterrupt as its cause (seen when SIGINT hit kinect-ukf filter in its first
    frames). kinect-ukf reports it as the interrupt it is; any other SystemError propagates."""
    from kinect_ukf_ros import cli
    from kinect_ukf_ros.cli import warmup_cmd

    def kernel_interrupted(args):
        try:
            raise KeyboardInterrupt
        except KeyboardInterrupt as exc:
            raise SystemError("CPUDispatcher(<function link_errors>) returned a result with an exception set") from exc

    def kernel_broken(args):
        raise SystemError("something else")

    for func, expected in ((kernel_interrupted, 130), (kernel_broken, None)):
        monkeypatch.setattr(warmup_cmd, "run", func)
        if expected is None:
            with pytest.raises(SystemError):
                cli.main(["warmup"])
        else:
            assert cli.main(["warmup"]) == expected
            assert capsys.readouterr().err == "kinect-ukf: interrupted\n"
