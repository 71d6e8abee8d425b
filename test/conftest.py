"""Shared pytest configuration. Each area keeps its fixtures in its own module, imported here."""

import os
import sys
from pathlib import Path

from conftest_ros import ros_domain, ros_probe, ros_procs  # noqa: F401  (ROS tests: test_ros_*.py)
from hypothesis import settings

# The default run draws the same examples every time (CI must not pass or fail by the draw);
# KUKF_HYPOTHESIS=explore draws new ones, to look for failures beyond them.
settings.register_profile("default_run", derandomize=True, database=None)
settings.register_profile("explore", derandomize=False)
settings.load_profile("explore" if os.environ.get("KUKF_HYPOTHESIS") == "explore" else "default_run")

# numba (the `fast` extra, installed by scripts/bootstrap.sh) is hidden from this process and every
# process it starts: the run tests the package as installed without the extra, the numpy path.
# test_compiled_path.py runs the tests of the compiled path in a pytest of its own with numba visible;
# KUKF_TEST_NUMBA=1 shows numba to the whole run instead (docs/decisions.md: why not by default).
HIDE_NUMBA = Path(__file__).resolve().parent / "hide_numba"
if os.environ.get("KUKF_TEST_NUMBA") != "1":
    if "numba" in sys.modules or "kinect_ukf_ros.core.compiled" in sys.modules:
        raise RuntimeError("numba or the core was imported before test/conftest.py could hide numba")
    sys.path.insert(0, str(HIDE_NUMBA))
    os.environ["PYTHONPATH"] = os.pathsep.join([str(HIDE_NUMBA)] + [p for p in [os.environ.get("PYTHONPATH")] if p])
