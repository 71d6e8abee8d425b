"""Fixtures of the ROS tests (imported by test/conftest.py; kept here so each area owns its own).

``ros_domain``  a fresh ROS_DOMAIN_ID, also set (LOCALHOST discovery) in this process's env.
``ros_procs``   a :class:`ros_helpers.Procs` for node processes, all stopped in teardown.
``ros_probe``   a :class:`ros_helpers.Probe` node in the test process, shut down in teardown.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))

import ros_helpers  # noqa: E402

# Fast DDS participants of this run (the probe here, every node process: they inherit the environment)
# announce themselves every 0.3 s, not 3 s: a node that starts after the probe is then found within a
# second instead of up to 3 s later, which every graph start-up waited (fastdds_test_discovery.xml).
# Set before any rclpy context exists (Fast DDS reads the file once per process); a profile file of
# the caller's own is kept.
_DISCOVERY_PROFILE = str(Path(__file__).resolve().parent / "fastdds_test_discovery.xml")
os.environ.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", _DISCOVERY_PROFILE)


def _rclpy_available() -> bool:
    try:
        import rclpy  # noqa: F401
    except ImportError:
        return False
    return True


requires_rclpy = pytest.mark.skipif(not _rclpy_available(), reason="rclpy is not installed (pip install -e '.[ros]')")


@pytest.fixture
def ros_domain(monkeypatch):
    domain = ros_helpers.unique_domain_id()
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.delenv("ROS_LOCALHOST_ONLY", raising=False)
    return domain


@pytest.fixture
def ros_procs(ros_domain, tmp_path):
    procs = ros_helpers.Procs(ros_helpers.ros_env(ros_domain), tmp_path)
    yield procs
    procs.stop()
    print(procs.logs())  # shown by pytest only when the test failed


@pytest.fixture
def ros_probe(ros_domain):
    if not _rclpy_available():
        pytest.skip("rclpy is not installed")
    probe = ros_helpers.Probe(ros_domain)
    yield probe
    probe.close()
