"""Issue 8: estimates keep flowing through a total marker loss (full variant, full-body model).

The same simulated session, every marker hidden for 2 s, replayed from two bags: one where the
mocap bridge sends empty ``MarkerArray`` messages while nothing is visible (occluded frames
stamped at arrival), and one where the marker source falls silent (no message at all; the
pipeline's ``output_rate_hz`` takes over). Both must publish estimates through the gap, at the
marker rate and at the output rate with their own stamps, and follow the truth there.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from biomech_ekf.bag.reader import iter_raw
from biomech_ekf.bag.writer import BagWriter
from biomech_ekf.evaluation import TimeSeries, score, series_from_estimates
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.msgs import conversions as cv
from biomech_ekf.msgs import typestore as ts
from biomech_ekf.pipeline import Pipeline, PipelineConfig, Variant
from biomech_ekf.pipeline.replay import ReplayResult, replay_bag
from biomech_ekf.simulation.bag_export import MARKER_TOPIC, write_session_bag
from biomech_ekf.simulation.session import SimulatedSession, SimulationConfig, simulate_session

GAP_START_S, GAP_S = 3.0, 2.0
RATE_HZ = 100.0  # the simulated marker rate and the default output.rate_hz


@pytest.fixture(scope="module")
def session(full_body_model: BodyModel) -> SimulatedSession:
    config = SimulationConfig(duration_s=6.5, seed=8, dropout_probability=0.0, gaps=(("all", GAP_START_S, GAP_S),))
    return simulate_session(full_body_model, config)


@pytest.fixture(scope="module")
def bags(tmp_path_factory: pytest.TempPathFactory, full_body_model: BodyModel, session: SimulatedSession):
    """(silent bag, bag with empty MarkerArrays during the gap, stamps of the gap's frames)."""
    root = tmp_path_factory.mktemp("marker_loss")
    silent = write_session_bag(session, full_body_model, root / "silent")  # no message without a visible marker
    gap_stamps = [f.stamp_s for f in session.marker_frames if not np.isfinite(f.positions_m).any()]
    assert len(gap_stamps) == round(GAP_S * RATE_HZ)
    empty = root / "empty"
    items = [(log_ns, topic, msgtype, raw) for topic, msgtype, log_ns, raw in iter_raw(silent)]
    nothing = ts.serialize(ts.message_class(ts.MARKER_ARRAY)(markers=[]))
    items += [(cv.ns_from_seconds(t), MARKER_TOPIC, ts.MARKER_ARRAY, nothing) for t in gap_stamps]
    items.sort(key=lambda item: item[0])
    with BagWriter(empty) as bag:
        for topic, msgtype in dict((topic, msgtype) for _, topic, msgtype, _ in items).items():
            bag.add_topic(topic, msgtype)
        for log_ns, topic, _, raw in items:
            bag.write_raw(topic, log_ns, raw)
    return silent, empty, np.array(gap_stamps)


def _replay(path: Path, model: BodyModel, session: SimulatedSession, rate_hz: float = RATE_HZ) -> ReplayResult:
    config = PipelineConfig(variant=Variant.FULL, output_rate_hz=rate_hz)
    return replay_bag(path, model, config, session.gyro_biases)


def _in_gap(times: np.ndarray) -> np.ndarray:
    return (times >= GAP_START_S) & (times < GAP_START_S + GAP_S)


def _gap_angle_rms_deg(model: BodyModel, session: SimulatedSession, series: TimeSeries) -> float:
    truth = session.imu_truth  # at the IMU stamps, which include the marker stamps
    reference = TimeSeries(truth.times, session.coordinate_names, truth.z, truth.zd, truth.zdd, truth.tau)
    result = score(series, reference, model.coordinate_kinds, model.coordinate_groups, mask=_in_gap(series.times_s))
    assert result.samples == int(_in_gap(series.times_s).sum())  # every estimate in the gap was scored
    return result.overall("position")


def test_empty_marker_arrays_keep_the_estimates_at_the_marker_rate(
    full_body_model: BodyModel, session: SimulatedSession, bags
) -> None:
    _, empty, gap_stamps = bags
    result = _replay(empty, full_body_model, session)
    stats = result.pipeline.stats
    assert stats.arrival_stamped_frames == gap_stamps.size
    assert stats.rate_estimates == 0  # a marker frame every 10 ms, empty or not: no IMU-stamped output
    series = series_from_estimates(result.estimates)
    np.testing.assert_allclose(series.times_s[_in_gap(series.times_s)], gap_stamps, atol=1e-9)
    angle = _gap_angle_rms_deg(full_body_model, session, series)
    assert angle <= 1.0, f"joint-angle RMS {angle:.2f}° through 2 s without any marker"


def test_a_silent_marker_source_does_not_stop_the_output(
    full_body_model: BodyModel, session: SimulatedSession, bags
) -> None:
    silent, _, gap_stamps = bags
    result = _replay(silent, full_body_model, session)
    stats = result.pipeline.stats
    assert stats.arrival_stamped_frames == 0
    series = series_from_estimates(result.estimates)
    inside = series.times_s[_in_gap(series.times_s)]
    assert stats.rate_estimates == inside.size
    assert abs(inside.size - gap_stamps.size) <= 2  # at the output rate (100 Hz) ...
    np.testing.assert_allclose(np.diff(inside), 1.0 / RATE_HZ, atol=1e-9)
    # ... from the first IMU stamp more than 1.5 marker periods after the last frame (200 Hz IMUs: 20 ms)
    assert np.diff(series.times_s).max() <= 2.0 / RATE_HZ + 1e-6
    assert np.diff(series.times_s).min() > 0.0  # never two estimates at one stamp
    imu_stamps = {round(s.stamp_s, 9) for s in session.imu_samples}
    assert {round(t, 9) for t in inside} <= imu_stamps  # each at the stamp of its IMU update
    angle = _gap_angle_rms_deg(full_body_model, session, series)
    assert angle <= 1.0, f"joint-angle RMS {angle:.2f}° through 2 s of a silent marker source"

    off = _replay(silent, full_body_model, session, rate_hz=0.0)  # output.rate_hz: 0 = the old behaviour
    times = series_from_estimates(off.estimates).times_s
    assert not _in_gap(times).any() and off.pipeline.stats.rate_estimates == 0


def test_markers_slower_than_the_output_rate_are_the_only_output(full_body_model: BodyModel) -> None:
    """A 60 Hz mocap with 200 Hz IMUs and output.rate_hz = 100: estimates at the marker stamps
    only (no IMU-stamped ones in between, none twice at one stamp)."""
    session = simulate_session(full_body_model, SimulationConfig(duration_s=4.0, seed=3, marker_rate_hz=60.0))
    config = PipelineConfig(variant=Variant.FULL, output_rate_hz=RATE_HZ)
    pipeline = Pipeline(full_body_model, config, session.gyro_biases)
    estimates = []
    for measurement in session.measurements:
        estimates += pipeline.push(measurement, measurement.stamp_s)
    estimates += pipeline.flush()
    stamps = np.array([e.stamp_s for e in estimates])
    assert pipeline.stats.rate_estimates == 0
    assert np.all(np.diff(stamps) > 0.0)
    marker_stamps = {round(f.stamp_s, 9) for f in session.marker_frames}
    assert {round(t, 9) for t in stamps} <= marker_stamps


def test_a_silent_marker_source_does_not_stop_the_markers_only_output(
    full_body_model: BodyModel, session: SimulatedSession, bags
) -> None:
    """Markers only, no message in the gap and no IMU to give a clock: the replay predicts an
    estimate every output period through the silence, the same as for empty frames, and the filter
    takes the markers back after it."""
    silent, empty, gap_stamps = bags
    config = PipelineConfig(variant=Variant.MARKERS, output_rate_hz=RATE_HZ)
    result = replay_bag(silent, full_body_model, config)
    stats = result.pipeline.stats
    series = series_from_estimates(result.estimates)
    inside = series.times_s[_in_gap(series.times_s)]
    assert stats.silence_estimates == inside.size and stats.rate_estimates == 0
    assert abs(inside.size - gap_stamps.size) <= 1
    np.testing.assert_allclose(np.diff(series.times_s), 1.0 / RATE_HZ, atol=1e-6)  # one per period, gap or not
    with_empty = series_from_estimates(replay_bag(empty, full_body_model, config).estimates)
    np.testing.assert_array_equal(series.times_s, with_empty.times_s)  # stamped on the same nanoseconds
    np.testing.assert_allclose(series.position, with_empty.position, rtol=0.0, atol=1e-9)
    after = series.times_s >= GAP_START_S + GAP_S + 0.5
    truth = session.marker_truth
    reference = TimeSeries(truth.times, session.coordinate_names, truth.z, truth.zd, truth.zdd, truth.tau)
    recovered = score(
        series, reference, full_body_model.coordinate_kinds, full_body_model.coordinate_groups, mask=after
    )
    assert recovered.overall("position") < 1.0

    off = replay_bag(silent, full_body_model, PipelineConfig(variant=Variant.MARKERS, output_rate_hz=0.0))
    assert not _in_gap(series_from_estimates(off.estimates).times_s).any()
    assert off.pipeline.stats.silence_estimates == 0


def test_live_the_poll_timer_predicts_through_a_silent_marker_source(
    full_body_model: BodyModel, session: SimulatedSession
) -> None:
    """Live (arrival = stamp + 5 ms): polled every 20 ms through the silence, the pipeline
    publishes estimates up to the stamp clock now less max_delay_s; the frames after the silence
    are taken, a frame stamped inside what was predicted is late and counted."""
    config = PipelineConfig(variant=Variant.MARKERS, output_rate_hz=RATE_HZ)
    pipeline = Pipeline(full_body_model, config)
    lead_s, max_delay_s = 0.005, config.alignment.max_delay_s
    visible = [f for f in session.marker_frames if np.isfinite(f.positions_m).any()]
    before = [f for f in visible if f.stamp_s < GAP_START_S]
    after = [f for f in visible if f.stamp_s >= GAP_START_S + GAP_S]
    for frame in before:
        pipeline.push(frame, frame.stamp_s + lead_s)
    last_s = before[-1].stamp_s
    polled: list = []
    now_s = last_s + lead_s
    while now_s < GAP_START_S + GAP_S + lead_s:
        now_s += 0.02
        out = pipeline.poll(now_s)
        assert all(e.stamp_s <= now_s - lead_s - max_delay_s + 1e-9 for e in out)  # never ahead of the clock
        polled += out
    stamps = np.array([e.stamp_s for e in polled])
    assert stamps.size == pipeline.stats.silence_estimates > 0.9 * GAP_S * RATE_HZ
    np.testing.assert_allclose(np.diff(np.concatenate([[last_s], stamps])), 1.0 / RATE_HZ, atol=1e-6)
    late_before = pipeline.stats.sources["markers"].late
    stale = session.marker_frames[np.searchsorted([f.stamp_s for f in session.marker_frames], stamps[-1]) - 5]
    assert pipeline.push(stale, now_s) == [] and pipeline.stats.sources["markers"].late == late_before + 1
    resumed = np.array([e.stamp_s for frame in after for e in pipeline.push(frame, frame.stamp_s + lead_s)])
    # the rest of the silence (predicted when its first frame came), then one estimate per frame
    assert resumed[0] > stamps[-1] and np.all(np.diff(resumed) > 0.0)
    assert resumed.size == len(after) + pipeline.stats.silence_estimates - stamps.size
    assert np.all(np.diff(np.concatenate([stamps, resumed])) <= 1.0 / RATE_HZ + 1e-6)


STALL_LEAD_S = 0.005  # arrival = stamp + this, live


def _stalled(model: BodyModel, session: SimulatedSession, stall_s: float, share: float):
    """Live, markers only: the frames before the gap, the first ``share`` of them pushed on time,
    then polled every 20 ms through a stall of ``stall_s``. (pipeline, frames after the stall, the
    arrival when they resume, the estimates the polls gave)."""
    pipeline = Pipeline(model, PipelineConfig(variant=Variant.MARKERS, output_rate_hz=RATE_HZ))
    frames = [f for f in session.marker_frames if np.isfinite(f.positions_m).any() and f.stamp_s < GAP_START_S]
    stall_at = int(len(frames) * share)
    for frame in frames[:stall_at]:
        pipeline.push(frame, frame.stamp_s + STALL_LEAD_S)
    now_s = frames[stall_at - 1].stamp_s + STALL_LEAD_S
    resume_s = now_s + stall_s
    polled = []
    while now_s < resume_s:
        now_s += 0.02
        polled += pipeline.poll(now_s)
    return pipeline, frames[stall_at:], resume_s, polled


def test_live_a_stall_shorter_than_the_sensor_timeout_is_waited_for(
    full_body_model: BodyModel, session: SimulatedSession
) -> None:
    """Live, frames held up for less than alignment.sensor_timeout_s (a transport or the process
    stalled) come to an aligner that has not moved past them: polled through a 0.3 s stall, nothing is
    predicted and every frame after it is fused, none late. Filled from max_delay_s on, as before,
    the frames of the stall came late and were dropped."""
    alignment = PipelineConfig().alignment
    assert alignment.max_delay_s < 0.3 < alignment.sensor_timeout_s
    pipeline, after, resume_s, polled = _stalled(full_body_model, session, 0.3, 0.5)
    assert polled == []
    estimates = [e for f in after for e in pipeline.push(f, max(resume_s, f.stamp_s + STALL_LEAD_S))]
    assert pipeline.stats.silence_estimates == 0
    assert pipeline.stats.sources["markers"].late == 0
    assert len(estimates) == len(after)


def test_live_late_frames_after_a_fill_keep_the_source_heard(
    full_body_model: BodyModel, session: SimulatedSession
) -> None:
    """Live, a 0.8 s stall (beyond alignment.sensor_timeout_s) is filled; the frames held up in it
    then arrive stamped inside the fill, late (counted). They still say the source is not silent:
    the next polls predict nothing more (taken from frames on time only, each poll filled on and
    made the frames behind it late in turn)."""
    pipeline, after, resume_s, polled = _stalled(full_body_model, session, 0.8, 1.0 / 3.0)
    filled = pipeline.stats.silence_estimates
    assert filled == len(polled) > 0
    held = [f for f in after if f.stamp_s + STALL_LEAD_S <= resume_s]  # what the stall held up
    for k, frame in enumerate(held):  # a burst: 1 ms apart, each poll in between
        pipeline.push(frame, resume_s + 0.001 * k)
        assert pipeline.poll(resume_s + 0.001 * k + 0.0005) == []
    assert pipeline.stats.silence_estimates == filled
    assert pipeline.stats.sources["markers"].late > 0
