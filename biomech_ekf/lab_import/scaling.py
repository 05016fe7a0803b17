"""A subject-specific full-body model from a static standing trial (``biomech-ekf scale``).

Input: the static trial's markers (a bag from ``biomech-ekf import``; their mean over the
window), the subject's mass, and a *marker map* (``config/marker_maps/*.yaml``)::

    name: opensim_gait10dof
    hip_regression: harrington2007     # or bell1990
    untracked: [R.Acromium]            # optional: scales, not tracked (the model: untracked_markers)
    markers:                           # lab label -> segment of the full-body template
      R.ASIS: pelvis
      R.Knee.Lat: r_thigh
      ...
    landmarks:                         # which labels define joint centres and segment frames
      r_asis: R.ASIS                   # l_asis, sacrum (or r_psis + l_psis)
      r_knee_lateral: R.Knee.Lat       # + r_knee_medial
      r_ankle_lateral: R.Ankle.Lat     # + r_ankle_medial
      r_heel: R.Heel                   # + r_toe
      r_acromion: R.Acromium           # shoulders (both sides)
      r_elbow_lateral: R.Elbow         # + r_elbow_medial (optional)
      r_wrist_radial: R.Wrist.Lat      # + r_wrist_ulnar
      head_left/head_right (+ head_top, or head_front_*/head_back_*)   (optional)

Joint centres (static pose, lab frame, m):

* hips: a regression in the pelvis frame of the ASIS and the sacrum (mid-PSIS). Harrington et
  al. (2007), "Prediction of the hip joint centre in adults, children, and patients with cerebral
  palsy based on magnetic resonance imaging", J Biomech 40(3):595-602, pelvis width PW
  (inter-ASIS) and depth PD (mid-ASIS to mid-PSIS), from the mid-ASIS, mm:
  posterior 0.24 PD + 9.9, inferior 0.30 PW + 10.9, lateral 0.33 PW + 7.3. Or Bell, Pedersen &
  Brand (1990), "A comparison of the accuracy of several hip center location prediction
  methods", J Biomech 23(6):617-621: posterior 19 %, inferior 30 %, lateral 36 % of PW (the
  template's own construction). Or ``hip_regression: given`` with
  ``hip_centre_mm: {posterior: P, inferior: I, lateral: L}``: offsets measured for this subject
  (MRI, a functional calibration) or taken from another model, in the same frame from the mid-ASIS;
* knees, ankles, elbows, wrists: mid-points of the epicondyle / malleolus / styloid pairs (an
  elbow with the lateral marker only: moved medially by the template's half elbow width);
* shoulders, lumbar and neck joints: the template's offsets from the acromion markers and the
  pelvis, scaled to the measured trunk.

Segment frames (the template's: origin at the proximal joint centre, Z up the long axis, Y to
the left, X forward): pelvis from the ASIS (Y) and the sacrum (X in their plane, towards the
mid-ASIS) turned about Y by the map's ``hip_regression_tilt_deg`` (the regression's frame; for
the project's own marker set the template's pelvis frame), origin at the hip-centre mid-point;
thigh Z from knee to hip centre, Y along the epicondyle axis; shank the thigh frame turned about
the knee axis to point at the ankle centre (the 1-DOF knee hinge), the ankle centre wherever it
is in it; foot the shank frame turned about the ankle axis until X is along the heel → toe
markers (zero inversion in the static pose); torso from the acromia; upper arm and forearm as
thigh and shank. Every segment length is a joint centre distance; each segment's CoM offset and
inertia scale with it (inertia as length²); masses are de Leva's fractions of the subject's mass
(the template's). Every marker of the map is then placed on its segment from the static pose
(mean positions), IMUs as in the template, scaled with their segment. The model written is a
plain URDF model file (``BodyModel.load``).

Landmark frames inherit every landmark's placement error (10 mm on markers 10 cm apart tilts a
frame by several degrees, a constant offset of the joint angles). When the static posture is
known (``reference_pose``, e.g. ``{}``: the template's neutral stance, as an IMU N-pose or
OpenSim's marker placement with locked coordinates assume), the markers are placed instead in
the segment frames of that posture (:func:`place_in_reference_pose`): the joint angles of the
static trial are then the reference by construction, however the markers were stuck on.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from biomech_ekf.lab_import.functional_joints import FunctionalCentre, functional_hip_centres
from biomech_ekf.lab_import.records import LabFileError
from biomech_ekf.model import full_body as fb

HIP_REGRESSIONS = ("harrington2007", "bell1990", "given")
HIP_CENTRE_KEYS = ("posterior", "inferior", "lateral")
SIDES = (("l", 1.0), ("r", -1.0))


# ---------------------------------------------------------------------- marker map
@dataclass(frozen=True)
class MarkerMap:
    """Label → segment, landmark role → label, and the hip regression."""

    name: str
    markers: dict[str, str]
    landmarks: dict[str, str]
    hip_regression: str = "harrington2007"
    source: str = ""
    regression_tilt_deg: float = 0.0  # the regression's pelvis frame: the ASIS-PSIS frame turned about Y
    untracked: frozenset[str] = frozenset()  # used to scale, left out of the model's marker set
    segments: tuple[str, ...] = fb.SEGMENTS  # kept; a dropped one's mass goes to its nearest kept ancestor
    hip_centre_mm: tuple[float, float, float] | None = None  # hip_regression "given": posterior, inferior, lateral

    @property
    def hip_method(self) -> str:
        """The hip regression's name, or the given offsets."""
        if self.hip_centre_mm is None:
            return self.hip_regression
        posterior, inferior, lateral = self.hip_centre_mm
        return f"given offsets ({posterior:.1f} mm posterior, {inferior:.1f} inferior, {lateral:.1f} lateral)"

    def label(self, role: str) -> str | None:
        return self.landmarks.get(role)


def read_marker_map(path: str | Path) -> MarkerMap:
    """A marker map YAML, checked (LabFileError naming the entry)."""
    path = Path(path)
    if not path.is_file():
        raise LabFileError(f"{path}: no such marker map (see config/marker_maps/).")
    try:
        raw = yaml.safe_load(path.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise LabFileError(f"{path}: not valid YAML ({exc}).") from exc
    if not isinstance(raw, dict) or not isinstance(raw.get("markers"), dict):
        raise LabFileError(
            f"{path}: a marker map needs 'markers: {{LABEL: SEGMENT}}' and 'landmarks: {{ROLE: LABEL}}'."
        )
    markers = {str(k): str(v) for k, v in raw["markers"].items()}
    unknown = sorted({s for s in markers.values() if s not in fb.SEGMENTS})
    if unknown:
        raise LabFileError(f"{path}: segments {unknown} are not full-body segments ({', '.join(fb.SEGMENTS)}).")
    landmarks = {str(k): str(v) for k, v in (raw.get("landmarks") or {}).items()}
    for role, label in landmarks.items():
        if label not in markers:
            raise LabFileError(f"{path}: landmark {role} = '{label}' is not in 'markers'; add it with its segment.")
    regression = str(raw.get("hip_regression", "harrington2007")).lower()
    if regression not in HIP_REGRESSIONS:
        raise LabFileError(f"{path}: hip_regression '{regression}' is unknown; use {' or '.join(HIP_REGRESSIONS)}.")
    hip_centre_mm = _given_hip_centre(path, regression, raw.get("hip_centre_mm"))
    needed = ["r_asis", "l_asis"]
    for side, _ in SIDES:
        needed += [f"{side}_knee_lateral", f"{side}_ankle_lateral", f"{side}_heel", f"{side}_toe"]
    missing = [r for r in needed if r not in landmarks]
    if missing:
        raise LabFileError(f"{path}: landmarks {missing} are missing (the legs and pelvis need them).")
    if "sacrum" not in landmarks and not {"r_psis", "l_psis"} <= set(landmarks):
        raise LabFileError(f"{path}: give landmark 'sacrum' or both 'r_psis' and 'l_psis' (the pelvis depth).")
    try:
        tilt = float(raw.get("hip_regression_tilt_deg", 0.0))
    except (TypeError, ValueError):
        raise LabFileError(f"{path}: hip_regression_tilt_deg must be a number of degrees.") from None
    untracked = frozenset(str(v) for v in (raw.get("untracked") or []))
    if untracked - set(markers):
        raise LabFileError(f"{path}: untracked labels {sorted(untracked - set(markers))} are not in 'markers'.")
    kept = tuple(str(v) for v in (raw.get("segments") or fb.SEGMENTS))
    unknown = sorted(set(kept) - set(fb.SEGMENTS))
    if unknown or "pelvis" not in kept:
        raise LabFileError(f"{path}: segments must be full-body segments incl. pelvis; unknown: {unknown}.")
    parents = {seg.name: seg.parent for seg in fb._segments(75.0, 1.75)}
    orphans = sorted(s for s in kept if parents[s] is not None and parents[s] not in kept)
    if orphans:
        raise LabFileError(f"{path}: segments {orphans} are kept but their parents are not.")
    on_dropped = sorted(label for label, seg in markers.items() if seg not in kept and label not in untracked)
    if on_dropped:
        raise LabFileError(f"{path}: markers {on_dropped[:4]} are on dropped segments; list them under untracked.")
    return MarkerMap(
        str(raw.get("name", path.stem)), markers, landmarks, regression, str(path), tilt, untracked, kept, hip_centre_mm
    )


def _given_hip_centre(path: Path, regression: str, raw: Any) -> tuple[float, float, float] | None:
    """``hip_centre_mm`` checked against ``hip_regression`` (one needs the other)."""
    if regression != "given":
        if raw is not None:
            raise LabFileError(f"{path}: hip_centre_mm is given but hip_regression is '{regression}'; set it to given.")
        return None
    if not isinstance(raw, dict) or set(raw) != set(HIP_CENTRE_KEYS):
        raise LabFileError(
            f"{path}: hip_regression: given needs hip_centre_mm: {{posterior: P, inferior: I, lateral: L}} "
            "(mm from the mid-ASIS in the pelvis frame)."
        )
    try:
        values = tuple(float(raw[k]) for k in HIP_CENTRE_KEYS)
    except (TypeError, ValueError):
        raise LabFileError(f"{path}: hip_centre_mm values must be numbers of millimetres.") from None
    if not all(math.isfinite(v) and v > 0.0 for v in values):
        raise LabFileError(f"{path}: hip_centre_mm values must be positive millimetres (got {values}).")
    return values[0], values[1], values[2]


# ---------------------------------------------------------------------- geometry helpers
def _unit(v: np.ndarray) -> np.ndarray:
    n = float(np.linalg.norm(v))
    if not n > 1e-9:
        raise LabFileError("two landmarks coincide: a segment frame cannot be built (check the marker map).")
    return v / n


def frame_from_axes(z_axis: np.ndarray, y_hint: np.ndarray) -> np.ndarray:
    """Rotation (columns x, y, z) with z along ``z_axis`` and y as near ``y_hint`` as z allows."""
    z = _unit(np.asarray(z_axis, dtype=float))
    y = _unit(np.asarray(y_hint, dtype=float) - np.dot(y_hint, z) * z)
    return np.column_stack([np.cross(y, z), y, z])


def rot_y(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def hip_centres(
    r_asis: np.ndarray,
    l_asis: np.ndarray,
    back: np.ndarray,
    regression: str,
    tilt_deg: float = 0.0,
    given_mm: tuple[float, float, float] | None = None,
) -> tuple[dict[str, np.ndarray], np.ndarray, dict[str, float]]:
    """Hip joint centres (lab), the pelvis rotation (columns x fwd, y left, z up), and PW/PD (m).

    ``tilt_deg``: the regression's frame is the ASIS-PSIS frame turned by this angle about its
    medio-lateral axis (positive: that frame's X raised; 0 for the published regressions).
    ``given_mm`` (posterior, inferior, lateral) for ``regression`` "given"."""
    mid_asis = 0.5 * (r_asis + l_asis)
    y = _unit(l_asis - r_asis)
    x = _unit((mid_asis - back) - np.dot(mid_asis - back, y) * y)
    rotation = np.column_stack([x, y, np.cross(x, y)])
    pw = float(np.linalg.norm(l_asis - r_asis))
    pd = float(np.linalg.norm(mid_asis - back))
    centres = {}
    for side, s in SIDES:
        if regression == "given":
            if given_mm is None:
                raise ValueError("hip regression 'given' needs given_mm (posterior, inferior, lateral)")
            local = np.array([-given_mm[0], s * given_mm[2], -given_mm[1]]) * 1e-3
        elif regression == "harrington2007":
            local = np.array([-(0.24 * pd * 1e3 + 9.9), s * (0.33 * pw * 1e3 + 7.3), -(0.30 * pw * 1e3 + 10.9)]) * 1e-3
        else:
            local = np.array([-0.19 * pw, s * 0.36 * pw, -0.30 * pw])
        centres[side] = mid_asis + rotation @ (rot_y(-math.radians(tilt_deg)) @ local)
    return centres, rotation, {"pelvis_width_m": pw, "pelvis_depth_m": pd}


# ---------------------------------------------------------------------- result
@dataclass
class ScaledModel:
    """What ``scale`` made: files, lengths and the static-pose fit."""

    model_file: Path
    lengths_m: dict[str, float]
    joint_centres_m: dict[str, list[float]]
    height_m: float
    mass_kg: float
    hip_regression: str
    static_rms_mm: float
    placed: list[str] = field(default_factory=list)
    unplaced: list[str] = field(default_factory=list)

    def summary_lines(self) -> list[str]:
        lengths = ", ".join(f"{k} {v * 1000:.0f}" for k, v in self.lengths_m.items())
        lines = [
            f"subject {self.mass_kg:g} kg, {self.height_m:.3f} m; hip centres by {self.hip_regression}",
            f"segment lengths (mm): {lengths}",
            f"{len(self.placed)} markers placed from the static pose; "
            f"static-pose IK residual {self.static_rms_mm:.2f} mm RMS",
        ]
        if self.unplaced:
            lines.append(f"not in the static trial, left unplaced: {', '.join(self.unplaced)}")
        return lines


# ---------------------------------------------------------------------- scaling
def mean_static_markers(bag: str | Path, window: tuple[float, float] | None = None) -> dict[str, np.ndarray]:
    """Mean position of every label over the bag's marker frames (window: s from the first)."""
    from biomech_ekf.bag.reader import read_measurements
    from biomech_ekf.measurements import MarkerFrame

    sums: dict[str, np.ndarray] = {}
    counts: dict[str, int] = {}
    start = None
    for _, m in read_measurements(bag, "/markers", imu_topics=[], require_imus=False):
        if not isinstance(m, MarkerFrame):
            continue
        start = m.stamp_s if start is None else start
        if window is not None and not window[0] <= m.stamp_s - start <= window[1]:
            continue
        for label, p in zip(m.labels, m.positions_m, strict=True):
            if np.all(np.isfinite(p)):
                sums[label] = sums.get(label, np.zeros(3)) + p
                counts[label] = counts.get(label, 0) + 1
    if not sums:
        raise LabFileError(f"{bag}: no visible marker{' in the window' if window else ''}.")
    return {label: sums[label] / counts[label] for label in sums}


def scale_from_bag(
    static_bag: str | Path,
    marker_map: str | Path | MarkerMap,
    *,
    mass_kg: float,
    out_dir: str | Path,
    height_m: float | None = None,
    name: str = "subject",
    window: tuple[float, float] | None = None,
    reference_pose: Mapping[str, float] | None = None,
    functional_bag: str | Path | None = None,
) -> ScaledModel:
    """Scale the full-body template to the static trial of ``static_bag``; write ``out_dir``.

    ``functional_bag``: a movement trial whose hip motion places the hip centres
    (:mod:`~biomech_ekf.lab_import.functional_joints`, SCoRE) instead of the map's regression."""
    mapping = marker_map if isinstance(marker_map, MarkerMap) else read_marker_map(marker_map)
    static = mean_static_markers(static_bag, window)
    functional = None
    if functional_bag is not None:
        labels, tracks = marker_tracks(functional_bag)
        functional = functional_hip_centres(static, labels, tracks, mapping.markers)
    return scale_model(
        static,
        mapping,
        mass_kg=mass_kg,
        out_dir=out_dir,
        height_m=height_m,
        name=name,
        reference_pose=reference_pose,
        functional_hips=functional,
    )


def marker_tracks(bag: str | Path) -> tuple[list[str], np.ndarray]:
    """Every label of a bag's marker frames and their positions (F, L, 3; NaN = not seen)."""
    from biomech_ekf.bag.reader import read_measurements
    from biomech_ekf.calibration.windows import stack_markers
    from biomech_ekf.measurements import MarkerFrame

    measurements = read_measurements(bag, "/markers", imu_topics=[], require_imus=False)
    frames = [m for _, m in measurements if isinstance(m, MarkerFrame)]
    if not frames:
        raise LabFileError(f"{bag}: no marker frame.")
    labels = sorted({label for f in frames for label in f.labels})
    _, tracks, _ = stack_markers(frames, labels)
    return labels, tracks


def scale_model(
    static: dict[str, np.ndarray],
    mapping: MarkerMap,
    *,
    mass_kg: float,
    out_dir: str | Path,
    height_m: float | None = None,
    name: str = "subject",
    reference_pose: Mapping[str, float] | None = None,
    functional_hips: Mapping[str, FunctionalCentre] | None = None,
) -> ScaledModel:
    """Scale from mean static marker positions (label → lab position, Z up, m).

    ``functional_hips`` (side "l"/"r" → :class:`FunctionalCentre`, static-trial lab frame): hip
    centres from a movement trial, used instead of the map's regression (the pelvis frame is still
    the ASIS-sacrum one).

    ``reference_pose``: the subject stood in this posture (joint coordinate → rad, the others
    0; ``{}``: the template's neutral stance) during the static trial; the markers are then
    placed in the segment frames of that posture (:func:`place_in_reference_pose`) instead of
    the landmark frames. None (default): landmark frames."""
    if not (math.isfinite(mass_kg) and 20.0 <= mass_kg <= 250.0):
        raise LabFileError(f"subject mass {mass_kg} kg is outside 20..250 kg; give --mass in kg.")

    def optional(role: str) -> np.ndarray | None:
        label = mapping.label(role)
        return static[label] if label is not None and label in static else None

    def at(role: str) -> np.ndarray:
        position = optional(role)
        if position is None:
            label = mapping.label(role)
            where = f"landmark {role} ('{label}')" if label else f"landmark {role}"
            raise LabFileError(f"{where} is not in the static trial; the static trial must show it.")
        return position

    def mid(a: str, b: str) -> np.ndarray | None:
        pa, pb = optional(a), optional(b)
        if pa is None or pb is None:
            return pa if pb is None else pb
        return 0.5 * (pa + pb)

    # --- pelvis and hips
    back = optional("sacrum")
    if back is None:
        back = 0.5 * (at("r_psis") + at("l_psis"))
    hjc, asis_psis_r, pelvis_dims = hip_centres(
        at("r_asis"), at("l_asis"), back, mapping.hip_regression, mapping.regression_tilt_deg, mapping.hip_centre_mm
    )
    # the pelvis segment frame is the regression's: the template's standing pelvis frame when the
    # map's markers are the template's (tilt 9.46°), the ASIS-PSIS frame for a real set (tilt 0)
    pelvis_r = asis_psis_r @ rot_y(-math.radians(mapping.regression_tilt_deg))
    hip_method = mapping.hip_method
    if functional_hips is not None:
        hjc = {side: np.asarray(functional_hips[side].centre_m, dtype=float) for side in ("l", "r")}
        hip_method = "functional (" + "; ".join(f"{side}: {functional_hips[side].summary()}" for side in "lr") + ")"
    pelvis_o = 0.5 * (hjc["l"] + hjc["r"])
    floor_z = min(float(at(f"{s}_heel")[2]) for s, _ in SIDES) - 0.02  # the heel marker's centre ~2 cm up
    # --- stature: given, or from the head-top marker, or from the hip height (template ratio)
    geo_ref = fb.geometry(1.0)
    if height_m is None:
        top = optional("head_top")
        height_m = (
            float(top[2] - floor_z + 0.01) if top is not None else float((pelvis_o[2] - floor_z) / geo_ref.hip_height)
        )
    if not 0.8 <= height_m <= 2.5:
        raise LabFileError(f"stature {height_m:.2f} m from the markers is outside 0.8..2.5 m; give --height.")
    H = height_m
    geo = fb.geometry(H)
    segments = {seg.name: seg for seg in copy.deepcopy(fb._segments(mass_kg, H))}
    template = {seg.name: seg for seg in fb._segments(mass_kg, H)}
    frames: dict[str, tuple[np.ndarray, np.ndarray]] = {"pelvis": (pelvis_o, pelvis_r)}
    scales: dict[str, float] = {}
    lengths: dict[str, float] = {}
    centres: dict[str, np.ndarray] = {"l_hip": hjc["l"], "r_hip": hjc["r"]}
    iad_template = fb.INTER_ASIS_FRACTION * H
    scales["pelvis"] = pelvis_dims["pelvis_width_m"] / iad_template
    segments["pelvis"].origin = (0.0, 0.0, float(pelvis_o[2] - floor_z))
    # --- legs
    for side, s in SIDES:
        lat, med = at(f"{side}_knee_lateral"), optional(f"{side}_knee_medial")
        kjc = 0.5 * (lat + med) if med is not None else lat - s * 0.032 * H * pelvis_r[:, 1]
        y_hint = s * (lat - med) if med is not None else pelvis_r[:, 1]
        thigh_r = frame_from_axes(hjc[side] - kjc, y_hint)
        alat, amed = at(f"{side}_ankle_lateral"), optional(f"{side}_ankle_medial")
        ajc = 0.5 * (alat + amed) if amed is not None else alat - s * 0.021 * H * thigh_r[:, 1]
        d = thigh_r.T @ (kjc - ajc)
        shank_r = thigh_r @ rot_y(math.atan2(d[0], d[2]))
        heel_toe = shank_r.T @ (at(f"{side}_toe") - at(f"{side}_heel"))
        foot_r = shank_r @ rot_y(-math.atan2(heel_toe[2], heel_toe[0]))
        frames[f"{side}_thigh"] = (hjc[side], thigh_r)
        frames[f"{side}_shank"] = (kjc, shank_r)
        frames[f"{side}_foot"] = (ajc, foot_r)
        centres[f"{side}_knee"], centres[f"{side}_ankle"] = kjc, ajc
        lengths[f"{side}_thigh"] = float(np.linalg.norm(hjc[side] - kjc))
        lengths[f"{side}_shank"] = float(np.linalg.norm(kjc - ajc))
        foot_len = float(np.linalg.norm(heel_toe))
        template_foot = template[f"{side}_foot"].markers
        ref_foot = template_foot[f"{side.upper()}TOE"][0] - template_foot[f"{side.upper()}HEE"][0]
        scales[f"{side}_thigh"] = lengths[f"{side}_thigh"] / geo.thigh
        scales[f"{side}_shank"] = lengths[f"{side}_shank"] / geo.shank
        scales[f"{side}_foot"] = foot_len / ref_foot
        segments[f"{side}_thigh"].origin = _vec(pelvis_r.T @ (hjc[side] - pelvis_o))
        segments[f"{side}_shank"].origin = (0.0, 0.0, -lengths[f"{side}_thigh"])
        segments[f"{side}_foot"].origin = _vec(shank_r.T @ (ajc - kjc))
    # --- trunk, head, arms (template offsets where no landmark says more)
    s_pelvis = scales["pelvis"]
    lumbar_local = np.array(template["torso"].origin) * s_pelvis
    lumbar = pelvis_o + pelvis_r @ lumbar_local
    segments["torso"].origin = _vec(lumbar_local)
    r_acr, l_acr = optional("r_acromion"), optional("l_acromion")
    t_torso = template["torso"].markers
    acr_template = 0.5 * (np.array(t_torso["LSHO"]) + np.array(t_torso["RSHO"]))
    if r_acr is not None and l_acr is not None:
        mid_acr = 0.5 * (r_acr + l_acr)
        delta = math.atan2(acr_template[0], acr_template[2])
        torso_r = frame_from_axes(mid_acr - lumbar, l_acr - r_acr) @ rot_y(-delta)
        scales["torso"] = float(np.linalg.norm(mid_acr - lumbar) / np.linalg.norm(acr_template))
    else:
        torso_r, scales["torso"] = pelvis_r, 1.0
    frames["torso"] = (lumbar, torso_r)
    s_torso = scales["torso"]
    neck_local = np.array(template["head"].origin) * s_torso
    segments["head"].origin = _vec(neck_local)
    neck = lumbar + torso_r @ neck_local
    head_l, head_r = mid("head_left", "head_front_left"), mid("head_right", "head_front_right")
    top = optional("head_top")
    z_head = (top - neck) if top is not None else torso_r[:, 2]
    head_rot = frame_from_axes(
        z_head, (head_l - head_r) if head_l is not None and head_r is not None else torso_r[:, 1]
    )
    frames["head"] = (neck, head_rot)
    scales["head"] = s_torso
    lengths["torso"] = float(np.linalg.norm(neck - lumbar))
    for side, s in SIDES:
        L = side.upper()
        acr = optional(f"{side}_acromion")
        sho_t = np.array(template[f"{side}_upper_arm"].origin)
        acr_t = np.array(t_torso[f"{L}SHO"])
        # shoulder centre: the template's offset from the acromion marker (or from the lumbar joint)
        sjc = acr + torso_r @ ((sho_t - acr_t) * s_torso) if acr is not None else lumbar + torso_r @ (sho_t * s_torso)
        segments[f"{side}_upper_arm"].origin = _vec(torso_r.T @ (sjc - lumbar))
        elat, emed = optional(f"{side}_elbow_lateral"), optional(f"{side}_elbow_medial")
        wjc = mid(f"{side}_wrist_radial", f"{side}_wrist_ulnar")
        if elat is None:
            frames[f"{side}_upper_arm"] = (sjc, torso_r)
            scales[f"{side}_upper_arm"] = scales[f"{side}_forearm"] = s_torso
            continue
        ejc = 0.5 * (elat + emed) if emed is not None else elat - s * 0.022 * H * torso_r[:, 1]
        arm_r = frame_from_axes(sjc - ejc, s * (elat - emed) if emed is not None else torso_r[:, 1])
        frames[f"{side}_upper_arm"] = (sjc, arm_r)
        lengths[f"{side}_upper_arm"] = float(np.linalg.norm(sjc - ejc))
        scales[f"{side}_upper_arm"] = lengths[f"{side}_upper_arm"] / geo.upper_arm
        segments[f"{side}_forearm"].origin = (0.0, 0.0, -lengths[f"{side}_upper_arm"])
        centres[f"{side}_shoulder"], centres[f"{side}_elbow"] = sjc, ejc
        if wjc is None:
            frames[f"{side}_forearm"] = (ejc, arm_r)
            scales[f"{side}_forearm"] = scales[f"{side}_upper_arm"]
            continue
        d = arm_r.T @ (ejc - wjc)
        frames[f"{side}_forearm"] = (ejc, arm_r @ rot_y(math.atan2(d[0], d[2])))
        lengths[f"{side}_forearm"] = float(np.linalg.norm(ejc - wjc))
        scales[f"{side}_forearm"] = lengths[f"{side}_forearm"] / geo.forearm
        centres[f"{side}_wrist"] = wjc
    # --- inertial parameters, visuals and IMUs follow each segment's length
    for seg_name, seg in segments.items():
        k = scales.get(seg_name, 1.0)
        seg.com = _vec(np.array(seg.com) * k)
        seg.inertia = _vec(np.array(seg.inertia) * k * k)
        shape, centre, size = seg.visual
        seg.visual = (shape, _vec(np.array(centre) * k), _vec(np.array(size) * k))
        if seg.imu is not None:
            position, normal, along = seg.imu
            seg.imu = (_vec(np.array(position) * k), normal, along)
    # --- dropped segments: their mass, CoM and inertia join the nearest kept ancestor (neutral pose)
    kept = [segments[n] for n in fb.SEGMENTS if n in mapping.segments]
    for seg_name in fb.SEGMENTS:
        if seg_name in mapping.segments:
            continue
        seg, offset, parent = segments[seg_name], np.array(segments[seg_name].origin), segments[seg_name].parent
        while parent not in mapping.segments:
            assert parent is not None  # the root (pelvis) is always kept
            offset = offset + np.array(segments[parent].origin)
            parent = segments[parent].parent
        _lump(segments[parent], seg, offset)
    # --- markers from the static pose
    placed, unplaced = {}, []
    for label, seg_name in mapping.markers.items():
        if label in mapping.untracked:
            continue
        if label not in static:
            unplaced.append(label)
            continue
        origin, rotation = frames[seg_name]
        placed[label] = {"segment": seg_name, "position_m": [float(v) for v in rotation.T @ (static[label] - origin)]}

    def write(markers: dict[str, dict[str, Any]]) -> Path:
        return _write_model(
            out_dir, name, kept, geo, mass_kg, markers, mapping, H, lengths, centres, pelvis_dims, hip_method
        )

    model_file = write(placed)
    if reference_pose is not None:
        placed = place_in_reference_pose(model_file, static, placed, reference_pose)
        model_file = write(placed)
    rms = _static_fit_mm(model_file, static)
    report = Path(out_dir) / "scaling.yaml"
    doc = yaml.safe_load(report.read_text(encoding="utf-8"))
    doc["static_ik_rms_mm"] = rms
    report.write_text(yaml.safe_dump(doc, sort_keys=False), encoding="utf-8")
    return ScaledModel(
        model_file=model_file,
        lengths_m=lengths,
        joint_centres_m={k: [float(x) for x in v] for k, v in centres.items()},
        height_m=H,
        mass_kg=mass_kg,
        hip_regression=hip_method,
        static_rms_mm=rms,
        placed=sorted(placed),
        unplaced=sorted(unplaced),
    )


def place_in_reference_pose(
    model_file: Path,
    static: dict[str, np.ndarray],
    placed: dict[str, dict[str, Any]],
    reference_pose: Mapping[str, float],
) -> dict[str, dict[str, Any]]:
    """Marker placements when the static trial's posture is known (an N-pose calibration, or
    OpenSim's marker placement with the coordinates locked): every joint coordinate is fixed
    at ``reference_pose`` (others 0), the root pose is the least-squares fit of the
    landmark-placed markers ``placed`` of ``model_file`` to the static positions, and each
    marker is placed at its static position in its segment frame of that pose,
    ``p = A_iᵀ (ȳ − r_i)``. Landmark placement errors then bend no segment frame: the joint
    angles are zero (the reference) in the static pose, as the subject's were."""
    import pinocchio as pin

    from biomech_ekf.estimation.initialisation import levenberg_marquardt, solve_ik
    from biomech_ekf.model.body_model import GROUP_JOINT, BodyModel
    from biomech_ekf.observation.measurement_model import MeasurementModel

    model = BodyModel.load(model_file)
    joints = np.array([g == GROUP_JOINT for g in model.coordinate_groups])
    unknown = sorted(k for k in reference_pose if k not in model.coordinate_names)
    if unknown or any(not joints[model.coordinate_index(k)] for k in reference_pose if k not in unknown):
        raise LabFileError(
            f"reference pose: {unknown or sorted(reference_pose)} are not joint coordinates of the scaled model; "
            f"use joint names such as {', '.join(model.coordinate_names[i] for i in np.flatnonzero(joints)[:3])}."
        )
    mm = MeasurementModel(model)
    indices = np.array([i for i, m in enumerate(model.markers) if m.label in static and m.position_m is not None])
    positions = np.array([static[model.markers[i].label] for i in indices])
    z = solve_ik(model, mm, indices, positions).z
    z[joints] = 0.0
    for coordinate, value in reference_pose.items():
        z[model.coordinate_index(coordinate)] = float(value)
    z, _ = levenberg_marquardt(mm, mm.placed_row[indices], positions, z, ~joints, 100)
    data = model.create_data()
    pin.framesForwardKinematics(model.pin_model, data, model.q_from_z(z))
    out = {}
    for label, entry in placed.items():
        pose = data.oMf[model.segments[entry["segment"]]]
        local = pose.rotation.T @ (static[label] - pose.translation)
        out[label] = {"segment": entry["segment"], "position_m": [float(v) for v in local]}
    return out


def _lump(target: Any, part: Any, offset: np.ndarray) -> None:
    """Add segment ``part`` (its frame at ``offset`` in ``target``'s, same axes) to ``target``:
    mass, CoM, and the inertia about the new CoM (diagonal: principal axes kept, parallel axes)."""
    m1, m2 = target.mass, part.mass
    c1, c2 = np.array(target.com), offset + np.array(part.com)
    com = (m1 * c1 + m2 * c2) / (m1 + m2)
    inertia = np.zeros(3)
    for m, c, i in ((m1, c1, np.array(target.inertia)), (m2, c2, np.array(part.inertia))):
        d = c - com
        inertia += i + m * (np.dot(d, d) - d * d)
    target.mass, target.com, target.inertia = m1 + m2, _vec(com), _vec(inertia)


def _vec(v: np.ndarray) -> tuple[float, float, float]:
    return (float(v[0]), float(v[1]), float(v[2]))


def _write_model(
    out_dir: str | Path,
    name: str,
    segments: list[Any],
    geo: fb.Geometry,
    mass_kg: float,
    markers: dict[str, dict[str, Any]],
    mapping: MarkerMap,
    height_m: float,
    lengths: dict[str, float],
    centres: dict[str, np.ndarray],
    pelvis_dims: dict[str, float],
    hip_method: str,
) -> Path:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    urdf = fb._urdf(name, segments, geo, mass_kg)
    (out / f"{name}.urdf").write_text(urdf, encoding="utf-8")
    imus = fb.imu_entries(segments)
    (out / "markers.yaml").write_text(yaml.safe_dump({"markers": markers}, sort_keys=False), encoding="utf-8")
    (out / "imus.yaml").write_text(yaml.safe_dump({"imus": imus}, sort_keys=False), encoding="utf-8")
    model_file = out / f"{name}.yaml"
    model_file.write_text(
        f"# Scaled by biomech-ekf scale from a static trial (marker map {mapping.name}); regenerate rather than edit.\n"
        + yaml.safe_dump(
            {"name": name, "urdf": f"{name}.urdf", "markers": "markers.yaml", "imus": "imus.yaml"}
            | ({"untracked_markers": sorted(mapping.untracked)} if mapping.untracked else {}),
            sort_keys=False,
        ),
        encoding="utf-8",
    )
    report = {
        "marker_map": mapping.source or mapping.name,
        "hip_regression": hip_method,
        "mass_kg": float(mass_kg),
        "height_m": float(height_m),
        **{k: float(v) for k, v in pelvis_dims.items()},
        "segment_lengths_m": {k: float(v) for k, v in lengths.items()},
        "joint_centres_static_m": {k: [float(x) for x in v] for k, v in centres.items()},
    }
    (out / "scaling.yaml").write_text(yaml.safe_dump(report, sort_keys=False), encoding="utf-8")
    return model_file


def _static_fit_mm(model_file: Path, static: dict[str, np.ndarray]) -> float:
    """RMS marker residual (mm, per coordinate) of IK on the mean static pose with the new model."""
    from biomech_ekf.estimation.initialisation import solve_ik
    from biomech_ekf.model.body_model import BodyModel
    from biomech_ekf.observation.measurement_model import MeasurementModel

    model = BodyModel.load(model_file)
    mm = MeasurementModel(model)
    indices = np.array([i for i, m in enumerate(model.markers) if m.position_m is not None and m.label in static])
    positions = np.array([static[model.markers[i].label] for i in indices])
    return 1000.0 * solve_ik(model, mm, indices, positions).rms_residual_m
