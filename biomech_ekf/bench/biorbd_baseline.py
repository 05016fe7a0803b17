"""biorbd's marker Kalman filter (``KalmanReconsMarkers``) on a ``.bioMod`` equivalent to our model.

The ``.bioMod`` text is generated from the Pinocchio model (:func:`biomod_text`):

* one biorbd segment per run of Pinocchio joints that biorbd can express as one segment: joints
  that follow each other with an identity placement, massless except the last, positive
  aligned axes (x, y or z), translations before rotations and no axis twice. The root chain
  (``tx ty tz rz rx ry``) becomes one segment with ``translations xyz`` and ``rotations zxy``;
  biorbd applies a segment's DOF as a chain (translations, then each rotation about the axis
  of the frame rotated so far), the same as the URDF chain.
* every other joint is a one-DOF segment of its own. biorbd's DOF are about the segment's
  own +x, +y or +z, so a joint about an unaligned axis ``a`` (the template's hips, ankles,
  elbows turn about −x, −y or −z) gets a segment frame rotated by ``C`` with ``C e_k = a``; the
  next segment's ``RT`` undoes it (``RT = C_parentᵀ · placement · C``), and mass, centre of
  mass, inertia and markers are expressed in the rotated frame. Such joints cannot share one
  biorbd segment (an Euler sequence about −y, −x, −z needs a rotation with det −1), so a 3-DOF
  hip with three negative axes is three chained segments, two of them massless. The
  kinematics are identical; :func:`check_biomod` asserts it on random poses.
* ``RT`` is the URDF joint placement (``rtinmatrix 1``: the 4×4 matrix), markers are in the
  segment frames (``technical 1``), mass / com / inertia from the Pinocchio inertias.

biorbd's generalised coordinates come in segment order, which is Pinocchio's joint (= z) order.
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pinocchio as pin

from biomech_ekf.dynamics.inverse_dynamics import InverseDynamics
from biomech_ekf.evaluation import TimeSeries
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.observation.measurement_model import MeasurementModel

_AXIS = {"X": 0, "Y": 1, "Z": 2}
_LETTER = "xyz"


class BiorbdUnavailable(RuntimeError):  # noqa: N818 - reads as a state, raised for "skip"
    """biorbd is missing, or the generated bioMod does not reproduce our model."""


def biorbd_module():
    """The biorbd module, or BiorbdUnavailable with the reason."""
    try:
        import biorbd
    except ImportError as exc:
        raise BiorbdUnavailable(f"biorbd is not installed ({exc}); pip install 'biomech_ekf[bench]'") from exc
    for name in ("Model", "KalmanParam", "KalmanReconsMarkers"):
        if not hasattr(biorbd, name):
            raise BiorbdUnavailable(f"the installed biorbd has no {name}")
    return biorbd


@dataclass
class _Dof:
    joint: int
    prismatic: bool
    axis: int  # 0, 1, 2 in the segment frame
    align: np.ndarray  # C: rotation of the biorbd segment frame w.r.t. the joint frame


def _joint_dof(pm: pin.Model, joint: int) -> _Dof:
    jm = pm.joints[joint]
    kind = jm.shortname()
    prismatic = "Prismatic" in kind or kind.startswith("JointModelP")
    if "Unaligned" in kind:
        axis = np.asarray(jm.extract().axis, dtype=float)
        axis = axis / np.linalg.norm(axis)
        k = int(np.argmax(np.abs(axis)))
        unit = np.eye(3)[k]
        if np.allclose(axis, unit):
            align = np.eye(3)
        elif np.allclose(axis, -unit):  # half turn about the next axis: e_k → −e_k
            align = pin.AngleAxis(np.pi, np.eye(3)[(k + 1) % 3]).toRotationMatrix()
        else:
            align = pin.Quaternion.FromTwoVectors(unit, axis).toRotationMatrix()
        return _Dof(joint, prismatic, k, align)
    return _Dof(joint, prismatic, _AXIS[kind[-1]], np.eye(3))


def _segments(model: BodyModel) -> list[list[_Dof]]:
    """Runs of Pinocchio joints, each one biorbd segment (see the module docstring)."""
    pm = model.pin_model
    children: dict[int, list[int]] = {}
    for j in range(1, pm.njoints):
        children.setdefault(int(pm.parents[j]), []).append(j)
    frame_joints = {int(pm.frames[f].parentJoint) for f in model.segments.values()}
    segments: list[list[_Dof]] = []
    used: set[int] = set()
    for j in range(1, pm.njoints):
        if j in used:
            continue
        run = [_joint_dof(pm, j)]
        used.add(j)
        while np.allclose(run[-1].align, np.eye(3)):
            last = run[-1].joint
            kids = children.get(last, [])
            if len(kids) != 1 or pm.inertias[last].mass > 0.0 or last in frame_joints:
                break
            child = kids[0]
            placement = pm.jointPlacements[child]
            if not (np.allclose(placement.rotation, np.eye(3)) and np.allclose(placement.translation, 0.0)):
                break
            dof = _joint_dof(pm, child)
            if not np.allclose(dof.align, np.eye(3)):
                break
            if dof.prismatic and not all(d.prismatic for d in run):
                break
            if any(d.prismatic == dof.prismatic and d.axis == dof.axis for d in run):
                break
            run.append(dof)
            used.add(child)
        segments.append(run)
    return segments


def _matrix(rows: np.ndarray, indent: str) -> str:
    return "\n".join(indent + " ".join(f"{v:.12g}" for v in row) for row in np.atleast_2d(rows))


def biomod_text(model: BodyModel) -> tuple[str, list[str]]:
    """The ``.bioMod`` text of ``model`` and its segment names (one per run of joints)."""
    pm = model.pin_model
    segments = _segments(model)
    segment_of_joint: dict[int, int] = {}
    for s, run in enumerate(segments):
        for dof in run:
            segment_of_joint[dof.joint] = s
    link_of_joint = {int(pm.frames[f].parentJoint): name for name, f in model.segments.items()}
    names = []
    for run in segments:
        last = run[-1].joint
        names.append(link_of_joint.get(last, pm.names[last]))
    lines = ["version 4", "", f"// generated by biomech_ekf.bench.biorbd_baseline from model '{model.name}'", ""]
    markers_by_joint: dict[int, list] = {}
    for marker in model.placed_markers():
        frame = pm.frames[model.segments[marker.segment]]
        markers_by_joint.setdefault(int(frame.parentJoint), []).append(
            (marker.label, frame.placement.act(np.asarray(marker.position_m, dtype=float)))
        )
    for s, run in enumerate(segments):
        first, last = run[0].joint, run[-1].joint
        parent_joint = int(pm.parents[first])
        parent_align = segments[segment_of_joint[parent_joint]][-1].align if parent_joint > 0 else np.eye(3)
        align = run[-1].align
        placement = pm.jointPlacements[first]
        rt = np.eye(4)
        rt[:3, :3] = parent_align.T @ placement.rotation @ run[0].align
        rt[:3, 3] = parent_align.T @ placement.translation
        lines.append(f"segment {names[s]}")
        if parent_joint > 0:
            lines.append(f"    parent {names[segment_of_joint[parent_joint]]}")
        lines += ["    rtinmatrix 1", "    rt", _matrix(rt, "        ")]
        translations = "".join(_LETTER[d.axis] for d in run if d.prismatic)
        rotations = "".join(_LETTER[d.axis] for d in run if not d.prismatic)
        if translations:
            lines.append(f"    translations {translations}")
        if rotations:
            lines.append(f"    rotations {rotations}")
        inertia = pm.inertias[last]
        if inertia.mass > 0.0:
            lines.append(f"    mass {inertia.mass:.12g}")
            lines.append("    com " + " ".join(f"{v:.12g}" for v in align.T @ inertia.lever))
            lines += ["    inertia", _matrix(align.T @ inertia.inertia @ align, "        ")]
        lines += ["endsegment", ""]
        for label, point in markers_by_joint.get(last, []):
            local = align.T @ point
            lines += [
                f"    marker {label}",
                f"        parent {names[s]}",
                "        position " + " ".join(f"{v:.12g}" for v in local),
                "        technical 1",
                "    endmarker",
            ]
        lines.append("")
    return "\n".join(lines), names


@dataclass
class BiorbdModel:
    """A loaded biorbd model equivalent to ``model`` and the marker order mapping."""

    model: BodyModel
    biorbd_model: object
    path: Path
    marker_order: np.ndarray  # biorbd marker k is our marker marker_order[k] (index into model.markers)
    max_marker_error_m: float


def load_biorbd_model(
    model: BodyModel, directory: str | Path | None = None, poses: int = 5, seed: int = 0
) -> BiorbdModel:
    """Write the bioMod (into ``directory``, default a ``biomech_ekf_biomod`` folder of the temp
    dir), load it and check it (BiorbdUnavailable with the reason if not)."""
    biorbd = biorbd_module()
    directory = Path(directory) if directory else Path(tempfile.gettempdir()) / "biomech_ekf_biomod"
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f"{model.name}.bioMod"
    text, _ = biomod_text(model)
    path.write_text(text, encoding="utf-8")
    try:
        brd = biorbd.Model(str(path))
    except Exception as exc:  # biorbd raises RuntimeError from its parser
        raise BiorbdUnavailable(f"biorbd cannot load the generated {path}: {exc}") from exc
    if brd.nbQ() != model.n:
        raise BiorbdUnavailable(f"the bioMod has {brd.nbQ()} DOF, our model {model.n}")
    names = [n.to_string() for n in brd.markerNames()]
    order = np.array([model.marker_index[n] for n in names], dtype=int)
    error = check_biomod(model, brd, order, poses, seed)
    if not error < 1e-6:
        raise BiorbdUnavailable(f"the bioMod's markers differ from ours by up to {error:.3g} m (> 1e-6 m)")
    return BiorbdModel(model, brd, path, order, error)


def check_biomod(model: BodyModel, brd, order: np.ndarray, poses: int = 5, seed: int = 0) -> float:
    """Largest marker position difference (m) between biorbd and our model at random poses."""
    rng = np.random.default_rng(seed)
    mm = MeasurementModel(model)
    zeros = np.zeros(model.n)
    rows = mm.placed_row[order]
    worst = 0.0
    for _ in range(poses):
        z = rng.uniform(-1.0, 1.0, model.n)
        mm.update(z, zeros, zeros)
        ours = mm.marker_positions()[rows]
        theirs = np.array([m.to_array() for m in brd.markers(z)])
        worst = max(worst, float(np.abs(ours - theirs).max()))
    return worst


def biorbd_kalman(
    loaded: BiorbdModel,
    times_s: np.ndarray,
    markers_m: np.ndarray,
    frequency_hz: float,
    noise_factor: float | None = None,
    error_factor: float | None = None,
) -> tuple[TimeSeries, np.ndarray]:
    """Run ``KalmanReconsMarkers`` over (T, k, 3) markers in our model's marker order (NaN:
    occluded; biorbd takes occluded markers as zeros). Returns the estimates, torques by our
    RNEA, and the wall time of each ``reconstructFrame`` call (s)."""
    import time

    biorbd = biorbd_module()
    brd = loaded.biorbd_model
    if noise_factor is None and error_factor is None:
        params = biorbd.KalmanParam(frequency_hz)
    else:
        params = biorbd.KalmanParam(frequency_hz, noise_factor or 1e-10, error_factor or 1e-5)
    kalman = biorbd.KalmanReconsMarkers(brd, params)
    q = biorbd.GeneralizedCoordinates(brd)
    qd = biorbd.GeneralizedVelocity(brd)
    qdd = biorbd.GeneralizedAcceleration(brd)
    n = loaded.model.n
    out = np.zeros((len(times_s), 3, n))
    steps = np.zeros(len(times_s))
    ordered = np.nan_to_num(markers_m[:, loaded.marker_order, :], nan=0.0)
    for k in range(len(times_s)):
        flat = np.ascontiguousarray(ordered[k].reshape(-1))
        started = time.perf_counter()
        kalman.reconstructFrame(brd, flat, q, qd, qdd)
        steps[k] = time.perf_counter() - started
        out[k] = q.to_array(), qd.to_array(), qdd.to_array()
    dynamics = InverseDynamics(loaded.model)
    tau = np.array([dynamics.torques(out[k, 0], out[k, 1], out[k, 2]) for k in range(len(times_s))])
    series = TimeSeries(
        np.asarray(times_s, dtype=float), loaded.model.coordinate_names, out[:, 0], out[:, 1], out[:, 2], tau
    )
    return series, steps
