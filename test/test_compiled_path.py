"""The compiled path (numba, the `fast` extra) passes its tests: a pytest of its own, numba visible.

The run hides numba (test/conftest.py, test/hide_numba), so that it tests the package as installed
without the extra, every process it starts included. This test runs the modules of the compiled
path in a pytest with numba visible: the kernels against the numpy path in one process
(test_core_structured_numba.py, test_core_kinematics_numba.py) and the load through numba
(test_compiled_load.py). Its first run in a checkout compiles the kernels into the checkout's
__pycache__ (about 30 s of CPU); later runs load them. Why numba is not visible to the whole run:
docs/decisions.md ("The compiled path in the test run").
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import HIDE_NUMBA

REPO = Path(__file__).resolve().parents[1]
MODULES = ["test/test_core_structured_numba.py", "test/test_core_kinematics_numba.py", "test/test_compiled_load.py"]


def visible_env() -> dict:
    env = dict(os.environ, KUKF_TEST_NUMBA="1")
    path = [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p and Path(p).resolve() != HIDE_NUMBA]
    env["PYTHONPATH"] = os.pathsep.join(path)
    return env


def test_the_compiled_path_passes_its_tests():
    if os.environ.get("KUKF_TEST_NUMBA") == "1":
        pytest.skip("numba is visible to this whole run: those modules run in it")
    env = visible_env()
    if subprocess.run([sys.executable, "-c", "import numba"], env=env, capture_output=True).returncode != 0:
        pytest.skip("numba is not installed (pip install -e '.[fast]'; scripts/bootstrap.sh installs it)")
    p = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *MODULES],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    summary = p.stdout.strip().splitlines()[-1] if p.stdout.strip() else ""
    assert p.returncode == 0, p.stdout[-6000:] + p.stderr[-2000:]
    assert re.search(r"\d+ passed", summary) and "skipped" not in summary, p.stdout[-3000:]
