"""The default full-body model: 13 segments, 34 DOF, a Plug-in-Gait-like marker set, 13 IMUs.

Generated for a subject's mass and stature by :func:`full_body_description` (the ``full_body``
template of :mod:`biomech_ekf.model.templates`); segment parameters from de Leva (1996), see
:mod:`biomech_ekf.model.anthropometry`.

Frames
------
World: Z up, X forward (direction of walking), Y to the left. Every segment frame sits at the
segment's proximal joint centre (the pelvis: at the mid-point of the hip joint centres) and,
in the neutral pose (all coordinates zero), is parallel to the world frame. The neutral pose is
the anatomical standing pose facing +X with the feet flat on the ground (z = 0) below the hips,
arms hanging down, palms facing the thighs (thumbs forward). The root offset is built into the
URDF: at zero coordinates the hip-joint-centre mid-point is at (0, 0, standing hip height), so
``pelvis_tx, pelvis_ty, pelvis_tz`` are the pelvis displacements from that standing position.

Root (massless helper links world → pelvis): prismatic ``pelvis_tx`` (X), ``pelvis_ty`` (Y),
``pelvis_tz`` (Z), then revolute ``pelvis_rz`` (rotation about world Z, heading; continuous),
``pelvis_rx`` (obliquity/list about the rotated X) and ``pelvis_ry`` (tilt about the pelvis
mediolateral axis; + = anterior tilt). This Z-X-Y sequence is the rotation-obliquity-tilt
order recommended for the pelvis in gait analysis (Baker 2001, "Pelvic angles: a
mathematically rigorous definition which is consistent with a conventional clinical
understanding of the terms", Gait & Posture 13:1-6): the angles read as clinical pelvic angles
for any heading, and gimbal lock (``pelvis_rx`` = ±90°, lying on the side) is far from upright
activities. All three are right-handed rotations about the axes named.

Joints
------
A 3-DOF joint is three revolutes flexion → ab/adduction (or lateral bending) → axial rotation
(the ISB joint-coordinate-system order: Wu et al. 2002/2005, about the proximal mediolateral
axis, a floating anteroposterior axis, the distal long axis), chained through massless helper
links named after the first two joints (``l_hip_flexion_link``, ``l_hip_adduction_link``).
Axes are given in the parent frame so that each positive angle is the named clinical motion on
both sides (the right side mirrors the left):

=========================  ===================  ============================================
joint                      axis (left / right)  positive
=========================  ===================  ============================================
lumbar_flexion, neck_fl.   +Y                   trunk / head bends forward
lumbar_bending, neck_b.    -X                   bends to the left
lumbar_rotation, neck_r.   +Z                   turns to the left
{l,r}_shoulder_flexion     -Y                   arm moves forward
{l,r}_shoulder_abduction   +X / -X              arm moves away from the body
{l,r}_shoulder_rotation    -Z / +Z              internal rotation
{l,r}_elbow_flexion        -Y                   forearm moves forward (hand towards shoulder)
{l,r}_elbow_pronation      -Z / +Z              pronation (palm turns backwards)
{l,r}_hip_flexion          -Y                   thigh moves forward
{l,r}_hip_adduction        -X / +X              thigh moves towards the midline
{l,r}_hip_rotation         -Z / +Z              internal rotation
{l,r}_knee_flexion         +Y                   shank moves backward
{l,r}_ankle_dorsiflexion   -Y                   toes up
{l,r}_ankle_inversion      -X / +X              sole turns towards the midline
=========================  ===================  ============================================

The shoulder shares the flexion-abduction-rotation order of the hip; its gimbal lock is at
90° abduction (T-pose). The filter keeps every such 3-DOF joint in an Euler chart of its own
(:mod:`biomech_ekf.estimation.root_chart`), so the lock is only that of the published angles.
Limits (URDF ``<limit>``) are physiological ranges
widened enough for walking, running and daily activities.

Segments and masses
-------------------
pelvis (de Leva lower trunk), torso (upper + middle trunk lumped), head (VERT-C7), upper arms,
forearms (forearm + hand lumped: hands are no separate segment), thighs, shanks, feet. The
masses are de Leva's fractions normalised to sum to the subject's mass; CoM on the segment's
long axis (the line between its joint centres; the foot's: heel-toe, lowered to half the ankle
height), principal inertia along the segment axes. De Leva's lengths stacked from vertex to
lateral malleolus leave only 2.2 % of stature for the ankle height, where the malleolus stands
at 3.9 % (Drillis & Contini, in Winter 2009); the vertical chain head-torso-pelvis-thigh-shank
is therefore shortened uniformly (by ≈ 1.7 %) so that the ankle joint centre is at 3.9 % of
stature and the vertex at the stature. Widths not in de Leva's table (hip joint centres after
Bell et al. 1990 from an inter-ASIS width of 14 % of stature, shoulder width, marker depths) are
plausible adult proportions of stature.

Markers
-------
Plug-in-Gait labels (47): head LFHD RFHD LBHD RBHD; torso C7 T10 CLAV STRN RBAK LSHO RSHO
(acromion markers on the torso as in Plug-in Gait); upper arms LUPA LELB LELM (+ R);
forearms LFRM LWRA LWRB LFIN (+ R); pelvis LASI RASI LPSI RPSI; thighs LTHI LKNE LKNM (+ R);
shanks LTIB LANK LMED (+ R); feet LHEE LTOE LMT5 (+ R). The medial markers LELM (medial humeral
epicondyle), LKNM (medial femoral epicondyle), LMED (medial malleolus) and LMT5 (5th metatarsal
head) are added to Plug-in Gait so that every segment carries at least three non-collinear
markers and can be tracked from its own markers. Thigh, shank and upper-arm markers are placed
asymmetrically (left low, right high), as Plug-in Gait asks for automatic labelling.

IMUs
----
One per segment, ``<segment>_imu`` (frame_id the same), on the skin surface with the IMU z axis
along the outward normal and x along the segment's long axis (the foot's: forward); each has a
case cluster ``<imu>_c1..c3`` of three non-collinear markers 3 cm from its centre (IMU frame).
"""

from __future__ import annotations

import math
from collections.abc import Collection
from dataclasses import dataclass, field
from typing import Any
from xml.etree import ElementTree

import numpy as np
import pinocchio as pin

from biomech_ekf.errors import ModelError
from biomech_ekf.model import anthropometry as anth
from biomech_ekf.model.description import ModelDescription

SEGMENTS = (
    "pelvis",
    "torso",
    "head",
    "l_upper_arm",
    "l_forearm",
    "r_upper_arm",
    "r_forearm",
    "l_thigh",
    "l_shank",
    "l_foot",
    "r_thigh",
    "r_shank",
    "r_foot",
)

#: Ankle joint centre height as a fraction of stature (Drillis & Contini, in Winter 2009).
ANKLE_HEIGHT_FRACTION = 0.039
#: Inter-ASIS width as a fraction of stature.
INTER_ASIS_FRACTION = 0.14
#: Shoulder joint centre distance from the midline as a fraction of stature.
SHOULDER_HALF_WIDTH_FRACTION = 0.10

_ROOT_TRANSLATION_LIMIT_M = 100.0
_EFFORT = 1000.0
_VELOCITY = 50.0
_CLUSTER_M = {"c1": (0.03, 0.0, 0.01), "c2": (0.0, 0.03, 0.01), "c3": (-0.03, -0.02, 0.01)}

Vec = tuple[float, float, float]


@dataclass
class _Joint:
    name: str
    axis: Vec
    lower: float | None  # None: continuous
    upper: float | None
    kind: str = "revolute"


@dataclass
class _Segment:
    name: str
    parent: str | None
    origin: Vec  # proximal joint centre in the parent segment frame
    joints: list[_Joint]
    mass: float
    com: Vec
    inertia: Vec  # principal moments about the CoM along the segment frame axes
    visual: tuple[str, Vec, Vec]  # (shape, centre, size): box size, cylinder (r, L, 0), sphere r
    markers: dict[str, Vec] = field(default_factory=dict)
    imu: tuple[Vec, Vec, Vec] | None = None  # (position, outward normal, preferred x)


@dataclass(frozen=True)
class Geometry:
    """Joint-to-joint lengths (m) of the model for one subject (exposed for tests and users)."""

    height: float
    ankle_height: float
    hip_height: float
    head: float
    torso: float
    pelvis: float
    thigh: float
    shank: float
    upper_arm: float
    forearm: float
    hand: float
    foot: float
    heel_x: float  # heel (posterior) in the foot frame, along X


def geometry(height_m: float) -> Geometry:
    """Segment lengths for a stature, with the vertical chain closed on it (module docstring)."""
    rows = anth.DE_LEVA_MALE
    stack = ("head", "upper_trunk", "middle_trunk", "lower_trunk", "thigh", "shank")
    k = (1.0 - ANKLE_HEIGHT_FRACTION) / sum(rows[r].length_fraction for r in stack)
    H = height_m

    def length(row: str, scale: float = 1.0) -> float:
        return rows[row].length_fraction * H * scale

    ankle = ANKLE_HEIGHT_FRACTION * H
    thigh, shank = length("thigh", k), length("shank", k)
    foot = length("foot")
    return Geometry(
        height=H,
        ankle_height=ankle,
        hip_height=ankle + shank + thigh,
        head=length("head", k),
        torso=length("upper_trunk", k) + length("middle_trunk", k),
        pelvis=length("lower_trunk", k),
        thigh=thigh,
        shank=shank,
        upper_arm=length("upper_arm"),
        forearm=length("forearm"),
        hand=length("hand"),
        foot=foot,
        heel_x=-0.22 * foot,
    )


def full_body_description(
    mass_kg: float,
    height_m: float,
    source: str,
    *,
    segments: Collection[str] | None = None,
    name: str = "full_body",
) -> ModelDescription:
    """URDF text, marker set and IMU set of the full-body model for one subject.

    ``segments`` keeps only a sub-tree containing the pelvis (e.g. the right leg:
    ``{"pelvis", "r_thigh", "r_shank", "r_foot"}``); markers and IMUs of the other segments are
    dropped. ``source`` is used in error messages.
    """
    if not (math.isfinite(mass_kg) and 20.0 <= mass_kg <= 250.0):
        raise ModelError(f"{source}: subject mass_kg = {mass_kg} is outside 20..250 kg; give the mass in kg.")
    if not (math.isfinite(height_m) and 0.8 <= height_m <= 2.5):
        raise ModelError(f"{source}: subject height_m = {height_m} is outside 0.8..2.5 m; give the height in m.")
    body = _segments(mass_kg, height_m)
    keep = set(SEGMENTS if segments is None else segments)
    unknown = sorted(keep - set(SEGMENTS))
    if unknown:
        raise ModelError(f"{source}: unknown segments {unknown}; the full-body segments are {list(SEGMENTS)}.")
    kept = [seg for seg in body if seg.name in keep]
    for seg in kept:
        if seg.parent is not None and seg.parent not in keep:
            raise ModelError(f"{source}: segment '{seg.name}' is kept but its parent '{seg.parent}' is not.")
    if "pelvis" not in keep:
        raise ModelError(f"{source}: a sub-model must keep the root segment 'pelvis'.")
    geo = geometry(height_m)
    urdf = _urdf(name, kept, geo, mass_kg)
    markers = {
        label: {"segment": seg.name, "position_m": [float(v) for v in pos]}
        for seg in kept
        for label, pos in seg.markers.items()
    }
    return ModelDescription(name=name, urdf_xml=urdf, markers=markers, imus=imu_entries(kept), source=source)


def imu_entries(segments) -> dict[str, dict]:
    """The IMU set of the template's segments (model-file form): one IMU per segment that has a
    mounting, named ``<segment>_imu``, with its 3-marker cluster."""
    imus = {}
    for seg in segments:
        if seg.imu is None:
            continue
        position, normal, along = seg.imu
        imu_name = f"{seg.name}_imu"
        imus[imu_name] = {
            "segment": seg.name,
            "position_m": [float(v) for v in position],
            "orientation_xyzw": _quaternion_xyzw(normal, along),
            "frame_id": imu_name,
            "cluster": {f"{imu_name}_{key}": list(pos) for key, pos in _CLUSTER_M.items()},
        }
    return imus


# ---------------------------------------------------------------------- the body
def _segments(mass_kg: float, height_m: float) -> list[_Segment]:
    """All 13 segments, parents before children."""
    H = height_m
    g = geometry(height_m)
    rows = anth.DE_LEVA_MALE
    norm = anth.mass_fraction_sum()

    def scaled(row: str, length: float) -> anth.ScaledSegment:
        return anth.scale_segment(rows[row], mass_kg, height_m, length_m=length, mass_normaliser=norm)

    up_len = (
        rows["upper_trunk"].length_fraction
        / (rows["upper_trunk"].length_fraction + rows["middle_trunk"].length_fraction)
        * g.torso
    )
    mid_len = g.torso - up_len
    # Trunk parts have their de Leva origin at the cranial end: lumped from the caudal end.
    pelvis_in = anth.combine("pelvis", [(scaled("lower_trunk", g.pelvis), g.pelvis, True)])
    torso_in = anth.combine(
        "torso",
        [(scaled("middle_trunk", mid_len), mid_len, True), (scaled("upper_trunk", up_len), g.torso, True)],
    )
    head_in = anth.combine("head", [(scaled("head", g.head), g.head, True)])
    upper_arm_in = scaled("upper_arm", g.upper_arm)
    forearm_in = anth.combine(
        "forearm", [(scaled("forearm", g.forearm), 0.0, False), (scaled("hand", g.hand), g.forearm, False)]
    )
    thigh_in = scaled("thigh", g.thigh)
    shank_in = scaled("shank", g.shank)
    foot_in = scaled("foot", g.foot)

    iad = INTER_ASIS_FRACTION * H
    hip_y = 0.36 * iad  # Bell et al. (1990): 36 % lateral, 30 % distal, 19 % posterior of IAD
    asis = (0.19 * iad, 0.5 * iad, 0.30 * iad)
    lumbar = (-0.03 * H, 0.0, g.pelvis)
    neck = (0.01 * H, 0.0, g.torso)
    shoulder_x, shoulder_y, shoulder_z = 0.03 * H, SHOULDER_HALF_WIDTH_FRACTION * H, g.torso - 0.045 * H
    a = g.ankle_height

    def along_z(seg: anth.ScaledSegment, sign: float) -> tuple[Vec, Vec]:
        """CoM on the Z axis (sign +1 upward segments, -1 hanging ones) and (AP, ML, long)."""
        return (0.0, 0.0, sign * seg.com_m), seg.inertia_kgm2

    def seg(
        name: str,
        parent: str | None,
        origin: Vec,
        joints: list[_Joint],
        inertial: anth.ScaledSegment,
        sign: float,
        visual: tuple[str, Vec, Vec],
    ) -> _Segment:
        com, inertia = along_z(inertial, sign)
        return _Segment(name, parent, origin, joints, inertial.mass_kg, com, inertia, visual)

    root = [
        _Joint("pelvis_tx", (1, 0, 0), -_ROOT_TRANSLATION_LIMIT_M, _ROOT_TRANSLATION_LIMIT_M, "prismatic"),
        _Joint("pelvis_ty", (0, 1, 0), -_ROOT_TRANSLATION_LIMIT_M, _ROOT_TRANSLATION_LIMIT_M, "prismatic"),
        _Joint("pelvis_tz", (0, 0, 1), -_ROOT_TRANSLATION_LIMIT_M, _ROOT_TRANSLATION_LIMIT_M, "prismatic"),
        _Joint("pelvis_rz", (0, 0, 1), None, None, "continuous"),
        _Joint("pelvis_rx", (1, 0, 0), -math.pi / 2, math.pi / 2),
        _Joint("pelvis_ry", (0, 1, 0), -math.pi, math.pi),
    ]
    pelvis = seg(
        "pelvis",
        None,
        (0.0, 0.0, g.hip_height),
        root,
        pelvis_in,
        1.0,
        ("box", (-0.015 * H, 0.0, 0.5 * g.pelvis), (0.12 * H, 0.16 * H, g.pelvis)),
    )
    pelvis.markers = {
        "LASI": asis,
        "RASI": (asis[0], -asis[1], asis[2]),
        "LPSI": (asis[0] - 0.09 * H, 0.025 * H, asis[2] + 0.015 * H),
        "RPSI": (asis[0] - 0.09 * H, -0.025 * H, asis[2] + 0.015 * H),
    }
    pelvis.imu = ((asis[0] - 0.095 * H, 0.0, 0.03 * H), (-1.0, 0.0, 0.0), (0.0, 0.0, 1.0))

    torso = seg(
        "torso",
        "pelvis",
        lumbar,
        _spine_joint("lumbar", ((-0.6, 1.6), (-0.8, 0.8), (-0.9, 0.9))),
        torso_in,
        1.0,
        ("box", (0.015 * H, 0.0, 0.5 * g.torso), (0.11 * H, 0.18 * H, g.torso)),
    )
    torso.markers = {
        "C7": (neck[0] - 0.045 * H, 0.0, g.torso),
        "T10": (-0.04 * H, 0.0, mid_len),
        "CLAV": (neck[0] + 0.05 * H, 0.0, g.torso - 0.035 * H),
        "STRN": (0.07 * H, 0.0, mid_len),
        "RBAK": (-0.045 * H, -0.07 * H, mid_len + 0.55 * up_len),
        "LSHO": (shoulder_x, shoulder_y + 0.005 * H, shoulder_z + 0.025 * H),
        "RSHO": (shoulder_x, -shoulder_y - 0.005 * H, shoulder_z + 0.025 * H),
    }
    torso.imu = ((0.068 * H, 0.0, mid_len + 0.4 * up_len), (1.0, 0.0, 0.0), (0.0, 0.0, 1.0))

    head = seg(
        "head",
        "torso",
        neck,
        _spine_joint("neck", ((-1.2, 1.2), (-0.9, 0.9), (-1.5, 1.5))),
        head_in,
        1.0,
        ("sphere", (0.01 * H, 0.0, 0.55 * g.head), (0.065 * H, 0.0, 0.0)),
    )
    head.markers = {
        "LFHD": (0.065 * H, 0.025 * H, 0.09 * H),
        "RFHD": (0.065 * H, -0.025 * H, 0.09 * H),
        "LBHD": (-0.045 * H, 0.028 * H, 0.075 * H),
        "RBHD": (-0.045 * H, -0.028 * H, 0.075 * H),
    }
    r = 1.0 / math.sqrt(2.0)
    head.imu = ((-0.04 * H, 0.0, 0.11 * H), (-r, 0.0, r), (0.0, 0.0, 1.0))

    body = [pelvis, torso, head]
    for side, s in (("l", 1.0), ("r", -1.0)):
        L = side.upper()
        low = s > 0  # left markers low, right markers high (Plug-in-Gait asymmetry)
        upper_arm = seg(
            f"{side}_upper_arm",
            "torso",
            (shoulder_x, s * shoulder_y, shoulder_z),
            _three(
                f"{side}_shoulder",
                ("flexion", "abduction", "rotation"),
                ((0, -1, 0), (s, 0, 0), (0, 0, -s)),
                ((-1.2, 3.1), (-1.0, 3.1), (-1.6, 1.6)),
            ),
            upper_arm_in,
            -1.0,
            ("cylinder", (0.0, 0.0, -0.5 * g.upper_arm), (0.025 * H, g.upper_arm, 0.0)),
        )
        upper_arm.markers = {
            f"{L}UPA": (-0.008 * H, s * 0.03 * H, -(0.55 if low else 0.45) * g.upper_arm),
            f"{L}ELB": (0.0, s * 0.022 * H, -g.upper_arm),
            f"{L}ELM": (0.0, -s * 0.02 * H, -g.upper_arm),
        }
        upper_arm.imu = ((0.0, s * 0.028 * H, -0.4 * g.upper_arm), (0.0, s, 0.0), (0.0, 0.0, -1.0))

        forearm = seg(
            f"{side}_forearm",
            f"{side}_upper_arm",
            (0.0, 0.0, -g.upper_arm),
            [
                _Joint(f"{side}_elbow_flexion", (0, -1, 0), -0.2, 2.7),
                _Joint(f"{side}_elbow_pronation", (0, 0, -s), -1.7, 1.7),
            ],
            forearm_in,
            -1.0,
            ("cylinder", (0.0, 0.0, -0.5 * (g.forearm + g.hand)), (0.018 * H, g.forearm + g.hand, 0.0)),
        )
        forearm.markers = {
            f"{L}FRM": (-0.01 * H, s * 0.02 * H, -0.5 * g.forearm),
            f"{L}WRA": (0.017 * H, 0.0, -g.forearm),
            f"{L}WRB": (-0.017 * H, 0.0, -g.forearm),
            f"{L}FIN": (0.005 * H, s * 0.013 * H, -(g.forearm + g.hand)),
        }
        forearm.imu = ((0.0, s * 0.019 * H, -0.8 * g.forearm), (0.0, s, 0.0), (0.0, 0.0, 1.0))

        thigh = seg(
            f"{side}_thigh",
            "pelvis",
            (0.0, s * hip_y, 0.0),
            _three(
                f"{side}_hip",
                ("flexion", "adduction", "rotation"),
                ((0, -1, 0), (-s, 0, 0), (0, 0, -s)),
                ((-0.9, 2.3), (-0.9, 0.6), (-0.9, 0.9)),
            ),
            thigh_in,
            -1.0,
            ("cylinder", (0.0, 0.0, -0.5 * g.thigh), (0.042 * H, g.thigh, 0.0)),
        )
        thigh.markers = {
            f"{L}THI": (0.0, s * 0.045 * H, -(0.65 if low else 0.45) * g.thigh),
            f"{L}KNE": (0.0, s * 0.032 * H, -g.thigh),
            f"{L}KNM": (0.0, -s * 0.032 * H, -g.thigh),
        }
        n_thigh = (r, s * r, 0.0)  # anterolateral
        thigh.imu = (_scale(n_thigh, 0.045 * H, (0.0, 0.0, -0.35 * g.thigh)), n_thigh, (0.0, 0.0, 1.0))

        shank = seg(
            f"{side}_shank",
            f"{side}_thigh",
            (0.0, 0.0, -g.thigh),
            [_Joint(f"{side}_knee_flexion", (0, 1, 0), -0.25, 2.6)],
            shank_in,
            -1.0,
            ("cylinder", (0.0, 0.0, -0.5 * g.shank), (0.03 * H, g.shank, 0.0)),
        )
        shank.markers = {
            f"{L}TIB": (0.0, s * (0.035 if low else 0.038) * H, -(0.65 if low else 0.4) * g.shank),
            f"{L}ANK": (-0.005 * H, s * 0.022 * H, -g.shank),
            f"{L}MED": (0.005 * H, -s * 0.02 * H, -g.shank + 0.006 * H),
        }
        n_shank = (r, -s * r, 0.0)  # anteromedial (the flat tibial surface)
        shank.imu = (_scale(n_shank, 0.028 * H, (0.0, 0.0, -0.3 * g.shank)), n_shank, (0.0, 0.0, -1.0))

        foot = _Segment(
            f"{side}_foot",
            f"{side}_shank",
            (0.0, 0.0, -g.shank),
            [
                _Joint(f"{side}_ankle_dorsiflexion", (0, -1, 0), -1.0, 0.75),
                _Joint(f"{side}_ankle_inversion", (-s, 0, 0), -0.7, 0.7),
            ],
            foot_in.mass_kg,
            (g.heel_x + foot_in.com_m, 0.0, -0.5 * a),
            # long axis is X: (about X, about Y, about Z) = (longitudinal, transverse, sagittal)
            (foot_in.inertia_kgm2[2], foot_in.inertia_kgm2[1], foot_in.inertia_kgm2[0]),
            ("box", (g.heel_x + 0.5 * g.foot, 0.0, -0.5 * a), (g.foot, 0.055 * H, a)),
        )
        foot.markers = {
            f"{L}HEE": (g.heel_x - 0.004 * H, 0.0, -a + 0.018 * H),
            f"{L}TOE": (0.5 * g.foot, 0.0, -a + 0.017 * H),
            f"{L}MT5": (0.42 * g.foot, s * 0.03 * H, -a + 0.012 * H),
        }
        n_foot = _unit((0.35, s * 0.2, 1.0))  # dorsum of the midfoot, sloping forward and out
        foot.imu = ((0.25 * g.foot, s * 0.005 * H, -a + 0.031 * H), n_foot, (1.0, 0.0, 0.0))
        body += [upper_arm, forearm, thigh, shank, foot]
    order = {name: i for i, name in enumerate(SEGMENTS)}
    return sorted(body, key=lambda item: order[item.name])


def _spine_joint(joint: str, limits: tuple[tuple[float, float], ...]) -> list[_Joint]:
    """A joint of the spine (lumbar, neck): flexion about y, bending about −x, rotation about z."""
    return _three(joint, ("flexion", "bending", "rotation"), ((0, 1, 0), (-1, 0, 0), (0, 0, 1)), limits)


def _three(
    joint: str, motions: tuple[str, str, str], axes: tuple[Any, Any, Any], limits: tuple[tuple[float, float], ...]
) -> list[_Joint]:
    return [
        _Joint(f"{joint}_{motion}", tuple(float(v) for v in axis), lo, hi)  # type: ignore[arg-type]
        for motion, axis, (lo, hi) in zip(motions, axes, limits, strict=True)
    ]


def _unit(v: Vec) -> Vec:
    n = math.sqrt(sum(x * x for x in v))
    return (v[0] / n, v[1] / n, v[2] / n)


def _scale(direction: Vec, length: float, base: Vec) -> Vec:
    return (base[0] + length * direction[0], base[1] + length * direction[1], base[2] + length * direction[2])


def _quaternion_xyzw(normal: Vec, along: Vec) -> list[float]:
    """IMU orientation in the segment frame: z along ``normal``, x along ``along`` ⟂ normal."""
    z = np.asarray(_unit(normal))
    x = np.asarray(along, dtype=float)
    x = x - x.dot(z) * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    quat = pin.Quaternion(np.column_stack([x, y, z]))
    quat.normalize()
    return [float(quat.x), float(quat.y), float(quat.z), float(quat.w)]


# ---------------------------------------------------------------------- URDF
def _num(x: float) -> str:
    """Shortest exact-enough text for a number (12 significant digits, no negative zero)."""
    value = float(f"{float(x):.12g}")
    if value.is_integer() and abs(value) < 1e12:
        return str(int(value))
    return repr(value)


def _vec(v: Vec) -> str:
    return " ".join(_num(x) for x in v)


def _urdf(name: str, segments: list[_Segment], geo: Geometry, mass_kg: float) -> str:
    robot = ElementTree.Element("robot", name=name)
    robot.append(
        ElementTree.Comment(
            f" Generated by biomech_ekf.model.full_body for a subject of {_num(mass_kg)} kg and "
            f"{_num(geo.height)} m (de Leva 1996 male segment parameters). Frames: Z up, X forward, "
            "Y left; segment frames at the proximal joint centre. Regenerate rather than edit. "
        )
    )
    materials = {"skin": "0.85 0.7 0.6 1", "left": "0.35 0.55 0.85 1", "right": "0.85 0.4 0.35 1"}
    for material, rgba in materials.items():
        ElementTree.SubElement(ElementTree.SubElement(robot, "material", name=material), "color", rgba=rgba)
    ElementTree.SubElement(robot, "link", name="world")
    for seg in segments:
        parent_link = "world" if seg.parent is None else seg.parent
        for index, joint in enumerate(seg.joints):
            last = index == len(seg.joints) - 1
            child = seg.name if last else f"{joint.name}_link"
            if not last:
                ElementTree.SubElement(robot, "link", name=child)
            else:
                _segment_link(robot, seg, materials)
            element = ElementTree.SubElement(robot, "joint", name=joint.name, type=joint.kind)
            origin = seg.origin if index == 0 else (0.0, 0.0, 0.0)
            ElementTree.SubElement(element, "origin", xyz=_vec(origin), rpy="0 0 0")
            ElementTree.SubElement(element, "parent", link=parent_link)
            ElementTree.SubElement(element, "child", link=child)
            ElementTree.SubElement(element, "axis", xyz=_vec(joint.axis))
            if joint.kind != "continuous":
                ElementTree.SubElement(
                    element,
                    "limit",
                    lower=_num(joint.lower),  # type: ignore[arg-type]  # set for every bounded joint
                    upper=_num(joint.upper),  # type: ignore[arg-type]
                    effort=_num(_EFFORT if joint.kind == "revolute" else 1e6),
                    velocity=_num(_VELOCITY),
                )
            parent_link = child
    ElementTree.indent(robot, space="  ")
    return '<?xml version="1.0"?>\n' + ElementTree.tostring(robot, encoding="unicode") + "\n"


def _segment_link(robot: ElementTree.Element, seg: _Segment, materials: dict[str, str]) -> None:
    link = ElementTree.SubElement(robot, "link", name=seg.name)
    inertial = ElementTree.SubElement(link, "inertial")
    ElementTree.SubElement(inertial, "origin", xyz=_vec(seg.com), rpy="0 0 0")
    ElementTree.SubElement(inertial, "mass", value=_num(seg.mass))
    ixx, iyy, izz = seg.inertia
    ElementTree.SubElement(inertial, "inertia", ixx=_num(ixx), ixy="0", ixz="0", iyy=_num(iyy), iyz="0", izz=_num(izz))
    shape, centre, size = seg.visual
    visual = ElementTree.SubElement(link, "visual")
    ElementTree.SubElement(visual, "origin", xyz=_vec(centre), rpy="0 0 0")
    geometry_element = ElementTree.SubElement(visual, "geometry")
    if shape == "box":
        ElementTree.SubElement(geometry_element, "box", size=_vec(size))
    elif shape == "cylinder":
        ElementTree.SubElement(geometry_element, "cylinder", radius=_num(size[0]), length=_num(size[1]))
    else:
        ElementTree.SubElement(geometry_element, "sphere", radius=_num(size[0]))
    material = "left" if seg.name.startswith("l_") else "right" if seg.name.startswith("r_") else "skin"
    ElementTree.SubElement(visual, "material", name=material)
