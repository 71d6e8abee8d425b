"""The graph's per-frame messages as serialized bytes (no rclpy import): read, and written.

A filter takes ``kinect/body_points`` (sensor_msgs/PointCloud2) and the merger the chains' states
(sensor_msgs/JointState) as serialized messages (``raw=True`` subscriptions) and reads only what they use,
instead of rclpy building the whole Python message first (for a cloud: the message, its header and
twelve PointField objects, about 0.1 ms in rclpy). The parts that repeat from message to message of a
publisher (the cloud's field list, the state's names) are recognised by their bytes and parsed once.

Serialized form: the 4-byte encapsulation header, then the message in plain CDR (DDS XCDR1; every
primitive aligned to its size counted from the end of the encapsulation header; a string is a uint32
length counting its NUL, the bytes and the NUL; a sequence a uint32 count and its elements). Only
little-endian CDR (encapsulation ``00 01``, what Fast DDS and Cyclone DDS write on x86 and ARM) is read
here: :func:`cloud_fields` and :func:`state_fields` return None for anything else, and the caller then
deserializes the message the usual way (rclpy), so no message is ever read differently.

Written: the driver's cloud (:func:`cloud_bytes`) and the filters' and merger's JointStates
(:func:`joint_state_bytes`), published as bytes (``Publisher.publish(bytes)``), so rclpy converts and
serializes no Python message; the parts that repeat (the cloud's fields, the names) are serialized once.
"""

from __future__ import annotations

import struct
from types import SimpleNamespace

import numpy as np

#: Encapsulation header of little-endian plain CDR.
CDR_LE = b"\x00\x01"

_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iII")  # sec, nanosec, the frame_id's length
_U32X2 = struct.Struct("<II")
_U32X3 = struct.Struct("<III")


class SerializedError(ValueError):
    """Serialized bytes that end before the message does, or hold an impossible length."""


def _align(o: int, n: int) -> int:
    """Offset ``o`` (from the buffer's start) aligned to ``n`` bytes counted after the encapsulation header."""
    return o + (-(o - 4) % n)


def _string(raw: bytes, o: int) -> tuple[str, int]:
    o = _align(o, 4)
    (n,) = _U32.unpack_from(raw, o)
    if n == 0 or o + 4 + n > len(raw):
        raise SerializedError("a string longer than the message")
    return raw[o + 4 : o + 3 + n].decode("utf-8", "replace"), o + 4 + n


def _header(raw: bytes) -> tuple[int, int, str, int]:
    """``(sec, nanosec, frame_id, offset after the header)`` of a message that starts with std_msgs/Header."""
    sec, nanosec, n = _STAMP.unpack_from(raw, 4)
    if n == 0 or 16 + n > len(raw):
        raise SerializedError("a frame_id longer than the message")
    return sec, nanosec, raw[16 : 15 + n].decode("utf-8", "replace"), 16 + n


class _Repeats:
    """The last few byte runs seen at one place of a message, with what they parsed to."""

    def __init__(self) -> None:
        self.known: list[tuple[bytes, object]] = []

    def match(self, raw: bytes, o: int):
        for run, parsed in self.known:
            if raw.startswith(run, o):
                return run, parsed
        return None

    def add(self, run: bytes, parsed) -> None:
        self.known.insert(0, (run, parsed))
        del self.known[4:]

    def sequence(self, raw: bytes, o: int, read_item, what: str) -> tuple[list, int]:
        """``(items, offset after the sequence)`` of the CDR sequence at ``o`` (a uint32 count, then each item
        read by ``read_item(raw, o) -> (item, o)``), parsed once per distinct byte run and then recognised.
        Raises :class:`SerializedError` (naming ``what``) for a count larger than the message."""
        seen = self.match(raw, o)
        if seen is not None:
            run, items = seen
            return items, o + len(run)
        start = o
        (count,) = _U32.unpack_from(raw, o)
        o += 4
        if count > len(raw):
            raise SerializedError(f"more {what} than bytes")
        items = []
        for _ in range(count):
            item, o = read_item(raw, o)
            items.append(item)
        self.add(raw[start:o], items)
        return items, o


_CLOUD_FIELDS = _Repeats()


def _point_field(raw: bytes, o: int) -> tuple[SimpleNamespace, int]:
    """One sensor_msgs/PointField at ``o``: ``(field, offset after it)``."""
    name, o = _string(raw, o)
    o = _align(o, 4)
    (offset,) = _U32.unpack_from(raw, o)
    datatype = raw[o + 4]
    o = _align(o + 5, 4)
    (n,) = _U32.unpack_from(raw, o)
    return SimpleNamespace(name=name, offset=offset, datatype=datatype, count=n), o + 4


def cloud_fields(raw: bytes) -> dict | None:
    """The fields of a serialized sensor_msgs/PointCloud2 that a skeleton decoder reads: ``sec``,
    ``nanosec``, ``frame_id``, ``height``, ``width``, ``fields`` (objects with ``name``, ``offset``,
    ``datatype``, ``count``; the same list object for every message with the same field bytes),
    ``is_bigendian``, ``point_step``, ``data`` (a memoryview into ``raw``); None where ``raw`` is not
    little-endian CDR. Raises :class:`SerializedError` for bytes that end too early."""
    if raw[:2] != CDR_LE:
        return None
    try:
        sec, nanosec, frame_id, o = _header(raw)
        o = _align(o, 4)
        height, width = _U32X2.unpack_from(raw, o)
        o += 8
        fields, o = _CLOUD_FIELDS.sequence(raw, o, _point_field, "fields")
        is_bigendian = bool(raw[o])
        o = _align(o + 1, 4)
        point_step, _row_step, n_data = _U32X3.unpack_from(raw, o)
        o += 12
        if o + n_data > len(raw):
            raise SerializedError("a data field longer than the message")
    except (struct.error, IndexError):
        raise SerializedError("the message ends early") from None
    return {
        "sec": sec,
        "nanosec": nanosec,
        "frame_id": frame_id,
        "height": height,
        "width": width,
        "fields": fields,
        "is_bigendian": is_bigendian,
        "point_step": point_step,
        "data": memoryview(raw)[o : o + n_data],
    }


_STATE_NAMES = _Repeats()


def state_fields(raw: bytes) -> dict | None:
    """The fields of a serialized sensor_msgs/JointState: ``sec``, ``nanosec``, ``frame_id``, ``name`` (a
    list; the same list object for every message with the same name bytes), ``position``, ``velocity``,
    ``effort`` (float64 arrays, read-only views into ``raw``); None where ``raw`` is not little-endian CDR.
    Raises :class:`SerializedError` for bytes that end too early."""
    if raw[:2] != CDR_LE:
        return None
    try:
        sec, nanosec, frame_id, o = _header(raw)
        o = _align(o, 4)
        names, o = _STATE_NAMES.sequence(raw, o, _string, "names")
        arrays = []
        for _ in range(3):
            o = _align(o, 4)
            (n,) = _U32.unpack_from(raw, o)
            o = _align(o + 4, 8) if n else o + 4
            if o + 8 * n > len(raw):
                raise SerializedError("a sequence longer than the message")
            arrays.append(np.frombuffer(raw, dtype="<f8", count=n, offset=o))
            o += 8 * n
    except (struct.error, IndexError):
        raise SerializedError("the message ends early") from None
    return {
        "sec": sec,
        "nanosec": nanosec,
        "frame_id": frame_id,
        "name": names,
        "position": arrays[0],
        "velocity": arrays[1],
        "effort": arrays[2],
    }


# --- writing --------------------------------------------------------------------------------


def _pad(out: bytearray, n: int) -> None:
    out += b"\0" * (-(len(out) - 4) % n)


def names_run(names) -> bytes:
    """The serialized ``name`` field of a JointState (count, then each string), padded to 4 bytes: built once
    per list of names and handed to :func:`joint_state_bytes` for every message with them."""
    out = bytearray(4)  # counted as if after the encapsulation header: the run starts aligned
    out += _U32.pack(len(names))
    for name in names:
        b = name.encode("utf-8") + b"\0"
        _pad(out, 4)
        out += _U32.pack(len(b)) + b
    _pad(out, 4)
    return bytes(out[4:])


def joint_state_bytes(sec: int, nanosec: int, frame_id: str, names: bytes, position, velocity) -> bytes:
    """A sensor_msgs/JointState serialized as rclpy would (little-endian CDR; padding written as zeros):
    header stamp ``sec``/``nanosec`` and ``frame_id``, the names of :func:`names_run`, ``position`` and
    ``velocity`` (float64 arrays), an empty effort. For a publisher's ``publish(bytes)``."""
    fid = frame_id.encode("utf-8") + b"\0"
    out = bytearray(CDR_LE + b"\0\0")
    out += _STAMP.pack(sec, nanosec, len(fid))
    out += fid
    _pad(out, 4)
    out += names
    for values in (position, velocity):
        a = np.ascontiguousarray(values, dtype="<f8")
        _pad(out, 4)
        out += _U32.pack(a.size)
        if a.size:
            _pad(out, 8)
            out += a.tobytes()
    _pad(out, 4)
    out += _U32.pack(0)  # effort
    return bytes(out)


def cloud_layout_run(fields, point_step: int) -> bytes:
    """The serialized run of a PointCloud2 from its ``fields`` (``(name, offset, datatype)`` triples, each
    with count 1) through ``point_step`` and ``row_step``'s place, little-endian (``is_bigendian`` false):
    built once per layout and handed to :func:`cloud_bytes` for every cloud of it."""
    out = bytearray(4)  # counted as if after the encapsulation header: the run starts aligned
    out += _U32.pack(len(fields))
    for name, offset, datatype in fields:
        b = name.encode("utf-8") + b"\0"
        _pad(out, 4)
        out += _U32.pack(len(b)) + b
        _pad(out, 4)
        out += _U32.pack(offset) + bytes((datatype,))
        _pad(out, 4)
        out += _U32.pack(1)
    out += b"\0"  # is_bigendian
    _pad(out, 4)
    out += _U32.pack(point_step)
    return bytes(out[4:])


def cloud_bytes(
    sec: int, nanosec: int, frame_id: str, width: int, layout: bytes, point_step: int, data: bytes
) -> bytes:
    """A sensor_msgs/PointCloud2 of one row of ``width`` points serialized as rclpy would (little-endian
    CDR; padding written as zeros): header stamp ``sec``/``nanosec`` and ``frame_id``, height 1, the
    layout of :func:`cloud_layout_run`, row_step ``width * point_step``, the points' bytes ``data`` and
    is_dense true. For a publisher's ``publish(bytes)``."""
    fid = frame_id.encode("utf-8") + b"\0"
    out = bytearray(CDR_LE + b"\0\0")
    out += _STAMP.pack(sec, nanosec, len(fid))
    out += fid
    _pad(out, 4)
    out += _U32X2.pack(1, width)
    out += layout
    out += _U32X2.pack(width * point_step, len(data))
    out += data
    out += b"\x01"  # is_dense
    return bytes(out)
