"""Segment inertia parameters scaled from body mass and stature (de Leva 1996, male subjects).

Source: P. de Leva (1996), "Adjustments to Zatsiorsky-Seluyanov's segment inertia parameters",
*Journal of Biomechanics* 29(9):1223-1230, Table 4, male columns. De Leva re-referenced the
gamma-scanner data of Zatsiorsky & Seluyanov (100 young male athletes, mean stature 1741 mm,
mean mass 73.0 kg) to joint centres and bony landmarks. Per segment the table gives:

* the mean segment length (mm) between two landmarks, for the 1741 mm reference male; here it is
  kept as a fraction of stature (``length_mm / 1741``) and scaled with the subject's height;
* the segment mass as a fraction of body mass;
* the CoM position as a fraction of the segment length measured from de Leva's *origin*
  landmark (``proximal``) — for the limbs the proximal joint, for the head the vertex (VERT)
  and for the trunk parts the cranial landmark (CERV, XYPH, OMPH): de Leva's "proximal" is the
  cranial end there;
* the radii of gyration about the CoM, as fractions of the segment length: ``r_sagittal``,
  ``r_transverse`` and ``r_longitudinal``. We read them, as is usual (and consistent with the
  wide upper trunk having its largest radius in the ``sagittal`` column), as about the
  anteroposterior axis, the mediolateral axis and the long axis of the segment respectively; the
  sagittal and transverse values differ little for every segment but the trunk.

The rows below form a partition of the body (head, three trunk parts, and two each of upper
arm, forearm, hand, thigh, shank, foot). Where de Leva gives two definitions of a segment, the
one whose end points are the joint centres of a multibody model is used: the head from VERT to
CERV (C7) and the upper trunk from CERV to XYPH (the alternative rows of Table 4), so that
head + upper + middle + lower trunk = CERV-MIDH trunk. De Leva's mass fractions of this
partition sum to 1.0000 to the four digits given; :func:`scale_segments` still divides by
their sum so that the scaled masses add up to the subject mass exactly (to rounding).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

from biomech_ekf.errors import ModelError

#: Stature (m) of de Leva's reference male, to which the tabulated lengths belong.
REFERENCE_STATURE_M = 1.741
#: Body mass (kg) of de Leva's reference male (for information; masses scale as fractions).
REFERENCE_MASS_KG = 73.0


@dataclass(frozen=True)
class SegmentFractions:
    """One row of de Leva's Table 4 (male): everything relative to mass, stature or length."""

    name: str
    proximal: str  # de Leva's origin landmark (CoM measured from here)
    distal: str
    length_mm: float  # mean length for the 1741 mm reference male
    mass_fraction: float  # of body mass
    com_fraction: float  # of segment length, from ``proximal``
    r_sagittal: float  # of segment length; about the anteroposterior axis
    r_transverse: float  # of segment length; about the mediolateral axis
    r_longitudinal: float  # of segment length; about the long axis

    @property
    def length_fraction(self) -> float:
        """Segment length as a fraction of stature."""
        return self.length_mm / (REFERENCE_STATURE_M * 1000.0)


@dataclass(frozen=True)
class ScaledSegment:
    """A segment scaled to one subject.

    ``com_m`` is the distance of the CoM from the ``proximal`` landmark along the long axis;
    ``inertia_kgm2`` holds the principal moments about the CoM, (anteroposterior, mediolateral,
    longitudinal) in kg·m².
    """

    name: str
    mass_kg: float
    length_m: float
    com_m: float
    inertia_kgm2: tuple[float, float, float]


#: de Leva (1996) Table 4, male; landmarks: VERT vertex, CERV C7 spinous process, XYPH
#: xiphion, OMPH omphalion, MIDH mid-point of the hip joint centres, SJC/EJC/WJC/HJC/KJC
#: shoulder/elbow/wrist/hip/knee joint centres, MET3 3rd metacarpale, LMAL lateral malleolus,
#: HEEL heel, TTIP tip of the longest toe.
DE_LEVA_MALE: dict[str, SegmentFractions] = {
    row.name: row
    for row in (
        SegmentFractions("head", "VERT", "CERV", 242.9, 0.0694, 0.5002, 0.303, 0.315, 0.261),
        SegmentFractions("upper_trunk", "CERV", "XYPH", 242.1, 0.1596, 0.5066, 0.505, 0.320, 0.465),
        SegmentFractions("middle_trunk", "XYPH", "OMPH", 215.5, 0.1633, 0.4502, 0.482, 0.383, 0.468),
        SegmentFractions("lower_trunk", "OMPH", "MIDH", 145.7, 0.1117, 0.6115, 0.615, 0.551, 0.587),
        SegmentFractions("upper_arm", "SJC", "EJC", 281.7, 0.0271, 0.5772, 0.285, 0.269, 0.158),
        SegmentFractions("forearm", "EJC", "WJC", 268.9, 0.0162, 0.4574, 0.276, 0.265, 0.121),
        SegmentFractions("hand", "WJC", "MET3", 86.2, 0.0061, 0.7900, 0.628, 0.513, 0.401),
        SegmentFractions("thigh", "HJC", "KJC", 422.2, 0.1416, 0.4095, 0.329, 0.329, 0.149),
        SegmentFractions("shank", "KJC", "LMAL", 434.0, 0.0433, 0.4459, 0.255, 0.249, 0.103),
        SegmentFractions("foot", "HEEL", "TTIP", 258.1, 0.0137, 0.4415, 0.257, 0.245, 0.124),
    )
}

#: How many of each row the body has (the partition whose masses sum to the body mass).
BODY_PARTITION: dict[str, int] = {
    "head": 1,
    "upper_trunk": 1,
    "middle_trunk": 1,
    "lower_trunk": 1,
    "upper_arm": 2,
    "forearm": 2,
    "hand": 2,
    "thigh": 2,
    "shank": 2,
    "foot": 2,
}


def mass_fraction_sum(table: dict[str, SegmentFractions] = DE_LEVA_MALE) -> float:
    """Sum of the tabulated mass fractions over the whole body (≈ 1; exactly 1.0000 here)."""
    return sum(table[name].mass_fraction * count for name, count in BODY_PARTITION.items())


def scale_segment(
    row: SegmentFractions,
    mass_kg: float,
    height_m: float,
    *,
    length_m: float | None = None,
    mass_normaliser: float = 1.0,
) -> ScaledSegment:
    """Scale one row to a subject.

    ``length_m`` overrides the length ``row.length_fraction * height_m`` (a model whose joint
    chain must close on the stature may stretch a segment slightly); CoM and radii of gyration
    then follow that length. The mass is ``mass_kg * row.mass_fraction / mass_normaliser``.
    """
    _check_subject(mass_kg, height_m)
    length = row.length_fraction * height_m if length_m is None else float(length_m)
    mass = mass_kg * row.mass_fraction / mass_normaliser
    inertia = tuple(mass * (r * length) ** 2 for r in (row.r_sagittal, row.r_transverse, row.r_longitudinal))
    return ScaledSegment(row.name, mass, length, row.com_fraction * length, inertia)  # type: ignore[arg-type]


def scale_segments(
    mass_kg: float,
    height_m: float,
    table: dict[str, SegmentFractions] = DE_LEVA_MALE,
) -> dict[str, ScaledSegment]:
    """Every row scaled to (mass_kg, height_m), masses normalised over :data:`BODY_PARTITION`.

    The masses of the partition (each row times its count) sum to ``mass_kg``.
    """
    total = mass_fraction_sum(table)
    return {name: scale_segment(row, mass_kg, height_m, mass_normaliser=total) for name, row in table.items()}


def combine(name: str, parts: Iterable[tuple[ScaledSegment, float, bool]]) -> ScaledSegment:
    """Lump collinear segments into one rigid segment (parallel-axis theorem).

    ``parts`` holds ``(segment, offset_m, reversed)``: the segment's ``proximal`` landmark lies
    at ``offset_m`` along the common long axis from the new segment's origin, and the segment
    runs towards +axis (``reversed=False``) or -axis (``reversed=True``, e.g. a trunk part whose
    de Leva origin is its cranial end, lumped from the caudal end). The result's ``com_m`` is
    from the new origin; its length spans all parts; moments are about the combined CoM.
    """
    items = list(parts)
    if not items:
        raise ValueError("combine needs at least one segment")
    mass = sum(seg.mass_kg for seg, _, _ in items)
    positions = [offset - seg.com_m if rev else offset + seg.com_m for seg, offset, rev in items]
    com = sum(seg.mass_kg * pos for (seg, _, _), pos in zip(items, positions, strict=True)) / mass
    ap = ml = lon = 0.0
    for (seg, _, _), pos in zip(items, positions, strict=True):
        shift = seg.mass_kg * (pos - com) ** 2
        ap += seg.inertia_kgm2[0] + shift
        ml += seg.inertia_kgm2[1] + shift
        lon += seg.inertia_kgm2[2]
    ends = [offset for _, offset, _ in items]
    ends += [offset - seg.length_m if rev else offset + seg.length_m for seg, offset, rev in items]
    return ScaledSegment(name, mass, max(ends) - min(ends), com, (ap, ml, lon))


def _check_subject(mass_kg: float, height_m: float) -> None:
    if not (math.isfinite(mass_kg) and 20.0 <= mass_kg <= 250.0):
        raise ModelError(f"subject mass_kg = {mass_kg} is outside 20..250 kg; give the mass in kg.")
    if not (math.isfinite(height_m) and 0.8 <= height_m <= 2.5):
        raise ModelError(f"subject height_m = {height_m} is outside 0.8..2.5 m; give the height in m.")
