"""Moving charts for Euler chains: Euler angles relative to a reference rotation.

A ball joint built as three revolute joints (a Tait–Bryan chain, e.g. the root's Z-X-Y or a
shoulder's flexion → abduction → rotation) is singular at a middle angle of ±90°: near it the
Euler rates of a segment turning at a few rad/s grow without bound, the linearisation breaks
down and the filter diverges (issue 8). Here the filter's coordinates ``a`` of such a chain are
Euler angles *relative to a reference rotation* ``R_ref``::

    R_rel = R_ref · E(a),      E(a) = exp(a₁ k₁) exp(a₂ k₂) exp(a₃ k₃)

``R_rel`` the rotation of the chain's last frame in its parent frame (the world, for the root).
``R_ref`` lives in the rotation of the chain's first joint's ``jointPlacements`` in a copy of the
Pinocchio model owned by the filter (composed with the URDF placement, whose translation from
the parent is unchanged; the :class:`BodyModel` is not touched), so every Pinocchio computation
on that copy (markers, IMUs, their Jacobians, RNEA) is in the chart.

:class:`EulerChart` is one such chart; :meth:`EulerChart.build` finds the root's (3 prismatic
+ 3 revolute joints from the world), :meth:`EulerChart.build_joints` every other chain of three
consecutive revolute joints with orthogonal axes through one point whose first two links are
massless helpers with nothing else attached (the full-body model's hips, lumbar, neck and
shoulders). :class:`ChartSet` is the filter's collection of them.

Re-centring (when the middle angle ``|a₂|`` exceeds ``threshold_rad``: the chain's conditioning
is ``|cos a₂|`` alone, so the first and third angles may turn freely): ``R_ref ← R_ref E(a)``, ``a ← 0``,
with the angular velocity ``ω = J(a) ȧ`` and acceleration ``α = J(a) ä + J̇(a, ȧ) ȧ`` of the
chain's last frame relative to its parent, in its own frame, unchanged (``J`` the chain's LOCAL
angular Jacobian; for the root the body-frame angular velocity)::

    ȧ' = J(0)⁻¹ J(a) ȧ,      ä' = J(0)⁻¹ (α − J̇(0, ȧ') ȧ')

and the covariance mapped by the Jacobian ``G`` of this map over the chain's nine state
components (position, velocity and acceleration blocks; ``G`` has ``T = J(0)⁻¹ J(a)`` on its
diagonal blocks, plus the cross terms of ȧ', ä' with respect to a and ȧ): ``P ← G P Gᵀ``. This is
an error-state update on SO(3) in all but name: the middle chart angle stays within ±threshold,
where the chain is well-conditioned. Nothing else moves: the root translation (three prismatic
joints *before* the rotation chain, in the world frame), the parent segment and the child's
subtree are unaffected.

Output (:meth:`EulerChart.output`, :meth:`ChartSet.output`): the model's own convention, the
Euler angles ``b`` with ``E(b) = R_ref E(a)``, first and third unwrapped continuously from the
previous published value (a revolute one with finite limits wrapped back inside them). The
middle angle's branch: ``[−90°, 90°]`` for the root and for a joint whose middle limits lie
within it; a joint whose middle limits reach beyond ±90° (the shoulders' abduction, up to 178°)
takes, of the two solutions ``(b₁, b₂, b₃)`` and ``(b₁ + π, π − b₂, b₃ + π)`` whose middle angle
is inside those limits, the one nearer the previous published angles (continuity; the first
comes from the initialisation's IK), unless its first or third angle is more than
``branch_margin_rad`` (30°) beyond its limits and the other's is not: an arm raised sideways
over the horizontal is published with abduction > 90°, as the URDF's range has it, not as
abduction < 90° with flexion and rotation turned by 180° (a switch of branch is a jump of the
published angles, near the pole where they swing anyway; a subject less than 30° beyond a limit
never switches). Their rates ``ḃ = J(b)⁻¹ ω`` are singular at
``cos b₂ = 0`` (gimbal lock of the *output* convention only): where ``|cos b₂| < min_cos`` the
rates are computed with ``|cos b₂|`` held at ``min_cos`` (finite, but not the true rates) and the
output is counted in ``singular_outputs``. Generalised forces: ``τ_out = Tᵀ τ_chart`` with
``T = J(a)⁻¹ J(b)`` (``ȧ = T ḃ``), finite everywhere. While ``R_ref`` = identity the chart's
angles are the convention's and the output is the state itself (no computation).
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, overload

import numpy as np
import pinocchio as pin

from biomech_ekf.geometry import skew
from biomech_ekf.model.body_model import GROUP_JOINT, GROUP_ROOT_ROTATION, GROUP_ROOT_TRANSLATION, BodyModel

if TYPE_CHECKING:
    from biomech_ekf.estimation.ekf import MotionEKF

_LOCAL = pin.ReferenceFrame.LOCAL
_TOLERANCE = 1e-9


def _wrap(angle: np.ndarray) -> np.ndarray:
    return (angle + np.pi) % (2.0 * np.pi) - np.pi


@dataclass(frozen=True)
class ChartState:
    """What a snapshot needs of the chart: the reference rotation and the last published angles."""

    reference: np.ndarray  # R_ref (3×3)
    published: np.ndarray | None  # last published angles of the chain (output convention), for unwrapping


@dataclass(frozen=True)
class OutputState:
    """The estimate in the model's documented convention (what JointState users get)."""

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    effort: np.ndarray
    position_std: np.ndarray
    singular: bool = False  # the output rates were computed with |cos b₂| held at min_cos


def _chain_axes(model: BodyModel, pin_model: pin.Model, chain: Sequence[int]) -> np.ndarray | None:
    """The axes k₁, k₂, k₃ (rows) of three joints forming an Euler chain, or None.

    An Euler chain: each joint the parent of the next, each a 1-DOF rotation (revolute or
    continuous), the second and third placed at the first's frame (axes through one point, no
    offset rotation), the first two links massless with nothing else attached (helper links),
    and the three axes orthogonal (Tait–Bryan).
    """
    first, second, third = chain
    if pin_model.parents[second] != first or pin_model.parents[third] != second:
        return None
    for joint in chain:
        if pin_model.joints[joint].nv != 1 or model.coordinate_kinds[pin_model.joints[joint].idx_v] == "prismatic":
            return None
    for joint in chain[1:]:  # the axes meet in one point, the helper frames are aligned
        placement = pin_model.jointPlacements[joint]
        offset = max(np.abs(placement.translation).max(), np.abs(placement.rotation - np.eye(3)).max())
        if offset > _TOLERANCE:
            return None
    for joint in chain[:2]:  # massless intermediate links, nothing else attached to them
        if pin_model.inertias[joint].mass > 0.0:
            return None
        if any(pin_model.parents[j] == joint for j in range(1, pin_model.njoints) if j not in chain):
            return None
    axes = []
    data = pin_model.createData()
    q = model.q_from_z(model.neutral_z())
    pin.computeJointJacobians(pin_model, data, q)
    for joint in chain:
        column = pin.getJointJacobian(pin_model, data, third, _LOCAL)[:, pin_model.joints[joint].idx_v]
        if np.abs(column[:3]).max() > _TOLERANCE:
            return None
        axes.append(column[3:] / np.linalg.norm(column[3:]))
    axes_array = np.array(axes)
    if np.abs(axes_array @ axes_array.T - np.eye(3)).max() > 1e-6:
        return None  # not three orthogonal axes (Tait–Bryan)
    return axes_array


class EulerChart:
    """The moving reference frame of one Euler chain (see the module docstring).

    Build with :meth:`build` (the root's chart, or None for a model whose root is not 3 prismatic
    + 3 revolute joints) or :meth:`build_joints` (every other Euler chain of the model).
    """

    threshold_rad = math.radians(30.0)  # re-centre when the middle angle |a₂| exceeds this
    min_cos = 1e-3  # output rates: |cos b₂| held at least at this (b₂ within 0.06° of ±90°)
    # A joint's output leaves the nearer branch only where that is this far beyond a limit (module docstring).
    branch_margin_rad = math.radians(30.0)

    def __init__(self, model: BodyModel, pin_model: pin.Model, joints: list[int], axes: np.ndarray) -> None:
        self.model = model
        self.pin_model = pin_model
        n = model.n
        self.indices = np.array([pin_model.joints[j].idx_v for j in joints], dtype=int)
        self.state_indices = np.concatenate([self.indices, n + self.indices, 2 * n + self.indices])
        self.name = str(pin_model.names[joints[0]])  # the chain's first joint
        self.is_root = model.coordinate_groups[int(self.indices[0])] == GROUP_ROOT_ROTATION
        self._joint = joints[0]
        base = pin_model.jointPlacements[self._joint]
        self._base_rotation = base.rotation.copy()
        self._base_translation = base.translation.copy()
        self.axes = axes  # (3, 3): k₁, k₂, k₃ as rows
        self._sign = float(np.dot(axes[0], np.cross(axes[1], axes[2])))  # ±1 for a Tait–Bryan chain
        self._K = skew(np.asarray(axes, dtype=float))
        self._K2 = self._K @ self._K
        self._eye, self._zero = np.eye(3), np.zeros(3)
        self._J0_inv = np.linalg.inv(self.jacobian(np.zeros(3)))
        lower, upper = model.lower_limits[self.indices], model.upper_limits[self.indices]
        self._out_lower, self._out_upper = lower, upper
        # The output's middle angle beyond ±90° where the middle joint's limits reach there (joints
        # only: the root's convention is [−90°, 90°]); the branch is then chosen by continuity.
        beyond = lower[1] < -math.pi / 2 - 1e-6 or upper[1] > math.pi / 2 + 1e-6
        self.continuous_branch = bool(not self.is_root and np.isfinite(lower[1]) and np.isfinite(upper[1]) and beyond)
        self.set_reference(np.eye(3))
        self.published: np.ndarray | None = None
        self.recentred = 0  # how many re-centrings
        self.singular_outputs = 0  # outputs whose rates were held at min_cos

    # ------------------------------------------------------------------ construction
    @staticmethod
    def model_copy(model: BodyModel) -> pin.Model:
        """A copy of the model's Pinocchio model for one filter (its charts move placements)."""
        return pin.Model(model.pin_model)

    @classmethod
    def build(cls, model: BodyModel, pin_model: pin.Model, threshold_deg: float = 30.0) -> EulerChart | None:
        """The root's chart on ``pin_model`` (a copy owned by the filter), re-centred past
        ``threshold_deg``; None where it does not apply (``threshold_deg`` ≤ 0: plain Euler angles)."""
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
        if kinds[:3] != ["prismatic"] * 3:
            return None
        axes = _chain_axes(model, pin_model, chain[3:])
        if axes is None:
            return None
        chart = cls(model, pin_model, chain[3:], axes)
        chart.threshold_rad = math.radians(threshold_deg)
        return chart

    @classmethod
    def build_joints(cls, model: BodyModel, pin_model: pin.Model, threshold_deg: float = 30.0) -> list[EulerChart]:
        """A chart for every Euler chain among the joint coordinates (not the root), in joint
        order, re-centred past ``threshold_deg``; none for ``threshold_deg`` ≤ 0 (plain Euler
        angles) or on the shared model."""
        if pin_model is model.pin_model or not threshold_deg > 0.0:
            return []
        charts: list[EulerChart] = []
        joint = 1
        while joint + 2 < pin_model.njoints:
            chain = [joint, joint + 1, joint + 2]
            in_joints = all(
                pin_model.joints[j].nv == 1 and model.coordinate_groups[pin_model.joints[j].idx_v] == GROUP_JOINT
                for j in chain
            )
            axes = _chain_axes(model, pin_model, chain) if in_joints else None
            if axes is None:
                joint += 1
                continue
            chart = cls(model, pin_model, chain, axes)
            chart.threshold_rad = math.radians(threshold_deg)
            charts.append(chart)
            joint += 3
        return charts

    # ------------------------------------------------------------------ reference
    def set_reference(self, rotation: np.ndarray) -> None:
        """R_ref, written into the first joint's placement of the filter's model copy."""
        self.reference = np.array(rotation, dtype=float)
        self._identity = bool(np.array_equal(self.reference, np.eye(3)))  # output() is the state itself
        placement = pin.SE3(self._base_rotation @ self.reference, self._base_translation)
        self.pin_model.jointPlacements[self._joint] = placement

    @property
    def identity(self) -> bool:
        """R_ref = identity: the chart's angles are the model convention's."""
        return self._identity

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

    @overload
    def _jacobians(self, a: np.ndarray, ad: None = None) -> tuple[np.ndarray, None]: ...
    @overload
    def _jacobians(self, a: np.ndarray, ad: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...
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
        """J(a) (B, 3, 3), ω = J ȧ; and J̇(a, ȧ) if ȧ is given."""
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
        """J(a) (3, 3): angular velocity ω = J(a) ȧ of the chain's last frame relative to its
        parent, in its own frame."""
        return self._jacobians(np.asarray(a, dtype=float))[0]

    def jacobian_rate(self, a: np.ndarray, ad: np.ndarray) -> np.ndarray:
        """J̇(a, ȧ) (3, 3): α = J(a) ä + J̇(a, ȧ) ȧ."""
        return self._jacobians(np.asarray(a, dtype=float), np.asarray(ad, dtype=float))[1]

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

    def convention_angles(self, R: np.ndarray) -> np.ndarray:
        """The published angles of E(b) = R: first and third unwrapped from the last published
        angles (inside finite limits), the middle angle on the convention's branch (module
        docstring)."""
        previous = self.published
        principal = self.angles(R, near=previous)
        if not self.continuous_branch:
            return self._unwrap(principal)
        lower, upper = self._out_lower[1], self._out_upper[1]
        candidates = [principal] if lower <= principal[1] <= upper else []
        alternative = np.array([principal[0] + math.pi, math.pi - principal[1], principal[2] + math.pi])
        alternative[[0, 2]] = _wrap(alternative[[0, 2]])
        for middle in (alternative[1], alternative[1] - 2.0 * math.pi):
            if lower <= middle <= upper:
                alternative[1] = middle
                candidates.append(alternative)
                break
        if not candidates:
            return self._unwrap(principal)
        candidates = [self._unwrap(b) for b in candidates]
        if previous is not None:  # the nearer first
            candidates.sort(key=lambda b: float(np.abs(b - previous).sum()))
        # ... unless it is far beyond a first or third angle's limit and the other is not
        if len(candidates) == 2 and self._excess(candidates[0]) > self.branch_margin_rad >= self._excess(candidates[1]):
            return candidates[1]
        return candidates[0]

    def _unwrap(self, b: np.ndarray) -> np.ndarray:
        """b with its first and third angles unwrapped from the last published ones where that
        stays inside their limits (else as they are, in (−π, π])."""
        previous = self.published
        if previous is not None:
            for i in (0, 2):
                unwrapped = previous[i] + _wrap(b[i] - previous[i])
                if self._out_lower[i] <= unwrapped <= self._out_upper[i]:
                    b[i] = unwrapped
        return b

    def _excess(self, b: np.ndarray) -> float:
        """How far (rad) the first or third angle of b is beyond its limits (0: inside)."""
        below = self._out_lower[[0, 2]] - b[[0, 2]]
        above = b[[0, 2]] - self._out_upper[[0, 2]]
        return float(max(0.0, below.max(), above.max()))

    def _held(self, b: np.ndarray) -> tuple[np.ndarray, bool]:
        """b with |cos b₂| held at least at ``min_cos`` on its own side of the pole (for the
        rates), and whether it was held."""
        c = math.cos(b[1])
        if abs(c) >= self.min_cos:
            return b, False
        held = b.copy()
        m = self.min_cos
        held[1] = math.atan2(math.copysign(math.sqrt(1.0 - m * m), math.sin(b[1])), math.copysign(m, c))
        return held, True

    def output_maps(self, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(T, B) at chart angles a and published angles b: published rates δḃ = T δȧ (with
        |cos b₂| held at ``min_cos``) and generalised forces τ_out = B τ_chart."""
        J_a = self._jacobians(a)[0]
        held, singular = self._held(b)
        J_b = self._jacobians(held)[0]
        T = np.linalg.solve(J_b, J_a)
        exact_J_b = J_b if not singular else self._jacobians(b)[0]
        return T, exact_J_b.T @ np.linalg.inv(J_a).T

    # ------------------------------------------------------------------ re-centring
    def _map(self, change: np.ndarray, states: np.ndarray) -> np.ndarray:
        """The change of chart, batched: (B, 9) chart states [a, ȧ, ä] in the chart of reference
        R_old → the same motion in the chart of reference R_new, ``change`` = R_newᵀ R_old (a
        re-centring at a0: R_new = R_old E(a0), ``change`` = E(a0)ᵀ)."""
        a, ad, add = states[:, :3], states[:, 3:6], states[:, 6:]
        relative = change @ self.rotation(a)  # E(b) = R_newᵀ R_old E(a)
        k1, k2, k3 = self.axes
        s = self._sign
        Rk3 = relative @ k3
        b2 = np.arctan2(s * (Rk3 @ k1), np.hypot(Rk3 @ k3, Rk3 @ k2))
        b1 = np.arctan2(-s * (Rk3 @ k2), Rk3 @ k3)
        Rtk1 = np.einsum("bji,j->bi", relative, k1)  # Rᵀ k₁
        b3 = np.arctan2(-s * (Rtk1 @ k2), Rtk1 @ k1)
        new_a = np.stack([b1, b2, b3], axis=1)
        J, Jd = self._jacobian_batch(a, ad)
        assert Jd is not None  # ȧ given
        omega = np.einsum("bij,bj->bi", J, ad)
        alpha = np.einsum("bij,bj->bi", J, add) + np.einsum("bij,bj->bi", Jd, ad)
        J_new, _ = self._jacobian_batch(new_a)
        new_ad = np.linalg.solve(J_new, omega[..., None])[..., 0]
        _, Jd_new = self._jacobian_batch(new_a, new_ad)
        assert Jd_new is not None
        new_add = np.linalg.solve(J_new, (alpha - np.einsum("bij,bj->bi", Jd_new, new_ad))[..., None])[..., 0]
        return np.hstack([new_a, new_ad, new_add])

    def transform(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(new chain state (9,), G (9, 9)) of re-centring at the state x."""
        s0 = x[self.state_indices]
        step = 1e-6 * np.maximum(1.0, np.abs(s0))
        batch = np.vstack([s0, s0 + np.diag(step), s0 - np.diag(step)])
        mapped = self._map(self.rotation(s0[:3]).T, batch)
        G = ((mapped[1:10] - mapped[10:]) / (2.0 * step[:, None])).T
        new = mapped[0].copy()
        new[:3] = 0.0  # exactly (the map gives it to rounding)
        return new, G

    def in_current_chart(self, state: np.ndarray, reference: np.ndarray) -> np.ndarray:
        """A chain state [a, ȧ, ä] (9,) in the chart of reference ``reference`` (this chart's
        before a re-centring) → the same motion in this chart now."""
        return self._map(self.reference.T @ reference, state[None])[0]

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
        if self._identity:
            # Not re-centred since the initialisation: the chart's angles are the convention's,
            # on its branch and continuous with the last output.
            if commit:
                self.published = z[self.indices]
            std = np.sqrt(np.maximum(np.diag(P_zz), 0.0))
            return OutputState(z, zd, zdd, np.array(effort, dtype=float), std)
        position, velocity, acceleration = z.copy(), zd.copy(), zdd.copy()
        tau = np.array(effort, dtype=float)
        variance = np.diag(P_zz).copy()
        singular = self._convert(z, zd, zdd, P_zz, (position, velocity, acceleration, tau, variance), commit)
        return OutputState(position, velocity, acceleration, tau, np.sqrt(np.maximum(variance, 0.0)), singular)

    def _convert(
        self,
        z: np.ndarray,
        zd: np.ndarray,
        zdd: np.ndarray,
        P_zz: np.ndarray,
        out: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray],
        commit: bool,
    ) -> bool:
        """This chain's entries of ``out`` = (position, velocity, acceleration, effort, variance)
        converted to the model's convention in place; True where the rates were held."""
        position, velocity, acceleration, tau, variance = out
        r = self.indices
        a, ad, add = z[r], zd[r], zdd[r]
        b = self.convention_angles(self.reference @ self.rotation(a))
        J_a, Jd_a = self._jacobians(a, ad)
        omega = J_a @ ad
        alpha = J_a @ add + Jd_a @ ad
        b_rates, singular = self._held(b)
        J_b = self._jacobians(b_rates)[0]
        J_b_inv = np.linalg.inv(J_b)
        bd = J_b_inv @ omega
        bdd = J_b_inv @ (alpha - self._jacobians(b_rates, bd)[1] @ bd)
        position[r], velocity[r], acceleration[r] = b, bd, bdd
        exact_J_b = J_b if not singular else self._jacobians(b)[0]
        tau[r] = exact_J_b.T @ (np.linalg.inv(J_a).T @ tau[r])  # τ_out = Tᵀ τ, T = J(a)⁻¹ J(b)
        T = J_b_inv @ J_a  # δb = J(b)⁻¹ J(a) δa
        variance[r] = np.einsum("ij,jk,ik->i", T, P_zz[np.ix_(r, r)], T)
        if commit:
            self.published = b.copy()
            self.singular_outputs += int(singular)
        return singular


#: The root's chart was the first; it is one EulerChart among the others now.
RootChart = EulerChart


class ChartSet:
    """The filter's Euler charts: the root's (if any) first, then the joints' in joint order."""

    def __init__(self, charts: Sequence[EulerChart] = ()) -> None:
        self.charts = tuple(charts)
        self.root = next((c for c in self.charts if c.is_root), None)
        self.joints = tuple(c for c in self.charts if not c.is_root)
        self.by_name = {c.name: c for c in self.charts}
        self._middle = np.array([c.indices[1] for c in self.charts], dtype=int)
        self._threshold = np.array([c.threshold_rad for c in self.charts])

    @classmethod
    def build(
        cls, model: BodyModel, pin_model: pin.Model, root_threshold_deg: float = 30.0, joint_threshold_deg: float = 30.0
    ) -> ChartSet:
        """The root's chart and every joint's (:meth:`EulerChart.build`, :meth:`EulerChart.build_joints`)."""
        root = EulerChart.build(model, pin_model, root_threshold_deg)
        joints = EulerChart.build_joints(model, pin_model, joint_threshold_deg)
        return cls(([] if root is None else [root]) + joints)

    def __iter__(self) -> Iterator[EulerChart]:
        return iter(self.charts)

    def __len__(self) -> int:
        return len(self.charts)

    def __bool__(self) -> bool:
        return bool(self.charts)

    # ------------------------------------------------------------------ filter hooks
    def due(self, x: np.ndarray) -> list[EulerChart]:
        """The charts whose middle angle in x passed their threshold (to re-centre)."""
        if not self.charts:
            return []
        beyond = np.abs(x[self._middle]) > self._threshold
        if not beyond.any():
            return []
        return [c for c, due in zip(self.charts, beyond, strict=True) if due]

    def moving_indices(self) -> np.ndarray:
        """Coordinates of the charts whose R_ref is not the identity (not the convention's)."""
        moving = [c.indices for c in self.charts if not c.identity]
        return np.concatenate(moving) if moving else np.zeros(0, dtype=int)

    def reset(self, published_z: np.ndarray | None = None) -> None:
        """Every R_ref = identity; ``published_z``: the model-convention pose (initialisation)."""
        for c in self.charts:
            c.reset(None if published_z is None else published_z[c.indices])

    def state(self) -> dict[str, ChartState]:
        return {c.name: c.state() for c in self.charts}

    def set_state(self, states: Mapping[str, ChartState] | None) -> None:
        """Every chart from ``states`` (by name); a chart not in it is reset."""
        states = states or {}
        for c in self.charts:
            c.set_state(states.get(c.name))

    def references(self) -> np.ndarray | None:
        """Every R_ref, (k, 3, 3) in chart order; None without charts."""
        return np.array([c.reference for c in self.charts]) if self.charts else None

    def set_references(self, references: np.ndarray | None) -> None:
        """Every R_ref from :meth:`references` (None: identity)."""
        for k, c in enumerate(self.charts):
            c.set_reference(np.eye(3) if references is None else references[k])

    def set_published(self, position: np.ndarray) -> None:
        """The last published angles of every chart from a published position vector."""
        for c in self.charts:
            c.published = np.array(position[c.indices], dtype=float)

    @property
    def recentred(self) -> int:
        return sum(c.recentred for c in self.charts)

    @property
    def singular_outputs(self) -> int:
        return sum(c.singular_outputs for c in self.charts)

    # ------------------------------------------------------------------ output
    def output(
        self, z: np.ndarray, zd: np.ndarray, zdd: np.ndarray, effort: np.ndarray, P_zz: np.ndarray, commit: bool = True
    ) -> OutputState:
        """The estimate in the model's convention, every chart converted (:meth:`EulerChart.output`).
        While every R_ref is the identity: the state itself."""
        moving = [c for c in self.charts if not c.identity]
        if commit:
            for c in self.charts:
                if c.identity:
                    c.published = z[c.indices]
        if not moving:
            return OutputState(z, zd, zdd, np.array(effort, dtype=float), np.sqrt(np.maximum(np.diag(P_zz), 0.0)))
        position, velocity, acceleration = z.copy(), zd.copy(), zdd.copy()
        tau = np.array(effort, dtype=float)
        variance = np.diag(P_zz).copy()
        out = (position, velocity, acceleration, tau, variance)
        singular = False
        for c in moving:
            singular |= c._convert(z, zd, zdd, P_zz, out, commit)
        return OutputState(position, velocity, acceleration, tau, np.sqrt(np.maximum(variance, 0.0)), singular)


def published_state(ekf: MotionEKF, effort: np.ndarray) -> OutputState:
    """The filter's current estimate in the model's convention, torques included.

    ``effort``: RNEA at the filter's state on its model copy (in its charts); without a chart
    away from the identity the estimate is returned as it is.
    """
    z, zd, zdd = ekf.z.copy(), ekf.zd.copy(), ekf.zdd.copy()
    n = z.size
    return ekf.charts.output(z, zd, zdd, effort, ekf.P[:n, :n])
