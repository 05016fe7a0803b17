"""C3D files through ``ezc3d`` (optional: ``pip install 'biomech_ekf[lab]'``).

Markers: ``POINT:LABELS`` (+ ``LABELS2``, ...) without the computed points Nexus lists under
``POINT:ANGLES/FORCES/MOMENTS/POWERS/SCALARS/REACTIONS`` and without unlabelled ``*N`` points;
``POINT:UNITS`` scales to metres; a point with a negative residual (the C3D mark of an invalid
point) or a non-finite coordinate is occluded. Stamps ``(first_frame + k) / POINT:RATE``.

Force plates (``FORCE_PLATFORM:USED`` of them), types 1-4 of the C3D standard. ezc3d returns the
analog channels already scaled (``(raw - OFFSET) · SCALE · GEN_SCALE``). Per plate, in the plate's
own axes, the six (type 3: eight) channels give the load *on the plate*:

* type 1: ``Fx Fy Fz CoPx CoPy Tz`` → moment about the centre of the working surface
  ``(CoPx, CoPy, 0) × F + (0, 0, Tz)``;
* type 2: ``Fx Fy Fz Mx My Mz`` about the transducer origin; type 4: the same after
  ``CAL_MATRIX`` (6 × 6); both moved to the surface centre: ``M_c = M_o + F × ORIGIN``, where
  ``ORIGIN`` is the vector from the transducer origin to the surface centre in plate axes (sign
  made negative in z as the standard's readers do);
* type 3 (Kistler, 8 channels ``fx12 fx34 fy14 fy23 fz1 fz2 fz3 fz4``; ``ORIGIN`` = (a, b, az0)):
  ``F = (fx12 + fx34, fy14 + fy23, Σfz)``, ``Mx = b (fz1 + fz2 − fz3 − fz4)``,
  ``My = a (−fz1 + fz2 + fz3 − fz4)``, ``Mz = b (−fx12 + fx34) + a (fy14 − fy23)`` about the
  sensor plane centre, then ``+ F × (0, 0, az0)`` to the surface (``az0`` taken negative, the
  sensor plane below the surface in the z-down plate axes, whatever its sign in the file). Sensor
  *i* sits at (+a, +b), (−a, +b), (−a, −b), (+a, −b), z = −az0: these are Σ rᵢ × fᵢ.

Plate axes in the lab from ``CORNERS`` (corner *i* in quadrant *i* of the plate frame): x along
``c1 − c2``, y along ``c1 − c4`` made orthogonal, z = x × y; the surface centre is the corners'
mean. ``FORCE_PLATFORM:ZERO`` (first, last point frame, 1-based, counted from the first frame
stored; ``0 N`` read as ``1 N`` as the standard says) gives a per-channel baseline, the mean over
those frames, that is subtracted when it is a range (``0 0``, first > last: none). The wrench
written is the reaction on the foot (minus the load on the plate), in lab axes, about the lab
origin: ``M_O = c × F + M_c``. Moment channels are scaled by their ``ANALOG:UNITS`` (``Nmm`` →
N·m; no unit: N times the POINT unit).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from biomech_ekf.lab_import.records import (
    LabFileError,
    MarkerTrajectories,
    PlateSeries,
    drop_never_visible,
    length_scale,
)

_COMPUTED_POINT_GROUPS = ("ANGLES", "FORCES", "MOMENTS", "POWERS", "SCALARS", "REACTIONS")


def _ezc3d() -> Any:
    try:
        import ezc3d
    except ImportError as exc:
        raise LabFileError(
            "C3D import needs ezc3d, which is not installed: pip install 'biomech_ekf[lab]' (or pip install ezc3d)."
        ) from exc
    return ezc3d


def _param(c3d: Any, group: str, name: str, default: Any = None) -> Any:
    try:
        return c3d["parameters"][group][name]["value"]
    except KeyError:
        return default


def _strings(values: Any) -> list[str]:
    return [str(v).strip() for v in (values if values is not None else [])]


def _labels(c3d: Any, group: str) -> list[str]:
    labels = _strings(_param(c3d, group, "LABELS", []))
    i = 2
    while _param(c3d, group, f"LABELS{i}") is not None:
        labels += _strings(_param(c3d, group, f"LABELS{i}"))
        i += 1
    return labels


def read_c3d(
    path: str | Path, *, allow_empty_markers: bool = False
) -> tuple[MarkerTrajectories | None, list[PlateSeries]]:
    """Markers (None if the file has none) and force plates of a C3D file, in the file's axes."""
    path = Path(path)
    src = str(path)
    if not path.is_file():
        raise LabFileError(f"{src}: no such file.")
    ezc3d = _ezc3d()
    try:
        c3d = ezc3d.c3d(str(path))
    except Exception as exc:  # ezc3d raises plain RuntimeError / IOError
        raise LabFileError(f"{src}: ezc3d cannot read it ({exc}).") from exc
    return _markers(c3d, src, allow_empty_markers), _plates(c3d, src)


def _first_frame(c3d: Any) -> int:
    return int(c3d["header"]["points"]["first_frame"])


def _markers(c3d: Any, src: str, allow_empty: bool) -> MarkerTrajectories | None:
    points = np.asarray(c3d["data"]["points"], dtype=float)
    if points.size == 0 or points.shape[1] == 0:
        return None
    labels = _labels(c3d, "POINT")
    if len(labels) < points.shape[1]:
        raise LabFileError(f"{src}: {points.shape[1]} points but only {len(labels)} POINT:LABELS.")
    labels = labels[: points.shape[1]]
    units = _strings(_param(c3d, "POINT", "UNITS", []))
    if not units or not units[0]:
        raise LabFileError(f"{src}: POINT:UNITS is missing, so the marker unit is unknown; set it (mm or m).")
    scale = length_scale(units[0], f"{src} POINT:UNITS")
    rate = float(np.asarray(_param(c3d, "POINT", "RATE", [0.0])).reshape(-1)[0])
    if not rate > 0:
        raise LabFileError(f"{src}: POINT:RATE is {rate}; a positive frame rate is needed.")
    computed = {lb for g in _COMPUTED_POINT_GROUPS for lb in _strings(_param(c3d, "POINT", g, []))}
    keep = [i for i, lb in enumerate(labels) if lb and lb not in computed and not lb.startswith("*")]
    if not keep:
        return None
    xyz = np.transpose(points[:3, keep, :], (2, 1, 0)) * scale  # (T, k, 3)
    residuals = np.asarray(c3d["data"]["meta_points"]["residuals"], dtype=float)
    occluded = ~np.all(np.isfinite(xyz), axis=2)
    if residuals.size:
        occluded |= residuals[0][keep].T < 0.0
    xyz[occluded] = np.nan
    names = [labels[i] for i in keep]
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if names.count(n) > 1})
        raise LabFileError(f"{src}: marker labels {dup} occur twice; every marker needs its own label.")
    names, xyz = drop_never_visible(src, names, xyz, allow_empty)
    times = (_first_frame(c3d) + np.arange(xyz.shape[0])) / rate
    return MarkerTrajectories(src, tuple(names), times, xyz, rate)


def plate_axes(corners_m: np.ndarray) -> np.ndarray:
    """Columns: the plate's x, y, z axes in the lab, from its four corners (3 × 4)."""
    c = np.asarray(corners_m, dtype=float)
    x = c[:, 0] - c[:, 1]
    y = c[:, 0] - c[:, 3]
    z = np.cross(x, y)
    y = np.cross(z, x)
    return np.column_stack([v / np.linalg.norm(v) for v in (x, y, z)])


def _moment_scale(unit: str, length_m: float, where: str) -> float:
    key = unit.strip().lower().replace(".", "").replace("·", "").replace(" ", "")
    table = {"nm": 1.0, "nmm": 1e-3, "ncm": 1e-2}
    if not key:
        return length_m
    if key not in table:
        raise LabFileError(f"{where}: unknown moment unit '{unit}' (known: Nmm, Nm).")
    return table[key]


def _known_moment(unit: str) -> bool:
    return unit.strip().lower().replace(".", "").replace("·", "").replace(" ", "") in ("nm", "nmm", "ncm")


def _force_scale(unit: str, where: str) -> float:
    key = unit.strip().lower()
    if key in ("", "n"):
        return 1.0
    if key == "kn":
        return 1e3
    raise LabFileError(f"{where}: unknown force unit '{unit}' (known: N).")


def _zero_range(value: Any) -> tuple[int, int] | tuple[None, None]:
    """FORCE_PLATFORM:ZERO as (first, last) 1-based point frames, or (None, None) for no baseline:
    ``0 0`` (and anything not a range: first > last, not two values). The standard reads ``0 N``
    as ``1 N`` (there is no frame 0)."""
    zero = np.asarray(value if value is not None else [], dtype=int).reshape(-1)
    if zero.size != 2:
        return None, None
    first, last = max(int(zero[0]), 1), int(zero[1])
    return (first, last) if first <= last else (None, None)


def _plates(c3d: Any, src: str) -> list[PlateSeries]:
    used = int(np.asarray(_param(c3d, "FORCE_PLATFORM", "USED", [0])).reshape(-1)[0] or 0)
    if used == 0:
        return []
    analogs = np.asarray(c3d["data"]["analogs"], dtype=float)
    if analogs.size == 0:
        raise LabFileError(f"{src}: FORCE_PLATFORM:USED = {used} but the file has no analog data.")
    analogs = analogs[0]  # (channels, samples)
    analog_rate = float(np.asarray(_param(c3d, "ANALOG", "RATE", [0.0])).reshape(-1)[0])
    point_rate = float(np.asarray(_param(c3d, "POINT", "RATE", [0.0])).reshape(-1)[0])
    if not analog_rate > 0:
        raise LabFileError(f"{src}: ANALOG:RATE is {analog_rate}; a positive rate is needed.")
    length_units = _strings(_param(c3d, "POINT", "UNITS", []))
    if not length_units or not length_units[0]:
        raise LabFileError(f"{src}: POINT:UNITS is missing, so the plate corners' unit is unknown.")
    length = length_scale(length_units[0], f"{src} POINT:UNITS")
    analog_units = _strings(_param(c3d, "ANALOG", "UNITS", []))
    types = np.asarray(_param(c3d, "FORCE_PLATFORM", "TYPE", []), dtype=int).reshape(-1)
    channels = np.asarray(_param(c3d, "FORCE_PLATFORM", "CHANNEL", []), dtype=int)
    corners = np.asarray(_param(c3d, "FORCE_PLATFORM", "CORNERS", []), dtype=float)
    origins = np.asarray(_param(c3d, "FORCE_PLATFORM", "ORIGIN", []), dtype=float)
    cal = np.asarray(_param(c3d, "FORCE_PLATFORM", "CAL_MATRIX", []), dtype=float)
    zero_first, zero_last = _zero_range(_param(c3d, "FORCE_PLATFORM", "ZERO", [0, 0]))
    if types.size < used or channels.ndim != 2 or channels.shape[1] < used:
        raise LabFileError(f"{src}: FORCE_PLATFORM:TYPE/CHANNEL describe fewer plates than USED = {used}.")
    if corners.size < 12 * used or origins.size < 3 * used:
        raise LabFileError(f"{src}: FORCE_PLATFORM:CORNERS/ORIGIN describe fewer plates than USED = {used}.")
    corners = corners.reshape(3, 4, -1)
    origins = origins.reshape(3, -1)
    samples = analogs.shape[1]
    times = _first_frame(c3d) / (point_rate if point_rate > 0 else analog_rate) + np.arange(samples) / analog_rate
    per_frame = max(1, round(analog_rate / point_rate)) if point_rate > 0 else 1
    plates = []
    for p in range(used):
        where = f"{src}: force plate {p + 1}"
        kind = int(types[p])
        n_ch = 8 if kind == 3 else 6
        if kind not in (1, 2, 3, 4):
            raise LabFileError(f"{where}: type {kind} is not supported (types 1-4 are).")
        if channels.shape[0] < n_ch:
            raise LabFileError(
                f"{where}: type {kind} needs {n_ch} FORCE_PLATFORM:CHANNEL entries per plate; "
                f"the file gives {channels.shape[0]}."
            )
        idx = channels[:n_ch, p] - 1
        if np.any(idx < 0) or np.any(idx >= analogs.shape[0]):
            raise LabFileError(
                f"{where}: FORCE_PLATFORM:CHANNEL {channels[:n_ch, p].tolist()} names a missing analog channel "
                f"(the file has {analogs.shape[0]})."
            )
        raw = analogs[idx].T.copy()  # (samples, n_ch)
        if zero_first is not None and zero_last is not None:  # both or neither
            lo, hi = (zero_first - 1) * per_frame, min(zero_last * per_frame, samples)
            if hi > lo:
                raw -= raw[lo:hi].mean(axis=0)
        units = [analog_units[i] if i < len(analog_units) else "" for i in idx]
        if not np.all(np.isfinite(raw)):
            raise LabFileError(f"{where}: an analog channel holds a non-number.")
        origin = origins[:, p] * length
        if kind == 3:
            a, b, az0 = origin[0], origin[1], -abs(origin[2])
            fx12, fx34, fy14, fy23, fz1, fz2, fz3, fz4 = (raw[:, i] * _force_scale(units[i], where) for i in range(8))
            force = np.column_stack([fx12 + fx34, fy14 + fy23, fz1 + fz2 + fz3 + fz4])
            moment = np.column_stack(
                [
                    b * (fz1 + fz2 - fz3 - fz4),
                    a * (-fz1 + fz2 + fz3 - fz4),
                    b * (-fx12 + fx34) + a * (fy14 - fy23),
                ]
            )
            moment = moment + np.cross(force, np.array([0.0, 0.0, az0]))
        elif kind == 1:
            force = raw[:, :3] * np.array([_force_scale(u, where) for u in units[:3]])
            cop = np.column_stack([raw[:, 3] * length, raw[:, 4] * length, np.zeros(samples)])
            tz = raw[:, 5] * _moment_scale(units[5], length, where)
            moment = np.cross(cop, force)
            moment[:, 2] += tz
        else:
            if origin[2] > 0.0:  # the standard's readers take ORIGIN z as negative (surface above the origin)
                origin = -origin
            six = raw[:, :6]
            if kind == 4:
                if cal.size < 36 * (p + 1):
                    raise LabFileError(f"{where}: type 4 needs FORCE_PLATFORM:CAL_MATRIX (6 × 6 per plate).")
                six = six @ cal.reshape(6, 6, -1)[:, :, p].T
            calibrated = kind == 4  # the channels' units are those before the matrix: N and N·(POINT unit) assumed
            force = six[:, :3] * np.array([1.0 if calibrated else _force_scale(u, where) for u in units[:3]])
            moment = six[:, 3:] * np.array(
                [length if calibrated and not _known_moment(u) else _moment_scale(u, length, where) for u in units[3:6]]
            )
            moment = moment + np.cross(force, origin)
        axes = plate_axes(corners[:, :, p] * length)
        centre = corners[:, :, p].mean(axis=1) * length
        force_lab = -(force @ axes.T)
        moment_lab = -(moment @ axes.T) + np.cross(centre, force_lab)
        plates.append(
            PlateSeries(
                name=f"plate{p + 1}",
                source=src,
                times_s=times,
                force_n=force_lab,
                moment_nm=moment_lab,
                rate_hz=analog_rate,
                centre_m=centre,
            )
        )
    return plates
