"""The live Kinect v2 source through pykinect2: body frame -> core Frame (pure) and opening.

No rclpy here: :func:`frame_from_body_frame` is a pure mapping, unit-tested with a stand-in
object of pykinect2's attribute shape; :func:`open_kinect` imports pykinect2 lazily and
turns every way it can fail (not Windows, no SDK, import error, no sensor) into one
:class:`KinectUnavailable` with a one-line reason.

pykinect2 shape (Kinect/PyKinect2)::

    runtime = PyKinectRuntime.PyKinectRuntime(PyKinectV2.FrameSourceTypes_Body)
    runtime.has_new_body_frame() -> bool
    bf = runtime.get_last_body_frame()
    bf.relative_time            # int, 100-ns ticks
    bf.bodies[i]                # 6 slots
      .is_tracked, .tracking_id
      .joints[j].Position.x/y/z, .joints[j].TrackingState
      .joint_orientations[j].Orientation.x/y/z/w
"""
from __future__ import annotations

import sys

import numpy as np

from ..core.skeleton import N_JOINTS, Body, Frame

#: Seconds per Kinect relative-time tick.
TICK_S = 1e-7
#: Body slots of a Kinect v2 body frame.
N_BODY_SLOTS = 6


class KinectUnavailable(RuntimeError):
    """The live Kinect v2 cannot be used here; ``str()`` is a one-line reason."""


def time_s_from_ticks(relative_time_ticks: int) -> float:
    """Seconds from the sensor's relative time (100-ns ticks)."""
    return int(relative_time_ticks) * TICK_S


def body_from_pykinect(body) -> Body:
    """One tracked pykinect2 body -> core Body.

    Positions (m, camera space) and states are copied as the SDK gives them. A zero
    quaternion (the SDK's value for leaf joints, which have no orientation) or a non-finite
    one becomes NaN ("unknown"); others are stored as (w, x, y, z).
    """
    positions = np.empty((N_JOINTS, 3))
    states = np.empty(N_JOINTS, dtype=np.int8)
    quats = np.full((N_JOINTS, 4), np.nan)
    orientations = getattr(body, "joint_orientations", None)
    for j in range(N_JOINTS):
        joint = body.joints[j]
        positions[j] = (joint.Position.x, joint.Position.y, joint.Position.z)
        states[j] = int(joint.TrackingState)
        if orientations is not None:
            o = orientations[j].Orientation
            q = np.array([o.w, o.x, o.y, o.z], dtype=float)
            if np.isfinite(q).all() and np.abs(q).sum() > 0.0:
                quats[j] = q
    return Body(tracking_id=int(body.tracking_id), positions_m=positions, states=states, orientations_wxyz=quats)


def frame_from_body_frame(body_frame, time_s: float | None = None) -> tuple[Frame, list[int]]:
    """pykinect2 body frame -> (core Frame of its tracked bodies, their body slots).

    Parameters
    ----------
    body_frame : pykinect2 KinectBodyFrameData (or an object of that shape)
    time_s : float, optional
        Frame time (s); default ``relative_time * 1e-7``.
    """
    if time_s is None:
        time_s = time_s_from_ticks(body_frame.relative_time)
    bodies = []
    slots = []
    for slot, body in enumerate(body_frame.bodies):
        if body is None or not body.is_tracked:
            continue
        bodies.append(body_from_pykinect(body))
        slots.append(slot)
    return Frame(time_s=float(time_s), bodies=bodies), slots


def open_kinect(platform: str | None = None):
    """Open the Kinect v2 body stream; returns the PyKinectRuntime.

    Raises
    ------
    KinectUnavailable
        With a one-line reason, wherever the live sensor cannot be used.
    """
    platform = sys.platform if platform is None else platform
    if not platform.startswith("win"):
        raise KinectUnavailable(
            f"the live Kinect v2 needs Windows with the Kinect for Windows SDK 2.0 and pykinect2 "
            f"(this is {platform})")
    try:
        from pykinect2 import PyKinectRuntime, PyKinectV2  # type: ignore[import-not-found]
    except Exception as exc:  # ImportError, or the COM module failing to load without the SDK
        raise KinectUnavailable(
            f"cannot import pykinect2 ({type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}); "
            f"install it and the Kinect for Windows SDK 2.0") from None
    try:
        runtime = PyKinectRuntime.PyKinectRuntime(PyKinectV2.FrameSourceTypes_Body)
    except Exception as exc:
        raise KinectUnavailable(f"cannot open the Kinect v2 ({type(exc).__name__}: {exc})") from None
    return runtime
