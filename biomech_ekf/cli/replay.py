"""Offline replay: a rosbag2 through the same Pipeline the live node runs, into an output bag.

With an output path, :func:`replay_bag` streams every estimate into the bag as the pipeline
makes it (:class:`EstimateWriter`; memory stays bounded however long the recording), except with
``--smooth``, whose smoothed estimates exist only once the pass is over.
"""

from __future__ import annotations

import math
import shutil
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType

import numpy as np
from tqdm import tqdm

from biomech_ekf.bag.reader import BagReader
from biomech_ekf.bag.writer import BagWriter
from biomech_ekf.errors import BagError
from biomech_ekf.evaluation import TimeSeries
from biomech_ekf.measurements import Estimate
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.msgs import typestore as ts
from biomech_ekf.msgs.cdr_templates import JointStateEncoder, JointTrajectoryEncoder, MarkerArrayEncoder
from biomech_ekf.pipeline import Pipeline, PipelineConfig, Variant, diagnostics
from biomech_ekf.pipeline.diagnostics import InputCounters, record_invalid
from biomech_ekf.pipeline.smoothing import (
    FixedIntervalSmoother,
    SmoothingConfig,
    SmoothingStats,
    smoothing_pipeline_config,
)

#: Output topics, the same names the fusion node publishes on.
JOINT_STATES = "/joint_states"
JOINT_STATE_FULL = "/joint_state_full"
ESTIMATED_MARKERS = "/estimated_markers"
JOINT_STATE_STD = "/joint_state_std"


@dataclass
class ReplayResult:
    """Estimates of a replay and the pipeline that made them (for its counters).

    ``estimates`` is empty when they were streamed into an output bag; ``count`` is the number of
    estimates either way, ``span_s`` the stamps they cover. ``invalid_messages``: source → messages
    the bag reader could not decode or convert (counted in the pipeline's stats as the node does).
    """

    estimates: list[Estimate]
    pipeline: Pipeline
    smoothing: SmoothingStats | None = None  # replay --smooth: the estimates are the smoothed ones
    count: int = 0
    span_s: float = 0.0
    invalid_messages: dict[str, int] = field(default_factory=dict)


def replay_bag(
    bag_path: str | Path,
    model: BodyModel,
    config: PipelineConfig,
    gyro_bias_rad_s: dict[str, np.ndarray] | None = None,
    marker_topic: str = "/markers",
    imu_topics: list[str] | None = None,
    zero_is_occluded: bool = False,
    progress: bool = False,
    smooth: SmoothingConfig | None = None,
    out: str | Path | None = None,
    estimated_markers: bool = True,
) -> ReplayResult:
    """Push every measurement of the bag into a Pipeline with arrival = its log time.

    ``smooth``: a fixed-interval RTS smoother over the pass (its filter per
    :func:`~biomech_ekf.pipeline.smoothing.smoothing_pipeline_config`); the smoothed estimates
    are returned, one per filtered estimate, with the same stamps.

    ``out``: write the estimates into this new bag (:class:`EstimateWriter`; ``estimated_markers``
    False leaves that topic out) as they come instead of returning them. A replay that fails or
    produces no estimate leaves no output bag.
    """
    smoother = None
    if smooth is not None:
        config = smoothing_pipeline_config(config, model, smooth)
    pipeline = Pipeline(model, config, gyro_bias_rad_s)
    if smooth is not None:
        smoother = FixedIntervalSmoother(pipeline)
    writer = EstimateWriter(out, estimated_markers=estimated_markers) if out is not None else None
    estimates: list[Estimate] = []
    sink: Callable[[Estimate], None] = estimates.append
    if smoother is not None:
        sink = _smoothed_later
    elif writer is not None:
        sink = writer.write
    wrench_topics = _wrench_topics(config)
    count = 0
    stamps = [math.inf, -math.inf]  # first, last estimate stamp

    def counted(estimate: Estimate) -> None:
        stamps[0] = min(stamps[0], estimate.stamp_s)
        stamps[1] = max(stamps[1], estimate.stamp_s)
        sink(estimate)

    invalid: dict[str, int] = {}
    try:
        with BagReader(bag_path) as bag:
            needs_imus = config.variant is not Variant.MARKERS
            stream = bag.read_measurements(
                marker_topic,
                imu_topics=imu_topics if needs_imus else [],
                wrench_topics=wrench_topics,
                zero_is_occluded=zero_is_occluded,
                require_imus=needs_imus,
            )
            total = sum(
                summary.count
                for topic, summary in bag.contents.topics.items()
                if topic == marker_topic or (needs_imus and summary.msgtype == ts.IMU) or topic in wrench_topics
            )
            for arrival_s, measurement in tqdm(
                stream,
                total=total,
                disable=None if progress else True,  # None: no bar when stderr is not a terminal (a log, CI)
                unit="msg",
                desc=f"replay {config.variant.value}",
            ):
                for estimate in pipeline.push(measurement, arrival_s):
                    counted(estimate)
                    count += 1
            for estimate in pipeline.flush():
                counted(estimate)
                count += 1
            pipeline.warnings += bag.warnings
            for topic, rejected in bag.rejected.items():  # under the route's source key, as the node counts
                for _ in range(rejected):
                    record_invalid(pipeline.stats, invalid, bag.routes[topic].source)
        smoothing = None
        if smoother is not None:
            estimates, smoothing = smoother.smoothed(), smoother.stats
            count = len(estimates)
            if writer is not None:
                for estimate in estimates:
                    writer.write(estimate)
                estimates = []
        if writer is not None:
            if count:
                writer.close()
            else:
                writer.discard()
    except BaseException:
        if writer is not None:
            writer.discard()
        raise
    span_s = stamps[1] - stamps[0] if count else 0.0
    return ReplayResult(estimates, pipeline, smoothing, count, span_s, invalid)


def _smoothed_later(estimate: Estimate) -> None:
    """Where a smoothed replay's filtered estimates go: nowhere (the smoother keeps what it needs)."""


def _wrench_topics(config: PipelineConfig) -> dict[str, str]:
    return {f"/{topic.lstrip('/')}": plate for topic, plate in config.plate_by_source.items()}


def summary_lines(
    pipeline: Pipeline, invalid_messages: Mapping[str, int] | None = None, duration_s: float | None = None
) -> list[str]:
    """What the replay summary adds to its first line: the frames of a total marker loss, the
    estimates of a silent marker source, (once per IMU) where a message covariance replaced the
    configured noise, then every status and counter the node's ``/diagnostics`` has
    (:mod:`biomech_ekf.pipeline.diagnostics`), rates as means over ``duration_s``.
    ``invalid_messages``: source → messages the reader could not decode or convert (None: "not
    counted")."""
    stats = pipeline.stats
    lines = []
    if stats.arrival_stamped_frames:
        lines.append(
            f"empty marker frames stamped at arrival: {stats.arrival_stamped_frames} (no marker visible; "
            "predicted from the IMUs)"
        )
    if stats.rate_estimates:
        lines.append(f"estimates at IMU stamps while no marker frame came: {stats.rate_estimates} (output.rate_hz)")
    imus = [c for _, c in sorted(stats.sources.items()) if c.imu]
    for c in imus:
        if c.message_covariance:
            lines.append(
                f"IMU {c.imu}: message covariance used for {c.message_covariance} of "
                f"{c.message_covariance + c.configured_std} samples ({', '.join(sorted(c.ignored_std))} ignored); "
                "set noise.use_message_covariance: false to override"
            )
    rates = (
        {name: c.received / duration_s for name, c in stats.sources.items()} if duration_s and duration_s > 0 else {}
    )
    inputs = InputCounters(rates_hz=rates, invalid_messages=invalid_messages)
    lines += diagnostics.summary_lines(diagnostics.statuses(pipeline, None, inputs, prefix="replay"))
    return lines


class EstimateWriter:
    """The node's output topics of a stream of estimates into a new bag (joint_states,
    joint_state_full, estimated_markers unless ``estimated_markers`` is False, joint_state_std).

    The CDR bytes come from :mod:`~biomech_ekf.msgs.cdr_templates` (the same bytes as serialising
    the messages of :mod:`~biomech_ekf.msgs.conversions`). Use as a context manager, or call
    :meth:`close` (finish the bag) or :meth:`discard` (remove it).
    """

    def __init__(self, path: str | Path, world_frame: str = "world", estimated_markers: bool = True) -> None:
        self.path = Path(path)
        self._bag = BagWriter(self.path)
        self._created = False
        self.world_frame = world_frame
        self.estimated_markers = estimated_markers
        self.count = 0
        self._encoders: tuple[JointStateEncoder, JointTrajectoryEncoder, JointStateEncoder] | None = None
        self._markers = MarkerArrayEncoder(world_frame)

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
        names = tuple(estimate.coordinate_names)
        if self._encoders is None or self._encoders[0].names != names:
            self._encoders = (JointStateEncoder(names), JointTrajectoryEncoder(names), JointStateEncoder(names))
        joint_states, full, std = self._encoders
        stamp, bag = estimate.stamp_s, self._bag
        bag.write_raw(
            JOINT_STATES, stamp, joint_states.encode(stamp, estimate.position, estimate.velocity, estimate.effort)
        )
        bag.write_raw(
            JOINT_STATE_FULL,
            stamp,
            full.encode(stamp, estimate.position, estimate.velocity, estimate.acceleration, estimate.effort),
        )
        bag.write_raw(
            JOINT_STATE_STD, stamp, std.encode(stamp, estimate.position_std, estimate.velocity_std, estimate.effort_std)
        )
        if self.estimated_markers and estimate.marker_positions_m.size:
            bag.write_raw(
                ESTIMATED_MARKERS,
                stamp,
                self._markers.encode(stamp, estimate.marker_labels, estimate.marker_positions_m),
            )
        self.count += 1

    def close(self) -> None:
        """Finish the bag (index and metadata.yaml); idempotent."""
        self.open()
        self._bag.close()

    def discard(self) -> None:
        """Abort the bag and remove what this writer created of it."""
        self._bag.abort()
        if self._created:
            shutil.rmtree(self.path, ignore_errors=True)
            self._created = False

    def __enter__(self) -> EstimateWriter:
        return self.open()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc_type is None:
            self.close()
        else:
            self.discard()


def write_estimates(
    path: str | Path, estimates: Iterable[Estimate], world_frame: str = "world", estimated_markers: bool = True
) -> Path:
    """Write the node's output topics (joint_states, joint_state_full, estimated_markers, joint_state_std)."""
    with EstimateWriter(path, world_frame, estimated_markers) as writer:
        for estimate in estimates:
            writer.write(estimate)
    return Path(path)


def series_from_trajectory_topic(bag_path: str | Path, topic: str) -> TimeSeries:
    """A TimeSeries from a trajectory_msgs/JointTrajectory topic (one point per message)."""
    with BagReader(bag_path) as bag:
        messages = bag.read_topic(topic)
    if not messages:
        raise BagError(f"topic {topic} of {bag_path} holds no message.")
    if not hasattr(messages[0][1], "points"):
        raise BagError(f"topic {topic} of {bag_path} is no trajectory_msgs/JointTrajectory topic; give one.")
    names = tuple(messages[0][1].joint_names)

    def column(field: str) -> np.ndarray:
        rows = [np.asarray(getattr(msg.points[0], field), dtype=float) for _, msg in messages]
        return np.array([r if r.size else np.full(len(names), np.nan) for r in rows])

    return TimeSeries(
        times_s=np.array([t for t, _ in messages]),
        names=names,
        position=column("positions"),
        velocity=column("velocities"),
        acceleration=column("accelerations"),
        effort=column("effort"),
    )
