"""ament_python package kinect_ukf_ros (also installable with pip: see README)."""

from glob import glob

from setuptools import find_packages, setup

package_name = "kinect_ukf_ros"

# ROS 2 Jazzy from PyPI wheels, for machines without a ROS distribution (pip install '.[ros]').
# On a robot with ROS 2 Jazzy from its distribution, colcon builds the package and these are
# never pulled in: the run dependencies are declared in package.xml instead.
ROS_WHEELS = [
    "ros-jazzy-rclpy[fastrtps]",
    "ros-jazzy-std-msgs",
    "ros-jazzy-sensor-msgs",
    "ros-jazzy-geometry-msgs",
    "ros-jazzy-visualization-msgs",
    "ros-jazzy-diagnostic-msgs",
    "ros-jazzy-std-srvs",
    "ros-jazzy-common-interfaces",
]

setup(
    name=package_name,
    version="0.1.0",
    packages=find_packages(exclude=["test", "test.*"]),
    data_files=[
        ("share/ament_index/resource_index/packages", ["resource/" + package_name]),
        ("share/" + package_name, ["package.xml"]),
        ("share/" + package_name + "/config", glob("config/*.yaml")),
        ("share/" + package_name + "/launch", glob("launch/*.launch.py")),
        ("share/" + package_name + "/data", glob("data/*")),
    ],
    # rosbags: ROS 2 bags read offline without rclpy (kinect_ukf_ros/io/rosbag.py; docs/decisions.md).
    install_requires=["setuptools", "numpy", "scipy", "filterpy", "pyyaml", "tqdm", "rosbags>=0.10"],
    extras_require={
        "plots": ["matplotlib"],
        # Optional: the step compiled (core/_kinematics_numba.py, core/_structured_numba.py); numpy is the fallback.
        "fast": ["numba"],
        "ros": ROS_WHEELS,
        # kinect-ukf filter DIR --scheduler ADDRESS: a folder on a Dask cluster (cli/batch.py; pure Python,
        # ~40 MB installed with its dependencies, a few seconds from wheels).
        "cluster": ["dask[distributed]>=2023.1"],
        # colcon pieces: the test that builds the package as a robot would (test_ros_colcon.py);
        # Dask distributed: the test that kills a cluster worker mid-run (test_cli_batch.py);
        # ruff, pinned (formats differ between releases): lint and format (test_lint.py, ruff.toml).
        "test": [
            "pytest",
            "ruff==0.17.7",
            "hypothesis",
            "matplotlib",
            "colcon-core",
            "colcon-ros",
            "colcon-python-setup-py",
            "colcon-library-path",
            "colcon-package-information",
            "colcon-output",
            "colcon-test-result",
            "dask[distributed]>=2023.1",
        ],
    },
    zip_safe=True,
    maintainer="kinect_ukf_ros developers",
    maintainer_email="dev@kinect-ukf-ros.local",
    description="Unscented Kalman filtering of Kinect v2 skeletons into joint kinematics (ROS 2 nodes and CLI).",
    license="MIT",
    python_requires=">=3.10",
    entry_points={
        "console_scripts": [
            "kinect-ukf = kinect_ukf_ros.cli:main",
            "driver_node = kinect_ukf_ros.ros.driver_node:main",
            "filter_node = kinect_ukf_ros.ros.filter_node:main",
            "merger_node = kinect_ukf_ros.ros.merger_node:main",
        ],
    },
)
