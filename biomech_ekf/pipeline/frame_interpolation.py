"""A marker frame between two IMU updates: its accelerations interpolated between theirs
(``output.imu_interpolation_max_s``).

The plant holds z̈ constant between updates. So a frame that falls between two IMU stamps (a
mocap at 120 Hz beside IMUs at 100 Hz) was published with the accelerations of the last IMU
update, extrapolated over up to an IMU period. The accelerometers pin z̈ at their stamps; a
marker frame says next to nothing about it (2 mm of noise over an 8 ms interval squared is
~30 m/s²). Torques follow the accelerations, so the torque error grew with the frame's distance
from the IMU stamps (stress motion at 2×, markers 120 Hz, IMUs 100 Hz, full variant: 0.12 N·m at
the frames that coincide with an IMU stamp, 1.46 N·m 4–6 ms from one; docs/benchmarks.md 6i).

A frame at ``t`` after an IMU update at ``t₁ < t`` is therefore held until the next IMU update, at
``t₂``, and published then:

* z̈ interpolated linearly between the two updates, ``z̈(t) = z̈(t₁) + (t − t₁)/(t₂ − t₁)
  (z̈(t₂) − z̈(t₁))``: the mean of the white-jerk prior between two updates that fix z̈ (a
  Brownian bridge), when the frame adds nothing to it. The interpolation is in the filter's
  coordinates; the published accelerations are affine in them at the frame's z, ż, so the
  frame's published z̈ moves by ``T δz̈`` (``T = J(b)⁻¹ J(a)``, :meth:`EulerChart.output_maps`)
  for a chart away from the identity, by δz̈ elsewhere;
* torques by RNEA from its own z, ż and those accelerations, with the plate wrenches of its instant;
* positions, velocities, their std and the estimated markers: the filter's at ``t``.

The latency this adds is ``t₂ − t``, at most an IMU period.

Published at once, as filtered: a frame at the stamp of the last IMU update (IMUs sampled with the
frames: nothing changes; the interpolation's weight there is 0 whichever IMUs that update had), or of
the update that took the samples just after it (``alignment.imu_after_frame_s``, which the pipeline
keeps for unsynchronised IMUs only); a frame before the first IMU update, or more than
``max_interval_s`` after the last. (Until stop 36 a frame at the stamp of an update that lacked an IMU,
one that lost its sample there, was held too: with weight 0 its z̈ became the filter's before its own
marker update, and a segment whose IMU was silent lost the markers' only word on it. Stress motion at
2×, every IMU silent 0.1–0.5 s about every 2 s: acceleration 233 → 209 °/s², torque 0.97 → 0.72 N·m;
docs/benchmarks.md, 6u.) A held frame is
published as filtered when no IMU update comes within ``max_interval_s`` of ``t₁``, when the
filter was reset or re-initialised in between, and at the end of the recording. A chart re-centred
in between (root_chart.py) has the earlier states mapped into its new chart before the
interpolation. Held frames are counted by outcome (``frames_interpolated``,
``held_frames_published_as_filtered``, in the replay summary and ``/diagnostics``).
"""

from __future__ import annotations

import dataclasses
from collections import deque
from dataclasses import dataclass

import numpy as np

from biomech_ekf.dynamics.inverse_dynamics import ForcePlate, InverseDynamics
from biomech_ekf.estimation.ekf import MotionEKF
from biomech_ekf.measurements import Estimate
from biomech_ekf.model.body_model import BodyModel

_SAME_STAMP_S = 1e-9


@dataclass(frozen=True)
class _FilterState:
    """What interpolation needs of the filter at one instant."""

    z: np.ndarray  # in the filter's charts
    zd: np.ndarray
    zdd: np.ndarray
    chart_versions: np.ndarray  # re-centrings of each chart so far
    references: np.ndarray  # (k, 3, 3): each chart's R_ref

    @classmethod
    def of(cls, ekf: MotionEKF) -> _FilterState:
        charts = ekf.charts.charts if ekf.charts else ()
        versions = np.array([c.recentred for c in charts], dtype=int)
        references = np.array([c.reference for c in charts]).reshape(len(charts), 3, 3)
        return cls(ekf.z.copy(), ekf.zd.copy(), ekf.zdd.copy(), versions, references)

    def chain(self, indices: np.ndarray) -> np.ndarray:
        """[a, ȧ, ä] of one chart's coordinates (9,)."""
        return np.concatenate([self.z[indices], self.zd[indices], self.zdd[indices]])


@dataclass(frozen=True)
class _ImuUpdate:
    """The filter right after an IMU update."""

    stamp_s: float
    state: _FilterState
    run: int  # the filter's initialisations so far


@dataclass
class _HeldFrame:
    estimate: Estimate
    before: _ImuUpdate
    state: _FilterState  # the filter's at the frame
    rate_maps: dict[int, np.ndarray]  # chart index → T, for each chart away from the identity
    wrenches: dict[str, np.ndarray]
    held_at_s: float  # arrival clock


class FrameInterpolation:
    """Holds marker-frame estimates until the next IMU update, then interpolates their accelerations."""

    def __init__(self, model: BodyModel, force_plates: tuple[ForcePlate, ...], max_interval_s: float) -> None:
        self.max_interval_s = float(max_interval_s)
        # RNEA in the model's own convention: what the held estimates are expressed in
        self.dynamics = InverseDynamics(model, force_plates)
        self.held: deque[_HeldFrame] = deque()
        self.ready: list[Estimate] = []
        self.interpolated = 0
        self.published_as_filtered = 0
        self._last_update: _ImuUpdate | None = None
        self._run = 0

    def set_model(self, model: BodyModel) -> None:
        """A new model (calibration) and filter: what was held is published as filtered."""
        self.reset()
        self.dynamics = InverseDynamics(model, tuple(self.dynamics.plates.values()))

    def reset(self) -> None:
        """The filter was reset or re-initialised: nothing before carries over."""
        self._run += 1
        self._last_update = None
        self._release_filtered()

    def imu_updated(self, stamp_s: float, ekf: MotionEKF) -> None:
        """After an IMU update at ``stamp_s``: the held frames it closes go to :attr:`ready`."""
        update = _ImuUpdate(stamp_s, _FilterState.of(ekf), self._run)
        while self.held and self.held[0].estimate.stamp_s <= stamp_s + _SAME_STAMP_S:
            held = self.held.popleft()
            if held.before.run != self._run or stamp_s - held.before.stamp_s > self.max_interval_s + _SAME_STAMP_S:
                self._publish_filtered(held.estimate)
                continue
            acceleration = held.estimate.acceleration + self._change(held, update, ekf)
            self.dynamics.world_wrenches = held.wrenches
            effort = self.dynamics.torques(held.estimate.position, held.estimate.velocity, acceleration)
            self.ready.append(dataclasses.replace(held.estimate, acceleration=acceleration, effort=effort))
            self.interpolated += 1
        self._last_update = update

    @staticmethod
    def _change(held: _HeldFrame, update: _ImuUpdate, ekf: MotionEKF) -> np.ndarray:
        """The published z̈'s change at a held frame: the interpolated z̈ minus the frame's own, in
        the filter's coordinates, mapped by each moving chart's T. A chart re-centred between the
        updates (or between the frame and the later update) has its earlier states mapped into its
        chart now (:meth:`EulerChart.in_current_chart`) first."""
        before, now, frame = held.before.state, update.state, held.state
        weight = (held.estimate.stamp_s - held.before.stamp_s) / (update.stamp_s - held.before.stamp_s)
        before_zdd, frame_zdd, rate_maps = before.zdd.copy(), frame.zdd.copy(), dict(held.rate_maps)
        charts = ekf.charts.charts if ekf.charts else ()
        recentred = (before.chart_versions != now.chart_versions) | (frame.chart_versions != now.chart_versions)
        for k in np.flatnonzero(recentred).tolist():
            chart = charts[k]
            indices = chart.indices
            if before.chart_versions[k] != now.chart_versions[k]:
                before_zdd[indices] = chart.in_current_chart(before.chain(indices), before.references[k])[6:]
            frame_chain = frame.chain(indices)
            if frame.chart_versions[k] != now.chart_versions[k]:
                frame_chain = chart.in_current_chart(frame_chain, frame.references[k])
                frame_zdd[indices] = frame_chain[6:]
            rate_maps[k] = chart.output_maps(frame_chain[:3], held.estimate.position[indices])[0]
        change = before_zdd + weight * (now.zdd - before_zdd) - frame_zdd
        for k, rate_map in rate_maps.items():
            indices = charts[k].indices
            change[indices] = rate_map @ change[indices]
        return change

    def frame(self, estimate: Estimate, ekf: MotionEKF, wrenches: dict[str, np.ndarray], arrival_s: float) -> None:
        """A marker frame's estimate: held for the next IMU update, or to :attr:`ready` at once
        (``arrival_s``: the arrival clock, for :meth:`expire`)."""
        update = self._last_update
        if self.held and (
            update is None or estimate.stamp_s - self.held[0].before.stamp_s > self.max_interval_s + _SAME_STAMP_S
        ):
            self._release_filtered()  # no IMU update came in time
        if (
            update is None
            or update.run != self._run
            or estimate.stamp_s - update.stamp_s <= _SAME_STAMP_S
            or estimate.stamp_s - update.stamp_s > self.max_interval_s
        ):
            self._release_filtered()
            self.ready.append(estimate)
            return
        charts = ekf.charts.charts if ekf.charts else ()
        rate_maps = {
            k: c.output_maps(ekf.z[c.indices], estimate.position[c.indices])[0]
            for k, c in enumerate(charts)
            if not c.identity
        }
        self.held.append(_HeldFrame(estimate, update, _FilterState.of(ekf), rate_maps, wrenches, arrival_s))

    def expire(self, now_s: float, wait_s: float) -> None:
        """Live, the IMUs silent: frames held longer than ``wait_s`` of arrival clock, as filtered."""
        while self.held and now_s - self.held[0].held_at_s > wait_s:
            self._publish_filtered(self.held.popleft().estimate)

    def finish(self) -> None:
        """End of the recording: every held frame, as filtered."""
        self._release_filtered()

    def take(self) -> list[Estimate]:
        out, self.ready = self.ready, []
        return out

    def _release_filtered(self) -> None:
        while self.held:
            self._publish_filtered(self.held.popleft().estimate)

    def _publish_filtered(self, estimate: Estimate) -> None:
        """A held frame published without interpolation (counted)."""
        self.ready.append(estimate)
        self.published_as_filtered += 1
