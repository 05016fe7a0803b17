"""The calibration record and its YAML file.

File format (``format: biomech_ekf_calibration``, ``version: 1``)::

    format: biomech_ekf_calibration
    version: 1
    model: rigid_body                 # BodyModel.name the calibration was computed for
    created: '2025-01-01T12:00:00+00:00'
    window_s: [start, end]            # static window (header clock, s)
    functional_window_s: [start, end] # or null
    time_offset_window_s: [start, end] # the movement the IMU clock offsets were found on, or null
    ik_rms_m: 0.0008                  # IK residual of the static pose
    warnings: [...]
    imus:
      body_imu:
        segment: body
        position_m: [x, y, z]          # r̅_s: IMU origin in the segment frame
        orientation_xyzw: [x, y, z, w] # A̅_s: IMU frame -> segment frame
        rpy_rad: [r, p, y]             # the same rotation as roll-pitch-yaw (information only)
        gyro_bias_rad_s: [bx, by, bz]  # subtract from the gyro reading (IMU frame)
        time_offset_s: -0.004          # added to the IMU's stamps: marker clock (calibration/time_offset.py);
                                       # absent or null: not calibrated, the model's own (0 unless it gives one)
        time_offset: {correlation: 0.99, rate_rms_rad_s: 0.7, samples: 1900}  # or null (not estimated)
        method: static-cluster         # see biomech_ekf.calibration.static / functional
        residuals: {cluster_rms_m: 0.0003, ...}
        gravity_angle_deg: 0.4         # mean accelerometer vs predicted up (static window)
        ill_conditioned: []            # what the data could not determine
        warnings: []
    markers:                           # markers placed from the static pose
      LABEL: {segment: pelvis, position_m: [x, y, z]}

:func:`load_calibration` checks the file against the model: every IMU must be in the model's
IMU set on the same segment, every marker in its marker set on the same segment.
"""

from __future__ import annotations

import datetime as _dt
import math
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import pinocchio as pin
import yaml

from biomech_ekf.errors import CalibrationError
from biomech_ekf.geometry import quaternion_xyzw as quaternion_xyzw  # re-exported
from biomech_ekf.geometry import rotation_from_xyzw
from biomech_ekf.model.body_model import BodyModel, ImuSpec
from biomech_ekf.model.description import MAX_IMU_TIME_OFFSET_S

FORMAT = "biomech_ekf_calibration"
VERSION = 1


def now_iso() -> str:
    """The current time, ISO 8601 with the UTC offset."""
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


@dataclass
class ImuCalibration:
    """One IMU's calibration: its pose in the segment, gyro bias, how it was found and how well."""

    name: str
    segment: str
    position_m: np.ndarray
    orientation_xyzw: np.ndarray
    gyro_bias_rad_s: np.ndarray
    method: str
    residuals: dict[str, float] = field(default_factory=dict)
    gravity_angle_deg: float = float("nan")
    ill_conditioned: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    position_calibrated: bool = True  # False: position_m is the model's nominal one
    time_offset_s: float | None = None  # δ_s added to the IMU's stamps (time_offset.py); None: the model's
    # how δ_s was found: correlation, rate_rms_rad_s, samples; empty: not estimated (δ_s = 0)
    time_offset_fit: dict[str, float] = field(default_factory=dict)

    @property
    def rotation(self) -> np.ndarray:
        """A̅_s (IMU frame -> segment frame)."""
        return rotation_from_xyzw(self.orientation_xyzw)

    @property
    def rpy_rad(self) -> np.ndarray:
        return np.asarray(pin.rpy.matrixToRpy(self.rotation), dtype=float)


@dataclass(frozen=True)
class MarkerPlacement:
    """A marker placed from the static pose: its position in its segment frame."""

    label: str
    segment: str
    position_m: np.ndarray


class AppliedCalibration(NamedTuple):
    """What :meth:`Calibration.apply` returns: unpack as ``model, gyro_bias, warnings``."""

    model: BodyModel  # the calibrated model: IMU poses and placed markers
    gyro_bias: dict[str, np.ndarray]  # IMU name -> gyro bias (rad/s, IMU frame), for the Pipeline
    warnings: list[str]  # to log / print where the calibration is applied


@dataclass
class Calibration:
    """A complete calibration of a model's IMUs (and unplaced markers)."""

    model_name: str
    imus: list[ImuCalibration]
    markers: dict[str, MarkerPlacement] = field(default_factory=dict)
    window_start_s: float = float("nan")
    window_end_s: float = float("nan")
    functional_window_s: tuple[float, float] | None = None
    time_offset_window_s: tuple[float, float] | None = None
    created_iso: str = field(default_factory=now_iso)
    ik_rms_m: float = float("nan")
    warnings: list[str] = field(default_factory=list)
    source: str = ""  # the file it was loaded from, for messages

    # ------------------------------------------------------------------ use
    def imu(self, name: str) -> ImuCalibration:
        for entry in self.imus:
            if entry.name == name:
                return entry
        raise KeyError(name)

    def imu_specs(self, model: BodyModel) -> tuple[ImuSpec, ...]:
        """The model's IMU specs with the calibrated poses (for ``Pipeline.set_calibration``)."""
        by_name = {s.name: s for s in model.imus}
        specs = []
        for entry in self.imus:
            spec = by_name.get(entry.name)
            if spec is None:
                raise CalibrationError(
                    f"calibration{self._from()}: IMU '{entry.name}' is not in model '{model.name}' "
                    f"(IMUs: {', '.join(model.imu_names) or 'none'})."
                )
            specs.append(
                replace(
                    spec,
                    position_m=np.asarray(entry.position_m, dtype=float).copy(),
                    orientation_xyzw=np.asarray(entry.orientation_xyzw, dtype=float).copy(),
                    time_offset_s=spec.time_offset_s if entry.time_offset_s is None else float(entry.time_offset_s),
                )
            )
        return tuple(specs)

    @property
    def gyro_bias(self) -> dict[str, np.ndarray]:
        """IMU name -> gyro bias (rad/s, IMU frame), for ``Pipeline.set_calibration``."""
        return {entry.name: np.asarray(entry.gyro_bias_rad_s, dtype=float).copy() for entry in self.imus}

    @property
    def marker_positions(self) -> dict[str, np.ndarray]:
        return {label: np.asarray(p.position_m, dtype=float).copy() for label, p in self.markers.items()}

    def apply(self, model: BodyModel) -> AppliedCalibration:
        """The one way a calibration is used (node start, ``~/load_calibration``, ``replay``,
        ``demo``): ``model`` with the calibrated IMU poses and the placed markers, the gyro
        biases, and the warnings to show (the file's, then each IMU's, named)."""
        calibrated = model.with_imus(self.imu_specs(model))
        if self.markers:
            calibrated = calibrated.with_marker_positions(self.marker_positions)
        warnings = [*self.warnings, *(f"IMU '{e.name}': {w}" for e in self.imus for w in e.warnings)]
        return AppliedCalibration(calibrated, self.gyro_bias, warnings)

    def summary(self) -> str:
        """One screen of text: per IMU method, pose, bias, gravity angle and flags."""
        lines = [
            f"calibration of model '{self.model_name}', {self.created_iso}, static window "
            f"{self.window_start_s:.2f}..{self.window_end_s:.2f} s, IK residual {self.ik_rms_m * 1000:.1f} mm"
        ]
        if self.functional_window_s is not None:
            lines[0] += f", functional window {self.functional_window_s[0]:.2f}..{self.functional_window_s[1]:.2f} s"
        if self.time_offset_window_s is not None:
            start, end = self.time_offset_window_s
            lines[0] += f", clock offsets from {start:.2f}..{end:.2f} s"
        for e in self.imus:
            rpy = np.degrees(e.rpy_rad)
            residuals = ", ".join(f"{k} {v:.3g}" for k, v in e.residuals.items())
            lines.append(
                f"  {e.name} on {e.segment} [{e.method}]: r = ({', '.join(f'{v * 1000:.1f}' for v in e.position_m)}) mm"
                f"{'' if e.position_calibrated else ' (nominal)'}, rpy = ({', '.join(f'{v:.1f}' for v in rpy)})°, "
                f"bias |b| = {np.linalg.norm(e.gyro_bias_rad_s):.4f} rad/s, gravity angle {e.gravity_angle_deg:.1f}°"
                + (f"; {residuals}" if residuals else "")
            )
            if e.time_offset_s is not None:
                correlation = e.time_offset_fit.get("correlation", math.nan)
                how = (
                    "as given in the file"
                    if not e.time_offset_fit
                    else f"correlation {correlation:.3f} with the markers' angular velocity"
                    if math.isfinite(correlation)
                    else "the other IMUs' median"
                )
                lines.append(f"    clock: time offset {e.time_offset_s * 1000:+.1f} ms (added to its stamps; {how})")
            lines.extend(f"    ill-conditioned: {f}" for f in e.ill_conditioned)
            lines.extend(f"    warning: {w}" for w in e.warnings)
        if self.markers:
            lines.append(f"  placed markers: {', '.join(sorted(self.markers))}")
        lines.extend(f"  warning: {w}" for w in self.warnings)
        return "\n".join(lines)

    def _from(self) -> str:
        return f" file {self.source}" if self.source else ""


# ---------------------------------------------------------------------- YAML
def _floats(values: Any) -> list[float]:
    return [float(v) for v in np.asarray(values, dtype=float).reshape(-1)]


def _finite_or_none(value: float) -> float | None:
    return float(value) if value is not None and math.isfinite(value) else None


def calibration_document(calib: Calibration) -> dict[str, Any]:
    """The YAML-ready mapping of a calibration."""
    return {
        "format": FORMAT,
        "version": VERSION,
        "model": calib.model_name,
        "created": calib.created_iso,
        "window_s": [_finite_or_none(calib.window_start_s), _finite_or_none(calib.window_end_s)],
        "functional_window_s": None if calib.functional_window_s is None else _floats(calib.functional_window_s),
        "time_offset_window_s": None if calib.time_offset_window_s is None else _floats(calib.time_offset_window_s),
        "ik_rms_m": _finite_or_none(calib.ik_rms_m),
        "warnings": list(calib.warnings),
        "imus": {
            e.name: {
                "segment": e.segment,
                "position_m": _floats(e.position_m),
                "orientation_xyzw": _floats(e.orientation_xyzw),
                "rpy_rad": _floats(e.rpy_rad),
                "gyro_bias_rad_s": _floats(e.gyro_bias_rad_s),
                "method": e.method,
                "position_calibrated": bool(e.position_calibrated),
                "time_offset_s": None if e.time_offset_s is None else float(e.time_offset_s),
                "time_offset": {k: _finite_or_none(v) for k, v in e.time_offset_fit.items()} or None,
                "residuals": {k: _finite_or_none(v) for k, v in e.residuals.items()},
                "gravity_angle_deg": _finite_or_none(e.gravity_angle_deg),
                "ill_conditioned": list(e.ill_conditioned),
                "warnings": list(e.warnings),
            }
            for e in calib.imus
        },
        "markers": {
            label: {"segment": p.segment, "position_m": _floats(p.position_m)} for label, p in calib.markers.items()
        },
    }


def save_calibration(calib: Calibration, path: str | Path) -> Path:
    """Write the calibration YAML (parent directories are created)."""
    path = Path(path).expanduser()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        text = "# IMU calibration written by biomech_ekf; see biomech_ekf/calibration/calibration_file.py\n"
        text += yaml.safe_dump(calibration_document(calib), sort_keys=False, default_flow_style=None, width=120)
        path.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise CalibrationError(f"cannot write calibration file {path}: {exc}") from exc
    return path


def _vector(path: Path, where: str, entry: dict[str, Any], key: str, size: int, default: Any = None) -> np.ndarray:
    value = entry.get(key, default)
    try:
        array = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        array = np.zeros(0)
    if array.size != size or not np.all(np.isfinite(array)):
        raise CalibrationError(f"calibration file {path}: {where} {key} = {value!r} must be {size} finite numbers.")
    return array


def load_calibration(path: str | Path, model: BodyModel) -> Calibration:
    """Read a calibration YAML and check it against ``model``.

    CalibrationError, naming the file and the entry, for: a missing or unreadable file, another
    format, an IMU that is not in the model or is on another segment, a marker that is not in the
    model or is on another segment, a malformed vector. A different model name is accepted with a
    warning in :attr:`Calibration.warnings` (the IMU and segment checks are what matter).
    """
    path = Path(path).expanduser()
    if not path.is_file():
        raise CalibrationError(f"calibration file {path} does not exist; run the calibration first or fix the path.")
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (yaml.YAMLError, OSError, UnicodeDecodeError) as exc:
        raise CalibrationError(f"calibration file {path} cannot be read as YAML: {exc}") from exc
    if not isinstance(doc, dict) or doc.get("format") != FORMAT:
        raise CalibrationError(
            f"calibration file {path} is not a biomech_ekf calibration (expected 'format: {FORMAT}')."
        )
    if int(doc.get("version", 0)) > VERSION:
        raise CalibrationError(
            f"calibration file {path} has version {doc.get('version')}; this biomech_ekf reads up to {VERSION}."
        )
    warnings = [str(w) for w in doc.get("warnings") or []]
    name = str(doc.get("model", ""))
    if name != model.name:
        warnings.append(f"calibration file {path} was computed for model '{name}', used with model '{model.name}'")
    segment_of_imu = {s.name: s.segment for s in model.imus}
    imus = []
    raw_imus = doc.get("imus") or {}
    if not isinstance(raw_imus, dict):
        raise CalibrationError(f"calibration file {path}: 'imus' must map IMU names to entries.")
    for imu_name, entry in raw_imus.items():
        where = f"IMU '{imu_name}'"
        if not isinstance(entry, dict):
            raise CalibrationError(f"calibration file {path}: {where} must be a mapping.")
        if imu_name not in segment_of_imu:
            raise CalibrationError(
                f"calibration file {path}: {where} is not in model '{model.name}' (IMUs: "
                f"{', '.join(model.imu_names) or 'none'}); this file belongs to another model or IMU set."
            )
        segment = str(entry.get("segment", ""))
        if segment != segment_of_imu[imu_name]:
            raise CalibrationError(
                f"calibration file {path}: {where} is on segment '{segment}' in the file but on "
                f"'{segment_of_imu[imu_name]}' in model '{model.name}'; recalibrate for this model."
            )
        quaternion = _vector(path, where, entry, "orientation_xyzw", 4)
        norm = float(np.linalg.norm(quaternion))
        if not 0.9 < norm < 1.1:
            raise CalibrationError(f"calibration file {path}: {where} orientation_xyzw has norm {norm:.3f}, not 1.")
        residuals = {str(k): float("nan") if v is None else float(v) for k, v in (entry.get("residuals") or {}).items()}
        gravity = entry.get("gravity_angle_deg")
        offset = (
            None if entry.get("time_offset_s") is None else float(_vector(path, where, entry, "time_offset_s", 1)[0])
        )
        if offset is not None and abs(offset) > MAX_IMU_TIME_OFFSET_S:
            raise CalibrationError(
                f"calibration file {path}: {where} time_offset_s = {offset:g} s is beyond "
                f"±{MAX_IMU_TIME_OFFSET_S:g} s; give seconds, or fix the IMU's clock."
            )
        fit = entry.get("time_offset") or {}
        if not isinstance(fit, dict):
            raise CalibrationError(f"calibration file {path}: {where} time_offset must be a mapping or null.")
        imus.append(
            ImuCalibration(
                name=str(imu_name),
                segment=segment,
                position_m=_vector(path, where, entry, "position_m", 3),
                orientation_xyzw=quaternion / norm,
                gyro_bias_rad_s=_vector(path, where, entry, "gyro_bias_rad_s", 3, [0.0, 0.0, 0.0]),
                method=str(entry.get("method", "unknown")),
                residuals=residuals,
                gravity_angle_deg=float("nan") if gravity is None else float(gravity),
                ill_conditioned=[str(x) for x in entry.get("ill_conditioned") or []],
                warnings=[str(x) for x in entry.get("warnings") or []],
                position_calibrated=bool(entry.get("position_calibrated", True)),
                time_offset_s=offset,
                time_offset_fit={str(k): float("nan") if v is None else float(v) for k, v in fit.items()},
            )
        )
    markers = {}
    segment_of_marker = {m.label: m.segment for m in model.markers}
    for label, entry in (doc.get("markers") or {}).items():
        where = f"marker '{label}'"
        if label not in segment_of_marker:
            raise CalibrationError(
                f"calibration file {path}: {where} is not in the marker set of model '{model.name}'."
            )
        segment = str((entry or {}).get("segment", ""))
        if segment != segment_of_marker[label]:
            raise CalibrationError(
                f"calibration file {path}: {where} is on segment '{segment}' in the file but on "
                f"'{segment_of_marker[label]}' in model '{model.name}'."
            )
        markers[str(label)] = MarkerPlacement(str(label), segment, _vector(path, where, entry, "position_m", 3))
    window = doc.get("window_s") or [None, None]
    functional = doc.get("functional_window_s")
    clock = doc.get("time_offset_window_s")
    ik = doc.get("ik_rms_m")
    return Calibration(
        model_name=name,
        imus=imus,
        markers=markers,
        window_start_s=float("nan") if window[0] is None else float(window[0]),
        window_end_s=float("nan") if window[1] is None else float(window[1]),
        functional_window_s=None if functional is None else (float(functional[0]), float(functional[1])),
        time_offset_window_s=None if clock is None else (float(clock[0]), float(clock[1])),
        created_iso=str(doc.get("created", "")),
        ik_rms_m=float("nan") if ik is None else float(ik),
        warnings=warnings,
        source=str(path),
    )
