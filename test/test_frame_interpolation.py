"""``output.imu_interpolation_max_s``: a marker frame between two IMU updates is published after the
later one, its accelerations interpolated between theirs and its torques recomputed from them."""

from __future__ import annotations

import dataclasses

import numpy as np
from pipeline_runs import push_in_arrival_order, score_after_onset

from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.pipeline import PipelineConfig, Variant
from biomech_ekf.pipeline.pipeline import Pipeline
from biomech_ekf.simulation.session import SimulatedSession, SimulationConfig, simulate_session


def _session(
    model: BodyModel, marker_rate_hz: float, imu_rate_hz: float, imu_phase_spread_s: float = 0.0
) -> SimulatedSession:
    config = SimulationConfig(
        imu_phase_spread_s=imu_phase_spread_s,
        duration_s=4.0,
        still_s=1.0,
        onset_s=0.5,
        seed=4,
        marker_rate_hz=marker_rate_hz,
        imu_rate_hz=imu_rate_hz,
        motion_style="stress",
        speed_factor=2.0,
    )
    return simulate_session(model, config)


def _run(model: BodyModel, session: SimulatedSession, max_interval_s: float, arrival_delay_s=None, after_frame_s=None):
    config = PipelineConfig(variant=Variant.FULL, imu_interpolation_max_s=max_interval_s)
    if after_frame_s is not None:
        config.alignment = dataclasses.replace(config.alignment, imu_after_frame_s=after_frame_s)
    pipeline = Pipeline(model, config, session.gyro_biases)
    return push_in_arrival_order(pipeline, session, arrival_delay_s), pipeline


def _rms(model: BodyModel, estimates, session: SimulatedSession) -> dict[str, float]:
    result = score_after_onset(model, estimates, session)
    return {q: float(np.sqrt(np.mean(result.rms[q] ** 2))) for q in ("position", "acceleration", "effort")}


def test_frames_between_imu_stamps_get_interpolated_accelerations_and_better_torques(
    rigid_body_model: BodyModel,
) -> None:
    """Markers 120 Hz, IMUs 100 Hz: 4 frames in 5 fall between two IMU stamps."""
    model = rigid_body_model
    session = _session(model, 120.0, 100.0)
    filtered, _ = _run(model, session, 0.0, after_frame_s=0.0)  # each frame with the IMU samples before it
    off, _ = _run(model, session, 0.0)  # ... and the one just after it (alignment.imu_after_frame_s)
    on, pipeline = _run(model, session, 0.025)
    assert [e.stamp_s for e in on] == [e.stamp_s for e in filtered], "every frame, at its stamp, in order"
    for a, b in zip(on, filtered, strict=True):  # the filter is the same: only accelerations and torques move
        np.testing.assert_array_equal(a.position, b.position)
        np.testing.assert_array_equal(a.velocity, b.velocity)
    stats = pipeline.stats
    between = sum(1 for e in on if abs(e.stamp_s * 100.0 - round(e.stamp_s * 100.0)) > 1e-6)
    assert stats.frames_interpolated >= between - 5, (stats.frames_interpolated, between)
    assert stats.held_frames_published_as_filtered <= 2  # at most the last frame, at the end
    before, after = _rms(model, off, session), _rms(model, on, session)
    assert after["acceleration"] < 0.8 * before["acceleration"], (before, after)
    assert after["effort"] < 0.7 * before["effort"], (before, after)
    assert after["effort"] < 0.7 * _rms(model, filtered, session)["effort"]
    from biomech_ekf.cli.replay import summary_lines
    from biomech_ekf.pipeline import diagnostics

    assert any("output.imu_interpolation_max_s" in line for line in summary_lines(pipeline))
    assert diagnostics.statuses(pipeline)[-1].values["frames_interpolated"] == str(stats.frames_interpolated)


def test_synchronised_imus_and_markers_only_are_unchanged(rigid_body_model: BodyModel) -> None:
    """IMUs sampled with the frames: every frame coincides with an IMU update, nothing is held."""
    model = rigid_body_model
    session = _session(model, 100.0, 200.0)
    off, _ = _run(model, session, 0.0)
    on, pipeline = _run(model, session, 0.025)
    assert pipeline.stats.frames_interpolated == 0
    assert len(on) == len(off)
    for a, b in zip(on, off, strict=True):
        assert a.stamp_s == b.stamp_s
        np.testing.assert_array_equal(a.acceleration, b.acceleration)
        np.testing.assert_array_equal(a.effort, b.effort)
    config = PipelineConfig(variant=Variant.MARKERS, imu_interpolation_max_s=0.025)
    markers = Pipeline(model, config)
    assert push_in_arrival_order(markers, session, None), "markers only publishes at once"
    assert markers.stats.frames_interpolated == 0


def test_a_frame_at_an_update_that_lacked_an_imu_is_published_at_once(full_body_model: BodyModel) -> None:
    """Synchronised IMUs, the left foot's losing its sample at every frame's stamp for 1.5 s (a
    wireless IMU): the frame still coincides with an IMU update (the other twelve), where the
    interpolation's weight is 0, so it is published at once with the filter's estimate after its own
    marker update, as without interpolation (before: held for the next update, its z̈ replaced by the
    one before its marker update, every such frame counted as interpolated)."""
    model = full_body_model
    session = _session(model, 100.0, 200.0)
    lost = {round(f.stamp_s, 9) for f in session.marker_frames if 2.0 <= f.stamp_s < 3.5}
    kept = [s for s in session.imu_samples if not (s.frame_id == "l_foot_imu" and round(s.stamp_s, 9) in lost)]
    assert len(session.imu_samples) - len(kept) == len(lost) >= 100
    lossy = dataclasses.replace(session, imu_samples=kept)
    off, _ = _run(model, lossy, 0.0, after_frame_s=0.0)
    on, pipeline = _run(model, lossy, 0.025, after_frame_s=0.0)
    assert pipeline.stats.frames_interpolated == pipeline.stats.held_frames_published_as_filtered == 0
    assert [e.stamp_s for e in on] == [e.stamp_s for e in off]
    for a, b in zip(on, off, strict=True):
        np.testing.assert_array_equal(a.acceleration, b.acceleration)


def test_live_arrival_gives_the_replay_and_silent_imus_release_held_frames(rigid_body_model: BodyModel) -> None:
    model = rigid_body_model
    session = _session(model, 120.0, 100.0)
    replayed, _ = _run(model, session, 0.025)
    rng = np.random.default_rng(3)
    delays = rng.uniform(0.0, 0.02, len(session.marker_frames) + len(session.imu_samples))
    live, _ = _run(model, session, 0.025, delays)
    assert [e.stamp_s for e in live] == [e.stamp_s for e in replayed]
    for a, b in zip(live, replayed, strict=True):
        np.testing.assert_allclose(a.effort, b.effort, rtol=0, atol=1e-9)
    # the IMUs stop at 2.5 s: the frames after keep coming, at once, none lost
    cut = dataclasses.replace(session, imu_samples=[s for s in session.imu_samples if s.stamp_s < 2.5])
    estimates, pipeline = _run(model, cut, 0.025)
    assert [e.stamp_s for e in estimates] == [e.stamp_s for e in replayed]
    assert pipeline.stats.held_frames_published_as_filtered >= 1


def test_unsynchronised_imus_keep_the_samples_just_after_each_frame(full_body_model: BodyModel) -> None:
    """IMUs each on its own phase: no single IMU stamp to interpolate between; the frame takes
    each IMU's sample nearest it (alignment.imu_after_frame_s), exactly as without interpolation."""
    model = full_body_model
    session = _session(model, 100.0, 200.0, imu_phase_spread_s=0.0049)
    off, _ = _run(model, session, 0.0)
    on, pipeline = _run(model, session, 0.025)
    assert pipeline.stats.frames_interpolated == 0
    assert pipeline.stats.imu_samples_after_frame > 0
    assert len(on) == len(off)
    for a, b in zip(on, off, strict=True):
        np.testing.assert_array_equal(a.effort, b.effort)


def test_live_a_frame_held_when_the_streams_stop_is_published_by_the_timer(rigid_body_model: BodyModel) -> None:
    model = rigid_body_model
    session = _session(model, 120.0, 100.0)
    pipeline = Pipeline(model, PipelineConfig(variant=Variant.FULL), session.gyro_biases)
    items = sorted([*session.marker_frames, *session.imu_samples], key=lambda m: m.stamp_s)
    last_frame_s = max(f.stamp_s for f in session.marker_frames)
    items = [m for m in items if m.stamp_s <= last_frame_s]  # the streams stop at the last frame
    live = [e for m in items for e in pipeline.push(m, m.stamp_s)]
    assert pipeline._interpolation is not None and pipeline._interpolation.held, "the last frame waits"
    live += pipeline.poll(last_frame_s + 0.01)
    assert live[-1].stamp_s < last_frame_s, "not before the interval and max_delay_s have passed"
    live += pipeline.poll(last_frame_s + 0.3)  # the aligner releases it (max_delay_s); held from then
    live += pipeline.poll(last_frame_s + 1.0)
    stamps = np.array([e.stamp_s for e in live])
    assert last_frame_s in stamps  # then predicted through the silence of every stream (output.rate_hz)
    assert np.sum(stamps > last_frame_s) == pipeline.stats.silence_estimates > 0
    assert pipeline.stats.held_frames_published_as_filtered >= 1
    assert [e.stamp_s for e in live] == sorted({e.stamp_s for e in live}), "each once, in order"


def test_frames_across_a_chart_recentring_are_interpolated_too(rigid_body_model: BodyModel) -> None:
    """A body turning about a tilted axis, its root chart re-centred every second or so: the
    states before a re-centring are mapped into the new chart, so no held frame is left as filtered
    (the last one aside) and the root's accelerations improve at no frame's expense."""
    from test_root_chart import Tumble

    model = rigid_body_model
    config = SimulationConfig(duration_s=4.0, seed=2, dropout_probability=0.0, marker_rate_hz=120.0, imu_rate_hz=100.0)
    session = simulate_session(model, config, motion=Tumble(rate=4.0, tilt=(1.0, 0.4, 0.2)))
    lookahead, _ = _run(model, session, 0.0)
    on, pipeline = _run(model, session, 0.025)
    assert pipeline.stats.root_chart_recentrings >= 3
    assert pipeline.stats.held_frames_published_as_filtered <= 1
    truth = session.marker_truth
    row = {round(float(t), 6): k for k, t in enumerate(truth.times)}

    def errors(estimates) -> np.ndarray:
        rows = [row[round(e.stamp_s, 6)] for e in estimates]
        keep = truth.times[rows] > 0.5
        return np.array([e.acceleration for e in estimates])[keep, 3:] - truth.zdd[rows][keep, 3:]

    before, after = errors(lookahead), errors(on)
    assert np.sqrt(np.mean(after**2)) < 0.9 * np.sqrt(np.mean(before**2))
    assert np.abs(after).max() < 1.1 * np.abs(before).max(), "no frame worse at a re-centring"
