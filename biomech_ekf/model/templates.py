"""Model templates: models generated for a subject instead of read from a URDF file.

A model file names one with ``template: NAME`` and gives ``subject: {mass_kg, height_m}``;
:func:`build_template` turns that into the same :class:`ModelDescription` a file-based model
resolves to. Known templates:

* ``full_body`` — 13 segments, 34 DOF, Plug-in-Gait-like markers, one IMU per segment
  (:mod:`biomech_ekf.model.full_body`).
"""

from __future__ import annotations

from collections.abc import Callable

from biomech_ekf.errors import ModelError
from biomech_ekf.model.description import ModelDescription
from biomech_ekf.model.full_body import full_body_description

#: name -> builder(mass_kg, height_m, source)
TEMPLATES: dict[str, Callable[[float, float, str], ModelDescription]] = {
    "full_body": full_body_description,
}


def build_template(name: str, *, mass_kg: float, height_m: float, source: str) -> ModelDescription:
    """The description of template ``name`` for a subject; ``source`` is for error messages."""
    try:
        builder = TEMPLATES[name]
    except KeyError:
        raise ModelError(
            f"{source}: unknown template '{name}'; known templates: {', '.join(sorted(TEMPLATES))}."
        ) from None
    return builder(mass_kg, height_m, source)
