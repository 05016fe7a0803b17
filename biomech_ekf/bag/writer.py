"""Writing rosbag2 recordings (format version 9, sqlite3 or mcap) with the package type store.

Every topic's message definition and RIHS01 hash are recorded, so the bag is self-describing
for ``ros2 bag``, rosbags and this package's reader.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

import numpy as np
from rosbags.interfaces import Connection
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError

from biomech_ekf.bag.lifecycle import BagLifecycle
from biomech_ekf.errors import BagError
from biomech_ekf.msgs import conversions as cv
from biomech_ekf.msgs import typestore as ts

_STORAGES = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}


def log_time_ns(stamp: float | int) -> int:
    """Log time in ns of ``stamp``: an ``int`` (Python or NumPy) is nanoseconds already, a
    ``float`` is seconds (rounded to the nearest ns); a ``builtin_interfaces/Time`` is exact."""
    if hasattr(stamp, "sec") and hasattr(stamp, "nanosec"):
        return cv.ns_from_stamp(stamp)
    if isinstance(stamp, (int, np.integer)) and not isinstance(stamp, bool):
        return int(stamp)
    return cv.ns_from_seconds(float(stamp))


class BagWriter(BagLifecycle):
    """A new rosbag2 recording; use as a context manager::

        with BagWriter(out_dir) as bag:
            bag.write("/imu", 12.5, imu_msg(...))        # float: seconds
            bag.write("/imu", 12_500_000_000, msg)        # int: nanoseconds

    ``path`` must not exist. ``storage``: ``"sqlite3"`` (default) or ``"mcap"``. On an
    exception inside the ``with`` block the bag is aborted (no metadata.yaml is written).
    """

    def __init__(self, path: str | Path, storage: Literal["sqlite3", "mcap"] = "sqlite3") -> None:
        self.path = Path(path).expanduser()
        if self.path.exists():
            raise BagError(f"output bag {str(self.path)!r} exists already; choose a new path or delete it")
        if storage not in _STORAGES:
            raise BagError(f"storage {storage!r} is not one of {sorted(_STORAGES)}")
        self.storage = storage
        self._writer: Writer | None = None
        self._connections: dict[str, Connection] = {}

    def open(self) -> BagWriter:
        """Create the bag directory (idempotent)."""
        if self._writer is None:
            try:
                writer = Writer(self.path, version=9, storage_plugin=_STORAGES[self.storage])
                writer.open()
            except (WriterError, OSError) as err:
                raise BagError(f"cannot create bag {str(self.path)!r}: {err}") from err
            self._writer = writer
        return self

    def close(self) -> None:
        """Write the index and metadata.yaml (idempotent)."""
        if self._writer is not None:
            writer, self._writer = self._writer, None
            writer.close()

    def abort(self) -> None:
        """Stop without writing metadata (the directory stays, unusable as a bag)."""
        if self._writer is not None:
            writer, self._writer = self._writer, None
            writer.abort()

    @property
    def topics(self) -> dict[str, str]:
        """topic → message type of the topics added so far."""
        return {t: c.msgtype for t, c in self._connections.items()}

    def add_topic(self, topic: str, msgtype: str) -> Connection:
        """Register ``topic`` with ``msgtype``; again with the same type is a no-op.

        BagError for another type on a known topic or a type the store does not know.
        """
        known = self._connections.get(topic)
        if known is not None:
            if known.msgtype != msgtype:
                raise BagError(f"topic {topic!r} was added with type {known.msgtype!r}, not {msgtype!r}")
            return known
        if msgtype not in ts.jazzy_store().fielddefs:
            raise BagError(f"message type {msgtype!r} is not in the Jazzy type store")
        self.open()
        assert self._writer is not None
        conn = self._writer.add_connection(topic, msgtype, typestore=ts.jazzy_store())
        self._connections[topic] = conn
        return conn

    def write(self, topic: str, stamp: float | int, msg: Any, msgtype: str | None = None) -> None:
        """Serialize ``msg`` and write it on ``topic`` at log time ``stamp``.

        ``stamp``: float seconds or int nanoseconds (see :func:`log_time_ns`). ``msgtype``
        defaults to the message's ``__msgtype__``; the topic is added on first use.
        """
        name = msgtype if msgtype is not None else msg.__msgtype__
        conn = self.add_topic(topic, name)
        self.write_raw(topic, stamp, ts.serialize(msg, conn.msgtype))

    def write_raw(self, topic: str, stamp: float | int, raw: bytes | memoryview) -> None:
        """Write already serialized CDR bytes on a topic added with :meth:`add_topic`."""
        conn = self._connections.get(topic)
        if conn is None:
            raise BagError(f"topic {topic!r} has not been added; call add_topic first")
        assert self._writer is not None
        ns = log_time_ns(stamp)
        if ns < 0:
            raise BagError(f"log time {ns} ns of {topic!r} is negative; rosbag2 needs ns >= 0")
        self._writer.write(conn, ns, raw)
