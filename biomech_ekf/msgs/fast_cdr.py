"""Field-skipping readers of Jazzy ``visualization_msgs/MarkerArray`` and ``sensor_msgs/Imu`` CDR
bytes, for the live node and the bag reader (replay).

A mocap frame of 47 markers is ~20 kB of CDR with a dozen fields per marker that the
conversion never reads (texture, mesh, colours, ...). Building every field with the generic
deserialiser costs ~1.6 ms a frame; this reader gives what
:func:`~biomech_ekf.msgs.conversions.marker_frame_from_marker_array` reads (stamp, labels,
positions, actions, frames) as arrays (:meth:`FastMarkerArray.columns`; the markers themselves,
with the typestore's attribute names, on demand), and the results are identical. A mocap stream
repeats its markers' layouts frame after frame (the same labels, the same empty fields),
whichever of them are visible: each marker's layout is remembered (:class:`_MarkerRecord`) and a
marker that repeats one is found at its offsets; a whole message that repeats the layout of the
last one of its size (:class:`_FrameLayout`: the same markers visible) is read in three numpy
calls. 86-marker frames of the demo's session (1 % random dropouts, so 43 % of the frames repeat
a layout): 254 µs a frame marker by marker, 147 µs with the frames' layouts; the conversion after
it 108 → 47 µs.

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

import numpy as np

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


@dataclass(frozen=True)
class _FrameLayout:
    """A whole MarkerArray's layout: the markers' records and offsets, the byte positions whose
    values every message of this layout repeats (the count, every frame_id and ns, every tail after
    ``frame_locked``: all but the markers' stamps and their fixed-size fields from ``id`` to
    ``frame_locked``), and where the variable fields the conversion reads are."""

    records: tuple[_MarkerRecord, ...]
    offsets: tuple[int, ...]
    fixed_at: np.ndarray  # byte positions that must repeat
    fixed: np.ndarray  # their bytes
    ints_at: np.ndarray  # (k · 12) byte positions of id, type, action
    position_at: np.ndarray  # (k · 24) byte positions of pose.position

    @classmethod
    def of(cls, data: bytes, records: list[_MarkerRecord], offsets: list[int]) -> _FrameLayout:
        variable = np.zeros(len(data), dtype=bool)
        for record, offset in zip(records, offsets, strict=True):
            variable[offset : offset + 8] = True  # the stamp
            variable[offset + record.id_at : offset + record.tail_at] = True  # id … frame_locked
        fixed_at = np.flatnonzero(~variable)
        starts = np.array(offsets, dtype=np.intp)
        ints_at = (starts + np.array([r.id_at for r in records], dtype=np.intp))[:, None] + np.arange(12)
        position_at = (starts + np.array([r.position_at for r in records], dtype=np.intp))[:, None] + np.arange(24)
        return cls(
            tuple(records),
            tuple(offsets),
            fixed_at,
            np.frombuffer(data, dtype=np.uint8)[fixed_at].copy(),
            ints_at.ravel(),
            position_at.ravel(),
        )

    def matches(self, data: bytes) -> bool:
        return bool(np.array_equal(np.frombuffer(data, dtype=np.uint8)[self.fixed_at], self.fixed))


#: (message length, marker count) → the layout of the last MarkerArray of that size (cleared when full)
_LAYOUTS: dict[tuple[int, int], _FrameLayout] = {}
_MAX_LAYOUTS = 256


class FastMarkerArray:
    """A MarkerArray read at its layout's offsets: :meth:`columns`, what the conversion reads, as
    arrays; ``markers`` (built on demand) with the typestore message's attribute names."""

    __slots__ = ("_data", "_ints", "_layout", "_positions")

    def __init__(self, data: bytes, layout: _FrameLayout) -> None:
        raw = np.frombuffer(data, dtype=np.uint8)
        self._data, self._layout = data, layout
        self._ints = raw[layout.ints_at].view("<i4").reshape(-1, 3)  # id, type, action
        self._positions = raw[layout.position_at].view("<f8").reshape(-1, 3)

    def columns(self) -> tuple[Any, list[str], np.ndarray, np.ndarray, tuple[str, ...]]:
        """(the first marker's stamp or None, labels (``ns``, else ``text``, else ``str(id)``),
        positions (k, 3) (a new array), actions (k,), frame_ids)."""
        records = self._layout.records
        if not records:
            return None, [], np.zeros((0, 3)), np.zeros(0, dtype=np.int32), ()
        ids = self._ints[:, 0]
        labels = [r.ns or r.text or str(int(ids[k])) for k, r in enumerate(records)]
        stamp = _Stamp(*_STAMP(self._data, self._layout.offsets[0]))
        return stamp, labels, self._positions.copy(), self._ints[:, 2], tuple(r.frame_id for r in records)

    @property
    def markers(self) -> list[Any]:
        data, markers = self._data, []
        for k, (record, offset) in enumerate(zip(self._layout.records, self._layout.offsets, strict=True)):
            marker_id, _, action = (int(v) for v in self._ints[k])
            header = _Header(_Stamp(*_STAMP(data, offset)), record.frame_id)
            position = _Point(*(float(v) for v in self._positions[k]))
            markers.append(_Marker(header, record.ns, marker_id, action, _Pose(position), record.text))
        return markers


def marker_array_view(raw: bytes | memoryview) -> Any:
    """The fields of a MarkerArray that the conversion reads (a typestore message if big-endian).

    A message of the same size and layout as the last one of its size (a mocap stream repeats its
    labels frame after frame) is read at that layout's offsets, its fixed bytes compared in one
    numpy call (:class:`_FrameLayout`, :class:`FastMarkerArray`). Any other is read marker by marker:
    a marker laid out as one seen before (same frame, label and alignment, the same bytes after
    ``frame_locked``: see :class:`_MarkerRecord`) at its offsets, any other field by field, and the
    layouts remembered."""
    if len(raw) < 8 or raw[1] != _LITTLE_ENDIAN:
        return ts.deserialize(bytes(raw), ts.MARKER_ARRAY)
    data = bytes(raw)
    base = 4  # CDR alignment counts from the end of the encapsulation header
    count = _U32(data, base)[0]
    key = (len(data), count)
    layout = _LAYOUTS.get(key)
    if layout is not None and layout.matches(data):
        return FastMarkerArray(data, layout)
    records = _RECORDS
    found, offsets = [], []
    try:
        offset = base + 4
        for _ in range(count):
            offset = base + ((offset - base + 3) & ~3)
            frame_id_length = _U32(data, offset + 8)[0]
            ns_at = base + ((offset + 12 + frame_id_length - base + 3) & ~3)
            marker_key = ((offset - base) & 7, data[offset + 8 : ns_at + 4 + _U32(data, ns_at)[0]])
            record = records.get(marker_key)
            if record is None or data[offset + record.tail_at : offset + record.length] != record.tail:
                record = _parse_marker(data, offset)
                if len(records) >= _MAX_RECORDS:
                    records.clear()
                records[marker_key] = record
            found.append(record)
            offsets.append(offset)
            offset += record.length
    except (struct.error, UnicodeDecodeError) as exc:
        raise ValueError(f"a visualization_msgs/MarkerArray of {len(data)} bytes is corrupt: {exc}") from exc
    if offset > len(data):
        raise ValueError(f"a visualization_msgs/MarkerArray of {len(data)} bytes is truncated")
    layout = _FrameLayout.of(data, found, offsets)
    if len(_LAYOUTS) >= _MAX_LAYOUTS:
        _LAYOUTS.clear()
    _LAYOUTS[key] = layout
    return FastMarkerArray(data, layout)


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
