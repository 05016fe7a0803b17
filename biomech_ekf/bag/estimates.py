"""The node's output topics of a stream of estimates, written into a new bag (replay, batch, demo).

The CDR bytes come from :mod:`~biomech_ekf.msgs.cdr_templates` (the same bytes as serialising
the messages of :mod:`~biomech_ekf.msgs.conversions`).
"""

from __future__ import annotations

import shutil
from collections.abc import Iterable
from pathlib import Path

from biomech_ekf.bag.lifecycle import BagLifecycle
from biomech_ekf.bag.writer import BagWriter
from biomech_ekf.measurements import Estimate
from biomech_ekf.msgs import typestore as ts
from biomech_ekf.msgs.cdr_templates import EstimateEncoder

#: Output topics, the same names the fusion node publishes on.
JOINT_STATES = "/joint_states"
JOINT_STATE_FULL = "/joint_state_full"
ESTIMATED_MARKERS = "/estimated_markers"
JOINT_STATE_STD = "/joint_state_std"


class EstimateWriter(BagLifecycle):
    """The node's output topics of a stream of estimates into a new bag (joint_states,
    joint_state_full, estimated_markers unless ``estimated_markers`` is False, joint_state_std).

    The CDR bytes come from :class:`~biomech_ekf.msgs.cdr_templates.EstimateEncoder`, as the node
    publishes them (the same bytes as serialising the messages of
    :mod:`~biomech_ekf.msgs.conversions`). Use as a context manager, or call :meth:`close` (finish
    the bag) or :meth:`abort` (remove it).
    """

    def __init__(self, path: str | Path, world_frame: str = "world", estimated_markers: bool = True) -> None:
        self.path = Path(path)
        self._bag = BagWriter(self.path)
        self._created = False
        self.world_frame = world_frame
        self.estimated_markers = estimated_markers
        self.count = 0
        self._encoder = EstimateEncoder(world_frame)

    def open(self) -> EstimateWriter:
        """Create the bag and its topics (idempotent)."""
        if not self._created:
            self._bag.open()
            self._created = True
            self._bag.add_topic(JOINT_STATES, ts.JOINT_STATE)
            self._bag.add_topic(JOINT_STATE_FULL, ts.JOINT_TRAJECTORY)
            if self.estimated_markers:
                self._bag.add_topic(ESTIMATED_MARKERS, ts.MARKER_ARRAY)
            self._bag.add_topic(JOINT_STATE_STD, ts.JOINT_STATE)
        return self

    def write(self, estimate: Estimate) -> None:
        """Write one estimate on every output topic at log time = its stamp."""
        self.open()
        stamp, bag, encoder = estimate.stamp_s, self._bag, self._encoder
        bag.write_raw(JOINT_STATES, stamp, encoder.joint_states(estimate))
        bag.write_raw(JOINT_STATE_FULL, stamp, encoder.joint_state_full(estimate))
        bag.write_raw(JOINT_STATE_STD, stamp, encoder.joint_state_std(estimate))
        if self.estimated_markers and estimate.marker_positions_m.size:
            bag.write_raw(ESTIMATED_MARKERS, stamp, encoder.estimated_markers(estimate))
        self.count += 1

    def close(self) -> None:
        """Finish the bag (index and metadata.yaml); idempotent."""
        self.open()
        self._bag.close()

    def abort(self) -> None:
        """Abort the bag and remove what this writer created of it."""
        self._bag.abort()
        if self._created:
            shutil.rmtree(self.path, ignore_errors=True)
            self._created = False


def write_estimates(
    path: str | Path, estimates: Iterable[Estimate], world_frame: str = "world", estimated_markers: bool = True
) -> Path:
    """Write the node's output topics (joint_states, joint_state_full, estimated_markers, joint_state_std)."""
    with EstimateWriter(path, world_frame, estimated_markers) as writer:
        for estimate in estimates:
            writer.write(estimate)
    return Path(path)
