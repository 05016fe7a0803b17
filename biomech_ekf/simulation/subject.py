"""The simulated subject differs from the model: segment lengths, marker placement, soft tissue.

A real subject is never the model the filter runs on. :func:`perturbed_subject` makes the
*subject*, a perturbed copy of a :class:`~biomech_ekf.model.body_model.BodyModel` on which the
truth is simulated and from which the sensors are measured (same coordinates, so the truth
joint angles are the subject's):

* **segment lengths**: every segment ``S`` is scaled by its own factor ``k_S`` drawn uniformly
  in ``[1 − f, 1 + f]`` (``segment_scale_fraction`` f): the origins of the joints whose parent
  link is ``S`` (the offsets to its child segments), its markers and IMU positions, its CoM and
  visual/collision geometry are multiplied by ``k_S``, its inertia by ``k_S²`` (mass kept);
  the IMU case clusters (rigid cases) are not scaled;
* **marker placement**: each placed model marker is moved in its segment frame by a random
  vector (Gaussian directions), rescaled so that the RMS of the offsets' lengths over the
  marker set is exactly ``marker_placement_m``.

:class:`SoftTissue` is the soft-tissue artefact (STA): smooth, joint-angle-driven motion of the
markers on their segments, in the spirit of the linear STA models of the literature (e.g.
Dumas, Cheze & Moissenet, "Soft tissue artifact compensation by linear 3D interpolation and
approximation methods", J Biomech 42(13), 2009; Bonci et al., "A soft tissue artefact model
driven by proximal and distal joint kinematics", J Biomech 47(10), 2014): each marker's
displacement in its segment frame is ``s_m(t) = A_m (z(t) − z₀)``, a per-marker random linear
map ``A_m`` (3 × n, non-zero only on the *adjacent* joints' coordinates: the joint between the
segment and its parent and the joints to its child segments; root coordinates never drive it)
of the joint angles' departure from the start pose ``z₀`` (so the static stand has no STA: the
static trial is where markers are placed). ``A_m`` is scaled so that the RMS of ``|s_m|`` over
the steady motion (marker stamps from ``still_s + onset_s``) is ``soft_tissue_m`` × 1.8 on
thighs, × 1.4 on shanks, × 1 elsewhere. The IMU straps move too, less: translation
``d_s = B_s (z − z₀)`` scaled to ``strap_fraction`` (default :data:`STRAP_FRACTION`) of their
segment's marker RMS, and a small rotation ``θ_s = C_s (z − z₀)`` (rotation vector, segment
frame) of RMS ``strap_rotation_rad_per_m`` × ``|d_s|_RMS`` (default
:data:`STRAP_ROTATION_RAD_PER_M`). Since the maps are linear, the derivatives are exact:
``ḋ = B ż``, ``d̈ = B z̈``, ``θ̇ = C ż``.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from xml.etree import ElementTree

import numpy as np
import pinocchio as pin

from biomech_ekf.model.body_model import GROUP_JOINT, BodyModel, ModelDescription

#: STA gain on thigh and shank markers relative to the other segments (thigh tissue moves most).
THIGH_GAIN = 1.8
SHANK_GAIN = 1.4
#: IMU strap translation RMS as a share of its segment's marker STA RMS.
STRAP_FRACTION = 0.3
#: Strap rotation RMS (rad) per metre of strap translation RMS: 3 mm → 0.03 rad = 1.7°.
STRAP_ROTATION_RAD_PER_M = 10.0

_THIGH = re.compile(r"thigh|femur", re.IGNORECASE)
_SHANK = re.compile(r"shank|tibia|shin", re.IGNORECASE)


def segment_gain(segment: str) -> float:
    """STA gain of a segment by name: :data:`THIGH_GAIN`, :data:`SHANK_GAIN` or 1."""
    if _THIGH.search(segment):
        return THIGH_GAIN
    if _SHANK.search(segment):
        return SHANK_GAIN
    return 1.0


@dataclass(frozen=True)
class Subject:
    """The perturbed copy of a model: the model, each segment's length factor and each placed
    marker's placement error (segment frame, m, after scaling)."""

    model: BodyModel
    segment_scale: dict[str, float]
    marker_offsets_m: dict[str, np.ndarray]


def _floats(text: str | None) -> np.ndarray:
    return np.array((text or "0 0 0").split(), dtype=float)


def _text(values: np.ndarray) -> str:
    return " ".join(repr(float(v)) for v in values)


def _scale_attribute(element: ElementTree.Element | None, name: str, factor: float) -> None:
    if element is not None and element.get(name) is not None:
        element.set(name, _text(_floats(element.get(name)) * factor))


def _scaled_urdf(urdf_xml: str, factors: dict[str, float]) -> str:
    """The URDF with every segment scaled by its factor (see the module docstring)."""
    root = ElementTree.fromstring(urdf_xml)
    for joint in root.iter("joint"):
        parent = joint.find("parent")
        factor = factors.get(parent.get("link", "") if parent is not None else "")
        if factor is not None:
            _scale_attribute(joint.find("origin"), "xyz", factor)
    for link in root.iter("link"):
        factor = factors.get(link.get("name", ""))
        if factor is None:
            continue
        inertial = link.find("inertial")
        if inertial is not None:
            _scale_attribute(inertial.find("origin"), "xyz", factor)
            inertia = inertial.find("inertia")
            if inertia is not None:
                for key, value in inertia.attrib.items():
                    inertia.set(key, repr(float(value) * factor**2))
        for element in [*link.findall("visual"), *link.findall("collision")]:
            _scale_attribute(element.find("origin"), "xyz", factor)
            geometry = element.find("geometry")
            if geometry is None:
                continue
            _scale_attribute(geometry.find("box"), "size", factor)
            for shape in ("sphere", "cylinder"):
                for key in ("radius", "length"):
                    _scale_attribute(geometry.find(shape), key, factor)
    return ElementTree.tostring(root, encoding="unicode")


def perturbed_subject(
    model: BodyModel, segment_scale_fraction: float, marker_placement_m: float, rng: np.random.Generator
) -> Subject:
    """The subject: ``model`` with segments scaled by U(1 ± fraction) and markers misplaced by
    ``marker_placement_m`` RMS (see the module docstring); every draw from ``rng``."""
    segments = sorted(model.segments)
    draws = rng.uniform(-1.0, 1.0, len(segments))
    factors = {s: 1.0 + segment_scale_fraction * float(u) for s, u in zip(segments, draws, strict=True)}
    placed = model.placed_markers()
    offsets = rng.normal(size=(len(placed), 3))
    rms = float(np.sqrt(np.mean(np.sum(offsets**2, axis=1)))) if placed else 0.0
    offsets *= marker_placement_m / rms if rms > 0.0 else 0.0
    offset_of = {m.label: offsets[i] for i, m in enumerate(placed)}
    markers = {
        m.label: {
            "segment": m.segment,
            "position_m": None
            if m.position_m is None
            else (np.asarray(m.position_m, dtype=float) * factors[m.segment] + offset_of[m.label]).tolist(),
        }
        for m in model.markers
    }
    imus = {
        s.name: {
            "segment": s.segment,
            "position_m": (np.asarray(s.position_m, dtype=float) * factors[s.segment]).tolist(),
            "orientation_xyzw": np.asarray(s.orientation_xyzw, dtype=float).tolist(),
            "frame_id": s.frame_id,
            "topic": s.topic,
            "cluster": {label: np.asarray(p, dtype=float).tolist() for label, p in s.cluster_m.items()},
        }
        for s in model.imus
    }
    description = ModelDescription(
        name=model.name,
        urdf_xml=_scaled_urdf(model.urdf_xml, factors),
        markers=markers,
        imus=imus,
        source=f"{model.source} (simulated subject)",
    )
    return Subject(BodyModel(description), factors, offset_of)


def adjacent_coordinates(model: BodyModel) -> dict[str, np.ndarray]:
    """Segment → boolean mask over z of its adjacent joint coordinates: the joint to its parent
    segment and the joints to its child segments (joint group only, never the root)."""
    pm = model.pin_model
    joint_of = {s: int(pm.frames[f].parentJoint) for s, f in model.segments.items()}
    segment_at = {j: s for s, j in joint_of.items()}
    is_joint = np.array([g == GROUP_JOINT for g in model.coordinate_groups])
    masks = {s: np.zeros(model.n, dtype=bool) for s in model.segments}
    for segment in model.segments:
        own = np.zeros(model.n, dtype=bool)
        own[model.segment_coordinates(segment)] = True
        own &= is_joint
        masks[segment] |= own
        parent = int(pm.parents[joint_of[segment]])
        while parent > 0 and parent not in segment_at:
            parent = int(pm.parents[parent])
        if parent in segment_at:
            masks[segment_at[parent]] |= own
    return masks


@dataclass(frozen=True)
class SoftTissue:
    """Linear STA maps (module docstring): markers ``(k, 3, n)``, strap translations and
    rotations ``(s, 3, n)``, all applied to ``z − z0``."""

    z0: np.ndarray
    marker_maps: np.ndarray
    strap_translation_maps: np.ndarray
    strap_rotation_maps: np.ndarray

    def marker_displacements_m(self, z: np.ndarray) -> np.ndarray:
        """(T, k, 3) marker displacements in their segment frames at the poses ``z`` (T, n)."""
        return np.einsum("kan,tn->tka", self.marker_maps, np.atleast_2d(z) - self.z0)

    def strap_translation_m(self, z: np.ndarray) -> np.ndarray:
        """(T, s, 3) strap translations (segment frame) at the poses ``z`` (T, n); their
        derivatives are this map applied to ż and z̈ (:meth:`strap_rates`)."""
        return np.einsum("san,tn->tsa", self.strap_translation_maps, np.atleast_2d(z) - self.z0)

    def strap_rotation_rad(self, z: np.ndarray) -> np.ndarray:
        """(T, s, 3) strap rotation vectors (segment frame) at the poses ``z`` (T, n)."""
        return np.einsum("san,tn->tsa", self.strap_rotation_maps, np.atleast_2d(z) - self.z0)

    def strap_rates(self, zd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(ḋ (T, s, 3), θ̇ (T, s, 3)) for the rates ``zd`` (T, n) (the maps are linear)."""
        zd = np.atleast_2d(zd)
        return (
            np.einsum("san,tn->tsa", self.strap_translation_maps, zd),
            np.einsum("san,tn->tsa", self.strap_rotation_maps, zd),
        )


def _random_maps(rng: np.random.Generator, masks: np.ndarray, dz: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """(m, 3, n) Gaussian maps on each row's ``masks`` columns, scaled so that the RMS of
    ``|A dz|`` over the samples ``dz`` (T, n) equals ``targets`` (m,) (zero where it cannot)."""
    maps = rng.normal(size=(len(masks), 3, dz.shape[1])) * masks[:, None, :]
    rms = np.sqrt(np.mean(np.sum(np.einsum("man,tn->tma", maps, dz) ** 2, axis=2), axis=0))
    gain = np.divide(targets, rms, out=np.zeros_like(targets), where=rms > 1e-12)
    return maps * gain[:, None, None]


def soft_tissue(
    model: BodyModel,
    marker_segments: list[str],
    z0: np.ndarray,
    z_motion: np.ndarray,
    soft_tissue_m: float,
    rng: np.random.Generator,
    strap_fraction: float = STRAP_FRACTION,
    strap_rotation_rad_per_m: float = STRAP_ROTATION_RAD_PER_M,
) -> SoftTissue:
    """Draw the STA of the markers on ``marker_segments`` and of ``model``'s IMU straps,
    scaled on the poses ``z_motion`` (T, n) (see the module docstring)."""
    adjacent = adjacent_coordinates(model)
    dz = np.atleast_2d(z_motion) - z0
    marker_targets = np.array([soft_tissue_m * segment_gain(s) for s in marker_segments])
    marker_masks = np.array([adjacent[s] for s in marker_segments]).reshape(len(marker_segments), model.n)
    strap_segments = [spec.segment for spec in model.imus]
    strap_masks = np.array([adjacent[s] for s in strap_segments]).reshape(len(strap_segments), model.n)
    strap_targets = strap_fraction * np.array([soft_tissue_m * segment_gain(s) for s in strap_segments])
    return SoftTissue(
        z0=np.asarray(z0, dtype=float).copy(),
        marker_maps=_random_maps(rng, marker_masks, dz, marker_targets),
        strap_translation_maps=_random_maps(rng, strap_masks, dz, strap_targets),
        strap_rotation_maps=_random_maps(rng, strap_masks, dz, strap_targets * strap_rotation_rad_per_m),
    )


def joint_centre_distances_m(model: BodyModel, pairs: Sequence[tuple[str, str]]) -> np.ndarray:
    """Distance (m) between the frame origins (joint centres) of each (segment, segment) pair at
    the neutral pose: e.g. (thigh, shank) is the thigh length, hip to knee centre."""
    pm = model.pin_model
    data = model.create_data()
    pin.framesForwardKinematics(pm, data, model.q_from_z(model.neutral_z()))
    origin = {s: data.oMf[f].translation for s, f in model.segments.items()}
    return np.array([np.linalg.norm(origin[a] - origin[b]) for a, b in pairs])
