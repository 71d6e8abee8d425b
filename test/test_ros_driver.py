"""driver_node as a real process."""
from __future__ import annotations

import subprocess
import sys

import pytest

from conftest_ros import requires_rclpy
from ros_helpers import ros_env, unique_domain_id

pytestmark = requires_rclpy


@pytest.mark.skipif(sys.platform.startswith("win"), reason="on Windows the live sensor may exist")
def test_kinect_source_off_windows_exits_nonzero_with_one_clear_error():
    p = subprocess.run([sys.executable, "-m", "kinect_ukf_ros.ros.driver_node", "--ros-args", "-p", "source:=kinect"],
                       env=ros_env(unique_domain_id()), capture_output=True, text=True, timeout=30)
    assert p.returncode != 0
    lines = [ln for ln in (p.stdout + p.stderr).splitlines() if ln.strip()]
    errors = [ln for ln in lines if "[ERROR]" in ln]
    assert len(errors) == 1, lines
    assert "source:=replay" in errors[0] and "Windows" in errors[0]
    assert "Traceback" not in p.stderr


def test_replay_of_a_missing_file_is_one_error_line(tmp_path):
    p = subprocess.run([sys.executable, "-m", "kinect_ukf_ros.ros.driver_node", "--ros-args",
                        "-p", f"file:={tmp_path / 'nope.csv'}"],
                       env=ros_env(unique_domain_id()), capture_output=True, text=True, timeout=30)
    assert p.returncode == 2
    errors = [ln for ln in (p.stdout + p.stderr).splitlines() if "[ERROR]" in ln]
    assert len(errors) == 1 and "nope.csv" in errors[0]
