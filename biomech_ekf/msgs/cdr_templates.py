"""CDR bytes of the output messages from preallocated templates (replay writes ~4 messages per estimate).

Building a rosbags message object per output and serialising it costs ~2 ms per full-body
estimate, mostly for the 47 ``Marker`` objects of ``estimated_markers``. Within one replay, an
output topic's messages differ only in a few fields (stamps, arrays of numbers, marker actions),
so each encoder builds the message's CDR bytes once per *layout* (names, frame, array sizes) and
then writes only the changing bytes into a copy: plain slice copies for the JointState and
JointTrajectory arrays, one NumPy scatter for all the markers of a MarkerArray.

The bytes are those :func:`biomech_ekf.msgs.typestore.serialize` gives for the messages of
:func:`~biomech_ekf.msgs.conversions.joint_state_truth_msg`,
:func:`~biomech_ekf.msgs.conversions.joint_trajectory_truth_msg` and
:func:`~biomech_ekf.msgs.conversions.marker_array_msg` (Jazzy layout, CDR little-endian: every
primitive aligned to its size from the end of the 4-byte encapsulation header; an empty sequence
adds no padding), checked byte for byte in the tests.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from biomech_ekf.measurements import Estimate
from biomech_ekf.msgs import conversions as cv

_HEADER = b"\x00\x01\x00\x00"  # CDR_LE encapsulation
_BASE = len(_HEADER)
_STAMP = struct.Struct("<iI")


class _Builder:
    """Appends CDR primitives to a buffer, each aligned to its size; returns where each went."""

    def __init__(self) -> None:
        self.buf = bytearray(_HEADER)

    def _align(self, size: int) -> int:
        self.buf += b"\x00" * (-(len(self.buf) - _BASE) % size)
        return len(self.buf)

    def pack(self, fmt: str, *values: float | int) -> int:
        """Primitives of one size (``"<iI"``, ``"<3d"``, ...); the offset of the first."""
        offset = self._align(struct.calcsize(fmt[-1]))
        self.buf += struct.pack(fmt, *values)
        return offset

    def string(self, text: str) -> None:
        data = text.encode("utf-8")
        self.pack("<I", len(data) + 1)
        self.buf += data + b"\x00"

    def strings(self, texts: Sequence[str]) -> None:
        self.pack("<I", len(texts))
        for text in texts:
            self.string(text)

    def doubles(self, count: int) -> int:
        """A float64 sequence of ``count`` zeros; the offset of its first element."""
        self.pack("<I", count)
        if count:
            self._align(8)
        offset = len(self.buf)
        self.buf += bytes(8 * count)
        return offset

    def empty_sequence(self) -> None:
        self.pack("<I", 0)

    def header(self, frame_id: str) -> int:
        """``std_msgs/Header`` with a zero stamp; the stamp's offset."""
        offset = self.pack("<iI", 0, 0)
        self.string(frame_id)
        return offset


def _stamp_bytes(stamp_s: float) -> bytes:
    """``builtin_interfaces/Time`` bytes of ``stamp_s`` (:func:`~biomech_ekf.msgs.conversions.stamp_from_seconds`)."""
    stamp = cv.stamp_from_seconds(stamp_s)
    return _STAMP.pack(stamp.sec, stamp.nanosec)


def _f64_bytes(values: ArrayLike | None, n: int, what: str) -> bytes:
    """Little-endian float64 bytes of ``values`` (None: none); like the message builders, an
    array must hold 0 or ``n`` values (ValueError)."""
    a = np.zeros(0) if values is None else np.asarray(values, dtype="<f8").reshape(-1)
    if a.size not in (0, n):
        raise ValueError(f"{what} has {a.size} values, expected {n}")
    return a.tobytes()


@dataclass(frozen=True)
class _Template:
    """CDR bytes of one layout and the offsets of its stamp and float64 arrays."""

    data: bytes
    stamp_offset: int
    array_offsets: tuple[int, ...]


class _JointArraysEncoder:
    """A header, the joint names, then float64 arrays of ``len(names)`` values or empty: the
    template is built once per layout (which arrays are empty), only stamp and numbers change."""

    #: The arrays' names, in message order (for the error of a wrong size).
    arrays: tuple[str, ...] = ()

    def __init__(self, names: Sequence[str], frame_id: str = "") -> None:
        self.names = tuple(str(n) for n in names)
        self.frame_id = str(frame_id)
        self._template: _Template | None = None
        self._sizes: tuple[int, ...] = ()

    def _body(self, b: _Builder, sizes: tuple[int, ...]) -> tuple[int, ...]:
        """After the names: the arrays (their offsets) and whatever the message puts around them."""
        return tuple(b.doubles(size) for size in sizes)

    def _encode(self, stamp_s: float, values: Sequence[ArrayLike | None]) -> bytes:
        n = len(self.names)
        data = [_f64_bytes(a, n, what) for a, what in zip(values, self.arrays, strict=True)]
        sizes = tuple(len(a) // 8 for a in data)
        if self._template is None or sizes != self._sizes:
            b = _Builder()
            stamp = b.header(self.frame_id)
            b.strings(self.names)
            offsets = self._body(b, sizes)
            self._template, self._sizes = _Template(bytes(b.buf), stamp, offsets), sizes
        template = self._template
        buf = bytearray(template.data)
        buf[template.stamp_offset : template.stamp_offset + 8] = _stamp_bytes(stamp_s)
        for offset, array in zip(template.array_offsets, data, strict=True):
            buf[offset : offset + len(array)] = array
        return bytes(buf)


class JointStateEncoder(_JointArraysEncoder):
    """``sensor_msgs/JointState`` CDR for fixed joint names and frame (position, velocity,
    effort: each of ``len(names)`` values or empty)."""

    arrays = ("position", "velocity", "effort")

    def encode(
        self, stamp_s: float, position: ArrayLike, velocity: ArrayLike | None = None, effort: ArrayLike | None = None
    ) -> bytes:
        """The message's bytes (ValueError for an array of another size than the names)."""
        return self._encode(stamp_s, (position, velocity, effort))


class JointTrajectoryEncoder(_JointArraysEncoder):
    """``trajectory_msgs/JointTrajectory`` CDR with one point (``time_from_start`` 0) for fixed
    joint names and frame (positions, velocities, accelerations, effort: ``len(names)`` or empty)."""

    arrays = ("position", "velocity", "acceleration", "effort")

    def _body(self, b: _Builder, sizes: tuple[int, ...]) -> tuple[int, ...]:
        b.pack("<I", 1)  # one point
        offsets = super()._body(b, sizes)
        b.pack("<iI", 0, 0)  # time_from_start
        return offsets

    def encode(
        self,
        stamp_s: float,
        position: ArrayLike,
        velocity: ArrayLike | None = None,
        acceleration: ArrayLike | None = None,
        effort: ArrayLike | None = None,
    ) -> bytes:
        """The message's bytes (ValueError for an array of another size than the names)."""
        return self._encode(stamp_s, (position, velocity, acceleration, effort))


class MarkerArrayEncoder:
    """``visualization_msgs/MarkerArray`` CDR as :func:`~biomech_ekf.msgs.conversions.marker_array_msg`
    builds it (one SPHERE per label; a row with a non-finite coordinate is DELETE with a zero pose),
    for a fixed frame, namespace prefix, colour and scale."""

    def __init__(
        self,
        frame_id: str,
        ns_prefix: str = "",
        color: tuple[float, float, float, float] = cv.DEFAULT_MARKER_COLOR,
        scale_m: float = 0.02,
    ) -> None:
        self.frame_id = str(frame_id)
        self.ns_prefix = ns_prefix
        self.color = tuple(float(c) for c in color)
        self.scale_m = float(scale_m)
        self._labels: tuple[str, ...] | None = None
        self._data = b""
        self._index = np.zeros(0, dtype=np.intp)  # byte offsets of stamps, actions, positions

    def _layout(self, labels: tuple[str, ...]) -> None:
        if labels == self._labels:
            return
        b = _Builder()
        b.pack("<I", len(labels))
        stamps, actions, positions = [], [], []
        for i, label in enumerate(labels):
            stamps.append(b.header(self.frame_id))
            b.string(f"{self.ns_prefix}{label}")
            b.pack("<ii", i, cv.MARKER_SPHERE)  # id, type
            actions.append(b.pack("<i", cv.MARKER_ADD))
            positions.append(b.pack("<3d", 0.0, 0.0, 0.0))
            b.pack("<4d", 0.0, 0.0, 0.0, 1.0)  # orientation
            b.pack("<3d", self.scale_m, self.scale_m, self.scale_m)
            b.pack("<4f", *self.color)
            b.pack("<iI", 0, 0)  # lifetime
            b.pack("<?", False)  # frame_locked
            b.empty_sequence()  # points
            b.empty_sequence()  # colors
            b.string("")  # texture_resource
            b.header("")  # texture.header
            b.string("")  # texture.format
            b.empty_sequence()  # texture.data
            b.empty_sequence()  # uv_coordinates
            b.string(str(label))  # text
            b.string("")  # mesh_resource
            b.string("")  # mesh_file.filename
            b.empty_sequence()  # mesh_file.data
            b.pack("<?", False)  # mesh_use_embedded_materials
        n = len(labels)
        self._index = np.concatenate(
            [
                (np.asarray(stamps, dtype=np.intp).reshape(n, 1) + np.arange(8)).ravel(),
                (np.asarray(actions, dtype=np.intp).reshape(n, 1) + np.arange(4)).ravel(),
                (np.asarray(positions, dtype=np.intp).reshape(n, 1) + np.arange(24)).ravel(),
            ]
        )
        self._labels, self._data = labels, bytes(b.buf)

    def encode(self, stamp_s: float, labels: Sequence[str], positions_m: ArrayLike) -> bytes:
        """The message's bytes (ValueError when labels and position rows differ in number)."""
        pos = np.asarray(positions_m, dtype=float).reshape(-1, 3)
        if len(labels) != len(pos):
            raise ValueError(f"{len(labels)} labels but {len(pos)} positions")
        self._layout(tuple(labels))
        visible = np.all(np.isfinite(pos), axis=1)
        values = np.concatenate(
            [
                np.tile(np.frombuffer(_stamp_bytes(stamp_s), dtype=np.uint8), len(pos)),
                np.where(visible, cv.MARKER_ADD, cv.MARKER_DELETE).astype("<i4").view(np.uint8),
                np.where(visible[:, None], pos, 0.0).astype("<f8").view(np.uint8).ravel(),
            ]
        )
        buf = bytearray(self._data)
        np.frombuffer(buf, dtype=np.uint8)[self._index] = values
        return bytes(buf)


class EstimateEncoder:
    """The CDR bytes of an estimate on each output topic, from the encoders above: what the
    node publishes and ``replay`` writes (one code path, the same bytes).

    ``joint_states`` (q, q̇, τ), ``joint_state_full`` (one JointTrajectory point with q̈),
    ``joint_state_std`` (std of q, q̇, τ) and ``estimated_markers`` (in ``world_frame``)."""

    def __init__(self, world_frame: str = "world") -> None:
        self._names: tuple[str, ...] | None = None
        self._joint_states = self._std = JointStateEncoder(())
        self._full = JointTrajectoryEncoder(())
        self._markers = MarkerArrayEncoder(world_frame)

    def _layout(self, names: Sequence[str]) -> None:
        names = tuple(names)
        if names != self._names:
            self._names = names
            self._joint_states, self._full, self._std = (
                JointStateEncoder(names),
                JointTrajectoryEncoder(names),
                JointStateEncoder(names),
            )

    def joint_states(self, estimate: Estimate) -> bytes:
        self._layout(estimate.coordinate_names)
        return self._joint_states.encode(estimate.stamp_s, estimate.position, estimate.velocity, estimate.effort)

    def joint_state_full(self, estimate: Estimate) -> bytes:
        self._layout(estimate.coordinate_names)
        return self._full.encode(
            estimate.stamp_s, estimate.position, estimate.velocity, estimate.acceleration, estimate.effort
        )

    def joint_state_std(self, estimate: Estimate) -> bytes:
        self._layout(estimate.coordinate_names)
        return self._std.encode(estimate.stamp_s, estimate.position_std, estimate.velocity_std, estimate.effort_std)

    def estimated_markers(self, estimate: Estimate) -> bytes:
        return self._markers.encode(estimate.stamp_s, estimate.marker_labels, estimate.marker_positions_m)
