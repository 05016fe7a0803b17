"""Calibration from a rosbag2 recording: read the bag, cut the static (and functional) window
out of it, run :func:`~biomech_ekf.calibration.static.calibrate_static` (and
:func:`~biomech_ekf.calibration.functional.calibrate_functional`), combine and save.

Times are relative to the bag start (see :class:`~biomech_ekf.calibration.windows.TimeWindow`).
"""

from __future__ import annotations

from pathlib import Path

from biomech_ekf.bag.reader import BagReader
from biomech_ekf.calibration.calibration_file import Calibration, save_calibration
from biomech_ekf.calibration.functional import FunctionalConfig, calibrate_functional
from biomech_ekf.calibration.static import StaticConfig, calibrate_static, combine
from biomech_ekf.calibration.time_offset import (
    TimeOffset,
    TimeOffsetConfig,
    apply_time_offsets,
    estimate_time_offsets,
    shifted_imu_samples,
)
from biomech_ekf.calibration.windows import CalibrationWindow, TimeWindow, collect_window
from biomech_ekf.errors import CalibrationError
from biomech_ekf.measurements import MarkerFrame
from biomech_ekf.model.body_model import BodyModel


def calibrate_bag(
    bag_path: str | Path,
    model: BodyModel,
    static: TimeWindow | tuple[float, float] = (0.0, 2.0),
    functional: TimeWindow | tuple[float, float] | None = None,
    time_offsets: TimeWindow | tuple[float, float] | None = None,
    out: str | Path | None = None,
    marker_topic: str = "/markers",
    imu_topics: list[str] | None = None,
    static_config: StaticConfig | None = None,
    functional_config: FunctionalConfig | None = None,
    time_offset_config: TimeOffsetConfig | None = None,
) -> Calibration:
    """Calibrate from a rosbag2 recording and (with ``out``) write the calibration YAML.

    ``static`` and ``functional`` are (start, end) in seconds **relative to the bag start**
    (the first message's log time, mapped to the header clock through the first message), negative
    from the bag end, or absolute header stamps: see :class:`TimeWindow`. Messages quote a window
    as typed, from the bag start and in stamps. A topic's rejected messages (a NaN IMU, say) are
    named in the error of a calibration that lacks them, else in the calibration's warnings.
    The static window gives the gyro biases, the cluster-based IMU poses, the IMU-orientation
    or gravity-based orientations of IMUs without clusters, and the placement of unplaced
    markers; the functional window (optional) gives orientation and lever arm of the IMUs the
    static window could not calibrate from clusters (see :func:`combine`). ``time_offsets``, a
    window of movement (optional), gives each IMU's clock offset from the markers'
    (:func:`~biomech_ekf.calibration.time_offset.estimate_time_offsets`), applied to the
    functional window's samples before their fit and written with the calibration.
    """
    with BagReader(bag_path) as bag:
        contents = bag.contents
        items = list(bag.read_measurements(marker_topic=marker_topic, imu_topics=imu_topics))
        rejected = [
            f"{topic}: {count} messages rejected ({bag.last_rejection[topic]})"
            for topic, count in sorted(bag.rejected.items())
        ]
    if not items:
        raise CalibrationError(
            f"bag {bag_path}: no usable marker or IMU message on {marker_topic} / IMU topics"
            + (f" ({'; '.join(rejected)})." if rejected else ".")
        )
    start_log_s, end_log_s = contents.start_ns / 1e9, contents.end_ns / 1e9
    # Header stamps may differ from log times (live recordings): relative times are taken on
    # the log clock and converted with the offset of the first message.
    offset = items[0][1].stamp_s - items[0][0]
    # Empty MarkerArrays (frames without labels, stamped at arrival) carry nothing to calibrate from.
    measurements = [m for _, m in items if not (isinstance(m, MarkerFrame) and m.stamped_at_arrival)]

    def window(span: TimeWindow | tuple[float, float], what: str) -> tuple[CalibrationWindow, str]:
        spec = span if isinstance(span, TimeWindow) else TimeWindow(float(span[0]), float(span[1]))
        start, end = spec.resolve(start_log_s, end_log_s, offset)
        quoted = spec.describe(start, end, start_log_s + offset)
        result = collect_window(measurements, start, end)
        if not result.marker_frames and not result.imu_samples:
            raise CalibrationError(
                f"bag {bag_path}: the {what} window {quoted} holds no measurement; the bag lasts "
                f"{end_log_s - start_log_s:.2f} s (stamps {start_log_s + offset:.3f}..{end_log_s + offset:.3f} s)."
            )
        return result, quoted

    static_window, static_quoted = window(static, "static")
    try:
        static_result = calibrate_static(
            model,
            static_window.marker_frames,
            static_window.imu_samples,
            static_config,
            window_label=static_quoted,
        )
    except CalibrationError as exc:
        if rejected:
            raise CalibrationError(f"{exc} Rejected in the bag: {'; '.join(rejected)}.") from exc
        raise
    static_result.warnings += [f"rejected in the bag: {note}" for note in rejected]
    calibrated_model = static_result.apply_markers(model)
    clock_offsets: dict[str, TimeOffset] = {}
    if time_offsets is not None:
        clock_window, _ = window(time_offsets, "time-offset")
        clock_offsets = estimate_time_offsets(
            calibrated_model,
            clock_window.marker_frames,
            clock_window.imu_samples,
            static_result.gyro_bias,
            time_offset_config,
        )
    functional_result = None
    if functional is not None:
        functional_window, _ = window(functional, "functional")
        functional_result = calibrate_functional(
            calibrated_model,
            functional_window.marker_frames,
            shifted_imu_samples(calibrated_model, functional_window.imu_samples, clock_offsets),
            functional_config,
            gyro_bias_rad_s=static_result.gyro_bias,
            imus=static_result.without_cluster(),
        )
    calibration = combine(model, static_result, functional_result)
    if time_offsets is not None:
        apply_time_offsets(calibration, clock_offsets, (clock_window.start_s, clock_window.end_s))
    if out is not None:
        save_calibration(calibration, out)
    return calibration
