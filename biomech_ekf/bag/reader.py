"""Reading rosbag2 recordings (sqlite3 or mcap) through ``rosbags.highlevel.AnyReader``.

Two uses:

- offline fusion: :func:`read_measurements` yields ``(log time s, Measurement)`` in log-time
  order from the marker, IMU and force-plate topics;
- the player: :func:`iter_raw` yields the serialized messages untouched, with the type names
  needed to create rclpy publishers (:attr:`BagContents.topic_types`).

Message definitions: a topic whose definition is embedded in the bag (Iron and later record
them) is decoded with that definition. A topic without one is decoded with the package's type
store (Jazzy + ``mocap4r2_msgs``); if the bag records a ``type_description_hash`` for it, the
first of the Jazzy, Humble, Iron and Kilted stores whose RIHS01 hash matches is used. A topic
none of these can decode is "unknown"; needing it raises BagError.

Measurements: :func:`read_measurements` takes each input topic along its route of
:mod:`biomech_ekf.msgs.routes` (the table the live nodes subscribe with): the route's converter
and source key, and its decoder for a topic recorded with Jazzy's definition (same RIHS01 hash),
which for MarkerArray and Imu is a field-skipping reader of :mod:`~biomech_ekf.msgs.fast_cdr`
(the same measurements, 4× less decoding time on a full-body bag); other layouts are decoded
with the bag's definition (or the distribution store whose hash matches).
"""

from __future__ import annotations

import sqlite3
import struct
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.interfaces import Connection, MessageDefinitionFormat
from rosbags.rosbag2 import ReaderError
from rosbags.serde import SerdeError
from rosbags.typesys import Stores
from rosbags.typesys.store import Typestore

from biomech_ekf.bag.lifecycle import BagLifecycle
from biomech_ekf.errors import BagError, MeasurementError
from biomech_ekf.measurements import MILLIMETRE_THRESHOLD, MarkerFrame, Measurement
from biomech_ekf.msgs import conversions as cv
from biomech_ekf.msgs import routes
from biomech_ekf.msgs import typestore as ts
from biomech_ekf.msgs.routes import Route

#: What the storage readers raise on a damaged file (rosbags' mcap reader: ReaderError for a
#: truncated record, OverflowError for a record length past any file size; sqlite3: DatabaseError).
STORAGE_ERRORS = (
    AnyReaderError,
    ReaderError,
    OverflowError,
    OSError,
    ValueError,
    KeyError,
    EOFError,
    struct.error,
    sqlite3.DatabaseError,
)


@dataclass(frozen=True)
class TopicSummary:
    """One topic of a bag: type name, message count, and whether it can be decoded."""

    topic: str
    msgtype: str
    count: int
    known: bool


@dataclass(frozen=True)
class BagContents:
    """What a bag holds."""

    path: Path
    storage: str
    ros_distro: str | None
    start_ns: int
    end_ns: int
    message_count: int
    topics: dict[str, TopicSummary] = field(default_factory=dict)

    @property
    def topic_types(self) -> dict[str, str]:
        """topic → message type name (e.g. ``"sensor_msgs/msg/Imu"``), for rclpy publishers."""
        return {t: s.msgtype for t, s in self.topics.items()}

    def topics_of_type(self, msgtype: str) -> list[str]:
        """Sorted topics carrying ``msgtype``."""
        return sorted(t for t, s in self.topics.items() if s.msgtype == msgtype)

    def describe(self) -> str:
        """One line per topic: ``topic [type] n msgs``; ``(none)`` for an empty bag."""
        if not self.topics:
            return "(none)"
        return "; ".join(
            f"{t} [{s.msgtype}] {s.count} msgs{'' if s.known else ' (unknown type)'}"
            for t, s in sorted(self.topics.items())
        )


def check_marker_units(frame: MarkerFrame) -> None:
    """Raise BagError when the frame's coordinates look like millimetres.

    The test: the median absolute finite coordinate exceeds :data:`MILLIMETRE_THRESHOLD`
    (50 m is far larger than any capture volume, 50 mm is a typical marker coordinate).
    A frame without visible markers passes.
    """
    values = np.abs(np.asarray(frame.positions_m, dtype=float))
    values = values[np.isfinite(values)]
    if values.size and float(np.median(values)) > MILLIMETRE_THRESHOLD:
        raise BagError(
            f"marker coordinates at t={frame.stamp_s:.6f} s look like millimetres (median |x| = "
            f"{float(np.median(values)):.1f}); they must be metres: convert the recording "
            "(divide by 1000) or fix the mocap driver's unit setting"
        )


def _resolve_bag_path(bag_path: str | Path) -> Path:
    path = Path(bag_path).expanduser()
    if not path.exists():
        raise BagError(f"bag {str(path)!r} does not exist")
    if path.is_file() and (path.parent / "metadata.yaml").exists():
        path = path.parent  # a storage file inside a bag directory: open the bag
    if not (path / "metadata.yaml").is_file():
        raise BagError(
            f"{str(path)!r} is not a rosbag2 recording: expected a directory holding "
            "metadata.yaml and the .db3/.mcap file(s)"
        )
    return path


class BagReader(BagLifecycle):
    """An open rosbag2 recording. Use as a context manager::

        with BagReader(path) as bag:
            print(bag.contents.describe())
            for t, m in bag.read_measurements(imu_topics=None): ...

    ``rejected`` counts, per topic, the messages :meth:`read_measurements` skipped because they
    were invalid (MeasurementError); ``last_rejection`` keeps the latest reason per topic;
    ``warnings`` names the selected IMU topics that hold no message; ``routes`` holds the route
    of every topic :meth:`read_measurements` reads (its ``source`` is the pipeline's source key).
    """

    def __init__(self, bag_path: str | Path) -> None:
        self.path = _resolve_bag_path(bag_path)
        self.rejected: Counter[str] = Counter()
        self.last_rejection: dict[str, str] = {}
        self.warnings: list[str] = []  # what read_measurements found worth telling (empty IMU topics)
        self.routes: dict[str, Route] = {}  # topic → route, of the topics read_measurements reads
        self._reader: AnyReader | None = None
        self._decoders: dict[int, Callable[[bytes | memoryview], Any] | None] = {}
        self._contents: BagContents | None = None

    # --- life cycle ---------------------------------------------------------------------------

    def open(self) -> BagReader:
        """Open the bag (idempotent)."""
        if self._reader is not None:
            return self
        try:
            reader = AnyReader([self.path], default_typestore=ts.jazzy_store())
            reader.open()
        except STORAGE_ERRORS as err:
            raise BagError(f"cannot open bag {str(self.path)!r}: {err}") from err
        self._reader = reader
        self._decoders = {c.id: self._make_decoder(c) for c in reader.connections}
        self._contents = self._summarize(reader)
        return self

    def close(self) -> None:
        """Close the bag (idempotent)."""
        if self._reader is not None:
            reader, self._reader = self._reader, None
            reader.close()

    @property
    def reader(self) -> AnyReader:
        """The underlying AnyReader (opened on first use)."""
        self.open()
        assert self._reader is not None
        return self._reader

    # --- decoding -----------------------------------------------------------------------------

    def _distro(self) -> str | None:
        """``ros_distro`` of the bag's metadata (None when it names none, e.g. Humble bags)."""
        readers = getattr(self._reader, "readers", ())
        try:
            return readers[0].ros_distro if readers else None
        except Exception:  # an older rosbags without Reader.ros_distro
            return None

    def _decoding_store(self, conn: Connection) -> Typestore | None:
        """The type store that decodes one connection (see the module docstring), None if unknown."""
        assert self._reader is not None
        if conn.msgdef.format != MessageDefinitionFormat.NONE and conn.msgtype in self._reader.typestore.fielddefs:
            return self._reader.typestore
        stores = (Stores.ROS2_JAZZY, Stores.ROS2_HUMBLE, Stores.ROS2_IRON, Stores.ROS2_KILTED)
        candidates = [ts.store_for(s) for s in stores]
        candidates = [c for c in candidates if conn.msgtype in c.fielddefs]
        if conn.digest:
            candidates = [c for c in candidates if _hash(c, conn.msgtype) == conn.digest]
        return candidates[0] if candidates else None

    def _make_decoder(self, conn: Connection) -> Callable[[bytes | memoryview], Any] | None:
        """Decoder for one connection (see the module docstring), None if the type is unknown."""
        store = self._decoding_store(conn)
        if store is None:
            return None
        return lambda raw: ts.decode_cdr(store, raw, conn.msgtype)

    def _measurement_decoder(self, conn: Connection) -> Callable[[bytes], Any]:
        """The decoder :meth:`read_measurements` uses for ``conn``: the route's decoder
        (:func:`biomech_ekf.msgs.routes.decoder`, field-skipping for MarkerArray and Imu) for a
        topic recorded with Jazzy's definition (same RIHS01 hash: same layout), else
        :meth:`deserialize`."""
        jazzy_decode = routes.decoder(conn.msgtype)
        store = self._decoding_store(conn) if jazzy_decode is not None else None
        if jazzy_decode is not None and store is not None and _hash(store, conn.msgtype) == _jazzy_hash(conn.msgtype):
            return jazzy_decode
        return lambda raw: self.deserialize(conn, raw)

    def deserialize(self, conn: Connection, raw: bytes | memoryview) -> Any:
        """The message of one raw record of connection ``conn`` (BagError if unknown type)."""
        self.open()
        decoder = self._decoders.get(conn.id)
        if decoder is None:
            raise BagError(self._unknown_message(conn.topic, conn.msgtype))
        return decoder(raw)

    def _unknown_message(self, topic: str, msgtype: str) -> str:
        return (
            f"topic {topic!r} of bag {str(self.path)!r} has type {msgtype!r}, whose definition "
            "is neither recorded in the bag nor known to the ROS 2 type store"
        )

    # --- contents -----------------------------------------------------------------------------

    def _summarize(self, reader: AnyReader) -> BagContents:
        topics: dict[str, TopicSummary] = {}
        for name, info in reader.topics.items():
            known = all(self._decoders.get(c.id) is not None for c in info.connections)
            msgtype = info.msgtype or ",".join(sorted({c.msgtype for c in info.connections}))
            topics[name] = TopicSummary(name, msgtype, int(info.msgcount), known)
        count = reader.message_count
        storage = ",".join(sorted({p.suffix.lstrip(".") for p in self.path.iterdir()} & {"db3", "mcap"}))
        return BagContents(
            path=self.path,
            storage={"db3": "sqlite3"}.get(storage, storage),
            ros_distro=self._distro(),
            start_ns=int(reader.start_time) if count else 0,
            end_ns=int(reader.end_time) if count else 0,
            message_count=int(count),
            topics=topics,
        )

    @property
    def contents(self) -> BagContents:
        """Topics, types, counts and time range."""
        self.open()
        assert self._contents is not None
        return self._contents

    def _messages(self, connections: list[Connection]) -> Iterator[tuple[Connection, int, bytes]]:
        """``AnyReader.messages`` with a damaged file reported as BagError (no traceback)."""
        records = self.reader.messages(connections=connections)
        while True:
            try:
                record = next(records)
            except StopIteration:
                return
            except STORAGE_ERRORS as err:
                raise BagError(
                    f"bag {str(self.path)!r} is damaged and cannot be read on ({type(err).__name__}: {err}); "
                    "re-record or repair it (mcap recover, ros2 bag reindex)"
                ) from err
            yield record

    def _connections(self, topics: Iterable[str]) -> list[Connection]:
        wanted = set(topics)
        return [c for c in self.reader.connections if c.topic in wanted]

    def _require_topic(self, topic: str, msgtypes: tuple[str, ...], role: str) -> str:
        summary = self.contents.topics.get(topic)
        if summary is None:
            raise BagError(
                f"{role} topic {topic!r} is not in bag {str(self.path)!r}; topics present: {self.contents.describe()}"
            )
        if summary.msgtype not in msgtypes:
            raise BagError(f"{role} topic {topic!r} has type {summary.msgtype!r}; expected {' or '.join(msgtypes)}")
        if not summary.known:
            raise BagError(self._unknown_message(topic, summary.msgtype))
        return summary.msgtype

    # --- reading ------------------------------------------------------------------------------

    def read_measurements(
        self,
        marker_topic: str | None = "/markers",
        imu_topics: list[str] | None = None,
        wrench_topics: dict[str, str] | None = None,
        zero_is_occluded: bool = False,
        require_imus: bool = False,
        check_units: bool = True,
    ) -> Iterator[tuple[float, Measurement]]:
        """An iterator of ``(log time s, measurement)`` in log-time order.

        ``marker_topic``: ``visualization_msgs/MarkerArray`` or ``mocap4r2_msgs/Markers``
        (None: no markers). ``imu_topics``: None takes every ``sensor_msgs/Imu`` topic; each
        sample's ``source`` is its topic. ``wrench_topics``: topic → plate name
        (``geometry_msgs/WrenchStamped``). ``require_imus``: BagError when no IMU topic is
        selected or every selected one is empty (an empty one among others: :attr:`warnings`).
        ``check_units``: :func:`check_marker_units` on the first frame with visible markers
        (BagError during iteration). The topics are checked (present, right type, decodable)
        at the call, before iterating. Invalid messages are skipped and counted in :attr:`rejected`.
        An empty MarkerArray (no marker visible) is a frame without labels stamped with its log
        time (``stamped_at_arrival``, see :func:`~biomech_ekf.msgs.conversions.marker_frame_from_marker_array`).
        """
        contents = self.contents
        plan: dict[str, Route] = {}
        if marker_topic is not None:
            mtype = self._require_topic(marker_topic, ts.MARKER_TYPES, "marker")
            plan[marker_topic] = routes.route(marker_topic, mtype, zero_is_occluded=zero_is_occluded)
        imus = contents.topics_of_type(ts.IMU) if imu_topics is None else list(imu_topics)
        if require_imus and not imus:
            raise BagError(
                f"this model variant needs IMUs but bag {str(self.path)!r} has no "
                f"sensor_msgs/msg/Imu topic{'' if imu_topics is None else ' selected'}; "
                f"topics present: {contents.describe()}"
            )
        for topic in imus:
            self._require_topic(topic, (ts.IMU,), "IMU")
            plan[topic] = routes.route(topic, ts.IMU)
        empty = [topic for topic in imus if contents.topics[topic].count == 0]
        if require_imus and len(empty) == len(imus):
            raise BagError(
                f"this model variant needs IMUs but the IMU topics of bag {str(self.path)!r} hold no message "
                f"({', '.join(empty)}: 0 msgs); record the IMUs or replay with --variant markers"
            )
        self.warnings += [f"IMU topic {topic} holds no message: that IMU is not fused" for topic in empty]
        for topic, plate in (wrench_topics or {}).items():
            self._require_topic(topic, (ts.WRENCH_STAMPED,), "wrench")
            plan[topic] = routes.route(topic, ts.WRENCH_STAMPED, plate=plate)
        self.routes.update(plan)
        return self._iter_measurements(plan, marker_topic, check_units)

    def _iter_measurements(
        self, plan: dict[str, Route], marker_topic: str | None, check_units: bool
    ) -> Iterator[tuple[float, Measurement]]:
        units_checked = not check_units
        if not plan:
            return
        connections = self._connections(plan)
        # per connection: (decode, convert); the bag's own definition decodes a non-Jazzy layout
        steps = {c.id: (self._measurement_decoder(c), plan[c.topic].convert) for c in connections}
        for conn, log_ns, raw in self._messages(connections):
            log_s = log_ns / cv.NS_PER_S
            decode, convert = steps[conn.id]
            try:
                measurement = convert(decode(raw), log_s)
            except (MeasurementError, SerdeError, ValueError, TypeError, KeyError) as err:
                self.rejected[conn.topic] += 1
                self.last_rejection[conn.topic] = str(err)
                continue
            if not units_checked and conn.topic == marker_topic:
                assert isinstance(measurement, MarkerFrame)
                if np.isfinite(measurement.positions_m).any():
                    check_marker_units(measurement)
                    units_checked = True
            yield log_s, measurement

    def iter_raw(self, topics: Iterable[str] | None = None) -> Iterator[tuple[str, str, int, bytes]]:
        """An iterator of ``(topic, msgtype, log time ns, CDR bytes)`` in log-time order.

        The bytes are as recorded (undecoded), ready for an rclpy publisher of serialized data.

        ``topics``: None for all; a topic absent from the bag raises BagError.
        """
        if topics is None:
            conns: list[Connection] = list(self.reader.connections)
        else:
            wanted = list(topics)
            if missing := [t for t in wanted if t not in self.contents.topics]:
                raise BagError(
                    f"topics {missing} are not in bag {str(self.path)!r}; topics present: {self.contents.describe()}"
                )
            conns = self._connections(wanted)
        return self._iter_raw(conns)

    def _iter_raw(self, conns: list[Connection]) -> Iterator[tuple[str, str, int, bytes]]:
        if not conns:
            return
        for conn, log_ns, raw in self._messages(conns):
            yield conn.topic, conn.msgtype, int(log_ns), bytes(raw)

    def read_topic(self, topic: str) -> list[tuple[float, Any]]:
        """All messages of ``topic`` as ``(stamp s, message)``, in log-time order.

        The stamp is ``header.stamp`` when the message has a header, else the log time.
        """
        summary = self.contents.topics.get(topic)
        if summary is None:
            raise BagError(
                f"topic {topic!r} is not in bag {str(self.path)!r}; topics present: {self.contents.describe()}"
            )
        if not summary.known:
            raise BagError(self._unknown_message(topic, summary.msgtype))
        out: list[tuple[float, Any]] = []
        for conn, log_ns, raw in self._messages(self._connections([topic])):
            try:
                msg = self.deserialize(conn, raw)
            except SerdeError as err:
                raise BagError(f"cannot decode a message of {topic!r}: {err}") from err
            header = getattr(msg, "header", None)
            stamp = cv.seconds_from_stamp(header.stamp) if header is not None else log_ns / cv.NS_PER_S
            out.append((stamp, msg))
        return out


@cache
def _jazzy_hash(msgtype: str) -> str | None:
    return _hash(ts.jazzy_store(), msgtype)


def _hash(store: Typestore, msgtype: str) -> str | None:
    try:
        return store.hash_rihs01(msgtype)
    except Exception:  # a definition the hash cannot be computed for
        return None


# --- one-shot helpers -------------------------------------------------------------------------


def bag_contents(bag_path: str | Path) -> BagContents:
    """Topics, types, counts and time range of a bag."""
    with BagReader(bag_path) as bag:
        return bag.contents


def topic_types(bag_path: str | Path) -> dict[str, str]:
    """topic → message type name of every topic of a bag (to create rclpy publishers)."""
    return bag_contents(bag_path).topic_types


def read_measurements(
    bag_path: str | Path,
    marker_topic: str | None = "/markers",
    imu_topics: list[str] | None = None,
    wrench_topics: dict[str, str] | None = None,
    zero_is_occluded: bool = False,
    require_imus: bool = False,
    check_units: bool = True,
) -> Iterator[tuple[float, Measurement]]:
    """:meth:`BagReader.read_measurements` on a bag opened for the iteration.

    Topic errors are raised at the call, before iteration starts; the bag closes when the
    iterator is exhausted or closed. Use :class:`BagReader` to see the rejection counts.
    """
    bag = BagReader(bag_path).open()
    try:
        it = bag.read_measurements(marker_topic, imu_topics, wrench_topics, zero_is_occluded, require_imus, check_units)
    except BaseException:
        bag.close()
        raise
    return _closing(bag, it)


def _closing(bag: BagReader, it: Iterator[Any]) -> Iterator[Any]:
    try:
        yield from it
    finally:
        bag.close()


def iter_raw(bag_path: str | Path, topics: Iterable[str] | None = None) -> Iterator[tuple[str, str, int, bytes]]:
    """:meth:`BagReader.iter_raw` on a bag opened for the iteration (errors at the call)."""
    bag = BagReader(bag_path).open()
    try:
        it = bag.iter_raw(topics)
    except BaseException:
        bag.close()
        raise
    return _closing(bag, it)


def read_topic(bag_path: str | Path, topic: str) -> list[tuple[float, Any]]:
    """:meth:`BagReader.read_topic` (e.g. ground-truth topics of simulated bags)."""
    with BagReader(bag_path) as bag:
        return bag.read_topic(topic)
