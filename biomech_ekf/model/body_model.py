"""The body model: a URDF kinematic tree plus a marker set and an IMU set.

A model file is YAML; paths inside it are relative to it::

    name: leg
    urdf: leg.urdf                 # or:  template: full_body  +  subject: {mass_kg, height_m}
    markers: markers.yaml          # file, or the mapping inline
    imus: imus.yaml                # file, or the mapping inline (optional)
    untracked_markers: [R.Elbow]   # labels the recordings carry that this model does not track (optional)

Marker set: ``LABEL: {segment: LINK, position_m: [x, y, z]}`` (``position_m: null`` leaves it to
be placed by static calibration). IMU set: ``NAME: {segment: LINK, position_m: [..],
orientation_xyzw: [..], frame_id: NAME}``; optional ``cluster: {LABEL: [x, y, z], ...}`` gives
markers fixed on the IMU case, positions in the IMU frame, for static calibration; optional
``time_offset_s`` (s, default 0) is added to the IMU's header stamps to put them on the marker
clock (a calibration file's, from ``calibrate --time-offsets``, takes its place).

The independent coordinates ``z`` are the URDF's 1-DOF joints in Pinocchio's velocity order, so
``z``, ``ż`` and ``z̈`` all have ``nv`` entries. A ``continuous`` joint has two configuration
numbers in Pinocchio (cos, sin) and one angle here; :meth:`BodyModel.q_from_z` maps between them.

Layout (a DAG): :mod:`~biomech_ekf.model.description` holds what a model file says
(:class:`ModelDescription`, :class:`MarkerSpec`, :class:`ImuSpec`);
:mod:`~biomech_ekf.model.model_file` reads and validates a file (expanding templates of
:mod:`~biomech_ekf.model.templates`); :mod:`~biomech_ekf.model.resources` finds the shipped
``config/``; this module builds the Pinocchio-backed :class:`BodyModel` on them and re-exports
the names above.
"""

from __future__ import annotations

import warnings
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from biomech_ekf.errors import ModelError
from biomech_ekf.model.description import (
    MAX_IMU_TIME_OFFSET_S,
    ImuSpec,
    MarkerSpec,
    ModelDescription,
    imus_by_topic,
    topic_key,
)
from biomech_ekf.model.model_file import (
    check_link_masses,
    finite_vector,
    position_offset,
    read_model_description,
    urdf_link_masses,
)

__all__ = [
    "GROUP_JOINT",
    "GROUP_ROOT_ROTATION",
    "GROUP_ROOT_TRANSLATION",
    "BodyModel",
    "ImuSpec",
    "MarkerSpec",
    "ModelDescription",
    "imus_by_topic",
    "read_model_description",
    "topic_key",
]

_REVOLUTE = ("JointModelRX", "JointModelRY", "JointModelRZ", "JointModelRevoluteUnaligned")
_PRISMATIC = ("JointModelPX", "JointModelPY", "JointModelPZ", "JointModelPrismaticUnaligned")
_CONTINUOUS = ("JointModelRUBX", "JointModelRUBY", "JointModelRUBZ", "JointModelRevoluteUnboundedUnaligned")


#: Coordinate groups, each with its own process-noise spectral density.
GROUP_ROOT_TRANSLATION = "root_translation"
GROUP_ROOT_ROTATION = "root_rotation"
GROUP_JOINT = "joint"


class BodyModel:
    """Pinocchio model + marker set + IMU set, with the coordinate bookkeeping of the filter.

    Model/data separation as in Pinocchio: this object holds no per-step state; every consumer
    creates its own ``pin.Data`` with :meth:`create_data`.
    """

    def __init__(self, description: ModelDescription) -> None:
        self.name = description.name
        self.source = description.source
        self.urdf_xml = description.urdf_xml
        check_link_masses(self.source, urdf_link_masses(self.source, description.urdf_xml))
        try:
            self.pin_model: pin.Model = pin.buildModelFromXML(description.urdf_xml)
        except Exception as exc:  # Pinocchio raises plain RuntimeError/ValueError
            raise ModelError(f"{self.source}: the URDF cannot be parsed ({exc}); fix the URDF.") from exc
        self.n = self.pin_model.nv
        self._index_coordinates()
        self.segments = self._massive_links()
        self.markers = tuple(self._parse_markers(description.markers))
        self.imus = tuple(self._parse_imus(description.imus))
        self.marker_labels = tuple(m.label for m in self.markers)
        self._check_cluster_labels()
        self.marker_index = {label: i for i, label in enumerate(self.marker_labels)}
        tracked = sorted(set(description.untracked_markers) & set(self.marker_index))
        if tracked:
            raise ModelError(
                f"{self.source}: untracked_markers {tracked} are in the marker set too; a label is tracked or not."
            )
        #: Labels left out on purpose (``untracked_markers``): counted apart from unknown labels, no warning.
        self.untracked_marker_labels = frozenset(description.untracked_markers)
        self.imu_names = tuple(s.name for s in self.imus)
        self.imu_by_frame_id = {s.frame_id: i for i, s in enumerate(self.imus)}
        self.imu_by_topic = imus_by_topic(self.imus)

    def imu_index_of(self, topic: str | None, frame_id: str) -> int | None:
        """The IMU a sample belongs to: by its topic first (a sample's ``source``), then by its
        ``frame_id``; None for an IMU the model has not."""
        index = self.imu_by_topic.get(topic) if topic else None
        return self.imu_by_frame_id.get(frame_id) if index is None else index

    def _check_cluster_labels(self) -> None:
        """A cluster marker must not share a label with a skin marker or another cluster's marker:
        the filter would fit the IMU-case marker to the skin marker's position (resets)."""
        owner = {label: f"model marker '{label}'" for label in self.marker_labels}
        for spec in self.imus:
            for label in spec.cluster_m:
                if label in owner:
                    raise ModelError(
                        f"{self.source}: IMU '{spec.name}' cluster marker '{label}' has the label of {owner[label]}; "
                        "every marker label must be unique: rename one of them."
                    )
                owner[label] = f"IMU '{spec.name}' cluster marker '{label}'"

    @property
    def cluster_labels(self) -> frozenset[str]:
        """Labels of the markers on IMU cases (used by calibration, not by the filter)."""
        return frozenset(label for spec in self.imus for label in spec.cluster_m)

    # ------------------------------------------------------------------ loading
    @classmethod
    def load(cls, path: str | Path) -> BodyModel:
        """Load a model YAML file (see the module docstring for the format)."""
        return cls(read_model_description(path))

    def _index_coordinates(self) -> None:
        model = self.pin_model
        names: list[str] = []
        kinds: list[str] = []
        q_simple: list[int] = []
        v_simple: list[int] = []
        q_cos: list[int] = []
        v_cont: list[int] = []
        for joint_id in range(1, model.njoints):
            joint = model.joints[joint_id]
            kind = joint.shortname()
            name = model.names[joint_id]
            if kind in _REVOLUTE or kind in _PRISMATIC:
                q_simple.append(joint.idx_q)
                v_simple.append(joint.idx_v)
                kinds.append("prismatic" if kind in _PRISMATIC else "revolute")
            elif kind in _CONTINUOUS:
                q_cos.append(joint.idx_q)
                v_cont.append(joint.idx_v)
                kinds.append("continuous")
            else:
                raise ModelError(
                    f"{self.source}: joint '{name}' is of type {kind}, which the filter does not "
                    "support; use revolute, continuous or prismatic joints (a 3-DOF joint is three "
                    "revolutes, the root a chain of 3 prismatic + 3 revolute joints)."
                )
            names.append(name)
        order = np.argsort([model.joints[j].idx_v for j in range(1, model.njoints)])
        self.coordinate_names: tuple[str, ...] = tuple(names[i] for i in order)
        self.coordinate_kinds: tuple[str, ...] = tuple(kinds[i] for i in order)
        self._q_simple = np.array(q_simple, dtype=int)
        self._v_simple = np.array(v_simple, dtype=int)
        self._q_cos = np.array(q_cos, dtype=int)
        self._v_cont = np.array(v_cont, dtype=int)
        self.coordinate_groups = self._coordinate_groups()
        lower = np.full(self.n, -np.inf)
        upper = np.full(self.n, np.inf)
        lower[self._v_simple] = model.lowerPositionLimit[self._q_simple]
        upper[self._v_simple] = model.upperPositionLimit[self._q_simple]
        self.lower_limits, self.upper_limits = lower, upper

    def _coordinate_groups(self) -> tuple[str, ...]:
        """Root translation / root rotation / joint, by the structure of the kinematic tree.

        The root is the leading non-branching chain of 1-DOF joints from the universe, at most
        six joints (prismatic → root translation, revolute or continuous → root rotation); it
        ends at the first link with more than one child joint. A tree that branches at the
        universe has no root. Link masses do not decide it (a 1e-6 kg helper link would),
        but a warning names the coordinates where they would (a mis-built root chain).
        """
        model = self.pin_model
        children: list[list[int]] = [[] for _ in range(model.njoints)]
        for joint_id in range(1, model.njoints):
            children[model.parents[joint_id]].append(joint_id)
        chain: list[int] = []
        joint_id = 0
        while len(chain) < 6 and len(children[joint_id]) == 1:
            joint_id = children[joint_id][0]
            chain.append(joint_id)
        groups = [GROUP_JOINT] * self.n
        for joint_id in chain:
            idx_v = model.joints[joint_id].idx_v
            prismatic = self.coordinate_kinds[idx_v] == "prismatic"
            groups[idx_v] = GROUP_ROOT_TRANSLATION if prismatic else GROUP_ROOT_ROTATION
        self._warn_if_masses_disagree(set(chain))
        return tuple(groups)

    def _warn_if_masses_disagree(self, root_joints: set[int]) -> None:
        """Warn where the mass rule (root = no massive link above the joint) differs."""
        model = self.pin_model
        by_mass = {
            j
            for j in range(1, model.njoints)
            if not any(model.inertias[a].mass > 0.0 for a in model.supports[j].tolist()[1:-1])
        }
        if by_mass == root_joints:
            return
        names = model.names
        notes = []
        heavy = sorted(root_joints - by_mass)
        if heavy:
            massive = sorted(
                {a for j in heavy for a in model.supports[j].tolist()[1:-1] if model.inertias[a].mass > 0.0}
            )
            carried = ", ".join(f"'{names[a]}' carries {model.inertias[a].mass:.3g} kg" for a in massive)
            notes.append(
                f"{', '.join(names[j] for j in heavy)} are root coordinates by the chain structure, though "
                f"links above them have mass (the link moved by {carried}); make helper links massless"
            )
        light = sorted(by_mass - root_joints)
        if light:
            notes.append(
                f"{', '.join(names[j] for j in light)} have no massive link above them but are joint "
                "coordinates (the root chain is at most 6 joints up to the first branching)"
            )
        warnings.warn(f"{self.source}: {'; '.join(notes)}.", UserWarning, stacklevel=5)

    def _massive_links(self) -> dict[str, int]:
        """Link name -> Pinocchio frame id, for URDF links that carry mass (segments)."""
        masses = urdf_link_masses(self.source, self.urdf_xml)
        model = self.pin_model
        return {
            frame.name: frame_id
            for frame_id, frame in enumerate(model.frames)
            if frame.type == pin.FrameType.BODY and masses.get(frame.name, 0.0) > 0.0
        }

    def _segment_frame(self, entry: str, segment: Any) -> int:
        model = self.pin_model
        if not isinstance(segment, str) or not model.existBodyName(segment):
            raise ModelError(
                f"{self.source}: {entry} names segment {segment!r}, which is no link of the URDF; "
                f"use one of: {', '.join(sorted(self.segments))}."
            )
        if segment not in self.segments:
            raise ModelError(
                f"{self.source}: {entry} is on link '{segment}', a massless helper link; attach it "
                f"to a segment with mass: {', '.join(sorted(self.segments))}."
            )
        return self.segments[segment]

    def _parse_markers(self, raw: dict[str, dict[str, Any]]) -> list[MarkerSpec]:
        markers = []
        for label, entry in raw.items():
            where = f"marker '{label}'"
            if not isinstance(entry, dict):
                raise ModelError(f"{self.source}: {where} must be a mapping with segment and position_m.")
            self._segment_frame(where, entry.get("segment"))
            position = entry.get("position_m")
            markers.append(
                MarkerSpec(
                    label=str(label),
                    segment=entry["segment"],
                    position_m=None
                    if position is None
                    else position_offset(self.source, where, "position_m", position),
                )
            )
        return markers

    def _parse_imus(self, raw: dict[str, dict[str, Any]]) -> list[ImuSpec]:
        imus = []
        frame_ids: dict[str, str] = {}
        for name, entry in raw.items():
            where = f"IMU '{name}'"
            if not isinstance(entry, dict):
                raise ModelError(f"{self.source}: {where} must be a mapping with segment, position_m, ...")
            self._segment_frame(where, entry.get("segment"))
            quaternion = finite_vector(
                self.source, where, "orientation_xyzw", entry.get("orientation_xyzw", [0, 0, 0, 1]), 4
            )
            norm = float(np.linalg.norm(quaternion))
            if not 0.9 < norm < 1.1:
                raise ModelError(
                    f"{self.source}: {where} orientation_xyzw has norm {norm:.3f}; give a unit quaternion (x, y, z, w)."
                )
            frame_id = str(entry.get("frame_id", name))
            if frame_id in frame_ids:
                raise ModelError(
                    f"{self.source}: {where} and IMU '{frame_ids[frame_id]}' share frame_id '{frame_id}'; "
                    "give every IMU its own frame_id."
                )
            frame_ids[frame_id] = str(name)
            cluster = {
                str(label): position_offset(self.source, f"{where} cluster marker '{label}'", "position", pos)
                for label, pos in (entry.get("cluster") or {}).items()
            }
            imus.append(
                ImuSpec(
                    name=str(name),
                    segment=entry["segment"],
                    position_m=position_offset(self.source, where, "position_m", entry.get("position_m", [0, 0, 0])),
                    orientation_xyzw=quaternion / norm,
                    frame_id=frame_id,
                    topic=entry.get("topic"),
                    cluster_m=cluster,
                    time_offset_s=self._time_offset(where, entry.get("time_offset_s", 0.0)),
                )
            )
        return imus

    def _time_offset(self, where: str, value: Any) -> float:
        offset = float(finite_vector(self.source, where, "time_offset_s", value, 1)[0])
        if abs(offset) > MAX_IMU_TIME_OFFSET_S:
            raise ModelError(
                f"{self.source}: {where} time_offset_s = {offset:g} s is beyond ±{MAX_IMU_TIME_OFFSET_S:g} s; "
                "give seconds (not milliseconds), or fix the IMU's clock."
            )
        return offset

    # ------------------------------------------------------------------ coordinates
    def create_data(self) -> pin.Data:
        """A fresh Pinocchio data object (one per consumer, as Pinocchio intends)."""
        return self.pin_model.createData()

    def q_from_z(self, z: np.ndarray) -> np.ndarray:
        """Pinocchio configuration from the independent coordinates (continuous: cos, sin)."""
        q = np.empty(self.pin_model.nq)
        q[self._q_simple] = z[self._v_simple]
        if self._q_cos.size:
            angles = z[self._v_cont]
            q[self._q_cos] = np.cos(angles)
            q[self._q_cos + 1] = np.sin(angles)
        return q

    def z_from_q(self, q: np.ndarray) -> np.ndarray:
        """Independent coordinates from a Pinocchio configuration."""
        z = np.empty(self.n)
        z[self._v_simple] = q[self._q_simple]
        if self._q_cos.size:
            z[self._v_cont] = np.arctan2(q[self._q_cos + 1], q[self._q_cos])
        return z

    def neutral_z(self) -> np.ndarray:
        """All coordinates zero (the URDF's reference pose)."""
        return np.zeros(self.n)

    def coordinate_index(self, name: str) -> int:
        """Index of a coordinate (URDF joint name) in z."""
        try:
            return self.coordinate_names.index(name)
        except ValueError as exc:
            raise ModelError(f"{self.source}: no coordinate '{name}'; coordinates are the URDF joints.") from exc

    def segment_coordinates(self, segment: str) -> list[int]:
        """Indices in z of the joint between ``segment`` and its parent segment (e.g. the elbow's 2)."""
        pm = self.pin_model
        if segment not in self.segments:
            raise ModelError(f"{self.source}: no segment '{segment}'; segments: {', '.join(sorted(self.segments))}.")
        joint = pm.frames[self.segments[segment]].parentJoint
        coordinates = []
        while joint > 0:
            coordinates.append(pm.joints[joint].idx_v)
            joint = pm.parents[joint]
            if pm.inertias[joint].mass > 0.0:
                break
        return sorted(coordinates)

    # ------------------------------------------------------------------ variants
    def with_imus(self, imus: tuple[ImuSpec, ...]) -> BodyModel:
        """A copy with another IMU set (after calibration): names must be the model's own."""
        clone = object.__new__(BodyModel)
        clone.__dict__.update(self.__dict__)
        known = {s.name for s in self.imus}
        unknown = [s.name for s in imus if s.name not in known]
        if unknown:
            raise ModelError(f"{self.source}: IMUs {unknown} are not in the model's IMU set.")
        by_name = {s.name: s for s in imus}
        clone.imus = tuple(by_name.get(s.name, s) for s in self.imus)
        for spec in clone.imus:
            self._segment_frame(f"IMU '{spec.name}'", spec.segment)
        clone.imu_names = tuple(s.name for s in clone.imus)
        clone.imu_by_frame_id = {s.frame_id: i for i, s in enumerate(clone.imus)}
        clone.imu_by_topic = imus_by_topic(clone.imus)
        return clone

    def with_marker_positions(self, positions_m: dict[str, np.ndarray]) -> BodyModel:
        """A copy with some markers' positions in their segments set (static calibration)."""
        clone = object.__new__(BodyModel)
        clone.__dict__.update(self.__dict__)
        unknown = sorted(set(positions_m) - set(self.marker_labels))
        if unknown:
            raise ModelError(f"{self.source}: markers {unknown} are not in the model's marker set.")
        clone.markers = tuple(
            replace(m, position_m=np.asarray(positions_m[m.label], dtype=float)) if m.label in positions_m else m
            for m in self.markers
        )
        return clone

    def placed_markers(self) -> tuple[MarkerSpec, ...]:
        """Markers whose position in the segment is known."""
        return tuple(m for m in self.markers if m.position_m is not None)
