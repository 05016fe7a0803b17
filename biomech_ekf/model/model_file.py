"""Reading and validating a model file (the format: :mod:`biomech_ekf.model.body_model`): the YAML
with unique labels, the marker / IMU sets inline or in files, a ``template`` expanded by
:mod:`biomech_ekf.model.templates`, and the checks of URDF masses and of positions that
:class:`~biomech_ekf.model.body_model.BodyModel` applies to what it reads.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any
from xml.etree import ElementTree

import numpy as np
import yaml

from biomech_ekf.errors import ModelError
from biomech_ekf.model.description import ModelDescription
from biomech_ekf.model.templates import build_template

#: Largest total mass (kg) of a model: above it the URDF masses are not kilograms (grams?).
MAX_TOTAL_MASS_KG = 250.0
#: Largest distance (m) of a marker or IMU from its segment's origin: beyond, millimetres?
MAX_OFFSET_M = 2.0
#: The keys a model file may have (anything else is a typo the loader would ignore).
MODEL_KEYS = ("name", "urdf", "template", "subject", "markers", "imus", "untracked_markers")


def urdf_link_masses(source: str, urdf_xml: str) -> dict[str, float]:
    """Mass (kg) of every URDF link that declares one."""
    try:
        root = ElementTree.fromstring(urdf_xml)
    except ElementTree.ParseError as exc:
        raise ModelError(f"{source}: the URDF is not valid XML ({exc}); fix the URDF.") from exc
    masses = {}
    for link in root.iter("link"):
        mass = link.find("inertial/mass")
        if mass is not None:
            name = link.get("name", "")
            try:
                masses[name] = float(mass.get("value", "0"))
            except ValueError as exc:
                raise ModelError(f"{source}: URDF link '{name}' mass {mass.get('value')!r} is not a number.") from exc
    return masses


def check_link_masses(source: str, masses: dict[str, float]) -> None:
    """Every link mass finite and ≥ 0, the total at most :data:`MAX_TOTAL_MASS_KG` (URDF masses are kg)."""
    bad = {name: m for name, m in masses.items() if not (math.isfinite(m) and m >= 0.0)}
    if bad:
        listed = ", ".join(f"'{name}' {m:g} kg" for name, m in sorted(bad.items()))
        raise ModelError(f"{source}: URDF link masses must be finite and ≥ 0 kg; {listed}: fix the URDF.")
    total = sum(masses.values())
    if total > MAX_TOTAL_MASS_KG:
        heaviest = max(masses, key=masses.__getitem__)
        raise ModelError(
            f"{source}: the URDF links weigh {total:g} kg in total (heaviest '{heaviest}' {masses[heaviest]:g} kg), "
            f"more than the {MAX_TOTAL_MASS_KG:g} kg of any subject: URDF masses are in kg (grams?); fix the URDF."
        )


def position_offset(source: str, where: str, key: str, value: Any) -> np.ndarray:
    """A position in a segment or IMU frame (m): 3 finite numbers within :data:`MAX_OFFSET_M`."""
    array = finite_vector(source, where, key, value, 3)
    distance = float(np.linalg.norm(array))
    if distance > MAX_OFFSET_M:
        raise ModelError(
            f"{source}: {where} {key} = {value!r} is {distance:g} m from the frame origin (more than "
            f"{MAX_OFFSET_M:g} m): positions are in metres (millimetres?)."
        )
    return array


def finite_vector(source: str, where: str, key: str, value: Any, size: int) -> np.ndarray:
    """``value`` as ``size`` finite numbers; ModelError naming ``where`` and ``key`` otherwise."""
    try:
        array = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as exc:
        raise ModelError(f"{source}: {where} {key} = {value!r} is not a list of {size} numbers.") from exc
    if array.size != size:
        raise ModelError(f"{source}: {where} {key} has {array.size} numbers; give {size}.")
    if not np.all(np.isfinite(array)):
        raise ModelError(f"{source}: {where} {key} = {value!r} holds a non-finite number; give finite values.")
    return array


def _read_text(path: Path, source: str) -> str:
    """A file's text; ModelError for a file that is not UTF-8 text (a binary file)."""
    try:
        return path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise ModelError(f"{source}: {path} is not a text (UTF-8) file ({exc.reason} at byte {exc.start}).") from exc


def _labelled_set(base: Path, source: str, key: str, value: Any) -> dict[str, dict[str, Any]]:
    """A marker or IMU set given inline or as a file; duplicate labels are refused."""
    if value is None:
        return {}
    if isinstance(value, str):
        path = base / value
        text_source = str(path)
        if not path.is_file():
            raise ModelError(
                f"{source}: {key} file {path} does not exist; check the path (relative to the model file)."
            )
        loader = _UniqueKeyLoader(_read_text(path, source))
        try:
            value = loader.get_single_data()
        except (yaml.YAMLError, ModelError) as exc:  # ModelError: a duplicate label
            raise ModelError(f"{text_source}: {exc}") from exc
        finally:
            loader.dispose()
        if isinstance(value, dict) and key in value and len(value) == 1:
            value = value[key]
    if not isinstance(value, dict):
        raise ModelError(f"{source}: {key} must map each label to its entry.")
    return {str(k): v for k, v in value.items()}


class _UniqueKeyLoader(yaml.SafeLoader):
    """SafeLoader that refuses a mapping with the same key twice (a duplicate marker label)."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        seen = set()
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=deep)
            if key in seen:
                raise ModelError(
                    f"line {key_node.start_mark.line + 1}: label '{key}' appears twice; every marker "
                    "label and IMU name must be unique."
                )
            seen.add(key)
        return super().construct_mapping(node, deep=deep)


def read_model_description(path: str | Path) -> ModelDescription:
    """Resolve a model YAML file into URDF text and marker / IMU entries."""
    path = Path(path)
    source = str(path)
    if not path.is_file():
        raise ModelError(f"model file {path} does not exist; pass an existing model YAML (see config/models/).")
    loader = _UniqueKeyLoader(_read_text(path, source))
    try:
        raw = loader.get_single_data()
    except ModelError as exc:
        raise ModelError(f"{source}: {exc}") from exc
    except yaml.YAMLError as exc:
        raise ModelError(f"{source}: not valid YAML ({exc}).") from exc
    finally:
        loader.dispose()
    if not isinstance(raw, dict):
        raise ModelError(f"{source}: a model file is a mapping with urdf (or template), markers and imus.")
    unknown = sorted(str(k) for k in raw if k not in MODEL_KEYS)
    if unknown:
        raise ModelError(
            f"{source}: unknown key{'s' if len(unknown) > 1 else ''} {', '.join(repr(k) for k in unknown)}; "
            f"a model file has: {', '.join(MODEL_KEYS)}."
        )
    base = path.parent
    name = str(raw.get("name", path.stem))
    untracked = raw.get("untracked_markers") or []
    if not isinstance(untracked, list) or not all(isinstance(label, str) for label in untracked):
        raise ModelError(f"{source}: untracked_markers must be a list of marker labels.")
    untracked_markers = tuple(sorted(set(untracked)))
    if "template" in raw:
        subject = raw.get("subject") or {}
        try:
            mass_kg = float(subject.get("mass_kg", 75.0))
            height_m = float(subject.get("height_m", 1.75))
        except (TypeError, ValueError) as exc:
            raise ModelError(f"{source}: subject mass_kg and height_m must be numbers.") from exc
        if not (math.isfinite(mass_kg) and 20.0 <= mass_kg <= 250.0):
            raise ModelError(f"{source}: subject mass_kg = {mass_kg} is outside 20..250 kg; give the mass in kg.")
        if not (math.isfinite(height_m) and 0.8 <= height_m <= 2.5):
            raise ModelError(f"{source}: subject height_m = {height_m} is outside 0.8..2.5 m; give the height in m.")
        described = build_template(str(raw["template"]), mass_kg=mass_kg, height_m=height_m, source=source)
        markers = described.markers
        imus = described.imus
        if "markers" in raw:
            markers = _labelled_set(base, source, "markers", raw["markers"])
        if "imus" in raw:
            imus = _labelled_set(base, source, "imus", raw["imus"])
        return ModelDescription(name, described.urdf_xml, markers, imus, source, untracked_markers)
    if "urdf" not in raw:
        raise ModelError(f"{source}: give 'urdf: FILE' (relative to the model file) or 'template: full_body'.")
    urdf_path = base / str(raw["urdf"])
    if not urdf_path.is_file():
        raise ModelError(
            f"{source}: urdf file {urdf_path} does not exist; check the path (relative to the model file)."
        )
    return ModelDescription(
        name=name,
        urdf_xml=_read_text(urdf_path, source),
        markers=_labelled_set(base, source, "markers", raw.get("markers")),
        imus=_labelled_set(base, source, "imus", raw.get("imus")),
        source=source,
        untracked_markers=untracked_markers,
    )
