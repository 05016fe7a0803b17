"""The smoothed pass through segment gaps (pipeline/smoothing.py, estimation/ekf.py): long gaps
re-filtered with a short, stationary memory; a segment without its markers keeps an adaptive
process noise so its std covers the error."""

from __future__ import annotations

import numpy as np

from biomech_ekf.evaluation import TimeSeries, series_from_estimates
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.pipeline import Pipeline, PipelineConfig, Variant
from biomech_ekf.pipeline.smoothing import (
    FixedIntervalSmoother,
    GapSchedule,
    SmoothingConfig,
    smoothing_filter_config,
    smoothing_pipeline_config,
)


def _smoothed(model, frames, smoothing: SmoothingConfig):
    config = smoothing_pipeline_config(PipelineConfig(variant=Variant.MARKERS), model, smoothing)
    pipeline = Pipeline(model, config)
    smoother = FixedIntervalSmoother(pipeline)
    for frame in frames:
        pipeline.push(frame, frame.stamp_s)
    pipeline.flush()
    return smoother.smoothed(), smoother


def _session(model, target: str, start: float, length: float, seed: int = 1):
    from biomech_ekf.simulation.session import SimulationConfig, simulate_session

    session = simulate_session(
        model,
        SimulationConfig(
            duration_s=start + length + 2.0, seed=seed, include_cluster_markers=False, gaps=((target, start, length),)
        ),
    )
    t = session.marker_truth
    return session, TimeSeries(t.times, session.coordinate_names, t.z, t.zd, t.zdd, t.tau)


def _errors(estimates, truth: TimeSeries, columns, mask) -> tuple[float, float]:
    """(RMS angle error, share within ±2 std) on ``columns`` where ``mask(t)``."""
    s = series_from_estimates(estimates)
    index = np.searchsorted(truth.times_s, s.times_s - 1e-9)
    error = (s.position - truth.position[index])[mask(s.times_s)][:, columns]
    std = np.array([e.position_std for e in estimates])[mask(s.times_s)][:, columns]
    return float(np.sqrt(np.mean(error**2))), float(np.mean(np.abs(error) <= 2.0 * std))


def test_gap_schedule_shortens_only_long_gaps(rigid_body_model: BodyModel) -> None:
    """A coordinate's gap longer than long_gap_s gets unobserved_decay_s (long_gap_s / L)^p, a
    shorter one (and every other coordinate) the configured time; no long gap: no schedule. The
    root's gaps (every marker gone) are long from long_gap_root_s (the rigid body: all its
    coordinates are the root's; 0 here, then 0.4)."""
    config = smoothing_filter_config(
        PipelineConfig().filter,
        rigid_body_model,
        SmoothingConfig(unobserved_decay_s=0.3, long_gap_s=1.0, long_gap_root_s=0.0),
    )
    n = rigid_body_model.n
    flags = [(0.0, np.zeros(n, bool)), (1.0, np.eye(n, dtype=bool)[0]), (3.0, np.zeros(n, bool))]
    flags += [(4.0, np.eye(n, dtype=bool)[1]), (4.5, np.zeros(n, bool))]
    schedule = GapSchedule.of(flags, 6.0, config)
    assert schedule is not None and schedule.count == 2
    long = 0.3 * (1.0 / (2.0 + config.unobserved_after_s)) ** config.long_gap_exponent
    np.testing.assert_allclose(schedule(2.0)[0], long)
    assert schedule(2.0)[1] == 0.3 and schedule(4.2)[1] == 0.3 and schedule(5.0)[0] == 0.3
    assert GapSchedule.of(flags[3:], 6.0, config) is None  # only a 0.5 s gap
    root = smoothing_filter_config(
        PipelineConfig().filter, rigid_body_model, SmoothingConfig(unobserved_decay_s=0.3, long_gap_s=1.0)
    )
    assert root.long_gap_root_s == 0.4
    schedule = GapSchedule.of(flags[3:], 6.0, root, np.ones(n, dtype=bool))
    assert schedule is not None  # the 0.5 s gap is a long one for the root
    np.testing.assert_allclose(
        schedule(4.2)[1], 0.3 * (0.4 / (0.5 + root.unobserved_after_s)) ** root.long_gap_exponent
    )


def test_long_gap_is_no_worse_than_interpolation(full_body_model: BodyModel) -> None:
    """A 2 s gap of the left forearm's markers (wholly unobserved): the smoothed elbow is no worse
    than the standard pipeline's interpolation. Without the re-filtered long gap (long_gap_s = 0)
    the 0.3 s memory of the rates carries the entry and exit velocities into an excursion (the
    benchmark: 11.7° against 6.4°)."""
    from biomech_ekf.bench.baselines import standard_pipeline

    model = full_body_model
    start, length = 5.0, 2.0
    session, truth = _session(model, "l_forearm", start, length)
    columns = model.segment_coordinates("l_forearm")
    inside = lambda t: (t >= start) & (t < start + length)  # noqa: E731
    smoothed, smoother = _smoothed(model, session.marker_frames, SmoothingConfig())
    error, cover = _errors(smoothed, truth, columns, inside)
    pipeline = standard_pipeline(model, session.marker_frames)
    index = np.searchsorted(truth.times_s, pipeline.times_s - 1e-9)
    e = (pipeline.position - truth.position[index])[inside(pipeline.times_s)][:, columns]
    interpolated = float(np.sqrt(np.mean(e**2)))
    assert error <= interpolated, (error, interpolated)
    assert cover >= 0.9
    assert any("re-filtered" in note for note in smoother.stats.notes)


def test_unseen_segment_std_covers_the_error(full_body_model: BodyModel) -> None:
    """A 1 s gap of the right shank's markers: the knee is seen only through the thigh and foot
    markers. With the stiff prior alone its smoothed std is too narrow (≈ 75 % within ±2 std); the
    adaptive process noise of an unseen segment (unseen_process_noise_max) makes it cover."""
    model = full_body_model
    start, length = 5.0, 1.0
    session, truth = _session(model, "r_shank", start, length)
    columns = model.segment_coordinates("r_shank")
    inside = lambda t: (t >= start) & (t < start + length)  # noqa: E731
    smoothed, _ = _smoothed(model, session.marker_frames, SmoothingConfig())
    _, cover = _errors(smoothed, truth, columns, inside)
    assert 0.9 <= cover <= 1.0, cover
