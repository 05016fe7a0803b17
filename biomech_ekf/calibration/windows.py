"""Collecting the measurements of a calibration window, and the per-IMU / per-marker views of it.

A :class:`CalibrationWindow` is the marker frames and IMU samples whose header stamps lie in
``[start_s, end_s]``. :class:`WindowCollector` fills one live (the calibration node);
:func:`collect_window` cuts one out of a recording (:func:`biomech_ekf.calibration.from_bag.calibrate_bag`
runs the whole calibration on a rosbag2 file).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from biomech_ekf.errors import CalibrationError
from biomech_ekf.measurements import ImuSample, MarkerFrame, Measurement
from biomech_ekf.model.body_model import BodyModel


@dataclass(frozen=True)
class TimeWindow:
    """A window as the user gives it (``biomech-ekf calibrate --static START:END``), in seconds.

    Each value ≥ 0 counts from the bag start, a negative one from the bag end (``-2:-1``: from
    2 s to 1 s before the end); a value beyond the bag's duration that lies within the bag's
    header stamps is an absolute stamp (the clock the calibration file records its window in).
    ``text`` is the window as typed, quoted in every message about it.
    """

    start_s: float
    end_s: float
    text: str = ""

    @classmethod
    def parse(cls, text: str) -> TimeWindow:
        """``START:END``; CalibrationError for anything else or an empty window."""
        try:
            start, end = (float(v) for v in text.split(":"))
        except ValueError as exc:
            raise CalibrationError(f"'{text}' is not START:END in seconds") from exc
        window = cls(start, end, text)
        if not (math.isfinite(start) and math.isfinite(end)):
            raise CalibrationError(f"window '{text}' holds a non-finite time")
        if (start < 0) == (end < 0) and not end > start:
            raise CalibrationError(f"window '{text}' ends before it starts")
        return window

    @property
    def quoted(self) -> str:
        return self.text or f"{self.start_s:g}:{self.end_s:g}"

    def resolve(self, start_log_s: float, end_log_s: float, offset_s: float) -> tuple[float, float]:
        """(start, end) on the header clock of a bag whose log times span ``start_log_s`` ..
        ``end_log_s`` and whose header stamps are log time + ``offset_s``."""
        duration = end_log_s - start_log_s
        first, last = start_log_s + offset_s, end_log_s + offset_s

        def stamp(t: float) -> float:
            if t < 0.0:
                return end_log_s + t + offset_s
            if t > duration and first <= t <= last:
                return t  # absolute
            return start_log_s + t + offset_s

        start, end = stamp(self.start_s), stamp(self.end_s)
        if not end > start:
            raise CalibrationError(
                f"window '{self.quoted}' is stamps {start:.3f}..{end:.3f} s in this bag ({duration:.2f} s long, "
                f"stamps {first:.3f}..{last:.3f} s): it ends before it starts."
            )
        return start, end

    def describe(self, start_stamp_s: float, end_stamp_s: float, bag_start_stamp_s: float) -> str:
        """The window as typed, with what it is from the bag start and on the header clock."""
        return (
            f"'{self.quoted}' ({start_stamp_s - bag_start_stamp_s:.2f}..{end_stamp_s - bag_start_stamp_s:.2f} s "
            f"from the bag start, stamps {start_stamp_s:.3f}..{end_stamp_s:.3f} s)"
        )


@dataclass
class CalibrationWindow:
    """The marker frames and IMU samples of one window (stamps in seconds, header clock)."""

    start_s: float
    end_s: float
    marker_frames: list[MarkerFrame] = field(default_factory=list)
    imu_samples: list[ImuSample] = field(default_factory=list)

    def describe(self) -> str:
        return (
            f"window {self.start_s:.2f}..{self.end_s:.2f} s: {len(self.marker_frames)} marker frames, "
            f"{len(self.imu_samples)} IMU samples"
        )


def collect_window(measurements: Iterable[Measurement], start_s: float, end_s: float) -> CalibrationWindow:
    """The marker frames and IMU samples with ``start_s <= stamp <= end_s`` (others dropped)."""
    if not (math.isfinite(start_s) and math.isfinite(end_s) and end_s > start_s):
        raise CalibrationError(f"calibration window {start_s}..{end_s} s is empty; give start < end.")
    window = CalibrationWindow(float(start_s), float(end_s))
    for m in measurements:
        if not start_s <= m.stamp_s <= end_s:
            continue
        if isinstance(m, MarkerFrame):
            window.marker_frames.append(m)
        elif isinstance(m, ImuSample):
            window.imu_samples.append(m)
    window.marker_frames.sort(key=lambda f: f.stamp_s)
    window.imu_samples.sort(key=lambda s: s.stamp_s)
    return window


class WindowCollector:
    """Accumulates a window live: :meth:`add` every measurement; :attr:`complete` once the
    stamps have passed ``start_s + duration_s`` (``start_s`` None: the first stamp added)."""

    def __init__(self, duration_s: float, start_s: float | None = None) -> None:
        if not (math.isfinite(duration_s) and duration_s > 0.0):
            raise CalibrationError(f"calibration window duration {duration_s} s must be > 0.")
        self.duration_s = float(duration_s)
        self.start_s = start_s
        self.latest_s = -math.inf
        self.window: CalibrationWindow | None = None
        self._frames: list[MarkerFrame] = []
        self._samples: list[ImuSample] = []

    @property
    def end_s(self) -> float:
        return math.inf if self.start_s is None else self.start_s + self.duration_s

    def add(self, measurement: Measurement) -> None:
        stamp = measurement.stamp_s
        if not math.isfinite(stamp) or not isinstance(measurement, (MarkerFrame, ImuSample)):
            return
        if self.start_s is None:
            self.start_s = stamp
        self.latest_s = max(self.latest_s, stamp)
        if self.start_s <= stamp <= self.end_s:
            (self._frames if isinstance(measurement, MarkerFrame) else self._samples).append(measurement)  # type: ignore[arg-type]

    @property
    def complete(self) -> bool:
        """True once a measurement stamped after the window's end arrived."""
        return self.start_s is not None and self.latest_s > self.end_s

    def result(self) -> CalibrationWindow:
        """The window collected so far."""
        start = self.start_s if self.start_s is not None else 0.0
        window = CalibrationWindow(start, start + self.duration_s, list(self._frames), list(self._samples))
        window.marker_frames.sort(key=lambda f: f.stamp_s)
        window.imu_samples.sort(key=lambda s: s.stamp_s)
        return window


# ---------------------------------------------------------------------- per-IMU / per-marker views
def imu_index(model: BodyModel, sample: ImuSample) -> int | None:
    """The model IMU a sample belongs to: by topic (``source``) first, then by ``frame_id``
    (the pipeline's rule)."""
    return model.imu_index_of(sample.source, sample.frame_id)


@dataclass
class ImuData:
    """The samples of one IMU in a window, as arrays: (T,) stamps, (T, 3) gyro and accel,
    (T, 4) orientation (NaN rows where the message had none)."""

    stamps: np.ndarray
    gyro: np.ndarray
    accel: np.ndarray
    orientation_xyzw: np.ndarray

    @property
    def count(self) -> int:
        return int(self.stamps.size)


def split_imu_samples(model: BodyModel, samples: Iterable[ImuSample]) -> tuple[dict[int, ImuData], dict[str, int]]:
    """Samples per model IMU index, and the count of samples whose IMU the model lacks
    (by frame_id)."""
    grouped: dict[int, list[ImuSample]] = {}
    unknown: dict[str, int] = {}
    for sample in samples:
        index = imu_index(model, sample)
        if index is None:
            unknown[sample.frame_id] = unknown.get(sample.frame_id, 0) + 1
            continue
        if not (
            np.all(np.isfinite(sample.angular_velocity_rad_s)) and np.all(np.isfinite(sample.linear_acceleration_m_s2))
        ):
            continue
        grouped.setdefault(index, []).append(sample)
    out = {}
    for index, items in grouped.items():
        items.sort(key=lambda s: s.stamp_s)
        quats = np.full((len(items), 4), np.nan)
        for k, s in enumerate(items):
            if s.orientation_xyzw is not None:
                quats[k] = s.orientation_xyzw
        out[index] = ImuData(
            stamps=np.array([s.stamp_s for s in items]),
            gyro=np.array([s.angular_velocity_rad_s for s in items], dtype=float).reshape(-1, 3),
            accel=np.array([s.linear_acceleration_m_s2 for s in items], dtype=float).reshape(-1, 3),
            orientation_xyzw=quats,
        )
    return out, unknown


def nonfinite_counts(model: BodyModel, samples: Iterable[ImuSample]) -> dict[int, int]:
    """Per model IMU index, the samples :func:`split_imu_samples` drops for a non-finite (NaN,
    inf) gyro or accelerometer reading: an IMU that sent only those did send something."""
    counts: dict[int, int] = {}
    for sample in samples:
        index = imu_index(model, sample)
        finite = np.all(np.isfinite(sample.angular_velocity_rad_s)) and np.all(
            np.isfinite(sample.linear_acceleration_m_s2)
        )
        if index is not None and not finite:
            counts[index] = counts.get(index, 0) + 1
    return counts


def stack_markers(frames: list[MarkerFrame], labels: Iterable[str]) -> tuple[np.ndarray, np.ndarray, set[str]]:
    """(T,) stamps, (T, L, 3) positions of ``labels`` (NaN: occluded or absent), and the labels
    present in the frames but not in ``labels``. A stream's frames share a few label tuples: each
    tuple's rows are looked up once."""
    labels = list(labels)
    column = {label: i for i, label in enumerate(labels)}
    positions = np.full((len(frames), len(labels), 3), np.nan)
    extra: set[str] = set()
    layouts: dict[tuple[str, ...], tuple[np.ndarray, np.ndarray]] = {}
    for k, frame in enumerate(frames):
        layout = layouts.get(frame.labels)
        if layout is None:
            rows = [row for row, label in enumerate(frame.labels) if label in column]
            extra.update(label for label in frame.labels if label not in column)
            layout = (np.array(rows, dtype=int), np.array([column[frame.labels[r]] for r in rows], dtype=int))
            layouts[frame.labels] = layout
        rows_k, columns_k = layout
        if rows_k.size:
            positions[k, columns_k] = np.asarray(frame.positions_m, dtype=float).reshape(-1, 3)[rows_k]
    return np.array([f.stamp_s for f in frames], dtype=float), positions, extra
