"""Least-squares inverse kinematics on markers (Levenberg–Marquardt), for initialisation.

Minimises ``Σ_m ||h_m(z) − y_m||²`` over z. The root is solved first on the root segment's
markers from four headings about the first root rotation axis (so a subject facing any way is
found), then every coordinate from the best of those.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from biomech_ekf.model.body_model import GROUP_ROOT_ROTATION, GROUP_ROOT_TRANSLATION, BodyModel
from biomech_ekf.observation.measurement_model import MeasurementModel


@dataclass(frozen=True)
class IkResult:
    """Solution, RMS marker residual (m) and whether every coordinate was observable."""

    z: np.ndarray
    rms_residual_m: float
    unobservable: tuple[str, ...]


def levenberg_marquardt(
    mm: MeasurementModel,
    rows: np.ndarray,
    measured: np.ndarray,
    z: np.ndarray,
    active: np.ndarray,
    iterations: int,
) -> tuple[np.ndarray, float]:
    """LM over the ``active`` coordinates; returns z and the final cost (sum of squares, m²)."""
    n = z.size

    def residual_and_jacobian(z_: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mm.update_geometry(z_)
        r = (mm.marker_positions()[rows] - measured).ravel()
        J = mm.marker_jacobian()[rows].reshape(-1, n)[:, active]
        return r, J

    r, J = residual_and_jacobian(z)
    cost = float(r @ r)
    damping = 1e-3
    for _ in range(iterations):
        JtJ = J.T @ J
        g = J.T @ r
        step = np.linalg.solve(JtJ + damping * (np.diag(np.diag(JtJ)) + 1e-9 * np.eye(JtJ.shape[0])), -g)
        candidate = z.copy()
        candidate[active] += step
        r_new, J_new = residual_and_jacobian(candidate)
        cost_new = float(r_new @ r_new)
        if cost_new < cost:
            converged = cost - cost_new < 1e-12 * max(cost, 1e-12) or np.abs(step).max() < 1e-10
            z, r, J, cost = candidate, r_new, J_new, cost_new
            damping = max(damping / 3.0, 1e-9)
            if converged:
                break
        else:
            damping *= 4.0
            if damping > 1e8:
                break
    return z, cost


def unobservable_coordinates(mm: MeasurementModel, rows: np.ndarray, z: np.ndarray) -> tuple[str, ...]:
    """Coordinates the visible markers cannot determine at pose z (rank-deficient Jacobian)."""
    n = z.size
    mm.update_geometry(z)
    J = mm.marker_jacobian()[rows].reshape(-1, n)
    scale = np.linalg.norm(J, axis=0)
    scale[scale == 0.0] = 1.0
    _, singular, vt = np.linalg.svd(J / scale, full_matrices=True)
    rank = int(np.sum(singular > 1e-6 * max(singular.max(initial=0.0), 1e-300)))
    if rank == n:
        return ()
    null_space = vt[rank:]
    weight = np.sum(null_space * null_space, axis=0)
    names = mm.model.coordinate_names
    return tuple(names[i] for i in np.flatnonzero(weight > 1e-3))


def solve_ik(
    model: BodyModel,
    mm: MeasurementModel,
    marker_indices: np.ndarray,
    positions_m: np.ndarray,
    z_start: np.ndarray | None = None,
    iterations: int = 100,
) -> IkResult:
    """Pose z that best fits the given markers (indices into ``model.markers``, all placed)."""
    rows = mm.placed_row[marker_indices]
    n = model.n
    groups = np.array(model.coordinate_groups)
    root = (groups == GROUP_ROOT_TRANSLATION) | (groups == GROUP_ROOT_ROTATION)
    if z_start is None:
        z_start = model.neutral_z()
        unobservable = unobservable_coordinates(mm, rows, z_start)
        best = _best_root_start(model, mm, marker_indices, positions_m, z_start, root)
    else:
        best = np.array(z_start, dtype=float)
        unobservable = ()
    z, cost = levenberg_marquardt(mm, rows, positions_m, best, np.ones(n, dtype=bool), iterations)
    z = canonical_root_angles(model, z)
    if not unobservable:
        unobservable = unobservable_coordinates(mm, rows, z)
    return IkResult(z=z, rms_residual_m=float(np.sqrt(cost / max(rows.size, 1))), unobservable=unobservable)


def _best_root_start(
    model: BodyModel,
    mm: MeasurementModel,
    marker_indices: np.ndarray,
    positions_m: np.ndarray,
    z: np.ndarray,
    root: np.ndarray,
) -> np.ndarray:
    """Root-only fits from four headings; the lowest-cost start, its root angles in (−π, π]."""
    rows = mm.placed_row[marker_indices]
    rotations = np.flatnonzero(np.array(model.coordinate_groups) == GROUP_ROOT_ROTATION)
    translations = np.flatnonzero(np.array(model.coordinate_groups) == GROUP_ROOT_TRANSLATION)
    root_segment = _root_segment(model)
    on_root = np.array([model.markers[i].segment == root_segment for i in marker_indices])
    use = on_root if on_root.sum() >= 3 else np.ones(len(marker_indices), dtype=bool)
    best_z, best_cost = z, np.inf
    for heading in (0.0, 0.5 * np.pi, np.pi, 1.5 * np.pi):
        start = z.copy()
        if rotations.size:
            start[rotations[0]] = heading
        mm.update_geometry(start)
        offset = positions_m[use].mean(axis=0) - mm.marker_positions()[rows[use]].mean(axis=0)
        start[translations] += offset[: translations.size] if translations.size == 3 else 0.0
        candidate, cost = levenberg_marquardt(mm, rows[use], positions_m[use], start, root, 30)
        # Two headings can converge to one orientation a turn apart, at costs equal but for
        # rounding: on the principal turn, which of them wins does not matter.
        candidate[rotations] = _wrap(candidate[rotations])
        if cost < best_cost:
            best_z, best_cost = candidate, cost
    return best_z


def _root_segment(model: BodyModel) -> str:
    """The first massive link below the root chain (e.g. the pelvis)."""
    pm = model.pin_model
    return min(model.segments, key=lambda name: pm.frames[model.segments[name]].parentJoint)


def _wrap(angle: np.ndarray | float) -> np.ndarray | float:
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


def canonical_root_angles(model: BodyModel, z: np.ndarray) -> np.ndarray:
    """The root's Euler angles on the branch with the middle angle in [−90°, 90°].

    Three root rotations about mutually orthogonal axes (a Tait–Bryan sequence) give the same
    orientation at (α, β, γ) and (α + π, π − β, γ + π); IK may land on either. The branch with
    |β| ≤ 90° is the convention, and the one ground truth and users expect.
    """
    rotations = np.flatnonzero(np.array(model.coordinate_groups) == GROUP_ROOT_ROTATION)
    if rotations.size != 3:
        return z
    middle = float(_wrap(z[rotations[1]]))
    if abs(middle) <= 0.5 * np.pi:
        return z
    twin = z.copy()
    twin[rotations[0]] = _wrap(z[rotations[0]] + np.pi)
    twin[rotations[1]] = _wrap(np.pi - middle)
    twin[rotations[2]] = _wrap(z[rotations[2]] + np.pi)
    if not np.allclose(_root_rotation(model, twin), _root_rotation(model, z), atol=1e-9):
        return z  # not a Tait–Bryan sequence: keep what IK found
    inside = (twin >= model.lower_limits) & (twin <= model.upper_limits)
    return twin if inside[rotations].all() else z


def _root_rotation(model: BodyModel, z: np.ndarray) -> np.ndarray:
    """World rotation of the frame after the root chain's last rotation joint."""
    pm = model.pin_model
    data = model.create_data()
    pin.forwardKinematics(pm, data, model.q_from_z(z))
    joint = max(j for j in range(1, pm.njoints) if model.coordinate_groups[pm.joints[j].idx_v] == GROUP_ROOT_ROTATION)
    return data.oMi[joint].rotation.copy()
