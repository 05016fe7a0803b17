"""Standard deviations of what is published: q (done by the root chart), q̇ and τ.

For a state ``x = [z, ż, z̈]`` with covariance ``P`` (filtered or smoothed), in the filter's chart:

* ``std(q̇)``: the ż block's diagonal; a moved chart's (the root's, a 3-DOF joint's) Euler
  rates in the published convention
  ``ḃ = J(b)⁻¹ J(a) ȧ`` get ``T P_ȧȧ Tᵀ`` with ``T = J(b)⁻¹ J(a)`` at the estimate (the rates'
  dependence on the angles, ``∂T/∂a · ȧ``, left out: first order in ``δa · ȧ``);
* ``std(τ)``: RNEA linearised at the estimate, ``Σ_τ = (∂τ/∂x) P (∂τ/∂x)ᵀ`` with
  ``∂τ/∂x = [∂τ/∂z, ∂τ/∂ż, M(z)]`` from Pinocchio's RNEA derivatives
  (:meth:`InverseDynamics.torques_and_jacobian`): the acceleration uncertainty through the mass
  matrix, plus the velocity (Coriolis) and pose (gravity, inertia) terms, all correlations of P
  included. Approximations: first order (the torque's curvature left out); force-plate wrenches
  exact and moving with their segment in the linearisation; the root's residual mapped to the
  published convention with ``τ_out = J(b)ᵀ J(a)⁻ᵀ τ`` at the estimate (the map's own
  uncertainty left out). ``P_effort`` replaces ``P`` in it when given: the smoothed pass's
  covariance without the observed coordinates' jerk (``P^s − D^s``, estimation/smoother.py): the
  white-jerk prior's share of the z̈ variance, ~5/6 of it, is jerk above the smoother's bandwidth
  that a smooth motion does not have, not torque error.
"""

from __future__ import annotations

import math

import numpy as np

from biomech_ekf.estimation.root_chart import OutputState


def _maps(chart, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T, B): published rates δḃ = T δȧ, generalised forces τ_out = B τ (the chart's own, if it has them)."""
    maps = getattr(chart, "output_maps", None)
    if maps is not None:
        return maps(a, b)
    J_a = chart.jacobian(a)
    b_rates = b.copy()
    if abs(math.cos(b[1])) < chart.min_cos:
        b_rates[1] = math.copysign(math.acos(chart.min_cos), b[1])
    T = np.linalg.solve(chart.jacobian(b_rates), J_a)
    return T, chart.jacobian(b).T @ np.linalg.inv(J_a).T


def output_std(
    charts,
    torque_jacobian: np.ndarray,
    x: np.ndarray,
    P: np.ndarray,
    out: OutputState,
    P_effort: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(std of the published velocities, std of the published generalised forces).

    ``charts``: the filter's Euler charts (``ekf.charts`` or ``[ekf.chart]``; None or empty: none);
    ``torque_jacobian``: ∂τ/∂x (n, 3n) at x (:meth:`InverseDynamics.torques_and_jacobian`);
    ``P_effort``: the covariance ``Σ_τ = (∂τ/∂x) P_effort (∂τ/∂x)ᵀ`` is taken of (None: ``P``).
    """
    n = x.size // 3
    z = x[:n]
    jacobian = torque_jacobian
    # one GEMM: only diagonals (and 3×3 blocks) of Σ_τ = J P Jᵀ are needed
    JP = jacobian @ (P if P_effort is None else P_effort)
    var_v = np.diagonal(P)[n : 2 * n].copy()
    var_tau = np.einsum("ij,ij->i", JP, jacobian)
    for chart in charts or ():
        if getattr(chart, "identity", False) or np.array_equal(chart.reference, np.eye(3)):
            continue  # the chart's angles are the convention's (EulerChart.identity: no 3×3 compare)
        r = chart.indices
        T, B = _maps(chart, z[r], out.position[r])
        var_v[r] = np.einsum("ij,jk,ik->i", T, P[np.ix_(n + r, n + r)], T)
        var_tau[r] = np.einsum("ij,jk,ik->i", B, JP[r] @ jacobian[r].T, B)
    return np.sqrt(np.maximum(var_v, 0.0)), np.sqrt(np.maximum(var_tau, 0.0))
