"""The ROS 2 nodes, their messages, parameters and processes.

Importing this package installs the compiled kernels' load notice (``compile_notice.py``): a node
started as ``python -m kinect_ukf_ros.ros.<node>`` or by its console script imports the core
before its ``main`` runs, and this package is the one thing imported before that. Where numba is
not installed the notice does nothing.
"""

from ..compile_notice import install as _install_compile_notice

_install_compile_notice()
