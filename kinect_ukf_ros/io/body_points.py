"""The compact skeleton frame: one ``sensor_msgs/PointCloud2`` point per joint (no ROS import).

The wire format between this package's driver and its filters (``kinect/body_points``); the
``visualization_msgs/MarkerArray`` of :mod:`.markers` stays the public, RViz-compatible one. Packing
and unpacking are a few numpy calls on the message's byte buffer, whatever the number of joints,
and work on anything shaped like the message (rclpy's, rosbags'), so this module imports neither
rclpy nor a message package.

Layout (docs/formats.md)
------------------------
``header.stamp`` = capture time, ``header.frame_id`` = the skeleton's frame (Kinect v2 camera space
axes), ``height = 1``, ``width`` = number of joints sent, ``is_bigendian = False``,
``point_step = 72``, ``row_step = 72 * width``, ``is_dense = True``. A frame with no body is a cloud
of width 0: its header still carries the stamp. Per point (offset, PointField datatype):

======================  ======  ========  =================================================
field                   offset  type      meaning
======================  ======  ========  =================================================
``x``, ``y``, ``z``     0-16    FLOAT64   joint position (m, Kinect v2 camera space)
``qx qy qz qw``         24-48   FLOAT64   joint orientation quaternion; NaN: unknown
``tracking_id_lo``      56      UINT32    low 32 bits of the body's 64-bit tracking id
``tracking_id_hi``      60      INT32     high 32 bits (the 8 bytes at 56 are the id as a
                                          little-endian int64; ids of 2**63 and more come
                                          back negative, Kinect v2's are below)
``joint``               64      UINT8     Kinect v2 ``JointType`` index 0..24
``state``               65      UINT8     0 not tracked, 1 inferred, 2 tracked (other
                                          values read as 0)
``body``                66      UINT8     the sensor's body slot 0..5
======================  ======  ========  =================================================

Bytes 67-71 are padding. Joints with no finite position are not sent (as in the MarkerArray), so a
not-tracked joint with a position is sent with state 0, and one without is absent; both decode to
the same Frame as the MarkerArray does. Readers look fields up by name and take their offsets,
types and the byte order from the message: only ``x``, ``y``, ``z`` and ``joint`` are required
(``state`` absent: tracked; ``body`` absent: 0; tracking id absent: the body slot; orientation
absent: unknown).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np

from ..core.skeleton import N_JOINTS, Body, Frame, TrackingState
from .markers import DecodedFrame

#: PointField datatype constants (sensor_msgs/PointField) -> numpy type code.
POINTFIELD_NUMPY = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
INT32, UINT32, UINT8, FLOAT64 = 5, 6, 2, 8

#: The fields this package writes: (name, offset, PointField datatype).
FIELDS: tuple[tuple[str, int, int], ...] = (
    ("x", 0, FLOAT64),
    ("y", 8, FLOAT64),
    ("z", 16, FLOAT64),
    ("qx", 24, FLOAT64),
    ("qy", 32, FLOAT64),
    ("qz", 40, FLOAT64),
    ("qw", 48, FLOAT64),
    ("tracking_id_lo", 56, UINT32),
    ("tracking_id_hi", 60, INT32),
    ("joint", 64, UINT8),
    ("state", 65, UINT8),
    ("body", 66, UINT8),
)
POINT_STEP = 72
_REQUIRED = ("x", "y", "z", "joint")
_MASK64 = (1 << 64) - 1
#: numpy dtype of one point as this package writes it.
POINT_DTYPE = np.dtype(
    {
        "names": [f[0] for f in FIELDS],
        "formats": ["<" + POINTFIELD_NUMPY[f[2]] for f in FIELDS],
        "offsets": [f[1] for f in FIELDS],
        "itemsize": POINT_STEP,
    }
)


class CloudLayoutError(ValueError):
    """A PointCloud2 that is not a skeleton frame (required field missing, sizes that do not add up)."""


def points_from_frame(frame: Frame, body_indices: Iterable[int] | None = None) -> np.ndarray:
    """The points (structured array of :data:`POINT_DTYPE`, one per joint sent) of every body of ``frame``.

    Parameters
    ----------
    frame : Frame
    body_indices : iterable of int, optional
        The sensor body slot of each body (0..5); default: its position in ``frame.bodies``.

    Returns
    -------
    ndarray, shape (n,)
        Bodies in ``frame.bodies`` order, joints in index order; joints with no finite position left out.
        ``.tobytes()`` is the message's ``data``.
    """
    bodies = frame.bodies
    if not bodies:
        return np.zeros(0, POINT_DTYPE)
    # Each point is 9 float64 slots: x y z qx qy qz qw, the tracking id (int64 of lo | hi << 32), then the
    # bytes joint, state, body and padding; filled per body in place, then the joints with a position kept.
    slots = range(len(bodies)) if body_indices is None else list(body_indices)
    raw = np.zeros((len(bodies), N_JOINTS, 9))
    ids = raw.view(np.int64)
    small = raw.view(np.uint8).reshape(len(bodies), N_JOINTS, POINT_STEP)
    for k, (b, slot) in enumerate(zip(bodies, slots)):
        raw[k, :, :3] = b.positions_m
        q = b.orientations_wxyz
        raw[k, :, 3:6] = q[:, 1:]
        raw[k, :, 6] = q[:, 0]
        ids[k, :, 7] = np.array(int(b.tracking_id) & _MASK64, dtype=np.uint64).view(np.int64)
        small[k, :, 65] = b.states
        small[k, :, 66] = np.asarray(slot, dtype=np.int64)
    small[:, :, 64] = _JOINT_INDEX_U8
    raw = raw.reshape(-1, 9)
    quat = raw[:, 3:7]
    quat[~np.isfinite(quat).all(axis=1)] = np.nan
    return raw[np.isfinite(raw[:, :3]).all(axis=1)].view(POINT_DTYPE).reshape(-1)


_JOINT_INDEX_U8 = np.arange(N_JOINTS, dtype=np.uint8)


_DTYPES: dict[tuple, np.dtype] = {}  # layouts seen (one or two per publisher), so each message costs no dtype build
_DTYPES[(FIELDS, POINT_STEP, False)] = POINT_DTYPE  # this package's own: read by _own_columns


def layout_dtype(fields: Iterable[Any], point_step: int, big_endian: bool) -> np.dtype:
    """The numpy dtype of one point of a cloud with ``fields`` (PointField-shaped), ``point_step`` and byte
    order; this package's own layout gives :data:`POINT_DTYPE`. Raises CloudLayoutError (module docstring)."""
    key = (tuple((f.name, int(f.offset), int(f.datatype)) for f in fields), int(point_step), bool(big_endian))
    dtype = _DTYPES.get(key)
    if dtype is None:
        dtype = _build_dtype(*key)
        if len(_DTYPES) < 64:
            _DTYPES[key] = dtype
    return dtype


def _build_dtype(fields: tuple, point_step: int, big_endian: bool) -> np.dtype:
    order = ">" if big_endian else "<"
    names, formats, offsets = [], [], []
    for name, offset, datatype in fields:
        code = POINTFIELD_NUMPY.get(datatype)
        if code is None or name in names:
            continue
        names.append(name)
        formats.append(order + code)
        offsets.append(offset)
    missing = [n for n in _REQUIRED if n not in names]
    if missing:
        raise CloudLayoutError(f"PointCloud2 without the field(s) {', '.join(missing)}")
    try:
        return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": int(point_step)})
    except ValueError as exc:  # a field beyond point_step
        raise CloudLayoutError(f"PointCloud2 fields do not fit point_step {point_step}: {exc}") from None


def _columns(buf: np.ndarray, n: int, dtype: np.dtype) -> tuple:
    """``(pos, joint, slot, tid, quat, state)`` of the ``n`` points in ``buf`` read with ``dtype`` (any layout
    with the required fields): positions (n, 3) float; joint, body slot and tracking id int64 (joint -1
    for a negative index); quaternion (n, 4) w x y z, NaN rows where any part is not finite; state int8,
    0 where out of range."""
    pts = buf[: n * dtype.itemsize].view(dtype) if n else np.zeros(0, dtype)
    names = dtype.names
    pos = np.stack([pts["x"], pts["y"], pts["z"]], axis=1).astype(float)
    joint = pts["joint"].astype(np.int64)
    joint[joint < 0] = N_JOINTS  # a negative index is out of range too
    slot = pts["body"].astype(np.int64) if "body" in names else np.zeros(n, np.int64)
    if "tracking_id_lo" in names and "tracking_id_hi" in names:
        tid = (pts["tracking_id_hi"].astype(np.int64) << 32) | (pts["tracking_id_lo"].astype(np.int64) & 0xFFFFFFFF)
    else:
        tid = slot.copy()
    if all(k in names for k in ("qx", "qy", "qz", "qw")):
        quat = np.stack([pts["qw"], pts["qx"], pts["qy"], pts["qz"]], axis=1).astype(float)
        quat[~np.isfinite(quat).all(axis=1)] = np.nan
    else:
        quat = np.full((n, 4), np.nan)
    if "state" in names:
        state = pts["state"].astype(np.int64)
        state = np.where((state >= 0) & (state <= int(TrackingState.TRACKED)), state, 0).astype(np.int8)
    else:
        state = np.full(n, int(TrackingState.TRACKED), np.int8)
    return pos, joint, slot, tid, quat, state


def _own_columns(buf: np.ndarray, n: int) -> tuple:
    """:func:`_columns` of points in this package's own layout (:data:`POINT_DTYPE`), read as 9 float64
    slots and bytes per point instead of field by field: the same values."""
    raw = buf[: n * POINT_STEP]
    slots = raw.view("<f8").reshape(n, 9)
    small = raw.reshape(n, POINT_STEP)
    quat = slots[:, (6, 3, 4, 5)]
    quat[~np.isfinite(quat).all(axis=1)] = np.nan
    state = small[:, 65]
    state = np.where(state <= int(TrackingState.TRACKED), state, 0).astype(np.int8)
    return slots[:, :3], small[:, 64], small[:, 66], raw.view("<i8").reshape(n, 9)[:, 7], quat, state


def _one_body(slot: np.ndarray, tid: np.ndarray) -> bool:
    """Whether non-empty points ``slot``/``tid`` are all of one body (one slot, one tracking id)."""
    return bool((slot == slot[0]).all() and (tid == tid[0]).all())


def _body_groups(slot: np.ndarray, tid: np.ndarray) -> list[tuple[Any, Any, Any]]:
    """``(body slot, tracking id, selection of its points)`` of each body in non-empty ``slot``/``tid``, by
    slot, then id: a few bodies, one pass each, not one per point (one body, the usual frame: no sort)."""
    if _one_body(slot, tid):
        return [(slot[0], tid[0], slice(None))]
    groups = []
    for b_slot in np.unique(slot):
        in_slot = slot == b_slot
        for b_id in np.unique(tid[in_slot]):
            groups.append((b_slot, b_id, in_slot & (tid == b_id)))
    return groups


def frame_from_cloud(msg: Any, origin_ns: int = 0) -> DecodedFrame:
    """:func:`frame_from_cloud_fields` of a PointCloud2 message: rclpy's or a bag reader's (only its
    attributes are read, so this stays free of ROS imports)."""
    return frame_from_cloud_fields(
        msg.fields,
        msg.data,
        msg.width,
        msg.height,
        msg.point_step,
        msg.is_bigendian,
        msg.header.stamp,
        msg.header.frame_id,
        origin_ns,
    )


def frame_from_cloud_fields(
    fields: Iterable[Any],
    data,
    width: int,
    height: int,
    point_step: int,
    is_bigendian: bool,
    stamp: Any,
    frame_id: str,
    origin_ns: int = 0,
) -> DecodedFrame:
    """Decode one skeleton PointCloud2's fields (module docstring layout) into a Frame.

    Parameters
    ----------
    fields : iterable of PointField-shaped objects (``name``, ``offset``, ``datatype``)
    data : bytes-like
        The message's ``data`` (rclpy: ``array.array('B')``; rosbags: ndarray of uint8).
    width, height, point_step, is_bigendian
        The message's fields of those names; rows are taken back to back (``row_step`` unused).
    stamp : builtin_interfaces/Time-shaped (``sec``, ``nanosec``)
    frame_id : str
    origin_ns : int
        Stamp (ns) that is time 0 of ``frame.time_s``.

    Returns
    -------
    DecodedFrame
        Bodies keyed by (body slot, tracking id), in that order, as :func:`.markers.frame_from_marker_fields`
        gives them; joints not sent are NaN with state NOT_TRACKED; points with a joint index out of range
        are counted in ``dropped_unknown_id``, points with a non-finite position in ``dropped_non_finite``;
        ``axes`` is ``kinect_v2``.

    Raises
    ------
    CloudLayoutError
        A required field missing, or fewer bytes than ``width * height * point_step``.
    """
    dtype = layout_dtype(fields, point_step, bool(is_bigendian))
    return frame_from_points_dtype(dtype, data, int(width) * int(height), stamp, frame_id, origin_ns)


def frame_from_points_dtype(
    dtype: np.dtype, data, n: int, stamp: Any, frame_id: str, origin_ns: int = 0
) -> DecodedFrame:
    """:func:`frame_from_cloud_fields` of ``n`` points of the layout :func:`layout_dtype` gave ``dtype``
    (for a reader that knows the layout of a run of messages)."""
    buf = np.frombuffer(data, dtype=np.uint8)
    if buf.size < n * dtype.itemsize:
        raise CloudLayoutError(f"PointCloud2 of {n} points of {dtype.itemsize} bytes holds only {buf.size} bytes")
    if dtype is POINT_DTYPE:
        pos, joint, slot, tid, quat, state = _own_columns(buf, n)
        body = _whole_body(pos, joint, slot, tid, quat, state)
        if body is not None:  # the usual frame: the same Frame, without the general path's masks
            return _decoded(stamp, frame_id, origin_ns, [body], [int(slot[0])], 0, 0)
    else:
        pos, joint, slot, tid, quat, state = _columns(buf, n, dtype)
    known = joint < N_JOINTS
    finite = np.isfinite(pos).all(axis=1)
    use = known & finite
    bodies = []
    slots = []
    if use.any():
        j_use, p_use, q_use, s_use = joint[use], pos[use], quat[use], state[use]
        for b_slot, b_id, sel in _body_groups(slot[use], tid[use]):
            body = Body(
                tracking_id=int(b_id),
                positions_m=np.full((N_JOINTS, 3), np.nan),
                states=np.zeros(N_JOINTS, dtype=np.int8),
            )
            j = j_use[sel]
            body.positions_m[j] = p_use[sel]
            body.orientations_wxyz[j] = q_use[sel]
            body.states[j] = s_use[sel]
            bodies.append(body)
            slots.append(int(b_slot))
    return _decoded(stamp, frame_id, origin_ns, bodies, slots, int((~known).sum()), int((known & ~finite).sum()))


def _decoded(stamp, frame_id, origin_ns, bodies, slots, unknown: int, non_finite: int) -> DecodedFrame:
    stamp_ns = int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
    frame = Frame(time_s=(stamp_ns - origin_ns) * 1e-9, bodies=bodies)
    return DecodedFrame(
        stamp_ns=stamp_ns,
        stamp=stamp,
        frame_id=frame_id,
        frame=frame,
        body_indices=slots,
        dropped_unknown_id=unknown,
        dropped_non_finite=non_finite,
        axes="kinect_v2",
    )


def _whole_body(pos, joint, slot, tid, quat, state) -> Body | None:
    """The one Body of points that are every joint once, in index order, of one body (one slot, one id), all
    with finite positions: this package's driver's frame with one person whose joints all have a position.
    Its arrays are what :func:`frame_from_points_dtype`'s general path builds for them (``quat`` and
    ``state`` are fresh arrays already); None for any other points."""
    if not (
        len(joint) == N_JOINTS and (joint == _JOINT_INDEX_U8).all() and _one_body(slot, tid) and np.isfinite(pos).all()
    ):
        return None
    return Body(tracking_id=int(tid[0]), positions_m=pos.copy(), states=state, orientations_wxyz=quat)
