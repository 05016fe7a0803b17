"""Scoring estimates against ground truth: RMS errors per coordinate and overall.

Angles are reported in degrees (velocities deg/s, accelerations deg/s²), root translations in
mm (mm/s, mm/s²), generalised forces in N·m (N for prismatic coordinates). "Overall" figures
are over the joint coordinates only: the root's six generalised forces are a residual wrench
(see :mod:`biomech_ekf.dynamics.inverse_dynamics`), and its pose is scored on its own.
Continuous-joint angle errors are wrapped to (−180°, 180°].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from biomech_ekf.measurements import Estimate
from biomech_ekf.model.body_model import GROUP_JOINT, GROUP_ROOT_TRANSLATION

QUANTITIES = ("position", "velocity", "acceleration", "effort")


@dataclass(frozen=True)
class TimeSeries:
    """Samples of (z, ż, z̈, τ) at ``times_s`` for named coordinates."""

    times_s: np.ndarray
    names: tuple[str, ...]
    position: np.ndarray  # (T, n)
    velocity: np.ndarray
    acceleration: np.ndarray
    effort: np.ndarray

    def columns(self, names: tuple[str, ...]) -> TimeSeries:
        index = [self.names.index(name) for name in names]
        return TimeSeries(
            self.times_s,
            names,
            self.position[:, index],
            self.velocity[:, index],
            self.acceleration[:, index],
            self.effort[:, index],
        )


def series_from_estimates(estimates: list[Estimate]) -> TimeSeries:
    """Estimates (as the pipeline produces them) as a TimeSeries for scoring."""
    if not estimates:
        raise ValueError("no estimates")
    return TimeSeries(
        times_s=np.array([e.stamp_s for e in estimates]),
        names=estimates[0].coordinate_names,
        position=np.array([e.position for e in estimates]),
        velocity=np.array([e.velocity for e in estimates]),
        acceleration=np.array([e.acceleration for e in estimates]),
        effort=np.array([e.effort for e in estimates]),
    )


@dataclass(frozen=True)
class Score:
    """RMS error per coordinate for each quantity, and the matched sample count."""

    names: tuple[str, ...]
    kinds: tuple[str, ...]
    groups: tuple[str, ...]
    rms: dict[str, np.ndarray]  # quantity → (n,) in report units
    samples: int

    def overall(self, quantity: str) -> float:
        """RMS over all joint coordinates (root excluded) in report units."""
        joints = np.array([g == GROUP_JOINT and k != "prismatic" for g, k in zip(self.groups, self.kinds, strict=True)])
        values = self.rms[quantity][joints]
        return float(np.sqrt(np.mean(values**2))) if values.size else float("nan")

    def root_translation_mm(self) -> float:
        mask = np.array([g == GROUP_ROOT_TRANSLATION for g in self.groups])
        values = self.rms["position"][mask]
        return float(np.sqrt(np.mean(values**2))) if values.size else float("nan")

    def table(self) -> str:
        """A per-coordinate table plus the overall line, ready to print."""
        lines = [f"{'coordinate':<24}{'angle':>10}{'velocity':>12}{'accel':>12}{'torque':>10}"]
        for i, name in enumerate(self.names):
            unit = "mm" if self.kinds[i] == "prismatic" else "deg"
            lines.append(
                f"{name:<24}{self.rms['position'][i]:>7.2f} {unit:<3}{self.rms['velocity'][i]:>12.2f}"
                f"{self.rms['acceleration'][i]:>12.1f}{self.rms['effort'][i]:>10.2f}"
            )
        lines.append(
            f"{'overall (joints)':<24}{self.overall('position'):>7.2f} deg{self.overall('velocity'):>12.2f}"
            f"{self.overall('acceleration'):>12.1f}{self.overall('effort'):>10.2f}"
        )
        lines.append(f"{'root translation':<24}{self.root_translation_mm():>7.2f} mm   ({self.samples} samples)")
        return "\n".join(lines)


def score(
    estimate: TimeSeries,
    truth: TimeSeries,
    kinds: tuple[str, ...],
    groups: tuple[str, ...],
    mask: np.ndarray | None = None,
    tolerance_s: float = 1e-6,
) -> Score:
    """Match samples by stamp (within ``tolerance_s``) and compute RMS errors.

    ``mask`` (over the estimate's samples) selects which to score, e.g. inside a gap.
    """
    truth = truth.columns(estimate.names)
    index = np.searchsorted(truth.times_s, estimate.times_s)
    index = np.clip(index, 0, truth.times_s.size - 1)
    previous = np.clip(index - 1, 0, truth.times_s.size - 1)
    closer = np.abs(truth.times_s[previous] - estimate.times_s) < np.abs(truth.times_s[index] - estimate.times_s)
    index = np.where(closer, previous, index)
    matched = np.abs(truth.times_s[index] - estimate.times_s) <= tolerance_s
    if mask is not None:
        matched &= mask
    kinds_array = np.array(kinds)
    angular = kinds_array != "prismatic"
    continuous = kinds_array == "continuous"
    to_report = np.where(angular, np.degrees(1.0), 1000.0)
    rms = {}
    for quantity in QUANTITIES:
        error = getattr(estimate, quantity)[matched] - getattr(truth, quantity)[index[matched]]
        if quantity == "position":
            error[:, continuous] = (error[:, continuous] + np.pi) % (2.0 * np.pi) - np.pi
        if quantity != "effort":
            error = error * to_report
        rms[quantity] = np.sqrt(np.mean(error**2, axis=0)) if error.size else np.full(len(estimate.names), np.nan)
    return Score(estimate.names, kinds, groups, rms, int(matched.sum()))
