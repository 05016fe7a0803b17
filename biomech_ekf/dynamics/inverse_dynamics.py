"""Joint torques by inverse dynamics: ``τ = RNEA(z, ż, z̈, f_ext)`` with Pinocchio.

External wrenches come from force plates. A plate is a frame fixed in the world (pose
``origin_m``, ``rotation``) whose ``WrenchStamped`` gives the force and the moment about the
plate origin, in plate coordinates, applied *to* the configured segment. It is moved to the
world origin (``M_O = R M + o × R F``) and then into the segment's joint frame, where RNEA takes it.

The root's six generalised forces (the root chain's prismatic and revolute coordinates) are the
*residual*: the force and moment that the world would have to apply to the pelvis to produce the
estimated motion, beyond the external wrenches given. Without force plates, in stance the ground
reaction enters the model only through this residual, at the pelvis: leg joint torques are then
those of a body hanging from its pelvis, not the stance-leg torques a lab reports. Give the
plates for stance-phase leg torques; the residual then measures the dynamic inconsistency
(modelling and marker errors), near zero when all is right.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from biomech_ekf.errors import ConfigError
from biomech_ekf.model.body_model import BodyModel


@dataclass(frozen=True)
class ForcePlate:
    """A plate fixed in the world, applying its wrench to ``segment``."""

    name: str
    segment: str
    origin_m: np.ndarray  # plate origin in the world frame
    rotation: np.ndarray  # plate axes in the world frame (3×3)


class InverseDynamics:
    """RNEA for one model, with the current external wrench of each force plate."""

    def __init__(
        self, model: BodyModel, plates: tuple[ForcePlate, ...] = (), pin_model: pin.Model | None = None
    ) -> None:
        """``pin_model``: a copy of ``model.pin_model`` to compute on (the filter's root chart)."""
        self.model = model
        self.pin_model = model.pin_model if pin_model is None else pin_model
        self.data = self.pin_model.createData()
        self.plates = {p.name: p for p in plates}
        for plate in plates:
            if plate.segment not in model.segments:
                raise ConfigError(
                    f"force plate '{plate.name}' is on segment '{plate.segment}', which the model "
                    f"has not; use one of {sorted(model.segments)}."
                )
        self._plate_joint = {p.name: model.pin_model.frames[model.segments[p.segment]].parentJoint for p in plates}
        self._world_wrench = {p.name: np.zeros(6) for p in plates}

    def set_wrench(self, plate: str, force_n: np.ndarray, torque_nm: np.ndarray) -> None:
        """Latest wrench of a plate (plate coordinates, moment about its origin)."""
        spec = self.plates.get(plate)
        if spec is None:
            raise ConfigError(f"no force plate '{plate}'; configured plates: {sorted(self.plates)}.")
        force_world = spec.rotation @ force_n
        moment_world = spec.rotation @ torque_nm + np.cross(spec.origin_m, force_world)
        self._world_wrench[plate] = np.concatenate([force_world, moment_world])

    @property
    def world_wrenches(self) -> dict[str, np.ndarray]:
        """Latest wrench of each plate, world frame about the origin (force, moment): a copy."""
        return {name: wrench.copy() for name, wrench in self._world_wrench.items()}

    @world_wrenches.setter
    def world_wrenches(self, wrenches: dict[str, np.ndarray]) -> None:
        self._world_wrench = {name: np.asarray(wrench, dtype=float).copy() for name, wrench in wrenches.items()}

    def torques(self, z: np.ndarray, zd: np.ndarray, zdd: np.ndarray) -> np.ndarray:
        """Generalised forces τ (N for prismatic, N·m for revolute coordinates)."""
        model, pm = self.model, self.pin_model
        q = model.q_from_z(z)
        if not self.plates:
            return pin.rnea(pm, self.data, q, zd, zdd).copy()
        return pin.rnea(pm, self.data, q, zd, zdd, self._external(q)).copy()

    def _external(self, q: np.ndarray) -> pin.StdVec_Force:
        """The plate wrenches in the local joint frames at configuration q."""
        pm = self.pin_model
        pin.forwardKinematics(pm, self.data, q)
        external = pin.StdVec_Force()
        for _ in range(pm.njoints):
            external.append(pin.Force.Zero())
        for name, wrench in self._world_wrench.items():
            joint = self._plate_joint[name]
            local = self.data.oMi[joint].actInv(pin.Force(wrench[:3], wrench[3:]))
            external[joint] = external[joint] + local
        return external

    def torques_and_jacobian(self, z: np.ndarray, zd: np.ndarray, zdd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(τ, ∂τ/∂[z, ż, z̈])`` ((n,), (n, 3n)) at the estimate from one pass of Pinocchio's
        RNEA derivatives, which computes τ on the way (the plate wrenches held fixed in their
        joints' frames, i.e. their moment arms' change with the pose left out). For the torque
        uncertainty ``Σ_τ ≈ (∂τ/∂x) P (∂τ/∂x)ᵀ``."""
        model, pm = self.model, self.pin_model
        q = model.q_from_z(z)
        if self.plates:
            dq, dv, da = pin.computeRNEADerivatives(pm, self.data, q, zd, zdd, self._external(q))
        else:
            dq, dv, da = pin.computeRNEADerivatives(pm, self.data, q, zd, zdd)
        return self.data.tau.copy(), np.hstack([dq, dv, da])
