"""Offline replay: a rosbag2 through the same Pipeline the live node runs, into an output bag."""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from biomech_ekf.bag import conversions as cv
from biomech_ekf.bag import typestore as ts
from biomech_ekf.bag.reader import BagReader
from biomech_ekf.bag.writer import BagWriter
from biomech_ekf.errors import BagError
from biomech_ekf.evaluation import TimeSeries
from biomech_ekf.measurements import Estimate
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.pipeline import Pipeline, PipelineConfig, Variant, diagnostics
from biomech_ekf.pipeline.diagnostics import InputCounters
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
    """Estimates of a replay and the pipeline that made them (for its counters)."""

    estimates: list[Estimate]
    pipeline: Pipeline
    smoothing: SmoothingStats | None = None  # replay --smooth: the estimates are the smoothed ones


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
) -> ReplayResult:
    """Push every measurement of the bag into a Pipeline with arrival = its log time.

    ``smooth``: a fixed-interval RTS smoother over the pass (its filter per
    :func:`~biomech_ekf.pipeline.smoothing.smoothing_pipeline_config`); the smoothed estimates
    are returned, one per filtered estimate, with the same stamps.
    """
    smoother = None
    if smooth is not None:
        config = smoothing_pipeline_config(config, model, smooth)
    pipeline = Pipeline(model, config, gyro_bias_rad_s)
    if smooth is not None:
        smoother = FixedIntervalSmoother(pipeline)
    wrench_topics = {f"/{topic.lstrip('/')}": plate for topic, plate in config.plate_by_source.items()}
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
        estimates: list[Estimate] = []
        # disable=None: no bar when stderr is not a terminal (a log file, a pipe, CI).
        for arrival_s, measurement in tqdm(
            stream, total=total, disable=None if progress else True, unit="msg", desc=f"replay {config.variant.value}"
        ):
            estimates += pipeline.push(measurement, arrival_s)
        estimates += pipeline.flush()
        pipeline.warnings += bag.warnings
    if smoother is not None:
        estimates = smoother.smoothed()
        return ReplayResult(estimates, pipeline, smoother.stats)
    return ReplayResult(estimates, pipeline)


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


def write_estimates(path: str | Path, estimates: Iterable[Estimate], world_frame: str = "world") -> Path:
    """Write the node's output topics (joint_states, joint_state_full, estimated_markers, joint_state_std)."""
    with BagWriter(path) as writer:
        writer.add_topic(JOINT_STATES, ts.JOINT_STATE)
        writer.add_topic(JOINT_STATE_FULL, ts.JOINT_TRAJECTORY)
        writer.add_topic(ESTIMATED_MARKERS, ts.MARKER_ARRAY)
        writer.add_topic(JOINT_STATE_STD, ts.JOINT_STATE)
        for estimate in estimates:
            stamp = estimate.stamp_s
            writer.write(JOINT_STATES, stamp, cv.joint_state_msg(estimate))
            writer.write(JOINT_STATE_FULL, stamp, cv.joint_trajectory_msg(estimate))
            writer.write(JOINT_STATE_STD, stamp, cv.joint_state_std_msg(estimate))
            if estimate.marker_positions_m.size:
                writer.write(
                    ESTIMATED_MARKERS,
                    stamp,
                    cv.marker_array_msg(stamp, estimate.marker_labels, estimate.marker_positions_m, world_frame),
                )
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
