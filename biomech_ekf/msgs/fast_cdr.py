"""Field-skipping readers of Jazzy ``visualization_msgs/MarkerArray`` and ``sensor_msgs/Imu`` CDR
bytes, for the live node and the bag reader (replay).

A mocap frame of 47 markers is ~20 kB of CDR with a dozen fields per marker that the
conversion never reads (texture, mesh, colours, ...). Building every field with the generic
deserialiser costs ~1.6 ms a frame; this reader builds only what
:func:`~biomech_ekf.msgs.conversions.marker_frame_from_marker_array` reads (header, ns, id,
action, position, text) in ~0.5 ms, as light objects with the same attribute names, so the one
conversion function serves both and the results are identical. A mocap stream repeats its
markers' layouts frame after frame (the same labels, the same empty fields), whichever of them
are visible: each marker's layout is remembered (:class:`_MarkerRecord`) and a marker that
repeats one is read at its offsets.

CDR (XCDR1, little-endian): after the 4-byte encapsulation header, every primitive is aligned
to its size relative to the start of the data; a string is a uint32 length (with its NUL)
and the bytes; a sequence is a uint32 count and the elements. The layout is Jazzy's
``Marker`` (with ``texture``, ``uv_coordinates``, ``mesh_file``); big-endian data is decoded
by the typestore instead.

``sensor_msgs/Imu`` has no optional field to skip, but its 37 doubles after the header are
contiguous: :func:`imu_view` reads them with one ``struct`` call (the generic deserialiser
builds six objects and three NumPy arrays per sample; 13 IMUs at 200 Hz are 2600
samples a second).

The bag reader uses these views only for topics whose recorded definition is Jazzy's (same
RIHS01 hash); other layouts go through the generic deserialiser.
"""

from __future__ import annotations

import struct
from collections import namedtuple
from dataclasses import dataclass
from typing import Any

from biomech_ekf.msgs import typestore as ts

_U32 = struct.Struct("<I").unpack_from
_STAMP = struct.Struct("<iI").unpack_from
_ID_TYPE_ACTION = struct.Struct("<iii").unpack_from
_POINT = struct.Struct("<3d").unpack_from
_IMU_BODY = struct.Struct("<37d")  # orientation 4, its covariance 9, gyro 3 + 9, accelerometer 3 + 9
_LITTLE_ENDIAN = 1  # second byte of the encapsulation header: 0x0001 = CDR_LE


# Named tuples: the cheapest objects with attributes (a frame builds ~300 of them).
_Stamp = namedtuple("_Stamp", "sec nanosec")
_Header = namedtuple("_Header", "stamp frame_id")
_Point = namedtuple("_Point", "x y z")
_Pose = namedtuple("_Pose", "position")
_Marker = namedtuple("_Marker", "header ns id action pose text")
_MarkerArray = namedtuple("_MarkerArray", "markers")
_Quaternion = namedtuple("_Quaternion", "x y z w")
_Vector3 = namedtuple("_Vector3", "x y z")
_Imu = namedtuple(
    "_Imu",
    "header orientation orientation_covariance angular_velocity angular_velocity_covariance "
    "linear_acceleration linear_acceleration_covariance",
)


@dataclass(frozen=True)
class _MarkerRecord:
    """One marker's layout in a MarkerArray, relative to the marker's first byte: where its id
    and position are, and the bytes after ``frame_locked`` (every string and sequence after it,
    ``text`` included) that a marker of this layout repeats."""

    id_at: int  # id, type, action
    position_at: int  # pose.position x, y, z
    tail_at: int  # after frame_locked
    length: int  # to the next marker
    tail: bytes
    frame_id: str
    ns: str
    text: str


#: (the marker's start mod 8 from the data start, its frame_id and ns bytes) → its layout, for the
#: markers seen (a mocap stream repeats its labels; cleared when full)
_RECORDS: dict[tuple[int, bytes], _MarkerRecord] = {}
_MAX_RECORDS = 4096


def marker_array_view(raw: bytes | memoryview) -> Any:
    """The fields of a MarkerArray that the conversion reads (a typestore message if big-endian).

    A marker laid out as one seen before (same frame, label and alignment, the same bytes after
    ``frame_locked``: see :class:`_MarkerRecord`) is read with three ``struct`` calls; any other
    is parsed field by field (and its layout remembered)."""
    if len(raw) < 8 or raw[1] != _LITTLE_ENDIAN:
        return ts.deserialize(bytes(raw), ts.MARKER_ARRAY)
    data = bytes(raw)
    base = 4  # CDR alignment counts from the end of the encapsulation header
    records = _RECORDS
    markers = []
    try:
        count = _U32(data, base)[0]
        offset = base + 4
        for _ in range(count):
            offset = base + ((offset - base + 3) & ~3)
            frame_id_length = _U32(data, offset + 8)[0]
            ns_at = base + ((offset + 12 + frame_id_length - base + 3) & ~3)
            key = ((offset - base) & 7, data[offset + 8 : ns_at + 4 + _U32(data, ns_at)[0]])
            record = records.get(key)
            if record is None or data[offset + record.tail_at : offset + record.length] != record.tail:
                record = _parse_marker(data, offset)
                if len(records) >= _MAX_RECORDS:
                    records.clear()
                records[key] = record
            sec, nanosec = _STAMP(data, offset)
            marker_id, _, action = _ID_TYPE_ACTION(data, offset + record.id_at)
            position = _Point(*_POINT(data, offset + record.position_at))
            header = _Header(_Stamp(sec, nanosec), record.frame_id)
            markers.append(_Marker(header, record.ns, marker_id, action, _Pose(position), record.text))
            offset += record.length
    except (struct.error, UnicodeDecodeError) as exc:
        raise ValueError(f"a visualization_msgs/MarkerArray of {len(data)} bytes is corrupt: {exc}") from exc
    if offset > len(data):
        raise ValueError(f"a visualization_msgs/MarkerArray of {len(data)} bytes is truncated")
    return _MarkerArray(markers)


def _parse_marker(data: bytes, start: int) -> _MarkerRecord:
    """The layout of the marker at ``start``, field by field (module docstring)."""
    base = 4

    def string(offset: int) -> tuple[str, int]:
        offset = base + ((offset - base + 3) & ~3)
        length = _U32(data, offset)[0]
        return data[offset + 4 : offset + 3 + length].decode("utf-8") if length > 1 else "", offset + 4 + length

    def skip_sequence(offset: int, element_size: int, element_align: int) -> int:
        offset = base + ((offset - base + 3) & ~3)
        count = _U32(data, offset)[0]
        offset += 4
        if count:
            offset = base + ((offset - base + element_align - 1) & ~(element_align - 1)) + count * element_size
        return offset

    frame_id, offset = string(start + 8)  # after the stamp
    ns, offset = string(offset)
    id_at = base + ((offset - base + 3) & ~3)
    position_at = base + ((id_at + 12 - base + 7) & ~7)
    offset = position_at + 7 * 8 + 3 * 8 + 4 * 4  # pose (point + quaternion), scale, color
    tail_at = base + ((offset - base + 3) & ~3) + 8 + 1  # lifetime, frame_locked
    offset = skip_sequence(tail_at, 24, 8)  # points
    offset = skip_sequence(offset, 16, 4)  # colors
    _, offset = string(offset)  # texture_resource
    offset = base + ((offset - base + 3) & ~3) + 8  # texture.header.stamp
    _, offset = string(offset)  # texture.header.frame_id
    _, offset = string(offset)  # texture.format
    offset = skip_sequence(offset, 1, 1)  # texture.data
    offset = skip_sequence(offset, 8, 4)  # uv_coordinates
    text, offset = string(offset)
    _, offset = string(offset)  # mesh_resource
    _, offset = string(offset)  # mesh_file.filename
    offset = skip_sequence(offset, 1, 1) + 1  # mesh_file.data, mesh_use_embedded_materials
    if offset > len(data):
        raise struct.error("the marker runs past the end of the message")
    return _MarkerRecord(
        id_at - start, position_at - start, tail_at - start, offset - start, data[tail_at:offset], frame_id, ns, text
    )


def imu_view(raw: bytes | memoryview) -> Any:
    """The fields of an Imu that :func:`~biomech_ekf.msgs.conversions.imu_sample_from_imu` reads
    (covariances as 9-tuples; a typestore message if big-endian). ValueError if truncated."""
    if len(raw) < 8 or raw[1] != _LITTLE_ENDIAN:
        return ts.deserialize(bytes(raw), ts.IMU)
    data = bytes(raw)
    base = 4
    try:
        sec, nanosec = _STAMP(data, base)
        length = _U32(data, base + 8)[0]
        frame_id = data[base + 12 : base + 11 + length].decode("utf-8") if length > 1 else ""
        offset = base + ((12 + length + 7) & ~7)  # the doubles are 8-aligned from the data start
        v = _IMU_BODY.unpack_from(data, offset)
    except (struct.error, UnicodeDecodeError) as exc:
        raise ValueError(f"a sensor_msgs/msg/Imu of {len(data)} bytes is truncated or corrupt: {exc}") from exc
    return _Imu(
        _Header(_Stamp(sec, nanosec), frame_id),
        _Quaternion(*v[0:4]),
        v[4:13],
        _Vector3(*v[13:16]),
        v[16:25],
        _Vector3(*v[25:28]),
        v[28:37],
    )
