"""Smoothing in the pipeline: fixed-interval (``replay --smooth``) and fixed-lag (``smoothing.lag_s``).

Both smooth the very pass the :class:`~biomech_ekf.pipeline.pipeline.Pipeline` made — same
alignment, gating, soft limits, re-centrings and resets — with the RTS recursion of
:mod:`biomech_ekf.estimation.smoother`, and publish what the filter would have published at the
same stamps: positions, velocities, accelerations in the model's convention, torques by RNEA on
the *smoothed* state (with the force-plate wrenches of that instant), estimated markers, and the
standard deviations of q, q̇ and τ (:mod:`biomech_ekf.estimation.uncertainty`). A reset or
re-initialisation ends a piece; each piece is smoothed on its own, from its last published
estimate back (the filter state after it, which the pipeline refused, is not used).

**Fixed interval** (:class:`FixedIntervalSmoother`). Storing the filter's covariance at every step
would cost 2 × 102² × 8 B per step on the full body (one prior, one posterior; 300 steps/s with
100 Hz markers and 200 Hz IMUs: 50 MB/s). Instead the forward pass keeps what the filter was
*given* (an operation log: the stamps of its predictions, the marker and IMU data of each update,
the initialisations and resets, in order) and a checkpoint of the complete filter state every
``checkpoint_steps`` predictions. The backward pass then goes through the checkpoint segments
from the last to the first: it restores a copy of the filter at the segment's checkpoint, replays
the segment's operations (the filter is deterministic: the replay reproduces the forward pass
bit for bit, which is checked at every checkpoint), recording every node, and runs the RTS
recursion over the segment from the smoothed state at its end (which the later segment left).
Memory: the log and the checkpoints (a few MB per minute, see :meth:`FixedIntervalSmoother.memory`)
plus one segment of nodes; time: one more forward pass of the filter plus the backward steps.

**Fixed lag** (:class:`FixedLagSmoother`). Live: the filter's nodes of the last ``lag_s`` are kept;
an estimate is held back until the filter has reached ``stamp + lag_s``, then smoothed by the RTS
recursion from the newest node back to it and published with its own stamp. Gains are computed
once per node. A piece's remaining estimates are released (smoothed to its end) when it ends and at
:meth:`Pipeline.flush`.
"""

from __future__ import annotations

import copy
import dataclasses
import time
from collections import deque
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from biomech_ekf.dynamics.inverse_dynamics import InverseDynamics
from biomech_ekf.errors import ConfigError
from biomech_ekf.estimation.ekf import FilterConfig, MotionEKF
from biomech_ekf.estimation.root_chart import published_state
from biomech_ekf.estimation.smoother import (
    ChartTransition,
    JerkResponse,
    Node,
    NodeRecorder,
    filter_charts,
    forward_jerk_response,
    rts_step,
    set_chart_references,
    smooth_piece,
    smooth_piece_with_jerk_response,
)
from biomech_ekf.estimation.uncertainty import output_std
from biomech_ekf.measurements import Estimate
from biomech_ekf.model.body_model import GROUP_JOINT, GROUP_ROOT_ROTATION, GROUP_ROOT_TRANSLATION, BodyModel

if TYPE_CHECKING:
    from biomech_ekf.pipeline.pipeline import Pipeline, PipelineConfig

_NO_WRENCH: dict[str, np.ndarray] = {}


# ---------------------------------------------------------------------- output
class OutputConverter:
    """A smoothed state (in the filter's charts at that node) → the :class:`Estimate` the pipeline
    would have published. It holds a filter of its own (never run: its Pinocchio model copy and
    charts, built exactly as the pipeline's filter builds them), RNEA and a measurement model on it."""

    def __init__(self, pipeline: Pipeline) -> None:
        model = pipeline.model
        self.n = model.n
        self.holder = MotionEKF(model, pipeline.config.filter)
        self.measurement_model = self.holder.measurement_model
        self.dynamics = InverseDynamics(model, pipeline.config.force_plates, pin_model=self.measurement_model.pin_model)
        self.charts = filter_charts(self.holder)

    def estimate(
        self,
        x: np.ndarray,
        P: np.ndarray,
        references: np.ndarray | None,
        wrenches: dict[str, np.ndarray],
        filtered: Estimate,
        P_effort: np.ndarray | None = None,
    ) -> Estimate:
        """``P_effort``: the covariance the τ std is taken of (None: ``P``; see :func:`output_std`)."""
        holder, n = self.holder, self.n
        if wrenches:
            self.dynamics.world_wrenches = wrenches
        set_chart_references(holder, references)  # the filter's charts at that node, in the same order
        for chart in self.charts:  # unwrapped next to the filtered estimate (the same branch)
            chart.published = np.array(filtered.position[chart.indices], dtype=float)
        holder.x, holder.P = x, P
        effort, torque_jacobian = self.dynamics.torques_and_jacobian(x[:n], x[n : 2 * n], x[2 * n :])
        out = published_state(holder, effort)
        velocity_std, effort_std = output_std(self.charts, torque_jacobian, x, P, out, P_effort)
        markers = filtered.marker_positions_m
        if markers.size:
            self.measurement_model.update_positions(x[:n])
            markers = self.measurement_model.marker_positions().copy()
        return Estimate(
            stamp_s=filtered.stamp_s,
            coordinate_names=filtered.coordinate_names,
            position=out.position,
            velocity=out.velocity,
            acceleration=out.acceleration,
            effort=out.effort,
            position_std=out.position_std,
            marker_labels=filtered.marker_labels,
            marker_positions_m=markers,
            velocity_std=velocity_std,
            effort_std=effort_std,
        )


@dataclass
class _Held:
    """An estimate waiting for its smoothing, the node it was made at, the plate wrenches then."""

    estimate: Estimate
    node: Node
    wrenches: dict[str, np.ndarray]


def _wrenches(pipeline: Pipeline) -> dict[str, np.ndarray]:
    return pipeline.dynamics.world_wrenches if pipeline.dynamics.plates else _NO_WRENCH


# ---------------------------------------------------------------------- fixed lag
class _LagRecorder(NodeRecorder):
    """The recorder of the fixed-lag smoother: it hears of restores (the chain cut back)."""

    def __init__(self, on_piece, on_cut) -> None:
        super().__init__(on_piece)
        self._on_cut = on_cut

    def on_restore(self, ekf: MotionEKF) -> None:
        super().on_restore(ekf)
        self._on_cut()


class FixedLagSmoother:
    """``smoothing.lag_s`` > 0: each estimate published ``lag_s`` (stamp time) late, smoothed."""

    def __init__(self, pipeline: Pipeline, lag_s: float) -> None:
        self.lag_s = float(lag_s)
        self.recorder = _LagRecorder(self._piece_ended, self._drop_cut)
        self.held: deque[_Held] = deque()
        self.ready: list[Estimate] = []
        self.released = 0
        self.passed_through = 0  # estimates without a node (published unsmoothed)
        self.attach(pipeline)

    def attach(self, pipeline: Pipeline) -> None:
        """The pipeline made a new filter (start, new calibration or noise settings)."""
        self.pipeline = pipeline
        self.converter = OutputConverter(pipeline)
        pipeline.ekf.observer = self.recorder
        pipeline.ekf.oscillator = False  # the RTS pass knows the decay's transitions only

    def register(self, estimate: Estimate) -> None:
        node = self.recorder.sync(self.pipeline.ekf)
        if node is None:
            self.ready.append(estimate)
            self.passed_through += 1
            return
        self.held.append(_Held(estimate, node, _wrenches(self.pipeline)))
        self._release(estimate.stamp_s - self.lag_s, self.recorder.nodes)

    def release(self, estimates: list[Estimate]) -> list[Estimate]:
        """What to publish now (the estimates passed were registered one by one)."""
        out, self.ready = self.ready, []
        return out

    def finish(self) -> list[Estimate]:
        """End of the recording: every held estimate, smoothed to the last node."""
        self._release(float("inf"), self.recorder.nodes)
        return self.release([])

    # -- internals
    def _drop_cut(self) -> None:
        """Estimates whose node a restore cut away (they are made again by the re-filtering)."""
        alive = {id(n) for n in self.recorder.nodes}
        self.held = deque(h for h in self.held if id(h.node) in alive)

    def _piece_ended(self, nodes: list[Node]) -> None:
        """A reset or re-initialisation: the piece's held estimates, smoothed to its last one."""
        if self.held:
            last = [k for k, node in enumerate(nodes) if node is self.held[-1].node]
            self._release(float("inf"), nodes[: last[0] + 1] if last else nodes)
        self.held.clear()

    def _release(self, until_s: float, nodes: list[Node]) -> None:
        """Publish the held estimates stamped ≤ ``until_s``, smoothed from the last of ``nodes``."""
        if not self.held or self.held[0].estimate.stamp_s > until_s + 1e-9:
            return
        due: dict[int, list[_Held]] = {}
        while self.held and self.held[0].estimate.stamp_s <= until_s + 1e-9:
            held = self.held.popleft()
            due.setdefault(id(held.node), []).append(held)
        index = {id(node): k for k, node in enumerate(nodes)}
        for key in [key for key in due if key not in index]:  # never lost: published as filtered
            self.ready.extend(h.estimate for h in due.pop(key))
            self.passed_through += 1
        if not due:
            return
        first = min(index[key] for key in due)
        x: np.ndarray = nodes[-1].x
        P: np.ndarray | None = nodes[-1].P
        out: list[Estimate] = []
        for k in range(len(nodes) - 1, first - 1, -1):
            if k < len(nodes) - 1:
                x, P = rts_step(nodes[k], nodes[k + 1], x, P, cache_gain=True)
            assert P is not None  # rts_step carries the covariance it is given
            for held in reversed(due.get(id(nodes[k]), [])):
                out.append(self.converter.estimate(x, P, nodes[k].reference, held.wrenches, held.estimate))
        self.ready.extend(reversed(out))
        self.released += len(out)
        # keep the nodes from the oldest estimate still held (or just the last one)
        keep_from = len(nodes) - 1
        if self.held:
            keep_from = index.get(id(self.held[0].node), keep_from)
        if nodes is self.recorder.nodes and keep_from > 0:
            del nodes[:keep_from]


# ---------------------------------------------------------------------- the smoothed pass's prior
@dataclass(frozen=True)
class SmoothingConfig:
    """The process noise of the forward pass that ``replay --smooth`` smooths (``smoothing.*``).

    A causal filter needs jerk densities large enough not to lag; a smoother has no lag to fight
    (the later data correct it), and its acceleration error grows with the jerk density
    (≈ q^⅚ r^⅙ for white jerk q and marker noise r): it wants them smaller. And torques weigh the
    accelerations by the mass matrix: a heavy coordinate's acceleration error costs far more than
    a light one's. So the smoothed pass runs with the joints' jerk density × ``process_noise_scale``,
    the root's × ``root_process_noise_scale`` (the heaviest coordinates: the whole body's mass and
    the trunk's inertia on them), a joint coordinate's further × min(``inertia_reference_kg_m2`` /
    M_jj, ``inertia_weight_max``)
    (M_jj its diagonal of the mass matrix at the neutral pose: hips and lumbar get less, wrists
    and ankles more), and without the adaptive process noise (which reacts to the correlated
    corrections of a lagging causal filter) unless ``adaptive_process_noise`` — but for the
    coordinates of a segment with an IMU in use (``adaptive_process_noise_imu``): a stiff prior's
    forward pass lags and the backward pass corrects it, but on motion the prior does not fit at
    all (a hand-held object turning at 7 rad/s, the stress motion at 3×) the gyro and
    accelerometer samples disagree with it by far more than their noise, are down-weighted by the
    thousand, and what they said is lost to both passes (BROAD 15, 38 s: 1.7° off with all markers seen,
    15° in a 10 s gap, where the causal filter is 0.5°). So there a density still grows, while its
    averaged consistency ratio is above ``adaptive_grow_ratio`` (10: corrections of ~3 std on
    average; the causal filter grows above 2, which on gait gave the gyro variant 6× its torque
    error), up to the causal filter's ceiling in absolute terms
    (``process_noise.adaptive_max_scale_imu`` × the causal density; ``adaptive_ceiling_weights``),
    and decays back to the smoothing prior once the motion fits it again. The other coordinates
    (markers only: all of them) follow the same rule (``adaptive_process_noise_without_imu``; up to
    ``process_noise.adaptive_max_scale`` × the causal density): with the stiff root prior alone, a
    markers-only pass over BROAD 15 lagged by degrees and re-initialised 110 times (3.1° where the
    causal filter is 0.35°; now 0.87°, none), the full body at 3× the stress speed 2.7° (now 0.28°);
    on gait 0.139 → 0.131°, 0.17 → 0.20 N·m. A segment all of whose markers are missing keeps its own
    rule instead (``unseen_process_noise_max`` above the causal filter's ratio 2). A segment without
    markers has its rates decay with ``unobserved_decay_s`` (the causal filter's 0.05 s keeps it
    from flying away; the smoother has the data after the gap, and a longer memory of the
    segment's motion bridges it better: 1 s forearm gap 3.8° → 2.8°).

    Two mechanisms fit the prior to what the data show where the markers do not fix a coordinate:

    * **long gaps** (``long_gap_s``): the smoother knows how long each gap was. A coordinate's gap
      longer than ``long_gap_s`` is filtered again (:class:`GapSchedule`, one more forward pass,
      only when there is such a gap) with the rates' time constant ``unobserved_decay_s ×
      (long_gap_s / L)^long_gap_exponent`` (1.5 s: 0.13 s, 2 s: 0.05 s) and a *stationary* model (ekf.py
      ``_stationary_gap``: the rates keep the variance the coordinate's observed motion had over
      ``stationary_gap_window_s``): its bridge is close to the straight line between the ends
      (2 s forearm gap 11.7° → 5.9°, the pipeline's interpolation 6.4°), and the 0.5–1 s gaps keep
      their 0.3 s memory (and the decayed white jerk: the stationary model's variances, from the
      motion seen so far, were too small early in a recording). The root's coordinates lose their
      markers only when every marker is gone, and then nothing shows the motion: their gaps are long
      from ``long_gap_root_s`` (0.4 s; a shaken box's rates carried 0.3 s into a 1 s gap put it
      120–160° out mid-gap);
    * **unseen segments** (``unseen_process_noise_max``): a segment none of whose markers is seen
      (a shank gap: the knee seen only through the thigh and foot markers) has its own and its
      child segments' joint coordinates keep the adaptive process noise, up to this factor. The
      stiff prior made the smoother confident of a too-smooth knee (77 % within ±2 std, angle
      0.13° against the pipeline's 0.08°); ×2 gives 100 % and 0.07°. All markers seen: unchanged.

    The τ std (``torque_std_observed_jerk`` false) is ``Σ_τ = (∂τ/∂x) (P^s − D^s) (∂τ/∂x)ᵀ``, D^s
    the smoothed error's response to the jerk of the coordinates the markers observed
    (estimation/smoother.py, one more forward pass over the checkpoint segments): under the
    white-jerk prior ``q/ω⁶`` a smooth motion's smoothed error is the noise response, 5/6 of P's z
    variance, 1/2 of ż's and 1/6 of z̈'s (measured: 0.80–0.82 / 0.48–0.50 / 0.15–0.16 on gait and the
    stress motion, the bias ≤ 0.06 of τ's variance); the other 5/6 of z̈'s is the prior's jerk above the
    smoother's bandwidth, a smoothing prior (tuned for accuracy), not motion: τ within ±2 std
    100 % with it. The jerk of a coordinate in a gap (its rates decaying) stays in: the motion
    the markers missed. q and q̇ keep the whole P. Estimates are unchanged.

    **Total marker gaps** (``marker_gap_causal_root``): while no update has used a marker for over
    0.1 s the IMUs alone carry the root, and the stiff root prior disagrees with them all gap long: on
    fast motion the smoothed orientation through a 10 s gap was up to twice the causal filter's error
    (the simulated hand-held object at 2×, full variant: 0.125° against 0.067°; the stiff translation
    prior makes the accelerometer's specific force read as tilt). There the root's densities are the
    causal filter's (ekf.py, ``marker_gap_jerk_weights``); wherever a marker is used nothing changes.

    **A rigid body** (``causal_prior_without_joints``): a model without joints (a hand-held object, a
    box) has no joint torque for the stiff prior to serve, and its root is all there is: it is smoothed
    on the causal filter's own densities and adaptation (``root_process_noise_scale`` 1,
    ``adaptive_process_noise``), the gap mechanisms above kept. With the stiff root the smoothed
    markers-only pass was twice the causal filter's error on BROAD's real box (02 / 15, every marker
    seen: 0.67 / 0.87° against 0.34 / 0.36°); with the causal prior it is 0.24 / 0.26°, and the smoothed
    full pass meets or beats the causal filter in every BROAD gap (docs/benchmarks.md S7).
    """

    process_noise_scale: float = 0.1
    root_process_noise_scale: float = 0.01
    marker_gap_causal_root: bool = True
    inertia_reference_kg_m2: float = 0.2
    inertia_weight_max: float = 10.0
    adaptive_process_noise: bool = False
    adaptive_process_noise_imu: bool = True
    adaptive_process_noise_without_imu: bool = True
    adaptive_grow_ratio: float = 10.0
    unobserved_decay_s: float = 0.3
    stationary_gap_window_s: float = 2.0
    long_gap_s: float = 1.2
    long_gap_root_s: float = 0.4
    long_gap_exponent: float = 3.5
    unseen_process_noise_max: float = 2.0
    torque_std_observed_jerk: bool = False
    causal_prior_without_joints: bool = True


@dataclass
class SmoothingFilterConfig(FilterConfig):
    """A FilterConfig whose jerk densities carry one factor per coordinate (``jerk_weights``)."""

    jerk_weights: tuple[float, ...] | None = None
    # per coordinate, × the adaptive ceilings: the causal density over this pass's, so the adaptive
    # noise may raise a density up to the causal filter's ceiling in absolute terms
    adaptive_ceiling_weights: tuple[float, ...] | None = None
    adaptive_imu_only: bool = False  # the adaptive noise only on the coordinates of segments with an IMU in use
    adaptive_grow_ratio: float | None = (
        None  # an adapting coordinate's density grows above this ratio (None: ekf.py's 2)
    )
    stationary_gap_window_s: float = 0.0  # > 0: a gap's coordinates as a stationary process (ekf.py)
    long_gap_s: float = 0.0  # > 0: a longer gap's decay time is unobserved_decay_s (long_gap_s / L)^exponent
    long_gap_root_s: float = 0.0  # > 0: the root's gaps (every marker gone) are long from this length
    long_gap_exponent: float = 2.5
    long_gap_decay_min_s: float = 0.02
    unseen_process_noise_max: float = 1.0  # > 1: adaptive noise up to this on a segment without its markers
    # per coordinate, × the jerk density while no update has used a marker (a total marker gap): the
    # root's causal density over this pass's (SmoothingConfig.marker_gap_causal_root), 1 elsewhere
    marker_gap_jerk_weights: tuple[float, ...] | None = None
    torque_std_observed_jerk: bool = True  # False: the τ std without the observed coordinates' jerk (smoother.py)

    def gap_decay_s(self, length_s: float, root: bool = False) -> float:
        """The rates' decay time constant in a gap of ``length_s`` (``root``: a root coordinate's)."""
        threshold = self.long_gap_root_s if root and self.long_gap_root_s > 0.0 else self.long_gap_s
        if self.long_gap_s <= 0.0 or length_s <= threshold:
            return self.unobserved_decay_s
        shorter = self.unobserved_decay_s * (threshold / length_s) ** self.long_gap_exponent
        return max(shorter, min(self.long_gap_decay_min_s, self.unobserved_decay_s))

    def jerk_psd(self, model: BodyModel) -> np.ndarray:
        base = super().jerk_psd(model)
        return base if self.jerk_weights is None else base * np.asarray(self.jerk_weights, dtype=float)


def _root(model: BodyModel) -> np.ndarray:
    """(n,) bool: the root's coordinates (translation and rotation)."""
    return np.isin(np.asarray(model.coordinate_groups), [GROUP_ROOT_TRANSLATION, GROUP_ROOT_ROTATION])


def inertia_weights(model: BodyModel, reference_kg_m2: float, largest: float) -> np.ndarray:
    """min(reference / M_jj, largest) for the revolute joint coordinates, 1 elsewhere."""
    data = model.create_data()
    M = pin.crba(model.pin_model, data, model.q_from_z(model.neutral_z()))
    diagonal = np.diagonal(M).copy()
    weights = np.ones(model.n)
    for j, (group, kind) in enumerate(zip(model.coordinate_groups, model.coordinate_kinds, strict=True)):
        if group == GROUP_JOINT and kind != "prismatic" and diagonal[j] > 0.0:
            weights[j] = min(reference_kg_m2 / diagonal[j], largest)
    return weights


def smoothing_filter_config(config: FilterConfig, model: BodyModel, smoothing: SmoothingConfig) -> FilterConfig:
    """The filter of the smoothed pass (see :class:`SmoothingConfig`)."""
    if smoothing.causal_prior_without_joints and GROUP_JOINT not in model.coordinate_groups:
        # a rigid body: no joint torque for the stiff prior to serve; the causal filter's own prior
        smoothing = dataclasses.replace(smoothing, root_process_noise_scale=1.0, adaptive_process_noise=True)
    values = {f.name: getattr(config, f.name) for f in dataclasses.fields(FilterConfig)}
    values["jerk_psd_joint"] *= smoothing.process_noise_scale
    values["jerk_psd_root_translation"] *= smoothing.root_process_noise_scale
    values["jerk_psd_root_rotation"] *= smoothing.root_process_noise_scale
    own_rule = not smoothing.adaptive_process_noise  # the smoothed pass's growth rule, not the causal filter's
    everywhere = own_rule and smoothing.adaptive_process_noise_without_imu
    imu_only = own_rule and smoothing.adaptive_process_noise_imu and not everywhere
    if own_rule and not (imu_only or everywhere):
        values["adaptive_process_noise_max"] = 1.0
    values["unobserved_decay_s"] = smoothing.unobserved_decay_s
    values["unobserved_decay_motion_ratio"] = 0.0  # its own memory and gap schedule (long_gap_s)
    weights = None
    if smoothing.inertia_reference_kg_m2 > 0.0:
        weights = tuple(
            float(w) for w in inertia_weights(model, smoothing.inertia_reference_kg_m2, smoothing.inertia_weight_max)
        )
    smoothed = SmoothingFilterConfig(
        **values,
        jerk_weights=weights,
        stationary_gap_window_s=smoothing.stationary_gap_window_s,
        long_gap_s=smoothing.long_gap_s,
        long_gap_root_s=smoothing.long_gap_root_s,
        long_gap_exponent=smoothing.long_gap_exponent,
        unseen_process_noise_max=smoothing.unseen_process_noise_max,
        torque_std_observed_jerk=smoothing.torque_std_observed_jerk,
        adaptive_imu_only=imu_only,
        adaptive_grow_ratio=smoothing.adaptive_grow_ratio if imu_only or everywhere else None,
    )
    smoothed.adaptive_ceiling_weights = tuple(float(w) for w in config.jerk_psd(model) / smoothed.jerk_psd(model))
    if smoothing.marker_gap_causal_root:
        root = _root(model)
        smoothed.marker_gap_jerk_weights = tuple(
            float(w) for w in np.where(root, np.asarray(smoothed.adaptive_ceiling_weights), 1.0)
        )
    return smoothed


def fixed_lag_filter_config(
    config: FilterConfig, process_noise_scale: float, model: BodyModel | None = None
) -> FilterConfig:
    """The forward filter of the fixed-lag smoother: every jerk density × ``process_noise_scale``
    (``smoothing.lag_process_noise_scale``; the adaptive noise still raises them on fast motion).

    With ``model`` (IMUs in use): in a total marker gap the root's densities are the causal filter's
    (``marker_gap_jerk_weights``, as ``smoothing.marker_gap_causal_root`` for the smoothed pass): the
    IMUs alone carry the root there, and the stiffer prior fights them."""
    scaled = dataclasses.replace(
        config,
        jerk_psd_joint=config.jerk_psd_joint * process_noise_scale,
        jerk_psd_root_translation=config.jerk_psd_root_translation * process_noise_scale,
        jerk_psd_root_rotation=config.jerk_psd_root_rotation * process_noise_scale,
    )
    if model is None or process_noise_scale == 1.0:
        return scaled
    root = _root(model)
    values = {f.name: getattr(scaled, f.name) for f in dataclasses.fields(FilterConfig)}
    return SmoothingFilterConfig(
        **values, marker_gap_jerk_weights=tuple(float(w) for w in np.where(root, 1.0 / process_noise_scale, 1.0))
    )


def smoothing_pipeline_config(config: PipelineConfig, model: BodyModel, smoothing: SmoothingConfig) -> PipelineConfig:
    """The pipeline of the smoothed pass: its filter (:func:`smoothing_filter_config`), no fixed lag.
    Markers only, nothing carries the root through a total marker gap: it keeps the smoothing prior
    there (``marker_gap_causal_root`` is for the IMUs)."""
    smoothed = smoothing_filter_config(config.filter, model, smoothing)
    # Variant is a str enum of pipeline.py, which imports this module: compared by its value
    if isinstance(smoothed, SmoothingFilterConfig) and config.variant == "markers":
        smoothed.marker_gap_jerk_weights = None
    return dataclasses.replace(config, filter=smoothed, smoothing_lag_s=0.0)


# ---------------------------------------------------------------------- long gaps
class GapSchedule:
    """Every coordinate's decay time constant through the forward pass's gaps
    (:meth:`SmoothingFilterConfig.gap_decay_s` of each gap's length), called as ``schedule(t)``.

    A smoother knows how long a gap is. Through a short gap the rates' memory (0.3 s) bridges it
    best (the motion seen at both ends carries on); through a long one the same memory carries the
    entry and exit velocities into a wrong excursion (2 s forearm gap: 11.7° against linear
    interpolation's 6.4°): there the decay is shorter, and the stationary gap model (ekf.py) makes
    the bridge close to a straight line between the ends.
    """

    def __init__(self, default_s: float, runs: list[list[tuple[float, float, float]]]) -> None:
        self.default_s = default_s
        self.runs = runs  # per coordinate: (start, end, decay time)
        self.count = sum(len(r) for r in runs)
        self._out = np.full(len(runs), default_s)

    @classmethod
    def of(
        cls,
        flags: list[tuple[float, np.ndarray]],
        end_s: float,
        config: SmoothingFilterConfig,
        root: np.ndarray | None = None,
    ):
        """From the forward pass's unobserved flags ((stamp, flags) at each change); None: no long gap.
        ``root``: (n,) bool, the root's coordinates (their gaps long from ``long_gap_root_s``)."""
        n = flags[0][1].size
        root = np.zeros(n, dtype=bool) if root is None else root
        runs: list[list[tuple[float, float, float]]] = [[] for _ in range(n)]
        open_at: list[float | None] = [None] * n
        long = False
        stamps = [t for t, _ in flags] + [end_s]
        for (t, f), _next in zip(flags, stamps[1:], strict=True):
            for j in range(n):
                if f[j] and open_at[j] is None:
                    open_at[j] = t
                elif not f[j] and open_at[j] is not None:
                    start = open_at[j]
                    assert start is not None
                    tau = config.gap_decay_s(t - start + config.unobserved_after_s, root[j])
                    long |= tau != config.unobserved_decay_s
                    runs[j].append((start, t, tau))
                    open_at[j] = None
        for j in range(n):  # gaps open at the end: their length so far
            start = open_at[j]
            if start is not None:
                tau = config.gap_decay_s(end_s - start + config.unobserved_after_s, root[j])
                long |= tau != config.unobserved_decay_s
                runs[j].append((start, float("inf"), tau))
        return cls(config.unobserved_decay_s, runs) if long else None

    def __call__(self, time_s: float) -> np.ndarray:
        out = self._out
        out[:] = self.default_s
        for j, runs in enumerate(self.runs):
            for start, end, tau in runs:
                if start - 1e-9 <= time_s <= end + 1e-9:
                    out[j] = tau
                    break
        return out


# ---------------------------------------------------------------------- fixed interval
#: MotionEKF attributes that are configuration or shared machinery, not filter state.
_NOT_STATE = frozenset(
    {
        "model",
        "config",
        "n",
        "measurement_model",
        "chart",
        "charts",
        "recentred_chart",
        "plant",
        "observer",
        "_lower",
        "_upper",
        "_marker_segment",
        "_base_jerk_psd",
        "gap_decay_s",
        "_segment_columns",
    }
)
_OPS = ("predict", "update_markers", "update_imus", "initialise", "reset", "restore")


@dataclass
class _Checkpoint:
    state: dict[str, Any]
    jerk_psd: np.ndarray
    chart: Any

    @classmethod
    def of(cls, ekf: MotionEKF) -> _Checkpoint:
        state = {k: copy.deepcopy(v) for k, v in vars(ekf).items() if k not in _NOT_STATE and not callable(v)}
        return cls(state, ekf.plant.jerk_psd.copy(), [c.state() for c in filter_charts(ekf)])

    def restore(self, ekf: MotionEKF) -> None:
        for key, value in self.state.items():
            setattr(ekf, key, copy.deepcopy(value))
        ekf.plant.jerk_psd = self.jerk_psd.copy()
        for chart, state in zip(filter_charts(ekf), self.chart, strict=True):
            chart.set_state(state)

    @property
    def nbytes(self) -> int:
        return sum(v.nbytes for v in self.state.values() if isinstance(v, np.ndarray)) + self.jerk_psd.nbytes


@dataclass
class _Entry:
    position: int  # the estimate was made after ops[:position]
    estimate: Estimate
    wrenches: dict[str, np.ndarray]


@dataclass
class SmoothingStats:
    """What the fixed-interval pass did and cost."""

    estimates: int = 0
    smoothed: int = 0
    nodes: int = 0
    pieces: int = 0
    recentrings: int = 0
    segments: int = 0
    log_bytes: int = 0
    checkpoint_bytes: int = 0
    peak_segment_bytes: int = 0
    recompute_s: float = 0.0
    backward_s: float = 0.0
    output_s: float = 0.0
    recorded_s: float = 0.0  # stamp span of the recording
    notes: list[str] = field(default_factory=list)

    @property
    def memory_bytes(self) -> int:
        """Peak state memory: log + checkpoints + one segment of nodes."""
        return self.log_bytes + self.checkpoint_bytes + self.peak_segment_bytes

    def summary(self) -> str:
        minutes = max(self.recorded_s / 60.0, 1e-9)
        return (
            f"smoothed {self.smoothed} of {self.estimates} estimates over {self.nodes} filter steps in "
            f"{self.pieces} piece(s) ({self.recentrings} chart re-centrings); state memory "
            f"{self.memory_bytes / 1e6:.1f} MB = log {self.log_bytes / 1e6:.1f} + checkpoints "
            f"{self.checkpoint_bytes / 1e6:.1f} + one segment {self.peak_segment_bytes / 1e6:.1f} "
            f"({(self.log_bytes + self.checkpoint_bytes) / 1e6 / minutes:.1f} MB per minute of recording "
            "+ the segment); "
            f"backward pass {self.recompute_s + self.backward_s + self.output_s:.1f} s (re-filtering "
            f"{self.recompute_s:.1f}, RTS {self.backward_s:.1f}, outputs {self.output_s:.1f})"
        )


class FixedIntervalSmoother:
    """``replay --smooth``: records the pipeline's pass; :meth:`smoothed` runs the backward pass.

    Install with ``FixedIntervalSmoother(pipeline)`` before the first measurement; the pipeline
    publishes its filtered estimates as usual meanwhile.
    """

    def __init__(self, pipeline: Pipeline, checkpoint_steps: int = 256) -> None:
        if pipeline.config.alignment.smooth_lagged_data:
            raise ConfigError(
                "replay --smooth and alignment.smooth_lagged_data do not go together (the smoother already "
                "uses every measurement); set alignment.smooth_lagged_data: false."
            )
        self.checkpoint_steps = int(checkpoint_steps)
        self.ops: list[tuple] = []
        self.entries: list[_Entry] = []
        self.stats = SmoothingStats()
        self._since_checkpoint = 0
        self._ekf: MotionEKF | None = None
        self._last_covariance: np.ndarray | None = None
        self._repeated: dict[tuple, np.ndarray] = {}
        self._flags: list[tuple[float, np.ndarray]] = []  # (predict stamp, unobserved coordinates) when they change
        self._schedule: GapSchedule | None = None
        self.pipeline = pipeline
        pipeline.smoother = self
        self.attach(pipeline)
        self._initial = _Checkpoint.of(pipeline.ekf)

    # -- the pipeline's protocol
    def attach(self, pipeline: Pipeline) -> None:
        ekf = pipeline.ekf
        if self._ekf is not None and ekf is not self._ekf:
            raise ConfigError("a smoothed replay cannot change the calibration or filter settings while it runs.")
        self._ekf = ekf
        ekf.observer = None  # (a fixed-lag smoother the pipeline made is replaced by this one)
        ekf.oscillator = False  # the RTS pass knows the decay's transitions only
        for name in _OPS:
            setattr(ekf, name, self._logged(name, getattr(type(ekf), name).__get__(ekf)))

    def register(self, estimate: Estimate) -> None:
        self.entries.append(_Entry(len(self.ops), estimate, _wrenches(self.pipeline)))

    def release(self, estimates: list[Estimate]) -> list[Estimate]:
        return estimates

    def finish(self) -> list[Estimate]:
        return []

    # -- forward pass: the operation log
    def _logged(self, name: str, method):
        ops = self.ops

        if name == "predict":

            def predict(time_s: float) -> None:
                ekf = self._ekf
                assert ekf is not None  # attach() came first
                if ekf.time_s is not None and float(time_s) > ekf.time_s:
                    if self._since_checkpoint >= self.checkpoint_steps:
                        ops.append(("checkpoint", _Checkpoint.of(ekf)))
                        self._since_checkpoint = 0
                    self._since_checkpoint += 1
                    unobserved = ekf.unobserved
                    if self._flags and np.array_equal(self._flags[-1][1], unobserved):
                        pass
                    else:
                        self._flags.append((float(time_s), unobserved.copy()))
                ops.append(("predict", float(time_s)))
                return method(time_s)

            return predict
        if name == "update_markers":

            def update_markers(indices, positions, std):
                ops.append(("update_markers", self._same(indices), np.array(positions), self._same(std)))
                return method(indices, positions, std)

            return update_markers
        if name == "update_imus":

            def update_imus(indices, gyro, accel, covariance, time_offsets_s=None):
                covariance = np.asarray(covariance)
                if self._last_covariance is not None and np.array_equal(covariance, self._last_covariance):
                    stored = self._last_covariance  # the same noise sample after sample: stored once
                else:
                    stored = self._last_covariance = covariance.copy()
                ops.append(
                    (
                        "update_imus",
                        self._same(indices),
                        np.array(gyro),
                        None if accel is None else np.array(accel),
                        stored,
                        None if time_offsets_s is None else np.array(time_offsets_s),  # an IMU window's
                    )
                )
                return method(indices, gyro, accel, covariance, time_offsets_s)

            return update_imus
        if name == "initialise":

            def initialise(time_s: float, z: np.ndarray) -> None:
                ops.append(("initialise", float(time_s), np.array(z)))
                return method(time_s, z)

            return initialise
        if name == "reset":

            def reset() -> None:
                ops.append(("reset",))
                return method()

            return reset

        def restore(snapshot) -> None:
            ops.append(("restore", snapshot))
            return method(snapshot)

        return restore

    def _same(self, array: np.ndarray) -> np.ndarray:
        """A copy of ``array``, or the stored copy of an equal array (marker sets and noise repeat
        frame after frame: stored once)."""
        array = np.asarray(array)
        key = (array.dtype.str, array.shape)
        previous = self._repeated.get(key)
        if previous is not None and np.array_equal(previous, array):
            return previous
        stored = self._repeated[key] = array.copy()
        return stored

    def memory(self) -> tuple[int, int]:
        """(bytes of the operation log, bytes of the checkpoints) so far; shared arrays once."""
        seen: set[int] = set()
        log = checkpoints = 0
        for op in self.ops:
            if op[0] == "checkpoint":
                checkpoints += op[1].nbytes
                continue
            for a in op[1:]:
                if isinstance(a, np.ndarray) and id(a) not in seen:
                    seen.add(id(a))
                    log += a.nbytes
            log += 8 * len(op)
        return log, checkpoints

    # -- backward pass
    def _replica(self) -> MotionEKF:
        pipeline = self.pipeline
        model = pipeline.model
        ekf = MotionEKF(model, pipeline.config.filter)  # its own measurement model and Pinocchio copy
        ekf.oscillator = False  # as the forward pass (attach)
        if self._schedule is not None:
            ekf.gap_decay_s = self._schedule
        return ekf

    def _refilter_long_gaps(self) -> None:
        """Gaps longer than ``long_gap_s`` (the forward pass's unobserved coordinates): the pass
        is filtered again with their own decay times (:class:`GapSchedule`), with new checkpoints;
        the backward pass then smooths that pass. Nothing to do (no cost) without such a gap."""
        config = self.pipeline.config.filter
        if not isinstance(config, SmoothingFilterConfig) or config.long_gap_s <= 0.0 or not self._flags:
            return
        if any(op[0] == "restore" for op in self.ops):
            self.stats.notes.append("long gaps not re-filtered: the pass restored snapshots")
            return
        schedule = GapSchedule.of(self._flags, self.ops_end_s(), config, _root(self.pipeline.model))
        if schedule is None:
            return
        self._schedule = schedule
        replica = self._replica()
        self._initial.restore(replica)  # the pass's own start: the pipeline's filter before its first step
        new_ops: list[tuple] = []
        moved = np.zeros(len(self.ops) + 1, dtype=int)
        since = 0
        for k, op in enumerate(self.ops):
            moved[k] = len(new_ops)
            if op[0] == "checkpoint":
                continue
            if op[0] == "predict" and replica.time_s is not None and op[1] > replica.time_s:
                if since >= self.checkpoint_steps:
                    new_ops.append(("checkpoint", _Checkpoint.of(replica)))
                    since = 0
                since += 1
            new_ops.append(op)
            self._run(replica, op)
        moved[len(self.ops)] = len(new_ops)
        for entry in self.entries:
            entry.position = int(moved[entry.position])
        self.ops = new_ops
        root = f" ({config.long_gap_root_s:g} s with every marker gone)" if config.long_gap_root_s > 0.0 else ""
        self.stats.notes.append(f"re-filtered for {schedule.count} gap(s) longer than {config.long_gap_s:g} s{root}")

    def ops_end_s(self) -> float:
        return max((op[1] for op in self.ops if op[0] == "predict"), default=0.0)

    @staticmethod
    def _run(ekf: MotionEKF, op: tuple) -> None:
        kind = op[0]
        if kind == "predict":
            ekf.predict(op[1])
        elif kind == "update_markers":
            ekf.update_markers(op[1], op[2], op[3])
        elif kind == "update_imus":
            ekf.update_imus(op[1], op[2], op[3], op[4], op[5])
        elif kind == "initialise":
            ekf.initialise(op[1], op[2])
        elif kind == "reset":
            ekf.reset()
        elif kind == "restore":
            ekf.restore(op[1])

    def _jerk_response_starts(self, starts: list[int], ends: list[int]) -> list[np.ndarray | None]:
        """``D⁺`` (estimation/smoother.py: the filter error's covariance from the observed
        coordinates' jerk alone) at each segment's first node, by one more forward pass over the
        segments (None for the first segment: its pieces start at an initialisation, D = 0)."""
        replica = self._replica()
        out: list[np.ndarray | None] = [None]
        for s in range(len(starts) - 1):
            recorder = NodeRecorder()
            replica.observer = None
            (self._initial if s == 0 else self.ops[starts[s]][1]).restore(replica)
            replica.observer = recorder
            if s > 0:
                recorder.start(replica)
            for p in range(starts[s] + (1 if s > 0 else 0), ends[s]):
                self._run(replica, self.ops[p])
            recorder.sync(replica)
            pieces = [*recorder.pieces, *([recorder.nodes] if recorder.nodes else [])]
            D_end: np.ndarray | None = None
            for i, piece in enumerate(pieces):
                carried = out[s] if s > 0 and i == 0 else None
                D_end = forward_jerk_response(piece, np.zeros_like(piece[0].P) if carried is None else carried)[-1]
            out.append(D_end if recorder.nodes else None)
        return out

    def smoothed(self) -> list[Estimate]:
        """The smoothed estimates, one per filtered estimate, in the same order."""
        stats = self.stats
        stats.log_bytes, stats.checkpoint_bytes = self.memory()
        began = time.perf_counter()
        self._refilter_long_gaps()
        stats.recompute_s += time.perf_counter() - began
        ops, entries = self.ops, self.entries
        stats.estimates = len(entries)
        if entries:
            stats.recorded_s = entries[-1].estimate.stamp_s - entries[0].estimate.stamp_s
        starts = [0] + [k for k, op in enumerate(ops) if op[0] == "checkpoint"]
        ends = [*starts[1:], len(ops)]
        stats.segments = len(starts)
        converter = OutputConverter(self.pipeline)
        result: list[Estimate | None] = [None] * len(entries)
        began = time.perf_counter()
        response_starts = (
            self._jerk_response_starts(starts, ends)
            if not getattr(self.pipeline.config.filter, "torque_std_observed_jerk", True)
            else None
        )
        stats.recompute_s += time.perf_counter() - began
        replica = self._replica()
        positions = [e.position for e in entries]
        carry: tuple[np.ndarray, np.ndarray] | None = None  # smoothed state at the next segment's start
        carry_response: JerkResponse | None = None  # and its observed-jerk response (response_starts)
        for s in range(len(starts) - 1, -1, -1):
            start, end = starts[s], ends[s]
            final = s == len(starts) - 1
            began = time.perf_counter()
            recorder = NodeRecorder()
            replica.observer = None
            (self._initial if s == 0 else ops[start][1]).restore(replica)
            replica.observer = recorder
            if s > 0:
                recorder.start(replica)
            lo = int(np.searchsorted(positions, start, side="left"))
            hi = int(np.searchsorted(positions, end, side="right" if final else "left"))
            e = lo
            tags: dict[int, list[int]] = {}  # id(node) → entry indices
            for p in range(start + (1 if s > 0 else 0), end):
                while e < hi and positions[e] <= p:
                    node = recorder.sync(replica)
                    if node is not None:
                        tags.setdefault(id(node), []).append(e)
                    e += 1
                self._run(replica, ops[p])
            while e < hi:
                node = recorder.sync(replica)
                if node is not None:
                    tags.setdefault(id(node), []).append(e)
                e += 1
            recorder.sync(replica)
            if not final:
                check = ops[end][1].state
                if not (np.array_equal(check["x"], replica.x) and np.array_equal(check["P"], replica.P)):
                    raise RuntimeError(
                        f"re-filtering segment {s} did not reproduce the forward pass (the filter has state "
                        "the checkpoint does not copy)"
                    )
            open_piece = recorder.nodes
            pieces = [*recorder.pieces, *([open_piece] if open_piece else [])]
            stats.peak_segment_bytes = max(stats.peak_segment_bytes, sum(n.nbytes for p in pieces for n in p))
            stats.recompute_s += time.perf_counter() - began
            carry_out = None
            carry_response_out = None
            for i in range(len(pieces) - 1, -1, -1):
                piece = pieces[i]
                is_open = piece is open_piece
                tagged = [k for k, node in enumerate(piece) if id(node) in tags]
                if is_open and final:
                    last, x_end, P_end = len(piece) - 1, None, None
                elif is_open and carry is not None:
                    last, (x_end, P_end) = len(piece) - 1, carry
                elif tagged:
                    last, x_end, P_end = tagged[-1], None, None
                else:
                    continue
                shared = int(s > 0 and i == 0)  # the first node is the previous segment's last
                stats.nodes += last + 1 - shared
                stats.recentrings += sum(isinstance(node.transition, ChartTransition) for node in piece[: last + 1])
                began = time.perf_counter()
                x0 = P0 = None
                response0 = None
                if response_starts is None:
                    steps = ((k, x, P, None) for k, x, P in smooth_piece(piece[: last + 1], x_end, P_end))
                else:
                    start_D = response_starts[s] if s > 0 and i == 0 else None
                    if start_D is None:
                        start_D = np.zeros_like(piece[0].P)
                    D = forward_jerk_response(piece[: last + 1], start_D)
                    later = carry_response if x_end is not None and carry_response is not None else None
                    steps = smooth_piece_with_jerk_response(
                        piece[: last + 1], D, later or JerkResponse.at_end(D[-1]), x_end, P_end
                    )
                for k, x, P, response in steps:
                    for index in tags.get(id(piece[k]), ()):
                        out_began = time.perf_counter()
                        entry = entries[index]
                        P_effort = None if response is None else P - response.smoothed
                        result[index] = converter.estimate(
                            x, P, piece[k].reference, entry.wrenches, entry.estimate, P_effort
                        )
                        stats.output_s += time.perf_counter() - out_began
                    x0, P0, response0 = x, P, response
                stats.backward_s += time.perf_counter() - began
                if s > 0 and i == 0:
                    assert x0 is not None and P0 is not None  # the piece has its shared first node
                    carry_out = (x0, P0)
                    carry_response_out = response0
            carry = carry_out
            carry_response = carry_response_out
        stats.backward_s -= stats.output_s
        stats.pieces = sum(op[0] == "initialise" for op in ops)
        missing = [k for k, r in enumerate(result) if r is None]
        if missing:
            stats.notes.append(f"{len(missing)} estimates without a filter node: published as filtered")
        stats.smoothed = len(entries) - len(missing)
        return [r if r is not None else entries[k].estimate for k, r in enumerate(result)]
