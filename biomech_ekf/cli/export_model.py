"""Export a model (file- or template-based) as URDF + markers.yaml + imus.yaml + NAME.yaml.

The URDF serves robot_state_publisher / RViz; the two YAML files are in the loader's format
(:mod:`biomech_ekf.model.body_model`), and the model file ``NAME.yaml`` beside them (``urdf:
NAME.urdf, markers: markers.yaml, imus: imus.yaml``) loads the same model. Usage::

    python -m biomech_ekf.cli.export_model config/models/full_body.yaml OUT_DIR
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
import yaml

from biomech_ekf.errors import BiomechEkfError, ModelError
from biomech_ekf.model.body_model import BodyModel, ImuSpec, MarkerSpec, read_model_description


def export_model(model_path: str | Path, out_dir: str | Path) -> list[Path]:
    """Write ``<name>.urdf``, ``markers.yaml``, ``imus.yaml`` and the model file ``<name>.yaml``
    loading them; return the paths (the model file last).

    The model is loaded (and so validated) first; raises :class:`ModelError` if it cannot be.
    """
    description = read_model_description(model_path)
    model = BodyModel(description)
    out = Path(out_dir)
    model_path_out = out / f"{model.name}.yaml"
    if model_path_out.resolve() == Path(model_path).resolve():
        raise ModelError(
            f"exporting into {out} would overwrite the model file {model_path} itself; choose another folder."
        )
    out.mkdir(parents=True, exist_ok=True)
    header = f"# Exported from {Path(model_path).name} (model '{model.name}') by biomech_ekf.cli.export_model.\n"
    urdf_path = out / f"{model.name}.urdf"
    urdf_path.write_text(description.urdf_xml, encoding="utf-8")
    markers_path = out / "markers.yaml"
    markers_path.write_text(header + markers_yaml(model.markers), encoding="utf-8")
    imus_path = out / "imus.yaml"
    imus_path.write_text(header + imus_yaml(model.imus), encoding="utf-8")
    entries: dict[str, object] = {
        "name": model.name,
        "urdf": urdf_path.name,
        "markers": markers_path.name,
        "imus": imus_path.name,
    }
    if description.untracked_markers:
        entries["untracked_markers"] = list(description.untracked_markers)
    model_path_out.write_text(header + yaml.safe_dump(entries, sort_keys=False), encoding="utf-8")
    return [urdf_path, markers_path, imus_path, model_path_out]


def markers_yaml(markers: Iterable[MarkerSpec]) -> str:
    """A marker set in the loader's format, one marker a line."""
    lines = []
    for m in markers:
        position = "null" if m.position_m is None else _list(m.position_m, 6)
        lines.append(f"{m.label}: {{segment: {m.segment}, position_m: {position}}}")
    return "\n".join(lines) + "\n" if lines else "{}\n"


def imus_yaml(imus: Iterable[ImuSpec]) -> str:
    """An IMU set in the loader's format."""
    lines = []
    for s in imus:
        lines += [
            f"{s.name}:",
            f"  segment: {s.segment}",
            f"  position_m: {_list(s.position_m, 6)}",
            f"  orientation_xyzw: {_list(s.orientation_xyzw, 9)}",
            f"  frame_id: {s.frame_id}",
        ]
        if s.topic:
            lines.append(f"  topic: {s.topic}")
        if s.cluster_m:
            lines.append("  cluster:")
            lines += [f"    {label}: {_list(pos, 6)}" for label, pos in s.cluster_m.items()]
    return "\n".join(lines) + "\n" if lines else "{}\n"


def _list(values: Sequence[float] | np.ndarray, decimals: int) -> str:
    return "[" + ", ".join(_fixed(float(v), decimals) for v in values) + "]"


def _fixed(value: float, decimals: int) -> str:
    """Fixed-point text (YAML reads it as a float: always a dot, never an exponent)."""
    text = f"{value:.{decimals}f}".rstrip("0")
    text = text + "0" if text.endswith(".") else text
    return "0.0" if text in ("-0.0", "0.0") else text


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model", type=Path, help="model YAML file (file- or template-based)")
    parser.add_argument("out_dir", type=Path, help="directory to write the files into")
    args = parser.parse_args(argv)
    try:
        paths = export_model(args.model, args.out_dir)
    except BiomechEkfError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    for path in paths:
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
