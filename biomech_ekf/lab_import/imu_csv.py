"""IMU samples from CSV files, with a YAML column map.

The map (``--imu-map MAP.yaml``) says which columns are what::

    delimiter: ","              # optional (default: sniffed from the header line)
    time: {column: t, unit: s}  # or ms, us, ns; or instead:  rate_hz: 100  (+ start_s: 0.0)
    gyro_unit: deg/s            # rad/s (default) or deg/s; per IMU too
    accel_unit: g               # m/s^2 (default) or g (9.80665 m/s²); per IMU too
    imus:
      pelvis_imu:               # the model's IMU name; topic imu/<name>
        frame_id: pelvis_imu    # optional (default: the name)
        gyro: [gx, gy, gz]      # column names, IMU frame
        accel: [ax, ay, az]

Values are in the IMU's own frame (REP 145: a resting IMU reads +9.81 m/s² on its up axis), so
no up-axis rotation applies to them. A row with an empty or non-numeric cell in an IMU's
columns drops that IMU's sample of the row (counted, reported).
"""

from __future__ import annotations

import contextlib
import csv
import math
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from biomech_ekf.lab_import.records import ImuSeries, LabFileError, regular_times

STANDARD_GRAVITY = 9.80665
_GYRO = {"rad/s": 1.0, "deg/s": math.pi / 180.0, "dps": math.pi / 180.0}
_ACCEL = {"m/s^2": 1.0, "m/s2": 1.0, "m/s²": 1.0, "g": STANDARD_GRAVITY}
_TIME = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}


def read_imu_map(path: str | Path) -> dict[str, Any]:
    """The column map YAML, checked (LabFileError naming the entry)."""
    path = Path(path)
    if not path.is_file():
        raise LabFileError(f"{path}: no such IMU map file.")
    try:
        raw = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise LabFileError(f"{path}: not valid YAML ({exc}).") from exc
    if not isinstance(raw, dict) or not isinstance(raw.get("imus"), dict) or not raw["imus"]:
        raise LabFileError(f"{path}: an IMU map needs 'imus: {{NAME: {{gyro: [3 columns], accel: [3 columns]}}}}'.")
    if "time" not in raw and "rate_hz" not in raw:
        raise LabFileError(f"{path}: give 'time: {{column: NAME, unit: s}}' or 'rate_hz: HZ'.")
    for name, entry in raw["imus"].items():
        if not isinstance(entry, dict):
            raise LabFileError(f"{path}: IMU '{name}' must map gyro and accel to three column names each.")
        for key in ("gyro", "accel"):
            cols = entry.get(key)
            if not (isinstance(cols, list) and len(cols) == 3):
                raise LabFileError(f"{path}: IMU '{name}' {key} must list three column names.")
        for key, table in (("gyro_unit", _GYRO), ("accel_unit", _ACCEL)):
            unit = str(entry.get(key, raw.get(key, next(iter(table)))))
            if unit not in table:
                raise LabFileError(f"{path}: IMU '{name}' {key} '{unit}' is unknown; use one of {', '.join(table)}.")
    return raw


def read_imu_csv(path: str | Path, mapping: dict[str, Any]) -> list[ImuSeries]:
    """One series per IMU of the map from a CSV file."""
    path = Path(path)
    src = str(path)
    if not path.is_file():
        raise LabFileError(f"{src}: no such file.")
    text = path.read_text(encoding="utf-8", errors="replace")
    lines = [line for line in text.splitlines() if line.strip()]
    if len(lines) < 2:
        raise LabFileError(f"{src}: needs a header line and at least one data row.")
    delimiter = mapping.get("delimiter")
    if delimiter is None:
        delimiter = max((",", ";", "\t"), key=lines[0].count)
    rows = list(csv.reader(lines, delimiter=delimiter))
    header = [h.strip() for h in rows[0]]
    index = {h: i for i, h in enumerate(header)}
    body = rows[1:]
    for number, row in enumerate(body, start=2):
        if len(row) != len(header):
            raise LabFileError(f"{src}: line {number} has {len(row)} cells for {len(header)} columns: unequal lengths.")

    def column(name: str, what: str) -> np.ndarray:
        if name not in index:
            raise LabFileError(f"{src}: missing {what} column '{name}' (columns: {', '.join(header[:10])}).")
        out = np.full(len(body), np.nan)
        for r, row in enumerate(body):
            with contextlib.suppress(ValueError):
                out[r] = float(row[index[name]])
        return out

    if "time" in mapping:
        spec = mapping["time"] if isinstance(mapping["time"], dict) else {"column": mapping["time"]}
        unit = str(spec.get("unit", "s"))
        if unit not in _TIME:
            raise LabFileError(f"{src}: time unit '{unit}' is unknown; use s, ms, us or ns.")
        raw_t = column(str(spec.get("column", "time")), "time") * _TIME[unit]
        times, _ = regular_times(raw_t, mapping.get("rate_hz"), src)
    else:
        rate = float(mapping["rate_hz"])
        times = float(mapping.get("start_s", 0.0)) + np.arange(len(body)) / rate
    series = []
    for name, entry in mapping["imus"].items():
        gyro = np.column_stack([column(str(c), f"IMU '{name}' gyro") for c in entry["gyro"]])
        accel = np.column_stack([column(str(c), f"IMU '{name}' accel") for c in entry["accel"]])
        gyro *= _GYRO[str(entry.get("gyro_unit", mapping.get("gyro_unit", "rad/s")))]
        accel *= _ACCEL[str(entry.get("accel_unit", mapping.get("accel_unit", "m/s^2")))]
        good = np.all(np.isfinite(gyro), axis=1) & np.all(np.isfinite(accel), axis=1)
        if not good.any():
            raise LabFileError(f"{src}: IMU '{name}' has no complete sample (every row lacks a gyro or accel value).")
        series.append(
            ImuSeries(
                name=str(name),
                frame_id=str(entry.get("frame_id", name)),
                source=src,
                times_s=times[good],
                gyro_rad_s=gyro[good],
                accel_m_s2=accel[good],
                topic=str(entry.get("topic", f"/imu/{name}")),
            )
        )
    return series
