"""What the lab-file readers return, in SI units and the lab's own axes, before the up-axis
rotation; the one error type of the importers; the rotation to the Z-up mocap frame.

Frames. The filter's mocap (world) frame is Z up (X forward, Y left in the full-body model).
OpenSim's ground frame is Y up (X forward, Z to the right of the walking direction): a Y-up file
is rotated by +90° about X, ``(x, y, z) → (x, −z, y)``, so OpenSim's forward stays forward, its
up becomes Z and its right becomes −Y (our Y is to the left). A proper rotation, so cross
products, and with them moments ``p × F``, rotate like the vectors.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from biomech_ekf.errors import BiomechEkfError


class LabFileError(BiomechEkfError):
    """A lab file (TRC, .mot, C3D, IMU CSV, mapping YAML) cannot be imported as given."""


#: Length units known to the importers, in metres.
LENGTH_UNITS_M = {"mm": 1e-3, "cm": 1e-2, "dm": 1e-1, "m": 1.0, "millimeters": 1e-3, "meters": 1.0}

#: The up axes a lab frame may have; value: rotation matrix lab → Z-up mocap frame.
UP_ROTATIONS = {
    "z": np.eye(3),
    "y": np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]),
}


def length_scale(unit: str, source: str) -> float:
    """Metres per unit of ``unit`` (case-insensitive); LabFileError for an unknown unit."""
    key = str(unit).strip().lower()
    if key not in LENGTH_UNITS_M:
        raise LabFileError(f"{source}: unknown length unit '{unit}'; known: mm, cm, m (fix the file's Units field).")
    return LENGTH_UNITS_M[key]


def up_rotation(up: str) -> np.ndarray:
    """Rotation (3×3) from a lab frame whose up axis is ``up`` ('y' or 'z') to the Z-up frame."""
    try:
        return UP_ROTATIONS[str(up).lower()].copy()
    except KeyError:
        raise LabFileError(f"up axis '{up}' is not y or z (--up y|z).") from None


def regular_times(times: np.ndarray, rate_hz: float | None, source: str) -> tuple[np.ndarray, float]:
    """Stamps ``t0 + k / rate`` from a file's first time and its rate (time columns are often
    rounded to a few digits: 1/60 s printed as 0.017). Without a rate it is the one that fits
    the first and last times. LabFileError when the column strays from that grid by more than
    half a sample (a file with dropped frames) or does not increase."""
    times = np.asarray(times, dtype=float)
    if times.size == 0:
        raise LabFileError(f"{source}: no data rows.")
    if not np.all(np.isfinite(times)):
        raise LabFileError(f"{source}: the time column holds a non-number.")
    if times.size > 1 and not np.all(np.diff(times) > 0):
        k = int(np.flatnonzero(np.diff(times) <= 0)[0])
        raise LabFileError(f"{source}: time does not increase at row {k + 2} ({times[k]} then {times[k + 1]}).")
    if rate_hz is None:
        if times.size < 2:
            raise LabFileError(f"{source}: one row and no rate: the sample rate is unknown.")
        rate_hz = (times.size - 1) / (times[-1] - times[0])
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise LabFileError(f"{source}: sample rate {rate_hz} is not a positive number.")
    grid = times[0] + np.arange(times.size) / rate_hz
    stray = np.abs(grid - times)
    if times.size > 1 and stray.max() > 0.5 / rate_hz:
        k = int(np.argmax(stray))
        raise LabFileError(
            f"{source}: row {k + 1} is at {times[k]:.6g} s, {stray[k] * rate_hz:.2f} samples off the {rate_hz:g} Hz "
            "grid from the first row (dropped or duplicated frames?); fix the time column or the rate."
        )
    return grid, float(rate_hz)


def drop_never_visible(
    source: str, labels: list[str], positions_m: np.ndarray, allow_empty: bool
) -> tuple[list[str], np.ndarray]:
    """(labels, positions) without the markers that are NaN in every frame: refused with their
    names unless ``allow_empty`` (``--allow-empty-markers``), then dropped."""
    never = [labels[i] for i in np.flatnonzero(np.isnan(positions_m).any(axis=2).all(axis=0))]
    if not never:
        return labels, positions_m
    if not allow_empty:
        raise LabFileError(
            f"{source}: marker(s) {', '.join(never)} are never visible; remove them or import with "
            "--allow-empty-markers to drop them."
        )
    keep = [i for i, label in enumerate(labels) if label not in never]
    return [labels[i] for i in keep], positions_m[:, keep]


@dataclass
class MarkerTrajectories:
    """Labelled marker positions: ``positions_m[k, i]`` of ``labels[i]`` at ``times_s[k]``; NaN =
    occluded. Metres, in the file's axes (``up`` says which axis is up)."""

    source: str
    labels: tuple[str, ...]
    times_s: np.ndarray  # (T,)
    positions_m: np.ndarray  # (T, k, 3)
    rate_hz: float
    up: str = "z"

    def rotated(self, rotation: np.ndarray) -> MarkerTrajectories:
        return MarkerTrajectories(
            self.source, self.labels, self.times_s, self.positions_m @ rotation.T, self.rate_hz, "z"
        )

    def mean_position(self, label: str) -> np.ndarray:
        """Mean of a marker's visible positions (a static trial), m."""
        i = self.labels.index(label)
        return np.nanmean(self.positions_m[:, i], axis=0)


@dataclass
class PlateSeries:
    """One force plate: the wrench the ground exerts on the foot, in the file's axes.

    ``force_n`` and ``moment_nm`` (about the lab origin: ``p × F + T_free`` for a CoP file)
    give what a ``geometry_msgs/WrenchStamped`` in the lab frame carries; ``cop_m`` (NaN where
    undefined) and ``free_torque_nm`` are kept for reports.
    """

    name: str
    source: str
    times_s: np.ndarray  # (T,)
    force_n: np.ndarray  # (T, 3)
    moment_nm: np.ndarray  # (T, 3) about the lab origin
    rate_hz: float
    cop_m: np.ndarray | None = None  # (T, 3)
    free_torque_nm: np.ndarray | None = None  # (T, 3)
    applied_to_body: str = ""  # the body the lab's setup applies it to (OpenSim ExternalLoads)
    centre_m: np.ndarray | None = None  # centre of the plate's working surface (C3D corners)
    up: str = "z"

    def rotated(self, rotation: np.ndarray) -> PlateSeries:
        def rot(a: np.ndarray | None) -> np.ndarray | None:
            return None if a is None else np.asarray(a) @ rotation.T

        return PlateSeries(
            self.name,
            self.source,
            self.times_s,
            self.force_n @ rotation.T,
            self.moment_nm @ rotation.T,
            self.rate_hz,
            rot(self.cop_m),
            rot(self.free_torque_nm),
            self.applied_to_body,
            None if self.centre_m is None else rotation @ self.centre_m,
            "z",
        )


@dataclass
class ImuSeries:
    """One IMU's samples in its own frame (REP 145: rad/s, m/s² including gravity)."""

    name: str
    frame_id: str
    source: str
    times_s: np.ndarray  # (T,)
    gyro_rad_s: np.ndarray  # (T, 3)
    accel_m_s2: np.ndarray  # (T, 3)
    topic: str = ""


@dataclass
class LabRecording:
    """Everything imported from one or several files of one trial."""

    markers: list[MarkerTrajectories] = field(default_factory=list)
    plates: list[PlateSeries] = field(default_factory=list)
    imus: list[ImuSeries] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)  # what was done (rotations, units), printed
