"""Conversions between core types and ROS messages. No node, no rclpy context needed.

Skeletons on the wire (``kinect/bodies``, ``kinect_ukf/skeleton``, ``kinect/body_points``)
--------------------------------------------------------------------------------------------
Between this package's driver and its filters the frame travels compact, as a
``sensor_msgs/PointCloud2`` on ``kinect/body_points``, one point per joint (layout:
:mod:`kinect_ukf_ros.io.body_points`, docs/formats.md; :func:`points_msg_from_frame`,
:func:`frame_from_points`): 60-70 times cheaper to serialise and parse in rclpy than the
MarkerArray, and it carries the same frame (a PointCloud2 always has a header, so also a frame with
no body has its stamp). The public format, for RViz, bags and other drivers, is the
``visualization_msgs/MarkerArray`` in the Azure Kinect ROS driver's body-tracking
convention (``kinect/bodies``), so RViz shows it and the filter also accepts that driver's
``body_tracking_data``:

* The array starts with one ``DELETEALL`` marker. It clears the previous frame's
  markers in RViz and carries the frame's header, so even a frame with no body has a
  capture stamp (the filter needs it to predict through the gap).
* Then one ``SPHERE`` per joint: ``id = body_index * 100 + joint_index`` (Kinect v2
  ``JointType`` order, :data:`~kinect_ukf_ros.core.skeleton.JOINT_NAMES`; the body index
  is the sensor's body slot 0..5), ``pose.position`` = joint position (m, Kinect camera
  space), ``pose.orientation`` = joint orientation (x, y, z, w) where known, identity
  otherwise, ``header.frame_id`` = the ``frame_id`` parameter (default
  ``depth_camera_link``, the Azure driver's frame), ``header.stamp`` = capture time.
* ``ns = "body_<tracking_id>"`` carries the sensor's 64-bit tracking id (it does not fit
  the int32 ``id``).
* ``color.a`` carries the joint's tracking state: 1.0 tracked, 0.5 inferred, 0.0 not
  tracked (invisible in RViz). Decoded with thresholds: a >= 0.75 tracked, a >= 0.25
  inferred, else not tracked.
* Joints with no finite position are not sent.

Markers from other publishers (``ns`` not of the form ``body_<int>``, e.g. the Azure
driver, whose markers carry no tracking state) are taken as TRACKED, with tracking id
``id // 100``; ``convention="azure_k4abt"`` maps the Azure Body Tracking SDK's 32 joints and
axes onto Kinect v2's. The decoding works on the messages' fields and lives, without any ROS
import, in :mod:`kinect_ukf_ros.io.markers`, so the offline bag reader decodes bags with the
same code.
The filters work in Kinect v2 camera space; every output labelled with the input's ``frame_id`` is
turned back into that frame's axes (:func:`input_axes_from_kinect`): a 180 degree turn about z, its own
inverse.
"""

from __future__ import annotations

import array
from types import SimpleNamespace

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Pose, Quaternion, Vector3
from sensor_msgs.msg import JointState, PointCloud2, PointField
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from ..core.counters import COUNTER_NAMES
from ..core.skeleton import N_JOINTS, Frame
from ..core.step_result import StepResult
from ..io import body_points
from ..io.body_points import CloudLayoutError  # noqa: F401  (re-exported for the filter node)
from ..io.markers import (  # noqa: F401  (re-exported: the convention's names, for the nodes)
    AXES_SIGNS,
    AZURE_IGNORED,
    AZURE_N_JOINTS,
    AZURE_TO_KINECT_V2,
    CONVENTIONS,
    JOINT_ID_STRIDE,
    NS_PREFIX,
    STATE_ALPHA,
    DecodedFrame,
    frame_from_marker_fields,
    input_axes_from_kinect,
    ns_from_time_msg,
    state_from_alpha,
)
from . import cdr

#: Default ``header.frame_id`` of skeleton markers (the Azure Kinect ROS driver's frame).
DEFAULT_FRAME_ID = "depth_camera_link"
#: Sphere diameter (m) of joint markers.
MARKER_SCALE_M = 0.05

# A colour per body slot (RViz only).
_BODY_RGB = ((0.9, 0.2, 0.2), (0.2, 0.8, 0.2), (0.2, 0.4, 0.9), (0.9, 0.8, 0.1), (0.8, 0.3, 0.8), (0.2, 0.8, 0.8))


# --- stamps ---------------------------------------------------------------------------------


def time_msg_from_ns(stamp_ns: int) -> Time:
    """builtin_interfaces/Time from integer nanoseconds."""
    stamp_ns = int(stamp_ns)
    return Time(sec=stamp_ns // 1_000_000_000, nanosec=stamp_ns % 1_000_000_000)


# --- Frame -> MarkerArray -------------------------------------------------------------------


def _joint_marker(header: Header, ns: str, marker_id: int, position_m, quat_xyzw, rgb, alpha: float) -> Marker:
    m = Marker()
    m.header = header
    m.ns = ns
    m.id = int(marker_id)
    m.type = Marker.SPHERE
    m.action = Marker.ADD
    m.pose = Pose(
        position=Point(x=float(position_m[0]), y=float(position_m[1]), z=float(position_m[2])),
        orientation=Quaternion(
            x=float(quat_xyzw[0]), y=float(quat_xyzw[1]), z=float(quat_xyzw[2]), w=float(quat_xyzw[3])
        ),
    )
    m.scale = Vector3(x=MARKER_SCALE_M, y=MARKER_SCALE_M, z=MARKER_SCALE_M)
    m.color = ColorRGBA(r=float(rgb[0]), g=float(rgb[1]), b=float(rgb[2]), a=float(alpha))
    return m


def _delete_all(header: Header) -> Marker:
    m = Marker()
    m.header = header
    m.action = Marker.DELETEALL
    return m


def markers_from_frame(
    frame: Frame, stamp: Time, frame_id: str = DEFAULT_FRAME_ID, body_indices: list[int] | None = None
) -> MarkerArray:
    """MarkerArray of every body of ``frame`` (module docstring convention).

    Parameters
    ----------
    frame : Frame
        Its ``time_s`` is not used; the capture time is ``stamp``.
    stamp : builtin_interfaces/Time
        Capture stamp for every marker's header.
    frame_id : str
    body_indices : list of int, optional
        Sensor body slot of each body (0..5); default: the position in ``frame.bodies``.
    """
    header = Header(stamp=stamp, frame_id=frame_id)
    out = MarkerArray()
    out.markers.append(_delete_all(header))
    for k, body in enumerate(frame.bodies):
        b = k if body_indices is None else int(body_indices[k])
        ns = f"{NS_PREFIX}{int(body.tracking_id)}"
        rgb = _BODY_RGB[b % len(_BODY_RGB)]
        for j in range(N_JOINTS):
            p = body.positions_m[j]
            if not np.isfinite(p).all():
                continue
            q = body.orientations_wxyz[j]
            q_xyzw = (q[1], q[2], q[3], q[0]) if np.isfinite(q).all() else (0.0, 0.0, 0.0, 1.0)
            alpha = STATE_ALPHA.get(int(body.states[j]), 0.0)
            out.markers.append(_joint_marker(header, ns, b * JOINT_ID_STRIDE + j, p, q_xyzw, rgb, alpha))
    return out


def markers_from_positions(
    positions_m: dict[int, np.ndarray],
    stamp: Time,
    frame_id: str = DEFAULT_FRAME_ID,
    ns: str = "kinect_ukf",
    body_index: int = 0,
) -> MarkerArray:
    """MarkerArray of filtered joint positions ``{joint_index: (3,) m}``, all drawn as tracked
    (alpha 1), ids ``body_index * 100 + joint_index``; non-finite positions are skipped."""
    header = Header(stamp=stamp, frame_id=frame_id)
    out = MarkerArray()
    out.markers.append(_delete_all(header))
    rgb = (0.1, 0.6, 1.0)
    for j in sorted(positions_m):
        p = np.asarray(positions_m[j], dtype=float)
        if not np.isfinite(p).all():
            continue
        out.markers.append(
            _joint_marker(header, ns, body_index * JOINT_ID_STRIDE + j, p, (0.0, 0.0, 0.0, 1.0), rgb, 1.0)
        )
    return out


# --- Frame <-> PointCloud2 (the compact wire frame) -----------------------------------------

_POINT_FIELDS = tuple(PointField(name=n, offset=o, datatype=t, count=1) for n, o, t in body_points.FIELDS)


def points_msg_from_frame(
    frame: Frame, stamp: Time, frame_id: str = DEFAULT_FRAME_ID, body_indices: list[int] | None = None
) -> PointCloud2:
    """sensor_msgs/PointCloud2 of every body of ``frame`` (layout: :mod:`kinect_ukf_ros.io.body_points`);
    the same frame :func:`markers_from_frame` sends, in Kinect v2 camera space. Parameters as there."""
    points = body_points.points_from_frame(frame, body_indices)
    return PointCloud2(
        header=Header(stamp=stamp, frame_id=frame_id),
        height=1,
        width=int(points.size),
        fields=list(_POINT_FIELDS),
        is_bigendian=False,
        point_step=body_points.POINT_STEP,
        row_step=body_points.POINT_STEP * int(points.size),
        data=points.tobytes(),
        is_dense=True,
    )


_POINTS_LAYOUT = cdr.cloud_layout_run(body_points.FIELDS, body_points.POINT_STEP)


def serialized_points_from_frame(
    frame: Frame, stamp: Time, frame_id: str = DEFAULT_FRAME_ID, body_indices: list[int] | None = None
) -> bytes:
    """:func:`points_msg_from_frame` serialized, the same bytes (what the driver publishes: rclpy then
    converts and serializes no Python message, and the twelve fields are serialized once)."""
    points = body_points.points_from_frame(frame, body_indices)
    return cdr.cloud_bytes(
        stamp.sec, stamp.nanosec, frame_id, int(points.size), _POINTS_LAYOUT, body_points.POINT_STEP, points.tobytes()
    )


def frame_from_points(msg: PointCloud2, origin_ns: int = 0) -> DecodedFrame:
    """Decode a skeleton PointCloud2 into a Frame (:func:`kinect_ukf_ros.io.body_points.frame_from_cloud`).
    Raises CloudLayoutError for a cloud that is not a skeleton frame."""
    return body_points.frame_from_cloud(msg, origin_ns)


_CLOUD_DTYPES: dict[tuple, tuple] = {}  # (id of a cdr field list, point_step, big-endian) -> (the list, its dtype)


def frame_from_serialized_points(raw: bytes, origin_ns: int = 0) -> DecodedFrame:
    """:func:`frame_from_points` of a serialized PointCloud2 (a ``raw=True`` subscription's message), read
    straight from the bytes (:mod:`.cdr`); bytes that are not little-endian CDR are deserialized by rclpy
    first. Raises CloudLayoutError for a cloud that is not a skeleton frame or bytes that end early."""
    try:
        f = cdr.cloud_fields(raw)
    except cdr.SerializedError as exc:
        raise CloudLayoutError(f"PointCloud2 bytes: {exc}") from None
    if f is None:
        from rclpy.serialization import deserialize_message

        try:
            msg = deserialize_message(raw, PointCloud2)
        except Exception as exc:  # whatever rclpy raises for bytes it cannot read
            raise CloudLayoutError(f"PointCloud2 bytes that do not deserialize: {exc}") from None
        return frame_from_points(msg, origin_ns)
    fields = f["fields"]
    # cdr returns one list object per run of identical field bytes; the entry holds it, so its id stays its own.
    key = (id(fields), f["point_step"], f["is_bigendian"])
    entry = _CLOUD_DTYPES.get(key)
    if entry is None or entry[0] is not fields:
        if len(_CLOUD_DTYPES) > 32:
            _CLOUD_DTYPES.clear()
        entry = _CLOUD_DTYPES[key] = (fields, body_points.layout_dtype(fields, f["point_step"], f["is_bigendian"]))
    dtype = entry[1]
    return body_points.frame_from_points_dtype(
        dtype,
        f["data"],
        f["width"] * f["height"],
        Time(sec=f["sec"], nanosec=f["nanosec"]),
        f["frame_id"],
        origin_ns,
    )


# --- MarkerArray -> Frame -------------------------------------------------------------------


def frame_from_markers(msg: MarkerArray, origin_ns: int = 0, convention: str = "kinect_v2") -> DecodedFrame:
    """Decode a skeleton MarkerArray (module docstring convention) into a Frame:
    :func:`kinect_ukf_ros.io.markers.frame_from_marker_fields` of ``msg.markers``."""
    return frame_from_marker_fields(msg.markers, origin_ns=origin_ns, convention=convention)


def finite_or_zero(values) -> list[float]:
    """Floats for a message field; non-finite values become 0.0 (never publish NaN)."""
    a = np.asarray(values, dtype=float).ravel()
    return np.where(np.isfinite(a), a, 0.0).tolist()


# --- one chain's StepResult <-> sensor_msgs/JointState (kinect_ukf/<chain>/state) -----------
#
# Layout (float64 throughout, so the merger works on the filter's exact numbers):
#   name[i] = <dof>                    position = angle (rad), velocity = angular velocity (rad/s)
#   name[i] = length_<parent>_<child>  position = link length (m)
#   name[i] = <joint>_x | _y | _z      position = filtered joint position (m), chain.joint_names order,
#                                      in the axes of header.frame_id (see ``axes``)
#   name[i] = root_velocity_x|_y|_z    position = root velocity (m/s), same axes
#   name[i] = nis | n_observed | predict_only (0/1) | n_gated
#                                      position = that value of the frame (FRAME_VALUES; n_gated optional)
#   name[i] = <counter>                position = that counter of the chain, one entry per field of
#                                      core.counters.ChainCounters (COUNTER_NAMES: repairs, reinits,
#                                      divergences, dropped, gated_total, ...); optional for readers: a
#                                      message without one reads it as 0
#   name[i] = sd_<dof>                 position = SD of the angle (rad), velocity = SD of the angular
#                                      velocity (rad/s), from the filter's covariance (optional)
#   name[i] = axes                     position = index in CONVENTIONS of the frame axes positions are in
#                                      (0 kinect_v2 camera space, 1 azure_k4abt; optional, 0 when absent)
#   name[i] = person_id_hi | person_id_lo   the followed body's tracking id, in two 32-bit halves (a
#                                      64-bit Kinect id does not fit a float64 exactly); -1, -1: none
#   name[i] = time_jumps_back          times the filter's input time jumped back and the chain calibrated
#                                      again (the merger starts a new timeline when it grows)
# velocity is 0 for every entry but the DOFs and the SDs; effort is empty. header.stamp = the capture
# stamp of the input frame, header.frame_id = the skeleton's frame. Entries are in this order, but
# readers look them up by name.

#: The frame's own values (StepResult fields) in the state message; ``n_gated`` is optional for readers.
FRAME_VALUES = ("nis", "n_observed", "predict_only", "n_gated")
#: Where the state message says who and in which axes (layout above).
STATE_EXTRAS = ("axes", "person_id_hi", "person_id_lo", "time_jumps_back")


def state_names(chain) -> list[str]:
    """JointState names of a chain's state message (layout above)."""
    names = _STATE_NAMES.get(chain.name)
    if names is None:
        names = _STATE_NAMES[chain.name] = tuple(_build_state_names(chain))
    return list(names)


_STATE_NAMES: dict[str, tuple[str, ...]] = {}  # chain name -> its state message's names (built once)


def _build_state_names(chain) -> list[str]:
    names = list(chain.dof_names) + list(chain.link_names)
    names += [f"{j}_{c}" for j in chain.joint_names for c in "xyz"]
    names += [f"root_velocity_{c}" for c in "xyz"]
    names += list(FRAME_VALUES) + list(COUNTER_NAMES)
    names += [f"sd_{d}" for d in chain.dof_names]
    names += list(STATE_EXTRAS)
    return names


def _person_halves(person_id) -> tuple[float, float]:
    if person_id is None or int(person_id) < 0:
        return -1.0, -1.0
    person_id = int(person_id) & 0xFFFFFFFFFFFFFFFF
    return float(person_id >> 32), float(person_id & 0xFFFFFFFF)


def state_msg_from_result(
    result,
    chain,
    stamp: Time,
    frame_id: str = DEFAULT_FRAME_ID,
    axes: str = "kinect_v2",
    person_id: int | None = None,
    time_jumps_back: int = 0,
):
    """sensor_msgs/JointState of one StepResult (layout above); positions turned into ``axes``."""
    position, velocity = _state_values(result, chain, axes, person_id, time_jumps_back)
    msg = JointState()
    msg.header = Header(stamp=stamp, frame_id=frame_id)
    msg.name = state_names(chain)
    msg.position = array.array("d", position.tobytes())
    msg.velocity = array.array("d", velocity.tobytes())
    return msg


def serialized_state_from_result(
    result,
    chain,
    stamp: Time,
    frame_id: str = DEFAULT_FRAME_ID,
    axes: str = "kinect_v2",
    person_id: int | None = None,
    time_jumps_back: int = 0,
) -> bytes:
    """:func:`state_msg_from_result` serialized (what the filter publishes: rclpy then converts no Python
    message, and the hundred names are serialized once per chain, :func:`cdr.names_run`)."""
    position, velocity = _state_values(result, chain, axes, person_id, time_jumps_back)
    names = _STATE_NAME_RUNS.get(chain.name)
    if names is None:
        names = _STATE_NAME_RUNS[chain.name] = cdr.names_run(state_names(chain))
    return cdr.joint_state_bytes(int(stamp.sec), int(stamp.nanosec), frame_id, names, position, velocity)


_STATE_NAME_RUNS: dict[str, bytes] = {}  # chain name -> its state names, serialized


def _state_values(result, chain, axes: str, person_id, time_jumps_back: int) -> tuple[np.ndarray, np.ndarray]:
    """``(position, velocity)`` of a chain state message (layout above), non-finite values as 0."""
    n_dof, n_link, n_joint = len(chain.dof_names), len(chain.link_names), len(chain.joint_names)
    at = n_dof + n_link + 3 * n_joint + 3  # where the frame's values begin
    sd_at = at + len(FRAME_VALUES) + len(COUNTER_NAMES)
    # position and velocity side by side, filled in place (one buffer, no list per part)
    out = np.zeros((2, sd_at + n_dof + len(STATE_EXTRAS)))
    position, velocity = out
    position[:n_dof] = result.angles_rad
    position[n_dof : n_dof + n_link] = result.lengths_m
    joints = np.asarray(result.positions_m, dtype=float).reshape(-1, 3)
    position[n_dof + n_link : at - 3] = input_axes_from_kinect(joints, axes).reshape(-1)
    position[at - 3 : at] = input_axes_from_kinect(result.root_velocity_m_s, axes)
    position[at : at + 4] = (result.nis, result.n_observed, bool(result.predict_only), result.n_gated)
    position[at + 4 : sd_at] = [getattr(result, k) for k in COUNTER_NAMES]
    angle_sd = getattr(result, "angle_sd_rad", None)
    vel_sd = getattr(result, "velocity_sd_rad_s", None)
    if angle_sd is not None:
        position[sd_at : sd_at + n_dof] = angle_sd
    if vel_sd is not None:
        velocity[sd_at : sd_at + n_dof] = vel_sd
    position[sd_at + n_dof :] = (CONVENTIONS.index(axes), *_person_halves(person_id), time_jumps_back)
    velocity[:n_dof] = result.velocities_rad_s
    out[~np.isfinite(out)] = 0.0  # never publish NaN
    return position, velocity


def state_extras(msg) -> tuple[str, int | None, int]:
    """``(axes, person_id, time_jumps_back)`` of a chain state message (layout above);
    ``("kinect_v2", None, 0)`` where absent."""
    return _state_layout(msg.name).extras(msg.position)


class _StateLayout:
    """Where each entry of a chain state message sits, for one list of names (a publisher sends the same
    names in every message, so the merger looks them up once, not twice per message)."""

    def __init__(self, names) -> None:
        self.names = list(names)
        self.index = {n: i for i, n in enumerate(self.names)}
        self._chains: dict[str, tuple] = {}

    def extras(self, pos) -> tuple[str, int | None, int]:
        index = self.index
        axes = "kinect_v2"
        if "axes" in index:
            k = int(pos[index["axes"]])
            axes = CONVENTIONS[k] if 0 <= k < len(CONVENTIONS) else "kinect_v2"
        person = None
        if "person_id_hi" in index and "person_id_lo" in index:
            hi, lo = pos[index["person_id_hi"]], pos[index["person_id_lo"]]
            if hi >= 0 and lo >= 0:
                person = (int(hi) << 32) | int(lo)
        jumps = int(pos[index["time_jumps_back"]]) if "time_jumps_back" in index else 0
        return axes, person, jumps

    def of_chain(self, chain) -> tuple:
        """Index arrays of ``chain``'s entries (KeyError if one is missing): joint positions, DOFs, links,
        root velocity, SDs (None if any is missing), and the counters present with their index."""
        got = self._chains.get(chain.name)
        if got is None:
            index = self.index

            def at(names):
                return np.array([index[n] for n in names], dtype=np.intp)

            sd_names = [f"sd_{d}" for d in chain.dof_names]
            got = self._chains[chain.name] = (
                at([f"{j}_{c}" for j in chain.joint_names for c in "xyz"]),
                at(chain.dof_names),
                at(chain.link_names),
                at([f"root_velocity_{c}" for c in "xyz"]),
                at(sd_names) if all(n in index for n in sd_names) else None,
                [(k, index[k]) for k in COUNTER_NAMES if k in index],
            )
        return got


_LAYOUTS: list[_StateLayout] = []  # the last few name lists seen (one per chain and publisher layout)


def _state_layout(names) -> _StateLayout:
    for layout in _LAYOUTS:
        if layout.names == names:
            return layout
    layout = _StateLayout(names)
    _LAYOUTS.insert(0, layout)
    del _LAYOUTS[8:]
    return layout


def state_from_serialized(raw: bytes):
    """A serialized JointState (a ``raw=True`` subscription's message) as an object with what
    :func:`result_from_state_msg` and :func:`state_extras` read: ``header`` (``stamp`` a
    builtin_interfaces/Time, ``frame_id``), ``name``, ``position``, ``velocity``, ``effort`` (read from the
    bytes, :mod:`.cdr`; bytes that are not little-endian CDR: the message rclpy deserializes). Raises
    ValueError for bytes that are not a JointState."""
    f = cdr.state_fields(raw)  # SerializedError is a ValueError
    if f is None:
        from rclpy.serialization import deserialize_message

        try:
            return deserialize_message(raw, JointState)
        except Exception as exc:  # whatever rclpy raises for bytes it cannot read
            raise ValueError(f"JointState bytes that do not deserialize: {exc}") from None
    return SimpleNamespace(
        header=SimpleNamespace(stamp=Time(sec=f["sec"], nanosec=f["nanosec"]), frame_id=f["frame_id"]),
        name=f["name"],
        position=f["position"],
        velocity=f["velocity"],
        effort=f["effort"],
    )


def result_from_state_msg(msg, chain, profile: str = ""):
    """StepResult (core.step_result) back from a chain state JointState, in Kinect v2 camera space
    whatever ``axes`` the message is in; ``time_s`` is the header stamp in seconds. Raises KeyError if
    an entry is missing."""
    layout = _state_layout(msg.name)
    index = layout.index
    pos = np.asarray(msg.position, dtype=float)
    vel = np.asarray(msg.velocity, dtype=float)
    axes = layout.extras(pos)[0]
    joints, dofs, links, root_vel, sds, counters = layout.of_chain(chain)
    return StepResult(
        chain=chain.name,
        time_s=ns_from_time_msg(msg.header.stamp) * 1e-9,
        positions_m=input_axes_from_kinect(pos[joints].reshape(-1, 3), axes),
        angles_rad=pos[dofs],
        velocities_rad_s=vel[dofs],
        lengths_m=pos[links],
        root_velocity_m_s=input_axes_from_kinect(pos[root_vel], axes),
        nis=float(pos[index["nis"]]),
        n_observed=int(pos[index["n_observed"]]),
        predict_only=bool(pos[index["predict_only"]]),
        n_gated=int(pos[index["n_gated"]]) if "n_gated" in index else 0,
        profile=profile,
        angle_sd_rad=pos[sds] if sds is not None else None,
        velocity_sd_rad_s=vel[sds] if sds is not None else None,
        **{k: int(pos[i]) for k, i in counters},
    )
