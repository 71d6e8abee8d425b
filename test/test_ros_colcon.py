"""colcon builds the package as on a robot, and the installed executable is a working node."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from conftest_ros import requires_rclpy
from ros_helpers import REPO, SHIPPED

pytestmark = requires_rclpy


def colcon_command():
    try:
        import colcon_core  # noqa: F401
    except ImportError:
        pytest.skip(
            "colcon is not installed (pip install colcon-core colcon-ros colcon-python-setup-py "
            "colcon-library-path colcon-package-information colcon-output colcon-test-result)"
        )
    exe = shutil.which("colcon", path=os.pathsep.join([str(Path(sys.executable).parent), os.environ.get("PATH", "")]))
    if exe is None:
        pytest.skip("colcon_core is importable but the colcon command is not on PATH")
    return exe


def copy_sources(dest: Path) -> None:
    """The package's files as git sees them (tracked and untracked, not ignored), like a checkout."""
    files = subprocess.run(
        ["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=REPO, capture_output=True, check=True
    ).stdout.split(b"\0")
    for f in filter(None, files):
        src = REPO / f.decode()
        if src.is_file():
            (dest / f.decode()).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / f.decode())


def test_colcon_build_installs_a_runnable_filter_node(tmp_path, ros_procs, ros_probe):
    from rcl_interfaces.srv import GetParameters
    from rclpy.parameter import parameter_value_to_python
    from sensor_msgs.msg import JointState
    from std_srvs.srv import Trigger
    from visualization_msgs.msg import MarkerArray

    from kinect_ukf_ros.io import read_recording
    from kinect_ukf_ros.ros import conversions as conv
    from kinect_ukf_ros.ros.node_util import FRAME_QOS

    colcon = colcon_command()
    ws = tmp_path / "ws"
    copy_sources(ws / "src" / "kinect_ukf_ros")
    build = subprocess.run(
        [
            colcon,
            "--log-base",
            str(ws / "log"),
            "build",
            "--base-paths",
            str(ws / "src"),
            "--build-base",
            str(ws / "build"),
            "--install-base",
            str(ws / "install"),
        ],
        cwd=ws,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert build.returncode == 0, build.stdout + build.stderr
    prefix = ws / "install" / "kinect_ukf_ros"
    exe = prefix / "lib" / "kinect_ukf_ros" / "filter_node"  # where `ros2 run` looks
    assert exe.is_file() and os.access(exe, os.X_OK)
    for rel in (
        "share/ament_index/resource_index/packages/kinect_ukf_ros",
        "share/kinect_ukf_ros/package.xml",
        "share/kinect_ukf_ros/config/nodes.yaml",
        "share/kinect_ukf_ros/config/profiles.yaml",
        "share/kinect_ukf_ros/launch/kinect_ukf.launch.py",
        "share/kinect_ukf_ros/data/Ges01_wavehand.csv",
    ):
        assert (prefix / rel).is_file(), rel

    # The environment `. install/setup.sh` gives, as on a robot.
    env_out = subprocess.run(
        ["bash", "-c", f". '{ws / 'install' / 'setup.sh'}' && env -0"],
        capture_output=True,
        check=True,
        env=ros_procs.env,
    ).stdout
    env = dict(kv.split("=", 1) for kv in env_out.decode().split("\0") if "=" in kv)
    where = subprocess.run(
        [
            sys.executable,
            "-c",
            "import kinect_ukf_ros, ament_index_python.packages as a; "
            "print(kinect_ukf_ros.__file__); print(a.get_package_prefix('kinect_ukf_ros'))",
        ],
        env=env,
        capture_output=True,
        text=True,
        check=True,
        cwd=tmp_path,
    ).stdout.split()
    assert where[0].startswith(str(prefix)) and where[1] == str(prefix)  # the installed copy, not the source
    # As on a robot after an install (docs/deployment.md): the kernels compiled once, before a node
    # starts. With numba visible (KUKF_TEST_NUMBA=1) this compiles them into the fresh install tree,
    # about 30 s of CPU (minutes on a loaded machine); without numba it says there is nothing to do.
    warm = subprocess.run(
        [sys.executable, "-m", "kinect_ukf_ros.cli", "warmup"],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
        cwd=tmp_path,
    )
    assert warm.returncode == 0, warm.stdout + warm.stderr

    states = ros_probe.subscribe(JointState, "kinect_ukf/lower/state")
    ros_procs.env = env
    ros_procs.start(
        "installed_filter_node", [str(exe), "--ros-args", "-p", "exercise:=US", "-p", "input_format:=markers"]
    )
    req = GetParameters.Request(names=["exercise", "chain"])
    res = ros_probe.call(GetParameters, "/chain_filter/get_parameters", req, timeout_s=20)
    assert [parameter_value_to_python(v) for v in res.values] == ["US", "lower"]
    assert ros_probe.call(Trigger, "/chain_filter/reset", Trigger.Request()).success
    # Feed it 40 frames of the shipped recording: the calibration window fills and results come out.
    pub = ros_probe.node.create_publisher(MarkerArray, "kinect/bodies", FRAME_QOS)
    assert ros_probe.spin_until(
        lambda: pub.get_subscription_count() >= 1 and ros_probe.subscriptions[0].get_publisher_count() >= 1, 20
    )
    frames = read_recording(SHIPPED).frames[:40]
    for f in frames:
        pub.publish(conv.markers_from_frame(f, conv.time_msg_from_ns(10**18 + round(f.time_s * 1e9))))
    assert ros_probe.spin_until(lambda: len(states) >= 40, 20), f"{len(states)} results"
    assert all(np.isfinite(m.position).all() for m in states)
    node_log = ros_procs.procs[-1][2].read_text(errors="replace")
    assert "compiling the filter's numba kernels" not in node_log, node_log  # the warm-up's cache served it
