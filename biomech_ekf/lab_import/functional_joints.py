"""Functional hip joint centres from a movement trial (SCoRE), for ``biomech-ekf scale``.

A hip centre is the one point fixed in both the pelvis and the thigh. Each segment's markers
give its pose in every frame of a movement trial (a star arc, circumduction: the hip moved in
several planes), as the rigid motion from the static trial's mean positions, Söderkvist & Wedin
(1993), "Determining the movements of the skeleton using well-configured markers", J Biomech
26(12):1473-1477 (the SVD fit, :func:`~biomech_ekf.geometry.fit_rigid`, every frame at once).
The symmetrical centre of rotation estimation (SCoRE), Ehrig, Taylor, Duda & Heller (2006), "A
survey of formal methods for determining the centre of rotation of ball joints", J Biomech
39(15):2798-2809, then solves

    min over c_p, c_t of  Σ_f ‖R_p,f c_p + t_p,f − (R_t,f c_t + t_t,f)‖²

for the centre in each segment's frame (here: the static trial's lab frame, so both are the
static-pose hip centre; their mid-point is returned). It is only as good as the motion and the
clusters:

* a hip moved about one axis only (walking: mostly flexion) leaves the centre undetermined along
  that axis, and noise on the cluster poses biases the least-squares fit along it (errors in
  variables: simulated gait, 2–3° RMS about the second axis, exact markers but 1 mm noise:
  9–17 mm lateral; every joint moving, 9–16°: below 1 mm). A trial whose thigh turns relative to
  the pelvis by less than ``MIN_SECOND_SPREAD_DEG`` (RMS) about its second principal axis is
  refused with a line saying what to record instead;
* skin markers move on the bone (soft tissue), and three markers on a thigh turn with them: a
  rigid fit's residual above ``MAX_RESIDUAL_MM`` (RMS over the frames of the two centre estimates'
  distance) is refused. (Simulated: a 16 mm RMS thigh artefact linear in the joint angles, 3 thigh
  markers, gave residuals of 15 and 44 mm and errors of 10 and 105 mm; the regression 10-15 mm.)
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from biomech_ekf.geometry import fit_rigid
from biomech_ekf.lab_import.records import LabFileError

#: Fewest frames (with every marker of both clusters seen) a functional centre is fitted on.
MIN_FRAMES = 30
#: Least RMS rotation (deg) of the thigh relative to the pelvis about its second principal axis.
MIN_SECOND_SPREAD_DEG = 6.0
#: Largest RMS distance (mm) between the centre as fixed in the pelvis and as fixed in the thigh.
MAX_RESIDUAL_MM = 12.0


@dataclass(frozen=True)
class FunctionalCentre:
    """One fitted joint centre (static-trial lab frame, m) and how well the trial determined it."""

    centre_m: np.ndarray
    residual_rms_mm: float  # RMS of |R_p c_p + t_p − (R_t c_t + t_t)| over the frames
    frames: int
    spread_deg: np.ndarray  # RMS rotation of the distal segment relative to the proximal, per principal axis

    def summary(self) -> str:
        spread = "/".join(f"{v:.0f}" for v in self.spread_deg)
        return (
            f"SCoRE over {self.frames} frames, motion {spread}° RMS about its principal axes, "
            f"residual {self.residual_rms_mm:.1f} mm RMS"
        )


def score_centre(
    rotation_p: np.ndarray, translation_p: np.ndarray, rotation_d: np.ndarray, translation_d: np.ndarray
) -> FunctionalCentre:
    """The SCoRE fit of two segments' poses (F frames each; module docstring)."""
    frames = rotation_p.shape[0]
    design = np.concatenate([rotation_p, -rotation_d], axis=2).reshape(3 * frames, 6)
    target = (translation_d - translation_p).reshape(3 * frames)
    solution, *_ = np.linalg.lstsq(design, target, rcond=None)
    residual = (design @ solution - target).reshape(frames, 3)
    relative = np.einsum("fji,fjk->fik", rotation_p, rotation_d)  # distal in proximal
    turns = Rotation.from_matrix(np.einsum("ji,fjk->fik", relative.mean(axis=0), relative)).as_rotvec()
    spread = np.sqrt(np.clip(np.linalg.eigvalsh(np.cov(turns.T)), 0.0, None))[::-1]
    return FunctionalCentre(
        centre_m=0.5 * (solution[:3] + solution[3:]),
        residual_rms_mm=1e3 * float(np.sqrt(np.mean(np.sum(residual**2, axis=1)))),
        frames=frames,
        spread_deg=np.degrees(spread),
    )


def functional_hip_centres(
    static_m: Mapping[str, np.ndarray],
    movement_labels: Sequence[str],
    movement_m: np.ndarray,
    segment_of: Mapping[str, str],
    max_residual_mm: float = MAX_RESIDUAL_MM,
) -> dict[str, FunctionalCentre]:
    """Both hip centres (side "l"/"r" → static-trial lab position) from a movement trial, each
    checked (:func:`check_fit`: LabFileError when the trial cannot place it).

    ``static_m``: the static trial's mean marker positions; ``movement_labels``/``movement_m``
    (F, L, 3, NaN = occluded): the movement trial; ``segment_of``: the marker map's label →
    segment. Pelvis and thigh clusters are the markers of each segment seen in both trials."""
    centres = {}
    for side in ("l", "r"):
        fit = fit_hip_centre(static_m, movement_labels, movement_m, segment_of, side)
        check_fit(fit, side, max_residual_mm)
        centres[side] = fit
    return centres


def fit_hip_centre(
    static_m: Mapping[str, np.ndarray],
    movement_labels: Sequence[str],
    movement_m: np.ndarray,
    segment_of: Mapping[str, str],
    side: str,
) -> FunctionalCentre:
    """One side's SCoRE fit (:func:`functional_hip_centres`), unchecked."""
    index = {label: i for i, label in enumerate(movement_labels)}

    def cluster(segment: str) -> list[str]:
        labels = [lab for lab, seg in segment_of.items() if seg == segment and lab in static_m and lab in index]
        if len(labels) < 3:
            raise LabFileError(
                f"functional hip centres: segment {segment} has {len(labels)} markers seen in both the static "
                "and the movement trial; a segment's pose needs 3."
            )
        return labels

    pelvis, thigh = cluster("pelvis"), cluster(f"{side}_thigh")
    labels = pelvis + thigh
    tracks = movement_m[:, [index[lab] for lab in labels]]
    seen = np.all(np.isfinite(tracks), axis=(1, 2))
    if int(seen.sum()) < MIN_FRAMES:
        raise LabFileError(
            f"functional hip centres: only {int(seen.sum())} frames of the movement trial show every pelvis and "
            f"{side}_thigh marker ({', '.join(labels)}); {MIN_FRAMES} are needed."
        )
    tracks = tracks[seen]
    reference = np.array([static_m[lab] for lab in labels])
    n_p = len(pelvis)
    rp, tp, _ = fit_rigid(reference[:n_p], tracks[:, :n_p])
    rt, tt, _ = fit_rigid(reference[n_p:], tracks[:, n_p:])
    return score_centre(rp, tp, rt, tt)


def check_fit(fit: FunctionalCentre, side: str, max_residual_mm: float = MAX_RESIDUAL_MM) -> None:
    """LabFileError when the motion (one axis) or the clusters (not rigid) cannot place the centre."""
    if not fit.spread_deg[1] >= MIN_SECOND_SPREAD_DEG:
        raise LabFileError(
            f"functional {side} hip centre: the movement trial turns the thigh about one axis only "
            f"({fit.summary()}; {MIN_SECOND_SPREAD_DEG:.0f}° needed about the second): move the hip in several "
            "planes (a star arc: flexion, abduction, circumduction), or leave --functional-hips out."
        )
    if not fit.residual_rms_mm <= max_residual_mm:
        raise LabFileError(
            f"functional {side} hip centre: the pelvis and thigh markers do not move as two rigid bodies "
            f"({fit.summary()}, more than {max_residual_mm:.0f} mm): soft tissue or a mislabelled marker; "
            "use rigid marker clusters, or leave --functional-hips out for the regression."
        )
