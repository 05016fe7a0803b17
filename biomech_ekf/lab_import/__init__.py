"""Real lab data in: TRC / C3D markers, OpenSim ``.mot`` and C3D force plates, IMU CSV files
→ one rosbag2 the pipeline replays (``biomech-ekf import FILE... --out BAG``).

Readers (:mod:`.trc`, :mod:`.grf_mot`, :mod:`.c3d`, :mod:`.imu_csv`) return SI units in the
file's axes; :func:`import_files` rotates the lab frame to the Z-up mocap frame the filter
expects (``up``: ``y`` for OpenSim's Y-up files, ``z`` for the usual C3D; by default ``y`` for
``.trc``/``.mot`` and ``z`` for ``.c3d``), checks that the plates' vertical force is along +Z
after it, and writes the bag (:mod:`.bag_out`). Every problem with a file is a
:class:`~biomech_ekf.lab_import.records.LabFileError` (a ``BiomechEkfError``): one line, exit 2.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Literal

import numpy as np

from biomech_ekf.lab_import.records import (
    ImuSeries,
    LabFileError,
    LabRecording,
    MarkerTrajectories,
    PlateSeries,
    up_rotation,
)

__all__ = [
    "ImuSeries",
    "LabFileError",
    "LabRecording",
    "MarkerTrajectories",
    "PlateSeries",
    "import_files",
    "read_recording",
]

DEFAULT_UP = {".trc": "y", ".mot": "y", ".sto": "y", ".c3d": "z"}
#: A plate sample with more force than this (N) is "loaded" for the vertical-axis check.
LOADED_N = 20.0
#: Markers this far below z = 0 (1st percentile) mean a wrong up axis.
BELOW_FLOOR_M = 0.10


def read_recording(
    paths: Sequence[str | Path],
    *,
    up: str | None = None,
    imu_map: str | Path | None = None,
    loads_xml: str | Path | None = None,
    allow_empty_markers: bool = False,
) -> LabRecording:
    """Read and rotate every file into one recording in the Z-up mocap frame."""
    from biomech_ekf.lab_import import c3d, grf_mot, imu_csv, trc

    recording = LabRecording()
    mapping = imu_csv.read_imu_map(imu_map) if imu_map is not None else None
    if not paths:
        raise LabFileError("no file to import.")
    for raw_path in paths:
        path = Path(raw_path)
        suffix = path.suffix.lower()
        if suffix == ".csv":
            if mapping is None:
                raise LabFileError(f"{path}: an IMU CSV needs its column map (--imu-map MAP.yaml).")
            recording.imus += imu_csv.read_imu_csv(path, mapping)
            continue
        if suffix not in DEFAULT_UP:
            raise LabFileError(
                f"{path}: unknown file type '{suffix}'; import .trc, .c3d, .mot (OpenSim GRF) or .csv (IMU)."
            )
        lab_up = (up or DEFAULT_UP[suffix]).lower()
        rotation = up_rotation(lab_up)
        markers: MarkerTrajectories | None = None
        plates: list[PlateSeries] = []
        if suffix == ".trc":
            markers = trc.read_trc(path, allow_empty_markers=allow_empty_markers)
        elif suffix in (".mot", ".sto"):
            plates = grf_mot.read_grf_mot(path, loads_xml)
        else:
            markers, plates = c3d.read_c3d(path, allow_empty_markers=allow_empty_markers)
            stem = path.stem
            plates = [_renamed(p, f"{stem}_{p.name}" if len(paths) > 1 else p.name) for p in plates]
        if lab_up != "z":
            recording.notes.append(
                f"{path.name}: {lab_up.upper()}-up lab frame rotated to the Z-up mocap frame "
                "((x, y, z) -> (x, -z, y): forward stays X, up becomes Z, OpenSim's right becomes -Y)"
            )
            markers = markers.rotated(rotation) if markers is not None else None
            plates = [p.rotated(rotation) for p in plates]
        if markers is not None:
            _check_markers(markers, path, lab_up)
            occluded = float(np.mean(~np.all(np.isfinite(markers.positions_m), axis=2)))
            recording.notes.append(
                f"{path.name}: {len(markers.labels)} markers, {markers.times_s.size} frames at {markers.rate_hz:g} Hz "
                f"from t = {markers.times_s[0]:g} s, {100 * occluded:.1f} % occluded"
            )
            recording.markers.append(markers)
        for plate in plates:
            recording.notes.append(_check_plate(plate, path, lab_up, flip_if_inverted=suffix == ".c3d"))
            recording.plates.append(plate)
    return recording


def _renamed(plate: PlateSeries, name: str) -> PlateSeries:
    plate.name = name
    return plate


def _check_markers(markers: MarkerTrajectories, path: Path, up: str) -> None:
    heights = markers.positions_m[..., 2]
    if not np.isfinite(heights).any():
        return
    low = float(np.nanpercentile(heights, 1))
    if low < -BELOW_FLOOR_M:
        raise LabFileError(
            f"{path}: after taking {up.upper()} as up, markers are down to {low:.2f} m, below the floor: "
            "the lab's up axis is another one (--up y|z)."
        )


def _check_plate(plate: PlateSeries, path: Path, up: str, flip_if_inverted: bool) -> str:
    """The vertical force must be +Z where the plate is loaded; one note line about the plate."""
    loaded = np.linalg.norm(plate.force_n, axis=1) > LOADED_N
    note = (
        f"{path.name}: force plate '{plate.name}'"
        + (f" (on {plate.applied_to_body})" if plate.applied_to_body else "")
        + f", {plate.times_s.size} samples at {plate.rate_hz:g} Hz, topic /force_plate/{plate.name}"
    )
    if not loaded.any():
        return note + ", never loaded"
    mean = np.abs(plate.force_n[loaded]).mean(axis=0)
    if mean[2] < max(mean[0], mean[1]):
        raise LabFileError(
            f"{path}: force plate '{plate.name}': the largest force is along {'XY'[int(np.argmax(mean[:2]))]}, not "
            f"the vertical, after taking {up.upper()} as up: the lab's up axis is another one (--up y|z)."
        )
    if np.median(plate.force_n[loaded, 2]) < 0.0:
        if not flip_if_inverted:
            raise LabFileError(
                f"{path}: force plate '{plate.name}': the vertical force points down; a ground reaction pushes up "
                "(a file of the load on the plate? negate it)."
            )
        plate.force_n = -plate.force_n
        plate.moment_nm = -plate.moment_nm
        note += ", channels read as the reaction (vertical force was downward: sign flipped)"
    return note + f", peak vertical {plate.force_n[:, 2].max():.0f} N"


def import_files(
    paths: Sequence[str | Path],
    out: str | Path,
    *,
    up: str | None = None,
    imu_map: str | Path | None = None,
    loads_xml: str | Path | None = None,
    allow_empty_markers: bool = False,
    frame_id: str = "world",
    storage: Literal["sqlite3", "mcap"] = "sqlite3",
) -> tuple[Path, LabRecording]:
    """Read, rotate and write ``paths`` into the bag ``out``; returns (bag path, recording)."""
    from biomech_ekf.lab_import.bag_out import write_lab_bag

    recording = read_recording(
        paths, up=up, imu_map=imu_map, loads_xml=loads_xml, allow_empty_markers=allow_empty_markers
    )
    return write_lab_bag(recording, out, frame_id=frame_id, storage=storage), recording
