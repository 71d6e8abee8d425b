"""Shared pytest configuration. Each area keeps its fixtures in its own module, imported here."""
from conftest_ros import ros_domain, ros_probe, ros_procs  # noqa: F401  (ROS tests: test_ros_*.py)
