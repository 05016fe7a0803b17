"""OpenSim ground-reaction files (``.mot`` / ``.sto``) and their ExternalLoads ``.xml``.

A ``.mot`` file has a header ending in ``endheader``, then a line of column names and rows of
numbers. A plate is a group of nine columns sharing a prefix: ``<p>force_vx/vy/vz`` (the force
the ground exerts on the foot, N), ``<p>force_px/py/pz`` (centre of pressure, m) and the free
moment ``<t>torque_x/y/z`` (N·m), where OpenSim's example data use ``ground_`` and
``1_ground_`` as prefixes. The ExternalLoads file (``<stem>.xml`` next to the ``.mot``, or given)
names each plate (``ExternalForce name``), the columns it takes (``force_identifier``,
``point_identifier``, ``torque_identifier``) and the body it acts on (``applied_to_body``,
e.g. ``calcn_r``); without it the plates are named ``plate1``, ``plate2``, ... in column order.

The wrench written for the filter is about the lab origin (the plate origin is taken to be the
lab origin: a ``.mot`` file carries no plate geometry): ``F`` and ``M_O = p × F + T``, with
``p`` the centre of pressure and ``T`` the free moment, in the file's axes (``ground``; the
ExternalLoads' ``force_expressed_in_body`` and ``point_expressed_in_body`` must be ``ground``).
Where the force is zero (swing) the centre of pressure is meaningless and often NaN or 0: the
moment is then ``T`` alone.
"""

from __future__ import annotations

import re
from pathlib import Path
from xml.etree import ElementTree

import numpy as np

from biomech_ekf.lab_import.records import LabFileError, PlateSeries, regular_times

_FORCE = re.compile(r"^(.*)force_vx$")


def read_mot_table(path: str | Path) -> tuple[dict[str, str], list[str], np.ndarray]:
    """(header key=value pairs, column names, data rows) of an OpenSim .mot/.sto file."""
    path = Path(path)
    src = str(path)
    if not path.is_file():
        raise LabFileError(f"{src}: no such file.")
    lines = path.read_text(encoding="utf-8", errors="replace").splitlines()
    try:
        end = next(i for i, line in enumerate(lines) if line.strip().lower() == "endheader")
    except StopIteration:
        raise LabFileError(f"{src}: no 'endheader' line: not an OpenSim .mot/.sto file.") from None
    header = {}
    for line in lines[:end]:
        if "=" in line:
            key, _, value = line.partition("=")
            header[key.strip()] = value.strip()
    body = [line for line in lines[end + 1 :] if line.strip()]
    if not body:
        raise LabFileError(f"{src}: no column names after endheader.")
    columns = body[0].split("\t") if "\t" in body[0] else body[0].split()
    columns = [c.strip() for c in columns]
    while columns and not columns[-1]:
        columns.pop()
    rows = []
    for number, line in enumerate(body[1:], start=end + 3):
        cells = [c for c in (line.split("\t") if "\t" in line else line.split())]
        while cells and not cells[-1].strip():
            cells.pop()
        if len(cells) != len(columns):
            raise LabFileError(
                f"{src}: line {number} has {len(cells)} values for {len(columns)} columns: unequal lengths."
            )
        try:
            rows.append([float(c) for c in cells])
        except ValueError as exc:
            raise LabFileError(f"{src}: line {number}: {exc}.") from None
    if not rows:
        raise LabFileError(f"{src}: no data rows.")
    if "nRows" in header and header["nRows"].isdigit() and int(header["nRows"]) != len(rows):
        raise LabFileError(f"{src}: the header says nRows={header['nRows']} but the file has {len(rows)} rows.")
    return header, columns, np.array(rows, dtype=float)


def read_external_loads(path: str | Path) -> list[dict[str, str]]:
    """The ExternalForce entries of an OpenSim ExternalLoads XML: name, applied_to_body,
    force/point/torque identifiers and the frames they are expressed in."""
    path = Path(path)
    try:
        root = ElementTree.parse(path).getroot()
    except (ElementTree.ParseError, OSError) as exc:
        raise LabFileError(f"{path}: not a readable ExternalLoads XML ({exc}).") from exc
    entries = []
    for force in root.iter("ExternalForce"):
        entry = {"name": force.get("name", "")}
        for key in (
            "isDisabled",
            "applied_to_body",
            "force_expressed_in_body",
            "point_expressed_in_body",
            "force_identifier",
            "point_identifier",
            "torque_identifier",
        ):
            node = force.find(key)
            entry[key] = "" if node is None or node.text is None else node.text.strip()
        if entry["isDisabled"].lower() != "true":
            entries.append(entry)
    if not entries:
        raise LabFileError(f"{path}: no enabled ExternalForce entry.")
    return entries


def _groups_from_columns(columns: list[str]) -> list[dict[str, str]]:
    groups = []
    for column in columns:
        match = _FORCE.match(column)
        if match:
            prefix = match.group(1)
            groups.append(
                {
                    "name": "",
                    "applied_to_body": "",
                    "force_identifier": f"{prefix}force_v",
                    "point_identifier": f"{prefix}force_p",
                    "torque_identifier": f"{prefix}torque_",
                    "force_expressed_in_body": "ground",
                    "point_expressed_in_body": "ground",
                }
            )
    for i, group in enumerate(groups):
        group["name"] = f"plate{i + 1}"
    return groups


def read_grf_mot(path: str | Path, loads_xml: str | Path | None = None) -> list[PlateSeries]:
    """The plates of an OpenSim ground-reaction file, wrench about the lab origin (file axes).

    ``loads_xml``: the ExternalLoads file; default ``<stem>.xml`` beside the .mot when it exists.
    LabFileError for a missing column (naming it), a CoP that looks like millimetres, a
    non-finite force, or frames other than ground.
    """
    path = Path(path)
    src = str(path)
    _, columns, data = read_mot_table(path)
    index = {c: i for i, c in enumerate(columns)}
    time_column = next((c for c in columns if c.lower() == "time"), None)
    if time_column is None:
        raise LabFileError(f"{src}: no 'time' column.")
    times, rate = regular_times(data[:, index[time_column]], None, src)
    if loads_xml is None and path.with_suffix(".xml").is_file():
        loads_xml = path.with_suffix(".xml")
    groups = read_external_loads(loads_xml) if loads_xml is not None else _groups_from_columns(columns)
    if not groups:
        raise LabFileError(f"{src}: no force columns (names ending in force_vx, as OpenSim writes them).")
    plates = []
    for group in groups:
        where = f"{src}: plate '{group['name']}'"
        for key in ("force_expressed_in_body", "point_expressed_in_body"):
            if group.get(key, "ground") not in ("", "ground"):
                raise LabFileError(f"{where}: {key} is '{group[key]}'; only ground-frame data can be imported.")

        def take(prefix: str, axes: str, what: str, where: str = where) -> np.ndarray:
            names = [f"{prefix}{a}" for a in axes]
            missing = [n for n in names if n not in index]
            if missing:
                raise LabFileError(
                    f"{where}: missing {what} channel {missing[0]} (columns: {', '.join(columns[:8])}, ...)."
                )
            return data[:, [index[n] for n in names]]

        force = take(group["force_identifier"], "xyz", "force")
        cop = take(group["point_identifier"], "xyz", "centre-of-pressure")
        torque = take(group["torque_identifier"], "xyz", "torque")
        if not np.all(np.isfinite(force)):
            k = int(np.flatnonzero(~np.all(np.isfinite(force), axis=1))[0])
            raise LabFileError(f"{where}: the force is not a number at t = {times[k]:.4f} s.")
        torque = np.where(np.isfinite(torque), torque, 0.0)
        loaded = np.linalg.norm(force, axis=1) > 1e-9
        cop = np.where(loaded[:, None] & np.all(np.isfinite(cop), axis=1)[:, None], cop, np.nan)
        if loaded.any() and np.nanmedian(np.abs(cop[loaded])) > 20.0:
            raise LabFileError(
                f"{where}: centre of pressure of median |{np.nanmedian(np.abs(cop[loaded])):.0f}| looks like "
                "millimetres; OpenSim .mot files are in metres (convert the file)."
            )
        lever = np.where(np.isnan(cop), 0.0, cop)
        moment = np.cross(lever, force) + torque
        plates.append(
            PlateSeries(
                name=group["name"],
                source=src,
                times_s=times,
                force_n=force,
                moment_nm=moment,
                rate_hz=rate,
                cop_m=cop,
                free_torque_nm=torque,
                applied_to_body=group.get("applied_to_body", ""),
            )
        )
    return plates
