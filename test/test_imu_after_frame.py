"""``alignment.imu_after_frame_s``: a marker frame waits for the IMU samples just after it, and
its update takes each one nearer to it than its IMU's previous sample (predicted forward to its
stamp), so the estimate at the frame has the IMU sample nearest it."""

from __future__ import annotations

import dataclasses

import numpy as np
from pipeline_runs import push_in_arrival_order, score_after_onset

from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.pipeline import PipelineConfig, Variant
from biomech_ekf.pipeline.pipeline import Pipeline
from biomech_ekf.pipeline.time_alignment import AlignmentConfig, TimeAligner
from biomech_ekf.simulation.session import SimulatedSession, SimulationConfig, simulate_session

AFTER_S = AlignmentConfig().imu_after_frame_s


# --- the aligner: hold, then release with what follows -----------------------------------------
def _stamps(released: list[tuple[str, float]]) -> list[tuple[str, float]]:
    return [(source, round(stamp, 6)) for source, stamp in released]


def test_a_frame_goes_with_the_first_sample_after_it_of_one_imu_or_synchronised_ones() -> None:
    """One IMU source (or several at one stamp): its first sample after the frame is the only
    candidate, so the frame goes when it comes, as early as without a lookahead."""
    aligner: TimeAligner[float] = TimeAligner(AlignmentConfig())
    push = aligner.push
    assert _stamps(push("imu", 0.000, 0.000, 0.000, follows=True).released) == [("imu", 0.0)]
    assert push("markers", 0.010, 0.010, 0.010, last_at_stamp=True, lookahead_s=0.005).released == []
    assert _stamps(push("imu", 0.012, 0.012, 0.012, follows=True).released) == [("markers", 0.01), ("imu", 0.012)]
    # a sample at the frame's stamp: released before it, and the frame goes at once (nothing follows)
    assert push("markers", 0.020, 0.020, 0.020, last_at_stamp=True, lookahead_s=0.005).released == []
    assert _stamps(push("imu", 0.020, 0.020, 0.020, follows=True).released) == [("imu", 0.02), ("markers", 0.02)]
    # two synchronised IMUs: the frame waits for both to reach the common stamp
    sync: TimeAligner[float] = TimeAligner(AlignmentConfig())
    for name in ("a", "b"):
        sync.push(name, 0.000, 0.000, 0.000, follows=True)
    sync.push("markers", 0.010, 0.010, 0.010, last_at_stamp=True, lookahead_s=0.005)
    assert sync.push("a", 0.011, 0.011, 0.011, follows=True).released == [], "b has not reached the frame"
    assert _stamps(sync.push("b", 0.011, 0.011, 0.011, follows=True).released) == [
        ("markers", 0.01),
        ("a", 0.011),
        ("b", 0.011),
    ]


def _pushed(aligner: TimeAligner[float], source: str, stamps_ms: list[float]) -> list[tuple[str, float]]:
    """An IMU source's samples pushed at arrival = stamp: what they released."""
    released = []
    for stamp_ms in stamps_ms:
        stamp = stamp_ms / 1000.0
        released += aligner.push(source, stamp, stamp, stamp, follows=True).released
    return _stamps(released)


def _from_frame(released: list[tuple[str, float]]) -> list[tuple[str, float]]:
    """What was released from the marker frame on ([] without it)."""
    frames = [k for k, (source, _) in enumerate(released) if source == "markers"]
    return released[frames[0] :] if frames else []


def test_unsynchronised_imus_release_a_frame_once_each_sent_its_first_sample_after_it() -> None:
    """200 Hz IMUs on their own phases: each one's next sample is past the lookahead once its first
    after the frame has come, so the frame goes with those, without waiting for the lookahead."""
    aligner: TimeAligner[float] = TimeAligner(AlignmentConfig())
    _pushed(aligner, "a", [1.0, 6.0])
    _pushed(aligner, "b", [3.0, 8.0])
    aligner.push("markers", 0.010, 0.010, 0.010, last_at_stamp=True, lookahead_s=0.005)
    assert _from_frame(_pushed(aligner, "a", [11.0])) == [], "b has not reached the frame"
    assert _from_frame(_pushed(aligner, "b", [13.0])) == [("markers", 0.01), ("a", 0.011), ("b", 0.013)]


def test_fast_unsynchronised_imus_hold_a_frame_until_nothing_can_come_inside_it_or_max_delay() -> None:
    """400 Hz IMUs on their own phases: each may send a second sample inside the lookahead; the
    frame waits, here until max_delay_s (a source silent from then on)."""
    config = AlignmentConfig()
    aligner: TimeAligner[float] = TimeAligner(config)
    _pushed(aligner, "a", [0.5, 3.0, 5.5, 8.0])
    _pushed(aligner, "b", [1.5, 4.0, 6.5, 9.0])
    aligner.push("markers", 0.010, 0.010, 0.010, last_at_stamp=True, lookahead_s=0.005)
    assert _from_frame(_pushed(aligner, "a", [10.5])) == []
    assert _from_frame(_pushed(aligner, "b", [11.5])) == [], "a at 10.5, b at 11.5 ms: either may send before 15 ms"
    assert aligner.poll(0.010 + 0.5 * config.max_delay_s) == []
    assert _stamps(aligner.poll(0.010 + config.max_delay_s)) == [("markers", 0.01), ("a", 0.0105), ("b", 0.0115)]
    # with a's next sample past the lookahead, b alone stands below it: the frame goes up to b's stamp
    again: TimeAligner[float] = TimeAligner(config)
    _pushed(again, "a", [0.5, 3.0, 5.5, 8.0])
    _pushed(again, "b", [1.5, 4.0, 6.5, 9.0])
    again.push("markers", 0.010, 0.010, 0.010, last_at_stamp=True, lookahead_s=0.005)
    assert _from_frame(_pushed(again, "a", [10.5]) + _pushed(again, "b", [11.5])) == []
    assert _from_frame(_pushed(again, "a", [13.0])) == [("markers", 0.01), ("a", 0.0105), ("b", 0.0115)]


def test_force_plates_never_hold_a_frame_for_its_lookahead_nor_become_late() -> None:
    """A source that does not follow (a 1 kHz plate) only has to reach what follows the frame."""
    aligner: TimeAligner[float] = TimeAligner(AlignmentConfig())
    aligner.push("imu", 0.000, 0.000, 0.000, follows=True)
    for k in range(11):
        aligner.push("plate", k / 1000, k / 1000, k / 1000)
    aligner.push("markers", 0.010, 0.010, 0.010, last_at_stamp=True, lookahead_s=0.005)
    released = _stamps(aligner.push("imu", 0.011, 0.011, 0.011, follows=True).released)
    assert released == [("plate", k / 1000) for k in range(1, 11)], "the plate is at 10 ms: the frame waits"
    released = _stamps(aligner.push("plate", 0.011, 0.011, 0.011).released)
    assert released == [("markers", 0.01), ("imu", 0.011), ("plate", 0.011)]
    assert sum(state.late for state in aligner.sources.values()) == 0


def test_what_follows_a_frame_stops_at_its_own_sources_next() -> None:
    aligner: TimeAligner[float] = TimeAligner(AlignmentConfig())
    for name in ("a", "b"):
        aligner.push(name, 0.000, 0.000, 0.000, follows=True)
    aligner.push("markers", 0.010, 0.010, 0.010, last_at_stamp=True, lookahead_s=0.005)
    aligner.push("markers", 0.013, 0.013, 0.013, last_at_stamp=True, lookahead_s=0.005)
    assert aligner.push("a", 0.011, 0.014, 0.011, follows=True).released == []
    released = _stamps(aligner.push("b", 0.012, 0.014, 0.012, follows=True).released)
    assert released == [("markers", 0.01), ("a", 0.011), ("b", 0.012)], "not past the next frame"
    assert aligner.push("a", 0.014, 0.015, 0.014, follows=True).released == []
    # a (3 ms apart now) may send another before 18 ms, b sent its first after 13 ms: the frame waits
    assert aligner.push("b", 0.016, 0.016, 0.016, follows=True).released == []
    assert aligner.buffered == 3  # the 13 ms frame, a 14 ms, b 16 ms


# Bad values of alignment.imu_after_frame_s, and 0 turning it off: test_imu_windows.py
# (test_an_impossible_window_is_a_config_error, one parametrisation for both alignment windows).


# --- the pipeline: the sample nearest each frame in its estimate ------------------------------
def _session(model: BodyModel, imu_phase_s: float) -> SimulatedSession:
    """Markers at 100 Hz, IMUs at 200 Hz sampled (and stamped) ``imu_phase_s`` after the frames."""
    config = SimulationConfig(duration_s=4.0, still_s=1.0, onset_s=0.5, seed=4, imu_time_offset_s=imu_phase_s)
    return simulate_session(model, config)


def _run(
    model: BodyModel,
    session: SimulatedSession,
    after_s: float,
    variant: Variant = Variant.FULL,
    arrival_delay_s: np.ndarray | None = None,
):
    config = PipelineConfig(variant=variant, imu_interpolation_max_s=0.0)  # the lookahead alone
    config.alignment = dataclasses.replace(config.alignment, imu_after_frame_s=after_s)
    pipeline = Pipeline(model, config, session.gyro_biases)
    estimates = push_in_arrival_order(pipeline, session, arrival_delay_s)
    return estimates, pipeline


def _rms(model: BodyModel, estimates, session: SimulatedSession) -> dict[str, float]:
    result = score_after_onset(model, estimates, session)
    return {q: float(np.sqrt(np.mean(result.rms[q] ** 2))) for q in ("position", "velocity", "acceleration")}


def test_the_sample_just_after_each_frame_is_in_its_estimate_and_the_acceleration_is_better(
    rigid_body_model: BodyModel,
) -> None:
    model = rigid_body_model
    session = _session(model, imu_phase_s=0.001)  # each frame: a sample 4 ms before, one 1 ms after
    without, _ = _run(model, session, 0.0)
    with_after, pipeline = _run(model, session, AFTER_S)
    assert [e.stamp_s for e in with_after] == [e.stamp_s for e in without], "published at the frames' stamps"
    stats = pipeline.stats
    frames_running = sum(1 for e in with_after)
    assert stats.imu_samples_after_frame >= frames_running - 2, "the 1 ms sample of (nearly) every frame"
    received = sum(c.received for c in stats.sources.values() if c.imu)
    processed = sum(c.processed for c in stats.sources.values() if c.imu)
    assert processed == received, "taken into a frame's update or after it: never lost"
    from biomech_ekf.cli.replay import summary_lines
    from biomech_ekf.pipeline import diagnostics

    assert any("alignment.imu_after_frame_s" in line for line in summary_lines(pipeline))
    filter_status = diagnostics.statuses(pipeline)[-1]
    assert filter_status.values["imu_samples_after_frame"] == str(stats.imu_samples_after_frame)
    before, after = _rms(model, without, session), _rms(model, with_after, session)
    assert after["acceleration"] < 0.8 * before["acceleration"], (before, after)
    assert after["velocity"] < before["velocity"], (before, after)
    assert after["position"] < 1.1 * before["position"] + 1e-3, (before, after)


def test_a_sample_no_nearer_than_the_previous_one_waits_for_the_next_frame(rigid_body_model: BodyModel) -> None:
    """IMUs sampled with the frames: the sample 5 ms after a frame is as far as the one at it
    (0 ms before), so it is not taken forward: the estimates are those without the lookahead."""
    model = rigid_body_model
    session = _session(model, imu_phase_s=0.0)
    without, _ = _run(model, session, 0.0)
    with_after, pipeline = _run(model, session, AFTER_S)
    assert pipeline.stats.imu_samples_after_frame == 0
    assert len(with_after) == len(without)
    for a, b in zip(with_after, without, strict=True):
        assert a.stamp_s == b.stamp_s
        np.testing.assert_array_equal(a.position, b.position)


def test_an_imu_that_lost_its_sample_at_a_frame_keeps_the_one_before(rigid_body_model: BodyModel) -> None:
    """IMUs sampled with the frames, the sample at every fifth frame's stamp lost (a wireless IMU):
    the samples 5 ms before and after that frame are equally near, and the one before, already fused
    at its own stamp, stands (before: the one after was moved to the frame, predicted back without the
    jerk over 5 ms, once per lost sample). Every sample is still processed, none lost."""
    model = rigid_body_model
    session = _session(model, imu_phase_s=0.0)
    lost = {round(f.stamp_s, 9) for f in session.marker_frames[20::5]}
    kept = [s for s in session.imu_samples if round(s.stamp_s, 9) not in lost]
    assert len(session.imu_samples) - len(kept) == len(lost) > 50
    estimates, pipeline = _run(model, dataclasses.replace(session, imu_samples=kept), AFTER_S)
    assert pipeline.stats.imu_samples_after_frame == 0
    assert len(estimates) == len(session.marker_frames)
    received = sum(c.received for c in pipeline.stats.sources.values() if c.imu)
    assert sum(c.processed for c in pipeline.stats.sources.values() if c.imu) == received == len(kept)


def test_markers_only_does_not_wait_and_live_arrival_gives_the_replay(rigid_body_model: BodyModel) -> None:
    model = rigid_body_model
    session = _session(model, imu_phase_s=0.001)
    markers_off, _ = _run(model, session, 0.0, Variant.MARKERS)
    markers_on, pipeline = _run(model, session, AFTER_S, Variant.MARKERS)
    assert pipeline.stats.imu_samples_after_frame == 0
    for a, b in zip(markers_on, markers_off, strict=True):
        np.testing.assert_array_equal(a.position, b.position)
    replayed, _ = _run(model, session, AFTER_S)
    count = len(session.marker_frames) + len(session.imu_samples)
    jitter = np.random.default_rng(2).uniform(0.0, 0.03, count)
    jitter[np.array([m.stamp_s for m in (*session.marker_frames, *session.imu_samples)]) < 0.2] = 0.0
    live, pipeline = _run(model, session, AFTER_S, arrival_delay_s=jitter)
    assert sum(c.late for c in pipeline.stats.sources.values()) == 0
    assert [e.stamp_s for e in live] == [e.stamp_s for e in replayed]
    for a, b in zip(live, replayed, strict=True):
        np.testing.assert_allclose(a.position, b.position, atol=1e-12)


def test_unsynchronised_imus_live_give_the_replay(full_body_model: BodyModel) -> None:
    """13 IMUs on their own phases over 4.9 ms, 0–30 ms arrival jitter: the frames take the same
    samples as in a replay at arrival = stamp, so the estimates are the replay's."""
    model = full_body_model
    config = SimulationConfig(duration_s=3.0, still_s=1.0, onset_s=0.5, imu_phase_spread_s=0.0049, seed=3)
    session = simulate_session(model, config)
    replayed, replay_pipeline = _run(model, session, AFTER_S)
    assert replay_pipeline.stats.imu_samples_after_frame > 0
    count = len(session.marker_frames) + len(session.imu_samples)
    jitter = np.random.default_rng(8).uniform(0.0, 0.03, count)
    jitter[np.array([m.stamp_s for m in (*session.marker_frames, *session.imu_samples)]) < 0.2] = 0.0
    live, pipeline = _run(model, session, AFTER_S, arrival_delay_s=jitter)
    assert sum(c.late for c in pipeline.stats.sources.values()) == 0
    assert pipeline.stats.imu_samples_after_frame == replay_pipeline.stats.imu_samples_after_frame
    assert [e.stamp_s for e in live] == [e.stamp_s for e in replayed]
    for a, b in zip(live, replayed, strict=True):
        np.testing.assert_allclose(a.position, b.position, atol=1e-12)
