"""Rotation helpers shared by calibration, the benchmarks and the tests: quaternions (x, y, z, w)
to and from rotation matrices, angles, rigid fits, the skew matrix (ROS-free, numpy + Pinocchio)."""

from __future__ import annotations

import math

import numpy as np
import pinocchio as pin


def quaternion_xyzw(rotation: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w), w >= 0, of a rotation matrix."""
    q = pin.Quaternion(np.asarray(rotation, dtype=float))
    q.normalize()
    xyzw = np.array([q.x, q.y, q.z, q.w])
    return -xyzw if xyzw[3] < 0 else xyzw


def rotation_from_xyzw(xyzw: np.ndarray) -> np.ndarray:
    """Rotation matrix of a quaternion (x, y, z, w), normalised first."""
    x, y, z, w = np.asarray(xyzw, dtype=float) / np.linalg.norm(xyzw)
    return pin.Quaternion(w, x, y, z).toRotationMatrix()


def mean_quaternion(quats_xyzw: np.ndarray) -> np.ndarray | None:
    """Sign-aligned mean of unit quaternions (rows, x y z w; NaN rows ignored); None if none."""
    q = np.asarray(quats_xyzw, dtype=float)
    q = q[np.all(np.isfinite(q), axis=1)]
    if not len(q):
        return None
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    q = np.where((q @ q[0])[:, None] < 0.0, -q, q)
    mean = q.mean(axis=0)
    return mean / np.linalg.norm(mean)


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking direction ``a`` onto direction ``b``."""
    a = np.asarray(a, dtype=float) / np.linalg.norm(a)
    b = np.asarray(b, dtype=float) / np.linalg.norm(b)
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(a @ b)
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        perpendicular = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        return pin.exp3(np.pi * perpendicular / np.linalg.norm(perpendicular))
    return pin.exp3(axis / s * math.atan2(s, c))


def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between two vectors (degrees)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return float(np.degrees(math.atan2(np.linalg.norm(np.cross(a, b)), float(a @ b))))


def rotation_angle_deg(R: np.ndarray) -> float:
    """Angle of a rotation matrix (degrees)."""
    return float(np.degrees(np.linalg.norm(pin.log3(np.asarray(R, dtype=float)))))


def fit_rigid(local: np.ndarray, measured: np.ndarray) -> tuple[np.ndarray, np.ndarray, float | np.ndarray]:
    """Kabsch/Horn: rotation R and translation t minimising Σ |R pₖ + t − yₖ|² ; and the RMS
    residual (m). ``measured`` (k, 3), or (F, k, 3) for F frames at once: then R (F, 3, 3), t (F, 3)
    and the residuals (F,)."""
    local = np.asarray(local, dtype=float)
    measured = np.asarray(measured, dtype=float)
    cl, cm = local.mean(axis=0), measured.mean(axis=-2)
    H = (local - cl).T @ (measured - cm[..., None, :])
    U, _, Vt = np.linalg.svd(H)
    V, Ut = np.swapaxes(Vt, -1, -2), np.swapaxes(U, -1, -2)
    d = np.sign(np.linalg.det(V @ Ut))
    d = np.where(d == 0.0, 1.0, d)
    R = (V * np.stack([np.ones_like(d), np.ones_like(d), d], axis=-1)[..., None, :]) @ Ut
    t = cm - R @ cl
    residual = measured - (local @ np.swapaxes(R, -1, -2) + t[..., None, :])
    rms = np.sqrt(np.mean(np.sum(residual**2, axis=-1), axis=-1))
    return R, t, float(rms) if rms.ndim == 0 else rms


def rigid_fit_rotation_std(points: np.ndarray, mean_std_m: float) -> float:
    """The largest standard deviation (rad, over the three axes) of the rotation :func:`fit_rigid`
    finds from ``points`` (k, 3) whose coordinates each carry independent noise of std ``mean_std_m``.

    Linearised: a turn δθ moves point k by ``δθ × c_k`` (c: the points about their centroid, which the
    translation absorbs), so the least-squares δθ has covariance ``σ² (Σ_k [c_k]×ᵀ [c_k]×)⁻¹``, with
    ``Σ_k [c_k]×ᵀ [c_k]× = Σ_k (|c_k|² I − c_k c_kᵀ)``. Of a mean over N frames, σ = the markers'
    noise / √N: a lower bound where that noise is correlated over frames."""
    centred = np.asarray(points, dtype=float) - np.mean(points, axis=0)
    return float(mean_std_m * np.sqrt(np.max(np.linalg.eigvalsh(np.linalg.inv(rotation_information(centred))))))


def rotation_information(centred: np.ndarray) -> np.ndarray:
    """``J = Σ_k (|c_k|² I − c_k c_kᵀ)`` of points ``centred`` (..., k, 3) about their centroid: a rigid
    fit's orientation covariance is ``σ² J⁻¹`` (rows of zeros, padding, add nothing)."""
    return np.einsum("...mi,...mi->...", centred, centred)[..., None, None] * np.eye(3) - np.einsum(
        "...mi,...mj->...ij", centred, centred
    )


def skew(vectors: np.ndarray) -> np.ndarray:
    """[v]× for each row of a (k, 3) array: (k, 3, 3), so that [v]× u = v × u.

    ``[v]× = Σ_k v_k [e_k]×``: one product with the three generators flattened (exact: each entry
    is one ±v_k), a fraction of the cost of filling the six entries one by one."""
    return (vectors @ _SKEW_GENERATORS).reshape(-1, 3, 3)


#: Row k: [e_k]× flattened (the generators of so(3)).
_SKEW_GENERATORS = np.array([np.cross(axis, np.eye(3)).T.ravel() for axis in np.eye(3)])


def rotation_exp(rotation_vectors: np.ndarray) -> np.ndarray:
    """exp([v]×) of each row of a (k, 3) array (Rodrigues): (k, 3, 3)."""
    angle = np.linalg.norm(rotation_vectors, axis=1)
    small = angle < 1e-12
    k = skew(rotation_vectors / np.where(small, 1.0, angle)[:, None])  # [axis]×
    sin, one_minus_cos = np.sin(angle)[:, None, None], (1.0 - np.cos(angle))[:, None, None]
    return np.eye(3) + sin * k + one_minus_cos * (k @ k)


def rotation_log(rotations: np.ndarray) -> np.ndarray:
    """The rotation vector (k, 3) of each rotation of a (k, 3, 3) array: its axis times its angle,
    from the skew part ``(R − Rᵀ)/2 = sin θ [a]×``; exact below θ = π − 10⁻⁶ (at π the axis is
    not in the skew part: callers keep to smaller turns)."""
    angle = rotation_angle(rotations)
    vee = 0.5 * np.stack(
        [
            rotations[:, 2, 1] - rotations[:, 1, 2],
            rotations[:, 0, 2] - rotations[:, 2, 0],
            rotations[:, 1, 0] - rotations[:, 0, 1],
        ],
        axis=1,
    )
    sine = np.sin(angle)
    factor = np.where(angle < 1e-8, 1.0, angle / np.where(sine > 1e-12, sine, 1.0))
    return vee * factor[:, None]


def rotation_angle(rotations: np.ndarray) -> np.ndarray:
    """The angle (rad, in [0, π]) of each rotation of a (k, 3, 3) array."""
    cosine = (np.trace(rotations, axis1=1, axis2=2) - 1.0) / 2.0
    return np.arccos(np.clip(cosine, -1.0, 1.0))
