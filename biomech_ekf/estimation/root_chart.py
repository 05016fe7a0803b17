"""A moving chart for the root orientation: Euler angles relative to a reference rotation.

The root's three revolute joints (a Tait–Bryan chain, e.g. Z-Y-X) are singular at a middle
angle of ±90°: near it the Euler rates of a body turning at a few rad/s grow without bound, the
linearisation breaks down and the filter diverges (issue 8). Here the filter's root rotation
coordinates ``a`` are Euler angles *relative to a reference rotation* ``R_ref``::

    R_root = R_ref · E(a),      E(a) = exp(a₁ k₁) exp(a₂ k₂) exp(a₃ k₃)

``R_ref`` lives in the rotation of the first root-rotation joint's ``jointPlacements`` in a copy
of the Pinocchio model owned by the filter (the :class:`BodyModel` is not touched), so every
Pinocchio computation on that copy (markers, IMUs, their Jacobians, RNEA) is in the chart.

Re-centring (when the middle angle ``|a₂|`` exceeds ``threshold_rad``: the chain's conditioning
is ``|cos a₂|`` alone, so the first and third angles may turn freely): ``R_ref ← R_ref E(a)``, ``a ← 0``,
with the body-frame angular velocity ``ω = J(a) ȧ`` and acceleration ``α = J(a) ä + J̇(a, ȧ) ȧ``
unchanged (``J`` the chain's LOCAL angular Jacobian)::

    ȧ' = J(0)⁻¹ J(a) ȧ,      ä' = J(0)⁻¹ (α − J̇(0, ȧ') ȧ')

and the covariance mapped by the Jacobian ``G`` of this map over the nine root-rotation state
components (position, velocity and acceleration blocks; ``G`` has ``T = J(0)⁻¹ J(a)`` on its
diagonal blocks, plus the cross terms of ȧ', ä' with respect to a and ȧ): ``P ← G P Gᵀ``. This is
an error-state update on SO(3) in all but name: the middle chart angle stays within ±threshold,
where the chain is well-conditioned. The root translation
(three prismatic joints *before* the rotation chain, in the world frame) is unaffected.

Output (:meth:`RootChart.output`): the model's own convention, the Euler angles ``b`` with
``E(b) = R_ref E(a)``, middle angle in [−90°, 90°], first and third unwrapped continuously from the
previous published value. Their rates ``ḃ = J(b)⁻¹ ω`` are singular at ``b₂ = ±90°`` (gimbal lock
of the *output* convention only): where ``|cos b₂| < min_cos`` the rates are computed with
``|cos b₂|`` held at ``min_cos`` (finite, but not the true rates) and the output is counted in
``singular_outputs``. Generalised forces: ``τ_out = Tᵀ τ_chart`` with ``T = J(a)⁻¹ J(b)``
(``ȧ = T ḃ``), finite everywhere.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from biomech_ekf.model.body_model import GROUP_ROOT_ROTATION, GROUP_ROOT_TRANSLATION, BodyModel

if TYPE_CHECKING:
    from biomech_ekf.estimation.ekf import MotionEKF

_LOCAL = pin.ReferenceFrame.LOCAL
_TOLERANCE = 1e-9


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


@dataclass(frozen=True)
class ChartState:
    """What a snapshot needs of the chart: the reference rotation and the last published angles."""

    reference: np.ndarray  # R_ref (3×3)
    published: np.ndarray | None  # last published root angles (output convention), for unwrapping


@dataclass(frozen=True)
class OutputState:
    """The estimate in the model's documented convention (what JointState users get)."""

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    effort: np.ndarray
    position_std: np.ndarray
    singular: bool = False  # the output rates were computed with |cos b₂| held at min_cos


class RootChart:
    """The moving reference frame of the root's Euler chain (see the module docstring).

    Build with :meth:`build`, which returns None for a model whose root is not 3 prismatic + 3
    revolute joints (in that order, orthogonal axes through one point, massless helper links).
    """

    threshold_rad = math.radians(30.0)  # re-centre when the middle angle |a₂| exceeds this
    min_cos = 1e-3  # output rates: |cos b₂| held at least at this (b₂ within 0.06° of ±90°)

    def __init__(self, model: BodyModel, pin_model: pin.Model, joints: list[int], axes: np.ndarray) -> None:
        self.model = model
        self.pin_model = pin_model
        n = model.n
        self.indices = np.array([pin_model.joints[j].idx_v for j in joints], dtype=int)
        self.state_indices = np.concatenate([self.indices, n + self.indices, 2 * n + self.indices])
        self._joint = joints[0]
        base = pin_model.jointPlacements[self._joint]
        self._base_rotation = base.rotation.copy()
        self._base_translation = base.translation.copy()
        self.axes = axes  # (3, 3): k₁, k₂, k₃ as rows
        self._sign = float(np.dot(axes[0], np.cross(axes[1], axes[2])))  # ±1 for a Tait–Bryan chain
        self._K = np.array([_skew(k) for k in axes])
        self._K2 = self._K @ self._K
        self._eye, self._zero = np.eye(3), np.zeros(3)
        self._J0_inv = np.linalg.inv(self.jacobian(np.zeros(3)))
        lower, upper = model.lower_limits[self.indices], model.upper_limits[self.indices]
        self._out_lower, self._out_upper = lower, upper
        self.reference = np.eye(3)
        self.published: np.ndarray | None = None
        self.recentred = 0  # how many re-centrings
        self.singular_outputs = 0  # outputs whose rates were held at min_cos

    # ------------------------------------------------------------------ construction
    @staticmethod
    def model_copy(model: BodyModel) -> pin.Model:
        """A copy of the model's Pinocchio model for one filter (its chart moves a placement)."""
        return pin.Model(model.pin_model)

    @classmethod
    def build(cls, model: BodyModel, pin_model: pin.Model, threshold_deg: float = 30.0) -> RootChart | None:
        """The chart on ``pin_model`` (a copy owned by the filter), re-centred past ``threshold_deg``;
        None where it does not apply (``threshold_deg`` ≤ 0: plain Euler angles, as before)."""
        if pin_model is model.pin_model or not threshold_deg > 0.0:
            return None  # never move the reference frame of the shared model
        groups = np.array(model.coordinate_groups)
        translation = np.flatnonzero(groups == GROUP_ROOT_TRANSLATION)
        rotation = np.flatnonzero(groups == GROUP_ROOT_ROTATION)
        if translation.size != 3 or rotation.size != 3:
            return None
        joint_of_v = {pin_model.joints[j].idx_v: j for j in range(1, pin_model.njoints)}
        chain = [joint_of_v[int(v)] for v in np.concatenate([translation, rotation])]
        if chain != list(range(chain[0], chain[0] + 6)) or chain[0] != 1:
            return None
        for previous, joint in zip([0, *chain[:-1]], chain, strict=True):
            if pin_model.parents[joint] != previous:
                return None
        kinds = [model.coordinate_kinds[pin_model.joints[j].idx_v] for j in chain]
        if kinds[:3] != ["prismatic"] * 3 or any(k == "prismatic" for k in kinds[3:]):
            return None
        rotations = chain[3:]
        for joint in rotations[1:]:  # the axes meet in one point, the helper frames are aligned
            placement = pin_model.jointPlacements[joint]
            offset = max(np.abs(placement.translation).max(), np.abs(placement.rotation - np.eye(3)).max())
            if offset > _TOLERANCE:
                return None
        for joint in rotations[:2]:  # massless intermediate links, nothing else attached to them
            if pin_model.inertias[joint].mass > 0.0:
                return None
            if any(pin_model.parents[j] == joint for j in range(1, pin_model.njoints) if j not in chain):
                return None
        axes = []
        data = pin_model.createData()
        q = model.q_from_z(model.neutral_z())
        pin.computeJointJacobians(pin_model, data, q)
        for joint in rotations:
            column = pin.getJointJacobian(pin_model, data, joint, _LOCAL)[:, pin_model.joints[joint].idx_v]
            if np.abs(column[:3]).max() > _TOLERANCE:
                return None
            axes.append(column[3:] / np.linalg.norm(column[3:]))
        axes = np.array(axes)
        if np.abs(axes @ axes.T - np.eye(3)).max() > 1e-6:
            return None  # not three orthogonal axes (Tait–Bryan)
        chart = cls(model, pin_model, rotations, axes)
        chart.threshold_rad = math.radians(threshold_deg)
        return chart

    # ------------------------------------------------------------------ reference
    def set_reference(self, rotation: np.ndarray) -> None:
        """R_ref, written into the first rotation joint's placement of the filter's model copy."""
        self.reference = np.array(rotation, dtype=float)
        self._identity = bool(np.array_equal(self.reference, np.eye(3)))  # output() is the state itself
        placement = pin.SE3(self._base_rotation @ self.reference, self._base_translation)
        self.pin_model.jointPlacements[self._joint] = placement

    def reset(self, published: np.ndarray | None = None) -> None:
        """R_ref = identity (initialisation: z then is in the model's own convention)."""
        self.set_reference(np.eye(3))
        self.published = None if published is None else np.array(published, dtype=float)

    def state(self) -> ChartState:
        published = None if self.published is None else self.published.copy()
        return ChartState(self.reference.copy(), published)

    def set_state(self, state: ChartState | None) -> None:
        if state is None:
            self.reset()
            return
        self.set_reference(state.reference)
        self.published = None if state.published is None else state.published.copy()

    # ------------------------------------------------------------------ chain kinematics (batched)
    def _rotations(self, a: np.ndarray) -> list[np.ndarray]:
        """exp(a_i k_i) for i = 1..3, each (B, 3, 3) for a (B, 3)."""
        s, c = np.sin(a), np.cos(a)
        eye = np.eye(3)
        return [eye + s[:, i, None, None] * self._K[i] + (1.0 - c[:, i, None, None]) * self._K2[i] for i in range(3)]

    def _rotation(self, i: int, angle: float) -> np.ndarray:
        """exp(angle k_i) (3, 3): the single-sample path (a handful of small numpy calls)."""
        return self._eye + math.sin(angle) * self._K[i] + (1.0 - math.cos(angle)) * self._K2[i]

    def rotation(self, a: np.ndarray) -> np.ndarray:
        """E(a): (3, 3) for a (3,), or (B, 3, 3) for a (B, 3)."""
        a = np.asarray(a, dtype=float)
        if a.ndim == 1:
            return self._rotation(0, a[0]) @ self._rotation(1, a[1]) @ self._rotation(2, a[2])
        R1, R2, R3 = self._rotations(a)
        return R1 @ R2 @ R3

    def _jacobians(self, a: np.ndarray, ad: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
        """J(a) and, if ȧ is given, J̇(a, ȧ), for one a (3,) (as :meth:`_jacobian_batch`)."""
        R2, R3 = self._rotation(1, a[1]), self._rotation(2, a[2])
        k1, k2, k3 = self.axes
        R2t_k1 = k1 @ R2  # R₂ᵀ k₁
        c1 = R2t_k1 @ R3  # R₃ᵀ R₂ᵀ k₁
        c2 = k2 @ R3  # R₃ᵀ k₂
        J = np.array([c1, c2, k3]).T
        if ad is None:
            return J, None
        K2, K3 = self._K[1], self._K[2]
        d2 = -float(ad[2]) * (K3 @ c2)
        d1 = -float(ad[2]) * (K3 @ c1) - float(ad[1]) * ((K2 @ R2t_k1) @ R3)
        return J, np.array([d1, d2, self._zero]).T

    def _jacobian_batch(self, a: np.ndarray, ad: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray | None]:
        """J(a) (B, 3, 3), body-frame ω = J ȧ; and J̇(a, ȧ) if ȧ is given."""
        _, R2, R3 = self._rotations(a)
        k1, k2, k3 = self.axes
        R2t_k1 = np.einsum("bji,j->bi", R2, k1)  # R₂ᵀ k₁
        c1 = np.einsum("bji,bj->bi", R3, R2t_k1)  # R₃ᵀ R₂ᵀ k₁
        c2 = np.einsum("bji,j->bi", R3, k2)  # R₃ᵀ k₂
        c3 = np.broadcast_to(k3, c1.shape)
        J = np.stack([c1, c2, c3], axis=2)
        if ad is None:
            return J, None
        # d(R₃ᵀ)/dt = −ȧ₃ [k₃]× R₃ᵀ,  d(R₂ᵀ)/dt = −ȧ₂ [k₂]× R₂ᵀ
        K2t, K3t = self._K[1].T, self._K[2].T  # v @ [k]×ᵀ = k × v for rows v
        d2 = -ad[:, 2, None] * (c2 @ K3t)
        d1 = -ad[:, 2, None] * (c1 @ K3t) - ad[:, 1, None] * np.einsum("bji,bj->bi", R3, R2t_k1 @ K2t)
        Jd = np.stack([d1, d2, np.zeros_like(d1)], axis=2)
        return J, Jd

    def jacobian(self, a: np.ndarray) -> np.ndarray:
        """J(a) (3, 3): body-frame angular velocity ω = J(a) ȧ of the chain's last frame."""
        return self._jacobians(np.asarray(a, dtype=float))[0]

    def jacobian_rate(self, a: np.ndarray, ad: np.ndarray) -> np.ndarray:
        """J̇(a, ȧ) (3, 3): α = J(a) ä + J̇(a, ȧ) ȧ."""
        return self._jacobians(np.asarray(a, dtype=float), np.asarray(ad, dtype=float))[1]  # type: ignore[return-value]

    def angles(self, R: np.ndarray, near: np.ndarray | None = None) -> np.ndarray:
        """Euler angles b of the chain with E(b) = R, middle angle in [−90°, 90°].

        At gimbal lock (cos b₂ ≈ 0) only b₁ ± b₃ is defined: b₁ is then taken from ``near``
        (or 0) and b₃ from the rest.
        """
        k1, k2, k3 = self.axes
        s = self._sign
        Rk3 = R @ k3
        cos2 = math.hypot(float(k3 @ Rk3), float(k2 @ Rk3))
        b2 = math.atan2(s * float(k1 @ Rk3), cos2)
        if cos2 > 1e-9:
            b1 = math.atan2(-s * float(k2 @ Rk3), float(k3 @ Rk3))
            k1R = k1 @ R
            return np.array([b1, b2, math.atan2(-s * float(k1R @ k2), float(k1R @ k1))])
        b1 = 0.0 if near is None else float(near[0])
        R3 = (self._rotation(0, b1) @ self._rotation(1, b2)).T @ R  # exp(b₃ k₃)
        R3k1 = R3 @ k1
        b3 = math.atan2(s * float(k2 @ R3k1), float(k1 @ R3k1))
        return np.array([b1, b2, b3])

    # ------------------------------------------------------------------ re-centring
    def _map(self, a0: np.ndarray, states: np.ndarray) -> np.ndarray:
        """The re-centring map, batched: (B, 9) chart states [a, ȧ, ä] → the same in the chart
        with reference R_ref E(a0)."""
        a, ad, add = states[:, :3], states[:, 3:6], states[:, 6:]
        relative = self.rotation(a0).T @ self.rotation(a)  # E(a0)ᵀ E(a)
        k1, k2, k3 = self.axes
        s = self._sign
        Rk3 = relative @ k3
        b2 = np.arctan2(s * (Rk3 @ k1), np.hypot(Rk3 @ k3, Rk3 @ k2))
        b1 = np.arctan2(-s * (Rk3 @ k2), Rk3 @ k3)
        Rtk1 = np.einsum("bji,j->bi", relative, k1)  # Rᵀ k₁
        b3 = np.arctan2(-s * (Rtk1 @ k2), Rtk1 @ k1)
        new_a = np.stack([b1, b2, b3], axis=1)
        J, Jd = self._jacobian_batch(a, ad)
        omega = np.einsum("bij,bj->bi", J, ad)
        alpha = np.einsum("bij,bj->bi", J, add) + np.einsum("bij,bj->bi", Jd, ad)
        J_new, _ = self._jacobian_batch(new_a)
        new_ad = np.linalg.solve(J_new, omega[..., None])[..., 0]
        _, Jd_new = self._jacobian_batch(new_a, new_ad)
        new_add = np.linalg.solve(J_new, (alpha - np.einsum("bij,bj->bi", Jd_new, new_ad))[..., None])[..., 0]
        return np.hstack([new_a, new_ad, new_add])

    def transform(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(new root-rotation state (9,), G (9, 9)) of re-centring at the state x."""
        s0 = x[self.state_indices]
        step = 1e-6 * np.maximum(1.0, np.abs(s0))
        batch = np.vstack([s0, s0 + np.diag(step), s0 - np.diag(step)])
        mapped = self._map(s0[:3], batch)
        G = ((mapped[1:10] - mapped[10:]) / (2.0 * step[:, None])).T
        new = mapped[0].copy()
        new[:3] = 0.0  # exactly (the map gives it to rounding)
        return new, G

    def needs_recentring(self, x: np.ndarray) -> bool:
        return abs(float(x[self.indices[1]])) > self.threshold_rad

    def recentre(self, x: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """R_ref ← R_ref E(a), a ← 0, rates mapped, P ← G P Gᵀ (new arrays)."""
        new, G = self.transform(x)
        a = x[self.indices]
        idx = self.state_indices
        x = x.copy()
        x[idx] = new
        P = P.copy()
        P[idx, :] = G @ P[idx, :]
        P[:, idx] = P[:, idx] @ G.T
        P = 0.5 * (P + P.T)
        self.set_reference(self.reference @ self.rotation(a))
        self.recentred += 1
        return x, P

    # ------------------------------------------------------------------ output convention
    def output(
        self, z: np.ndarray, zd: np.ndarray, zdd: np.ndarray, effort: np.ndarray, P_zz: np.ndarray, commit: bool = True
    ) -> OutputState:
        """The estimate in the model's convention (see the module docstring); ``commit`` records
        the published angles for the unwrapping of the next output."""
        r = self.indices
        if self._identity:
            # Not re-centred since the initialisation: the chart's angles are the convention's,
            # on its branch (|a₂| ≤ threshold < 90°) and continuous with the last output.
            if commit:
                self.published = z[r].copy()
            std = np.sqrt(np.maximum(np.diag(P_zz), 0.0))
            return OutputState(z, zd, zdd, np.array(effort, dtype=float), std)
        a, ad, add = z[r], zd[r], zdd[r]
        b = self.angles(self.reference @ self.rotation(a), near=self.published)
        if self.published is not None:
            for i in (0, 2):
                unwrapped = self.published[i] + _wrap(b[i] - self.published[i])
                if self._out_lower[i] <= unwrapped <= self._out_upper[i]:
                    b[i] = unwrapped
        J_a, Jd_a = self._jacobians(a, ad)
        omega = J_a @ ad
        alpha = J_a @ add + Jd_a @ ad  # type: ignore[operator]
        singular = abs(math.cos(b[1])) < self.min_cos
        b_rates = b.copy()
        if singular:
            b_rates[1] = math.copysign(math.acos(self.min_cos), b[1])
        J_b = self._jacobians(b_rates)[0]
        J_b_inv = np.linalg.inv(J_b)
        bd = J_b_inv @ omega
        bdd = J_b_inv @ (alpha - self._jacobians(b_rates, bd)[1] @ bd)  # type: ignore[operator]
        position, velocity, acceleration = z.copy(), zd.copy(), zdd.copy()
        position[r], velocity[r], acceleration[r] = b, bd, bdd
        tau = np.array(effort, dtype=float)
        exact_J_b = J_b if not singular else self._jacobians(b)[0]
        tau[r] = exact_J_b.T @ (np.linalg.inv(J_a).T @ tau[r])  # τ_out = Tᵀ τ, T = J(a)⁻¹ J(b)
        T = J_b_inv @ J_a  # δb = J(b)⁻¹ J(a) δa
        variance = np.diag(P_zz).copy()
        variance[r] = np.einsum("ij,jk,ik->i", T, P_zz[np.ix_(r, r)], T)
        if commit:
            self.published = b.copy()
            self.singular_outputs += int(singular)
        std = np.sqrt(np.maximum(variance, 0.0))
        return OutputState(position, velocity, acceleration, tau, std, singular)


def published_state(ekf: MotionEKF, torques: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]) -> OutputState:
    """The filter's current estimate in the model's convention, torques included.

    ``torques(z, ż, z̈)`` is RNEA on the filter's model copy (in the chart); without a chart the
    estimate is returned as it is.
    """
    z, zd, zdd = ekf.z.copy(), ekf.zd.copy(), ekf.zdd.copy()
    n = z.size
    effort = torques(z, zd, zdd)
    chart = ekf.chart
    if chart is None:
        return OutputState(z, zd, zdd, effort, np.sqrt(np.diag(ekf.P)[:n]))
    return chart.output(z, zd, zdd, effort, ekf.P[:n, :n])
