"""The smoothed pass's prior on motion it was not tuned for (pipeline/smoothing.py): its coordinates
keep the adaptive process noise up to the causal filter's ceiling, growing only on gross
inconsistency (``smoothing.adaptive_process_noise_imu`` where an IMU is in use,
``smoothing.adaptive_process_noise_without_imu`` elsewhere), so a fast hand-held object is smoothed,
not lost. A model without joints is smoothed on the causal filter's own prior
(``smoothing.causal_prior_without_joints``); the other tests run the rigid body with the stiff prior
of a body's root (:func:`_stiff`)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from biomech_ekf.bench.baselines import push_in_stamp_order
from biomech_ekf.evaluation import TimeSeries, score, series_from_estimates
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.pipeline import Pipeline, PipelineConfig, Variant
from biomech_ekf.pipeline.smoothing import FixedIntervalSmoother, SmoothingConfig, smoothing_pipeline_config
from biomech_ekf.simulation.session import SimulationConfig, simulate_session


def _stiff(**settings: object) -> SmoothingConfig:
    """The smoothing prior of a model with joints (``causal_prior_without_joints`` off): the rigid body
    here is the light stand-in for a body's root, whose prior is the stiff one."""
    return SmoothingConfig(causal_prior_without_joints=False, **settings)  # type: ignore[arg-type]


def _passes(model: BodyModel, session, variant: Variant, smoothing: SmoothingConfig | None):
    """(estimates, pipeline): the causal filter (``smoothing`` None) or ``replay --smooth``."""
    config = PipelineConfig(variant=variant)
    if smoothing is not None:
        config = smoothing_pipeline_config(config, model, smoothing)
    pipeline = Pipeline(model, config, session.gyro_biases if variant is not Variant.MARKERS else None)
    smoother = FixedIntervalSmoother(pipeline) if smoothing is not None else None
    estimates = push_in_stamp_order(pipeline, session.marker_frames, session.imu_samples)
    return (smoother.smoothed() if smoother is not None else estimates), pipeline


def _assert_identical(on: list, off: list, fields: tuple[str, ...]) -> None:
    """The two passes' estimates the same, to the bit, in each of ``fields``."""
    assert len(on) == len(off)
    for a, b in zip(on, off, strict=True):
        for name in fields:
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


def _rotation_error_deg(model: BodyModel, estimates, truth: TimeSeries, start_s: float, end_s: float) -> float:
    series = series_from_estimates(estimates)
    result = score(
        series, truth, model.coordinate_kinds, model.coordinate_groups,
        mask=(series.times_s >= start_s) & (series.times_s <= end_s),
    )  # fmt: skip
    rotation = [i for i, g in enumerate(model.coordinate_groups) if g == "root_rotation"]
    return float(np.sqrt(np.mean(result.rms["position"][rotation] ** 2)))


def _stress_session(model: BodyModel, duration_s: float, speed_factor: float, **overrides):
    """The simulator's stress motion of ``model`` after a 1 s still stand (no IMU-case markers unless
    ``overrides`` say otherwise)."""
    settings = dict(seed=1, still_s=1.0, include_cluster_markers=False) | overrides
    return simulate_session(
        model,
        SimulationConfig(duration_s=duration_s, motion_style="stress", speed_factor=speed_factor, **settings),
    )


@pytest.fixture(scope="module")
def fast_hand_held(rigid_body_model: BodyModel):
    """The stress suite's hand-held object at 2×: rotation rates up to ~7 rad/s."""
    session = _stress_session(rigid_body_model, 6.0, 2.0)
    return session, session.truth_series()


def test_fast_hand_held_is_smoothed_not_lost(rigid_body_model: BodyModel, fast_hand_held) -> None:
    """The smoothed orientation is no worse than the causal filter's; with the smoothed pass's stiff
    root prior and no adaptation (the flag off) it was several times worse, its gyro samples
    down-weighted for disagreeing with a prior no fast motion fits."""
    session, truth = fast_hand_held
    causal, _ = _passes(rigid_body_model, session, Variant.FULL, None)
    smoothed, pipeline = _passes(rigid_body_model, session, Variant.FULL, _stiff())
    fixed_prior = _stiff(adaptive_process_noise_imu=False, adaptive_process_noise_without_imu=False)
    stiff, stiff_pipeline = _passes(rigid_body_model, session, Variant.FULL, fixed_prior)
    errors = [_rotation_error_deg(rigid_body_model, e, truth, 1.0, 5.7) for e in (causal, smoothed, stiff)]
    assert errors[1] <= errors[0], errors
    assert errors[2] > 2.0 * errors[0], errors  # what the flag fixes
    assert pipeline.stats.downweighted_imu_samples < stiff_pipeline.stats.downweighted_imu_samples


def test_fast_hand_held_markers_only_is_smoothed_not_lost(rigid_body_model: BodyModel, fast_hand_held) -> None:
    """Markers only, every coordinate follows the smoothed pass's growth rule
    (``smoothing.adaptive_process_noise_without_imu``): within 1.5× the causal filter's orientation
    error. Without it the stiff root prior lagged the fast object by degrees (1.8° against the causal
    filter's 0.18°; at 3× 4.7° with 5 re-initialisations)."""
    session, truth = fast_hand_held
    causal, _ = _passes(rigid_body_model, session, Variant.MARKERS, None)
    smoothed, pipeline = _passes(rigid_body_model, session, Variant.MARKERS, _stiff())
    stiff, _ = _passes(rigid_body_model, session, Variant.MARKERS, _stiff(adaptive_process_noise_without_imu=False))
    errors = [_rotation_error_deg(rigid_body_model, e, truth, 1.0, 5.7) for e in (causal, smoothed, stiff)]
    assert errors[1] <= 1.5 * errors[0], errors
    assert errors[2] > 4.0 * errors[0], errors  # what the flag fixes
    assert pipeline.stats.resets == 0


def test_without_the_rule_elsewhere_the_markers_only_pass_ignores_the_imu_flag(
    rigid_body_model: BodyModel, fast_hand_held
) -> None:
    """With ``adaptive_process_noise_without_imu`` off, no coordinate of a markers-only pass adapts:
    it is the same with ``adaptive_process_noise_imu`` on and off, to the bit."""
    session, _ = fast_hand_held
    own = _stiff(adaptive_process_noise_without_imu=False)
    on, _ = _passes(rigid_body_model, session, Variant.MARKERS, own)
    off, _ = _passes(
        rigid_body_model,
        session,
        Variant.MARKERS,
        _stiff(adaptive_process_noise_without_imu=False, adaptive_process_noise_imu=False),
    )
    _assert_identical(on, off, ("position", "acceleration", "position_std"))


def test_long_gap_refilter_keeps_the_imu_coordinates(rigid_body_model: BodyModel) -> None:
    """A 5 s marker gap with gyros only: the root translation is unobserved (a long gap, filtered
    again), its rotation is not. The re-filtered pass starts from the forward pass's own filter —
    which knows its IMU coordinates and lets them adapt — not from a fresh one (which did not: the
    rotation was then ~8× worse than without the re-filtering)."""
    session = _stress_session(rigid_body_model, 12.0, 2.0, gaps=(("body", 4.0, 5.0),))
    truth = session.truth_series()
    refiltered, _ = _passes(rigid_body_model, session, Variant.GYRO, _stiff())
    plain, _ = _passes(rigid_body_model, session, Variant.GYRO, _stiff(long_gap_s=0.0))
    errors = [_rotation_error_deg(rigid_body_model, e, truth, 1.0, 11.7) for e in (refiltered, plain)]
    assert errors[0] <= 1.1 * errors[1], errors


def test_without_a_total_marker_gap_the_root_keeps_the_smoothing_prior(
    rigid_body_model: BodyModel, fast_hand_held
) -> None:
    """``smoothing.marker_gap_causal_root`` acts only where no marker is used for over 0.1 s: a
    session without such a gap is smoothed the same with it on and off, to the bit."""
    session, _ = fast_hand_held
    on, _ = _passes(rigid_body_model, session, Variant.FULL, _stiff())
    off, _ = _passes(rigid_body_model, session, Variant.FULL, _stiff(marker_gap_causal_root=False))
    _assert_identical(on, off, ("position", "acceleration"))


def test_a_total_marker_gap_is_bridged_on_the_causal_root_densities(rigid_body_model: BodyModel) -> None:
    """A 10 s total marker gap in the hand-held object's fast motion (2×), full variant: on the
    smoothed pass's stiff root prior (× 0.01) the IMUs' rotation and acceleration disagree with it
    all gap long and the smoothed orientation was ~2× the causal filter's error (0.125° against
    0.067°, docs/benchmarks.md 6o); on the causal root densities while no marker is used it is below
    the causal filter's."""
    start_s, gap_s = 15.0, 10.0
    session = _stress_session(
        rigid_body_model, 32.0, 2.0, seed=5, onset_s=0.5, include_cluster_markers=True, gaps=(("all", start_s, gap_s),)
    )
    truth = session.truth_series()
    causal, _ = _passes(rigid_body_model, session, Variant.FULL, None)
    bridged, _ = _passes(rigid_body_model, session, Variant.FULL, _stiff())
    stiff, _ = _passes(rigid_body_model, session, Variant.FULL, _stiff(marker_gap_causal_root=False))
    end_s = start_s + gap_s
    errors = [_rotation_error_deg(rigid_body_model, e, truth, start_s, end_s) for e in (causal, bridged, stiff)]
    assert errors[1] <= errors[0], errors
    assert errors[2] > 1.5 * errors[1], errors  # what the causal densities in the gap fix


def test_the_causal_root_in_a_gap_is_for_the_imu_variants(rigid_body_model: BodyModel) -> None:
    """The weights are the causal root densities over the smoothed pass's (1 / 0.01) on the root, 1
    elsewhere, with IMUs in use; markers only (nothing carries the root through the gap) none."""
    model = rigid_body_model
    root = np.isin(model.coordinate_groups, ["root_translation", "root_rotation"])
    for variant in (Variant.GYRO, Variant.FULL):
        weights = smoothing_pipeline_config(PipelineConfig(variant=variant), model, _stiff()).filter
        np.testing.assert_allclose(np.asarray(weights.marker_gap_jerk_weights)[root], 100.0)
        np.testing.assert_array_equal(np.asarray(weights.marker_gap_jerk_weights)[~root], 1.0)
    markers = smoothing_pipeline_config(PipelineConfig(variant=Variant.MARKERS), model, _stiff()).filter
    assert markers.marker_gap_jerk_weights is None
    off = _stiff(marker_gap_causal_root=False)
    assert smoothing_pipeline_config(PipelineConfig(), model, off).filter.marker_gap_jerk_weights is None


def test_a_total_marker_gap_is_bridged_not_extrapolated(rigid_body_model: BodyModel) -> None:
    """Markers only, every marker gone for 1 s and 0.5 s on an object turning fast (3× the stress speed):
    the root's gaps are long from smoothing.long_gap_root_s (0.4 s), so the smoothed bridge stays within
    holding the last pose in the 1 s gap; with the 0.3 s memory of the other gaps (the flag at 0) it
    carried the ends' rates into excursions of 3–4× that (115° and 86° here)."""
    session = _stress_session(rigid_body_model, 8.0, 3.0, gaps=(("all", 4.0, 1.0), ("all", 6.0, 0.5)))
    truth = session.truth_series()
    model = rigid_body_model
    data = model.create_data()
    body = model.pin_model.frames[model.segments["body"]].parentJoint

    def rotation(z: np.ndarray) -> np.ndarray:
        pin.forwardKinematics(model.pin_model, data, model.q_from_z(z))
        return data.oMi[body].rotation.copy()

    def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
        return float(np.degrees(np.arccos(np.clip((np.trace(a.T @ b) - 1.0) / 2.0, -1.0, 1.0))))

    def gap_errors(estimates) -> list[tuple[float, float]]:
        """(bridge, hold) rotation RMS in each gap."""
        times = np.array([e.stamp_s for e in estimates])
        index = np.searchsorted(truth.times_s, times - 1e-9)
        out = []
        for start, length in ((4.0, 1.0), (6.0, 0.5)):
            inside = np.flatnonzero((times >= start) & (times < start + length))
            held = rotation(estimates[np.flatnonzero(times < start)[-1]].position)
            true = [rotation(truth.position[index[k]]) for k in inside]
            bridge = [angle_deg(rotation(estimates[k].position), r) for k, r in zip(inside, true, strict=True)]
            hold = [angle_deg(held, r) for r in true]
            out.append((float(np.sqrt(np.mean(np.square(bridge)))), float(np.sqrt(np.mean(np.square(hold))))))
        return out

    bridged, _ = _passes(model, session, Variant.MARKERS, _stiff())
    extrapolated, _ = _passes(model, session, Variant.MARKERS, _stiff(long_gap_root_s=0.0))
    now, before = gap_errors(bridged), gap_errors(extrapolated)
    assert now[0][0] <= now[0][1], now  # the 1 s gap within holding the last pose
    assert now[0][0] < 0.5 * before[0][0] and now[1][0] < 0.5 * before[1][0], (now, before)


def test_a_rigid_body_is_smoothed_on_the_causal_prior(rigid_body_model: BodyModel, fast_hand_held) -> None:
    """A model without joints (no joint torque to smooth for) gets the causal filter's densities and
    adaptation in the smoothed pass (``smoothing.causal_prior_without_joints``): markers only, the fast
    hand-held object's smoothed orientation is below the causal filter's and below the stiff prior's."""
    session, truth = fast_hand_held
    config = smoothing_pipeline_config(PipelineConfig(variant=Variant.MARKERS), rigid_body_model, SmoothingConfig())
    causal_filter = PipelineConfig().filter
    assert config.filter.jerk_psd_root_rotation == causal_filter.jerk_psd_root_rotation
    causal, _ = _passes(rigid_body_model, session, Variant.MARKERS, None)
    smoothed, pipeline = _passes(rigid_body_model, session, Variant.MARKERS, SmoothingConfig())
    stiff, _ = _passes(rigid_body_model, session, Variant.MARKERS, _stiff())
    errors = [_rotation_error_deg(rigid_body_model, e, truth, 1.0, 5.7) for e in (causal, smoothed, stiff)]
    assert errors[1] < 0.9 * errors[0] and errors[1] < errors[2], errors
    assert pipeline.stats.resets == 0
