"""ROS-free, I/O-free core: skeleton model, kinematics, UKF, profiles, chain filters.

Nothing in this package imports rclpy, matplotlib or the io/ package.
"""
