"""Offline replay, the library half: a rosbag2 through the same Pipeline the live node runs.

:func:`run_measurements` pushes a stream of ``(arrival s, measurement)`` into a pipeline, flushes
it and hands every estimate to a sink; :func:`record_bag_input` adds what the bag reader found
(warnings, messages it could not decode or convert) to the pipeline's counters, as the node
counts them. :func:`replay_bag` is both over a bag (the ``biomech-ekf replay`` command,
:mod:`biomech_ekf.cli.replay`, and every bag of ``biomech-ekf batch``).

With an output path, :func:`replay_bag` streams every estimate into the bag as the pipeline
makes it (:class:`~biomech_ekf.bag.estimates.EstimateWriter`; memory stays bounded however long
the recording), except with ``smooth``, whose smoothed estimates exist only once the pass is over.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from biomech_ekf.bag.estimates import EstimateWriter
from biomech_ekf.bag.reader import BagReader
from biomech_ekf.measurements import Estimate, Measurement
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.msgs import typestore as ts
from biomech_ekf.pipeline.diagnostics import record_invalid
from biomech_ekf.pipeline.pipeline import Pipeline, PipelineConfig, Variant
from biomech_ekf.pipeline.smoothing import (
    FixedIntervalSmoother,
    SmoothingConfig,
    SmoothingStats,
    smoothing_pipeline_config,
)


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


@dataclass
class RunCounts:
    """What :func:`run_measurements` handed to its sink: the number of estimates and their stamps."""

    count: int = 0
    first_s: float = math.inf
    last_s: float = -math.inf

    @property
    def span_s(self) -> float:
        """Seconds from the first to the last estimate stamp (0 without estimates)."""
        return self.last_s - self.first_s if self.count else 0.0


def run_measurements(
    pipeline: Pipeline, stream: Iterable[tuple[float, Measurement]], sink: Callable[[Estimate], None]
) -> RunCounts:
    """Push every ``(arrival s, measurement)`` of ``stream`` into ``pipeline``, then flush it;
    each estimate goes to ``sink`` as it is made. The counts of what the sink got."""
    counts = RunCounts()

    def deliver(estimates: Iterable[Estimate]) -> None:
        for estimate in estimates:
            counts.first_s = min(counts.first_s, estimate.stamp_s)
            counts.last_s = max(counts.last_s, estimate.stamp_s)
            sink(estimate)
            counts.count += 1

    push = pipeline.push
    for arrival_s, measurement in stream:
        deliver(push(measurement, arrival_s))
    deliver(pipeline.flush())
    return counts


def record_bag_input(pipeline: Pipeline, bag: BagReader) -> dict[str, int]:
    """Add the bag reader's warnings to the pipeline's and count the messages it rejected in the
    pipeline's stats under their route's source key (as the node counts invalid messages);
    source → rejected messages."""
    invalid: dict[str, int] = {}
    pipeline.warnings += bag.warnings
    for topic, rejected in bag.rejected.items():
        for _ in range(rejected):
            record_invalid(pipeline.stats, invalid, bag.routes[topic].source)
    return invalid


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

    ``out``: write the estimates into this new bag (:class:`~biomech_ekf.bag.estimates.EstimateWriter`;
    ``estimated_markers`` False leaves that topic out) as they come instead of returning them. A
    replay that fails or produces no estimate leaves no output bag.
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
            shown = tqdm(
                stream,
                total=total,
                disable=None if progress else True,  # None: no bar when stderr is not a terminal (a log, CI)
                unit="msg",
                desc=f"replay {config.variant.value}",
            )
            counts = run_measurements(pipeline, shown, sink)
            invalid = record_bag_input(pipeline, bag)
        count = counts.count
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
                writer.abort()
    except BaseException:
        if writer is not None:
            writer.abort()
        raise
    return ReplayResult(estimates, pipeline, smoothing, count, counts.span_s if count else 0.0, invalid)


def _smoothed_later(estimate: Estimate) -> None:
    """Where a smoothed replay's filtered estimates go: nowhere (the smoother keeps what it needs)."""


def _wrench_topics(config: PipelineConfig) -> dict[str, str]:
    return {f"/{topic.lstrip('/')}": plate for topic, plate in config.plate_by_source.items()}
