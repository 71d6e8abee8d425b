"""The compiled kernels' load through numba itself: its compile events, `kinect-ukf warmup`, Ctrl-C
inside numba's JIT callbacks, a numba with no cache folder (only where numba is visible: the
compiled path's run, test_compiled_path.py)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

numba = pytest.importorskip("numba")

from kinect_ukf_ros.core import compiled  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
KERNELS = compiled.load_kernels()  # compiled here where the checkout's cache is cold: the tests below load them


def cli(code: str, *args: str, env: dict | None = None, timeout_s: float = 120) -> subprocess.CompletedProcess:
    """Python ``code`` then ``kinect-ukf ARGS`` in a child with SIGINT as a terminal leaves it
    (``env``: added to this process's environment)."""
    script = f"import sys\n{code}\nfrom kinect_ukf_ros.cli import main\nsys.exit(main(sys.argv[1:]))\n"
    return subprocess.run(
        [sys.executable, "-c", script, *args],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        cwd=REPO,
        env=os.environ | (env or {}),
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )


class Calls:
    def __init__(self):
        self.calls = []

    def compile_started(self, kernel):
        self.calls.append(kernel)


def test_the_kernels_load_compiled():
    assert KERNELS.backend == "numba" and KERNELS.problem is None
    assert Path(KERNELS.cache_dir).is_dir()


def test_numbas_compile_events_reach_the_observers_once_per_kernel():
    from numba.core import event

    @numba.njit
    def callee(x):
        return x + 1

    @numba.njit
    def kernel(x):
        return 2 * callee(x)

    calls = Calls()
    with compiled.forwarding([calls], event) as counter:
        assert kernel(1) == 4
        assert kernel(2) == 6  # compiled once
    assert calls.calls == ["kernel"] and counter.compiled == 1


def test_warmup_says_where_the_kernels_are():
    p = cli("", "warmup")
    assert p.returncode == 0, p.stderr
    assert p.stdout.startswith("the kernels were already compiled: loaded from ") and KERNELS.cache_dir in p.stdout


def sigint_in_callback(n: int) -> str:
    """Child code: SIGINT to itself in the ``n``-th of numba's object-code callbacks (ctypes, from LLVM)."""
    return (
        "import os, signal\n"
        "seen = []\n"
        "def prof(frame, event, arg):\n"
        "    if event == 'call' and frame.f_code.co_name == '_raw_object_cache_notify':\n"
        "        seen.append(1)\n"
        f"        if len(seen) == {n}:\n"
        "            sys.setprofile(None)\n"
        "            print('SIGINT in the callback', file=sys.stderr)\n"
        "            os.kill(os.getpid(), signal.SIGINT)\n"
        "sys.setprofile(prof)"
    )


def test_ctrl_c_inside_numbas_jit_callback_interrupts_a_warm_load():
    """The first object LLVM emits at every start is numba's runtime: without the notice's hold,
    the KeyboardInterrupt was dropped in that callback ("Exception ignored on calling ctypes
    callback function") and the command went on to the end, exit 0."""
    p = cli(sigint_in_callback(1), "warmup")
    assert p.stderr.splitlines() == ["SIGINT in the callback", "kinect-ukf: interrupted"], p.stderr
    assert p.returncode == 130


def test_ctrl_c_inside_numbas_jit_callback_interrupts_a_cold_compile(tmp_path):
    """Past numba's runtime (two objects), the third is the first kernel's: without the hold, its
    object code was lost with the interrupt and the compile failed with numba's "RuntimeError: no
    compiled object yet for <Library '_same'>". Held, the interrupt comes before the next kernel
    compiles, and the kernel compiled stays cached."""
    p = cli(sigint_in_callback(3), "warmup", env={"NUMBA_CACHE_DIR": str(tmp_path)})
    lines = p.stderr.splitlines()
    assert lines[0].startswith("kinect-ukf: compiling the filter's numba kernels"), p.stderr
    assert lines[1:] == ["SIGINT in the callback", "kinect-ukf: interrupted"], p.stderr
    assert p.returncode == 130
    assert [f.name.split("-")[0] for f in tmp_path.glob("*/*.nbi")] == ["_kinematics_numba._same"]


def test_a_numba_without_a_cache_folder_runs_the_numpy_path_and_says_so(tmp_path):
    no_cache = "import numba.core.caching as c\n(getattr(c, 'CacheImpl', None) or c._CacheImpl)._locator_classes = []"
    p = cli(no_cache, "warmup")
    assert p.returncode == 1 and p.stdout == ""
    assert p.stderr.splitlines()[-1].startswith(
        "kinect-ukf: error: numba cannot serve the compiled kernels: cannot cache function"
    ), p.stderr
    out = tmp_path / "out.csv"
    p = cli(no_cache, "filter", str(REPO / "data" / "Ges01_wavehand.csv"), "--exercise", "US", "-o", str(out))
    assert p.returncode == 0, p.stderr
    warnings = [ln for ln in p.stderr.splitlines() if "numba" in ln]
    assert len(warnings) == 1 and warnings[0].endswith("the numpy path runs (slower, the same filter to rounding)")
    assert out.is_file()
