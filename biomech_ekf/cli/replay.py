"""``biomech-ekf replay``, the CLI half: the summary it prints, and reading an output bag back.

The replay itself (a bag through the Pipeline, streamed into an output bag) is the library's
:func:`biomech_ekf.pipeline.replay.replay_bag`; the output bag's topics are those of
:mod:`biomech_ekf.bag.estimates`; the arguments are handled by ``cmd_replay`` of
:mod:`biomech_ekf.cli.main`.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from biomech_ekf.bag.reader import BagReader
from biomech_ekf.errors import BagError
from biomech_ekf.evaluation import TimeSeries
from biomech_ekf.pipeline import Pipeline, diagnostics
from biomech_ekf.pipeline.diagnostics import InputCounters
from biomech_ekf.pipeline.imu_check import SAMPLE_GAP_INTERVALS, SAMPLE_GAP_S
from biomech_ekf.pipeline.stamp_dejitter import MIN_JITTER_S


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
    if stats.silence_estimates:
        lines.append(
            f"estimates predicted while no marker frame and no IMU update came: {stats.silence_estimates} "
            "(output.rate_hz; a silent marker source)"
        )
    if stats.windowed_imu_updates:
        lines.append(
            f"IMU windows (alignment.imu_window_s): {stats.windowed_imu_updates} updates fused samples of several "
            f"stamps; {stats.fused_imu_samples} samples fused with a later one of their IMU (gyro averaged in, "
            "accelerometer superseded)"
        )
    if stats.imu_samples_after_frame:
        lines.append(
            f"IMU samples just after a marker frame (alignment.imu_after_frame_s): {stats.imu_samples_after_frame} "
            "taken into that frame's update, nearer to it than their IMU's previous sample"
        )
    if stats.accel_samples_after_init:
        lines.append(
            f"accelerometer samples left out of each IMU's first update after an initialisation: "
            f"{stats.accel_samples_after_init} (its gyro fused alone: the velocities start at 0)"
        )
    if stats.frames_interpolated or stats.held_frames_published_as_filtered:
        lines.append(
            f"marker frames between IMU updates (output.imu_interpolation_max_s): {stats.frames_interpolated} "
            "published with accelerations interpolated between the IMU updates around them, "
            f"{stats.held_frames_published_as_filtered} as filtered (no IMU update in time or a reset in between, "
            "the end of the recording)"
        )
    if stats.gyro_bias_windows:
        moved = ", ".join(f"{name} {change:.4f}" for name, change in sorted(stats.gyro_bias_change_rad_s.items()))
        lines.append(
            f"gyro biases followed (gyro_bias.window_s): {stats.gyro_bias_windows} windows, {stats.gyro_bias_skipped} "
            f"IMU windows skipped (a gap, a clipped sample, a realignment or a late start in it), "
            f"{stats.gyro_bias_clamped} held at gyro_bias.max_change_rad_s; change "
            f"since the calibration (rad/s): {moved}"
        )
    if stats.accel_bias_windows:
        found = ", ".join(f"{name} {bias:.4f}" for name, bias in sorted(stats.accel_bias_change_m_s2.items()))
        lines.append(
            f"accelerometer biases followed (accel_bias.window_s): {stats.accel_bias_windows} windows, "
            f"{stats.accel_bias_windows_in_marker_gaps} in marker gaps (not used), {stats.accel_bias_skipped} IMU "
            f"windows skipped (a sample gap, a clipped sample or a realignment in it), {stats.accel_bias_clamped} held "
            f"at accel_bias.max_change_m_s2; |bias| (m/s²): {found}"
        )
    if stats.gyro_alignments:
        turned = ", ".join(f"{name} {angle:.2f}" for name, angle in sorted(stats.gyro_alignment_deg.items()))
        lines.append(
            f"gyro axes aligned to their segments' marker turns (imu_check.gyro_align_window_s): "
            f"{stats.gyro_alignments} corrections, {stats.gyro_alignments_clamped} held at "
            f"imu_check.gyro_align_max_deg; turn from the calibrated mount (deg): {turned}"
        )
    if stats.imu_stamps_dejittered:
        scatter = sorted(stats.imu_stamp_jitter_s.items())
        jitter = ", ".join(f"{n} {j * 1000.0:.2f}" for n, j in scatter if j >= MIN_JITTER_S)
        lines.append(
            f"IMU stamps de-jittered (alignment.imu_dejitter_window_s): {stats.imu_stamps_dejittered} samples "
            f"stamped by their IMU's sample clock, {stats.imu_dejitter_restarts} restarts; the stamps' scatter "
            f"about it (ms): {jitter}"
        )
    imus = [c for _, c in sorted(stats.sources.items()) if c.imu]
    for c in imus:
        if c.sample_gaps:
            lines.append(
                f"IMU {c.imu}: {c.sample_gaps} gaps in its samples (steps longer than {SAMPLE_GAP_S * 1000:.0f} ms "
                f"and {SAMPLE_GAP_INTERVALS:g} of its sample intervals: lost packets?), the longest "
                f"{c.longest_gap_s:.3f} s; its segment's markers alone carried the estimate meanwhile"
            )
        if c.message_covariance:
            lines.append(
                f"IMU {c.imu}: message covariance used for {c.message_covariance} of "
                f"{c.message_covariance + c.configured_std} samples, raised to the configured noise.* std (its floor) "
                f"on {c.raised_to_floor}; noise.use_message_covariance: false uses the configured stds only"
            )
    rates = (
        {name: c.received / duration_s for name, c in stats.sources.items()} if duration_s and duration_s > 0 else {}
    )
    inputs = InputCounters(rates_hz=rates, invalid_messages=invalid_messages)
    lines += diagnostics.summary_lines(diagnostics.statuses(pipeline, None, inputs, prefix="replay"))
    return lines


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
