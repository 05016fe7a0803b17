"""TRC marker files (Motion Analysis / OpenSim text format).

Layout (tab-separated)::

    PathFileType  4  (X/Y/Z)  name.trc
    DataRate  CameraRate  NumFrames  NumMarkers  Units  OrigDataRate  OrigDataStartFrame  OrigNumFrames
    60.00     60.00       151        41          mm     60.00         1                   151
    Frame#  Time  R.ASIS  <tab> <tab>  L.ASIS ...
                  X1  Y1  Z1  X2  Y2  Z2 ...
    (blank line)
    1  0.000  608.66  1072.71  157.44  ...

``Units`` (mm, cm, m) scales the coordinates to metres. An empty cell (two tabs in a row, or a
row that ends early) is an occluded coordinate: the marker is occluded in that frame. Stamps
are ``t0 + k / DataRate`` from the first row's time (the Time column is usually rounded). The
axes are the file's: OpenSim writes Y up (see :mod:`.records` for the rotation).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from biomech_ekf.lab_import.records import (
    LabFileError,
    MarkerTrajectories,
    drop_never_visible,
    length_scale,
    regular_times,
)


def _cells(line: str) -> list[str]:
    line = line.rstrip("\r\n")
    return line.split("\t") if "\t" in line else line.split()


def read_trc(path: str | Path, *, allow_empty_markers: bool = False) -> MarkerTrajectories:
    """Markers of a TRC file, in metres, in the file's axes.

    LabFileError (one line) for a missing header field, an unknown unit, rows with more values
    than labels, a non-number, a header that disagrees with the data, and a marker that is never
    visible (unless ``allow_empty_markers``: it is dropped then).
    """
    path = Path(path)
    src = str(path)
    if not path.is_file():
        raise LabFileError(f"{src}: no such file.")
    lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    if len(lines) < 5 or not lines[0].startswith("PathFileType"):
        raise LabFileError(f"{src}: not a TRC file (the first line must start with PathFileType).")
    keys = [k.strip() for k in _cells(lines[1])]
    values = [v.strip() for v in _cells(lines[2])]
    header = dict(zip(keys, values, strict=False))
    for key in ("DataRate", "NumMarkers", "Units"):
        if key not in header or not header[key]:
            raise LabFileError(f"{src}: the header has no {key} field (line 2 names the fields, line 3 their values).")
    scale = length_scale(header["Units"], src)
    try:
        rate = float(header["DataRate"])
        declared_markers = int(float(header["NumMarkers"]))
        declared_frames = int(float(header["NumFrames"])) if header.get("NumFrames") else None
    except ValueError as exc:
        raise LabFileError(f"{src}: header value is not a number ({exc}).") from exc
    names = _cells(lines[3])
    if len(names) < 2 or names[0].strip().lower() not in ("frame#", "frame") or names[1].strip().lower() != "time":
        raise LabFileError(f"{src}: line 4 must be 'Frame#  Time  LABEL ...'.")
    labels = [c.strip() for c in names[2:] if c.strip()]
    if len(set(labels)) != len(labels):
        dup = sorted({lb for lb in labels if labels.count(lb) > 1})
        raise LabFileError(f"{src}: marker labels {dup} occur twice; every marker needs its own label.")
    if len(labels) != declared_markers:
        raise LabFileError(
            f"{src}: the header says NumMarkers {declared_markers} but line 4 names {len(labels)} markers."
        )
    k = len(labels)
    rows: list[list[str]] = []
    first_data = 5
    for number, line in enumerate(lines[first_data:], start=first_data + 1):
        if not line.strip():
            continue
        cells = _cells(line)
        if len(cells) > 2 + 3 * k and any(c.strip() for c in cells[2 + 3 * k :]):
            raise LabFileError(
                f"{src}: line {number} has {len(cells) - 2} coordinates for {k} markers ({3 * k} columns): "
                "unequal lengths."
            )
        rows.append(cells[: 2 + 3 * k] + [""] * (2 + 3 * k - len(cells)))
        rows[-1].append(str(number))
    if not rows:
        raise LabFileError(f"{src}: no data rows.")
    if declared_frames is not None and declared_frames != len(rows):
        raise LabFileError(f"{src}: the header says NumFrames {declared_frames} but the file has {len(rows)} rows.")
    data = np.full((len(rows), 2 + 3 * k), np.nan)
    for r, cells in enumerate(rows):
        line_number = cells.pop()
        for c, cell in enumerate(cells):
            cell = cell.strip()
            if not cell:
                continue
            try:
                data[r, c] = float(cell)
            except ValueError:
                what = "Frame#" if c == 0 else "Time" if c == 1 else f"{labels[(c - 2) // 3]} {'XYZ'[(c - 2) % 3]}"
                raise LabFileError(f"{src}: line {line_number}, column {what}: '{cell}' is not a number.") from None
    if np.isnan(data[:, 1]).any():
        r = int(np.flatnonzero(np.isnan(data[:, 1]))[0])
        raise LabFileError(f"{src}: data row {r + 1} has no time.")
    times, rate = regular_times(data[:, 1], rate, src)
    positions = data[:, 2:].reshape(len(rows), k, 3) * scale
    occluded = ~np.all(np.isfinite(positions), axis=2)
    positions[occluded] = np.nan
    labels, positions = drop_never_visible(src, list(labels), positions, allow_empty_markers)
    return MarkerTrajectories(src, tuple(labels), times, positions, rate)


def write_trc(path: str | Path, trajectories: MarkerTrajectories, units: str = "mm") -> Path:
    """Write markers as a TRC file (NaN → empty cells), coordinates in ``units``."""
    path = Path(path)
    scale = 1.0 / length_scale(units, str(path))
    labels = trajectories.labels
    n, k = trajectories.positions_m.shape[:2]
    rate = trajectories.rate_hz
    out = [
        f"PathFileType\t4\t(X/Y/Z)\t{path.name}",
        "DataRate\tCameraRate\tNumFrames\tNumMarkers\tUnits\tOrigDataRate\tOrigDataStartFrame\tOrigNumFrames",
        f"{rate:.2f}\t{rate:.2f}\t{n}\t{k}\t{units}\t{rate:.2f}\t1\t{n}",
        "Frame#\tTime\t" + "\t".join(f"{lb}\t\t" for lb in labels),
        "\t\t" + "\t".join(f"X{i + 1}\tY{i + 1}\tZ{i + 1}" for i in range(k)),
        "",
    ]
    for r in range(n):
        cells = [str(r + 1), f"{trajectories.times_s[r]:.6f}"]
        for p in trajectories.positions_m[r] * scale:
            cells += ["", "", ""] if not np.all(np.isfinite(p)) else [f"{v:.6f}" for v in p]
        out.append("\t".join(cells))
    path.write_text("\n".join(out) + "\n", encoding="utf-8")
    return path
