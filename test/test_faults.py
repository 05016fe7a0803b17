"""The fault suite of the input (issue 12): faults a recording or a live stream can carry.

Each case injects one fault into a short simulated session (full-body model, or the rigid body)
and pushes it through the Pipeline the node and ``replay`` run, arrival = the true time. Each
asserts the outcome: a counted rejection shown by the replay summary (``summary_lines``), no
needless re-initialisation, and the joint angles back under 1° RMS within 0.5 s of the fault's
end (against the simulation truth).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import pytest

from biomech_ekf.bag.reader import BagReader, iter_raw
from biomech_ekf.bench.stress import slipped_samples
from biomech_ekf.cli.replay import summary_lines
from biomech_ekf.estimation.ekf import FilterConfig
from biomech_ekf.evaluation import TimeSeries, score, series_from_estimates
from biomech_ekf.measurements import Estimate, ImuSample, MarkerFrame, Measurement
from biomech_ekf.model.body_model import GROUP_ROOT_ROTATION, BodyModel
from biomech_ekf.msgs import conversions as cv
from biomech_ekf.msgs import typestore as ts
from biomech_ekf.pipeline import Pipeline, PipelineConfig, Variant, diagnostics
from biomech_ekf.pipeline.imu_check import ImuCheckConfig
from biomech_ekf.pipeline.replay import replay_bag
from biomech_ekf.simulation import write_session_bag
from biomech_ekf.simulation.session import SimulatedSession, SimulationConfig, simulate_session

FAULT_START_S, FAULT_END_S, DURATION_S = 2.0, 3.0, 5.0
SETTLE_S = 0.5  # the estimate must be back within this of the fault's end
BOUND_DEG = 1.0

Arrivals = list[tuple[float, Measurement]]


@pytest.fixture(scope="module")
def gait(full_body_model: BodyModel) -> SimulatedSession:
    config = SimulationConfig(duration_s=DURATION_S, seed=4, still_s=0.5, onset_s=0.5)
    return simulate_session(full_body_model, config)


@pytest.fixture(scope="module")
def box(rigid_body_model: BodyModel) -> SimulatedSession:
    config = SimulationConfig(duration_s=DURATION_S, seed=4, still_s=0.5, onset_s=0.5)
    return simulate_session(rigid_body_model, config)


def _arrivals(
    session: SimulatedSession,
    frames: Sequence[MarkerFrame] | None = None,
    imus: Sequence[ImuSample] | None = None,
) -> Arrivals:
    """The session's measurements in stamp order, each arriving at its (true) stamp."""
    items: list[Measurement] = [*(session.marker_frames if frames is None else frames)]
    items += session.imu_samples if imus is None else imus
    order = sorted(range(len(items)), key=lambda i: (items[i].stamp_s, i))
    return [(items[i].stamp_s, items[i]) for i in order]


def _run(
    model: BodyModel, session: SimulatedSession, arrivals: Arrivals, config: PipelineConfig | None = None
) -> tuple[list[Estimate], Pipeline]:
    pipeline = Pipeline(model, config or PipelineConfig(variant=Variant.FULL), session.gyro_biases)
    estimates: list[Estimate] = []
    for arrival_s, measurement in arrivals:
        estimates += pipeline.push(measurement, arrival_s)
    estimates += pipeline.flush()
    return estimates, pipeline


def _in_fault(stamp_s: float) -> bool:
    return FAULT_START_S <= stamp_s < FAULT_END_S


def _rms_deg(
    model: BodyModel, session: SimulatedSession, estimates: list[Estimate], after_s: float, before_s: float = np.inf
) -> float:
    """Joint-angle RMS (deg) of the estimates stamped in [after_s, before_s); for a model without
    joints (the rigid body), the root rotation's."""
    truth = session.imu_truth  # at every IMU stamp, which include the marker stamps
    reference = TimeSeries(truth.times, session.coordinate_names, truth.z, truth.zd, truth.zdd, truth.tau)
    series = series_from_estimates(estimates)
    mask = (series.times_s >= after_s) & (series.times_s < before_s)
    assert mask.sum() > 10, "estimates to score"
    result = score(series, reference, model.coordinate_kinds, model.coordinate_groups, mask=mask)
    assert result.samples == int(mask.sum())
    overall = result.overall("position")
    if np.isfinite(overall):
        return overall
    rotation = np.array([g == GROUP_ROOT_ROTATION for g in model.coordinate_groups])
    return float(np.sqrt(np.mean(result.rms["position"][rotation] ** 2)))


def _settled(
    model: BodyModel, session: SimulatedSession, estimates: list[Estimate], end_s: float = FAULT_END_S
) -> None:
    rms = _rms_deg(model, session, estimates, end_s + SETTLE_S)
    assert rms < BOUND_DEG, f"{rms:.2f}° RMS from {SETTLE_S} s after the fault"


def _shown(pipeline: Pipeline, counter: str) -> int:
    """The robustness counter, as the replay summary (and /diagnostics) shows it."""
    value = pipeline.stats.robustness()[counter]
    assert f"{counter}={value};" in "\n".join(summary_lines(pipeline))
    return value


def _restamp(arrivals: Arrivals, stamp: Callable[[float, Measurement], float]) -> Arrivals:
    return [(t, dataclasses.replace(m, stamp_s=stamp(t, m))) for t, m in arrivals]


# --------------------------------------------------------------------------- clocks and stamps
def test_every_stamp_zero_is_refused_not_filtered(full_body_model: BodyModel, gait: SimulatedSession) -> None:
    """A sender whose stamps stand still (every header stamp 0): its messages after the first are
    rejected and counted, with a warning saying so; no reset, no estimates all stamped 0."""
    arrivals = _restamp(_arrivals(gait), lambda t, m: 0.0)
    estimates, pipeline = _run(full_body_model, gait, arrivals)
    assert pipeline.stats.resets == 0
    assert len(estimates) <= 1
    senders = 1 + len(full_body_model.imus)  # one marker source, one per IMU: each first message taken
    assert _shown(pipeline, "frozen_stamps_rejected") == len(arrivals) - senders
    assert any("stamps stand still" in w and "'markers'" in w for w in pipeline.warnings)


def test_stamps_standing_still_for_a_while(full_body_model: BodyModel, gait: SimulatedSession) -> None:
    """Every stamp 0 for 1 s mid-session: nothing is filtered at stamp 0, and the estimate is back
    after the fault."""
    arrivals = _restamp(_arrivals(gait), lambda t, m: 0.0 if _in_fault(t) else m.stamp_s)
    estimates, pipeline = _run(full_body_model, gait, arrivals)
    assert np.all(np.diff([e.stamp_s for e in estimates]) > 0.0)  # none filtered at stamp 0 again
    assert _shown(pipeline, "frozen_stamps_rejected") > 0.9 * sum(_in_fault(t) for t, _ in arrivals)
    _settled(full_body_model, gait, estimates)


def test_a_forward_clock_jump_resets_like_a_backward_one(full_body_model: BodyModel, gait: SimulatedSession) -> None:
    """Every stamp 100 s ahead from 2 s on (arrival goes on): a clock jump, one reset, not a
    100 s prediction (which diverged). Every source moved: none of them disagrees."""
    jump_s = 100.0
    arrivals = _restamp(_arrivals(gait), lambda t, m: m.stamp_s + (jump_s if t >= FAULT_START_S else 0.0))
    estimates, pipeline = _run(full_body_model, gait, arrivals)
    stats = pipeline.stats
    assert stats.clock_jumps == 1 and stats.resets == 1
    assert _shown(pipeline, "clock_disagreements_rejected") == 0 and not stats.clock_disagreeing_sources
    assert not stats.divergences, dict(stats.divergences)
    assert any("jumped forwards" in w for w in pipeline.warnings)
    assert _shown(pipeline, "stamp_jumps_rejected") > 0  # before the jump was confirmed
    back = [dataclasses.replace(e, stamp_s=e.stamp_s - jump_s) if e.stamp_s > jump_s else e for e in estimates]
    _settled(full_body_model, gait, back, end_s=FAULT_START_S)


def _one_source_jumps(arrivals: Arrivals, jumps: Callable[[Measurement], bool], jump_s: float) -> Arrivals:
    """The stamps of the messages ``jumps`` picks ``jump_s`` ahead from FAULT_START_S on, for good."""
    return _restamp(arrivals, lambda t, m: m.stamp_s + (jump_s if t >= FAULT_START_S and jumps(m) else 0.0))


def test_one_imu_clock_jumping_ahead_for_good_is_rejected_not_a_reset(
    full_body_model: BodyModel, gait: SimulatedSession
) -> None:
    """One IMU restamped 100 s ahead from 2 s on, for good, while the markers and the other IMUs
    keep the old clock: its clock disagrees with the others, so the IMU is the faulty one. Its
    samples are rejected (counted, shown), one warning names it and the offset; no reset, an
    estimate for every marker frame, under 1° RMS throughout (before the fix: the confirmed jump
    reset the filter, then every other source was late: the session was lost)."""
    jump_s, imu = 100.0, "l_thigh_imu"
    arrivals = _one_source_jumps(_arrivals(gait), lambda m: isinstance(m, ImuSample) and m.frame_id == imu, jump_s)
    estimates, pipeline = _run(full_body_model, gait, arrivals)
    stats = pipeline.stats
    assert stats.clock_jumps == 0 and stats.resets == 0
    source = next(m.source for _, m in arrivals if isinstance(m, ImuSample) and m.frame_id == imu)
    jumped = sum(t >= FAULT_START_S and isinstance(m, ImuSample) and m.frame_id == imu for t, m in arrivals)
    pending, rejected = _shown(pipeline, "stamp_jumps_rejected"), _shown(pipeline, "clock_disagreements_rejected")
    assert pending + rejected == jumped and 0 < pending < 0.1 * jumped  # pending: until the other sources tell
    assert _shown(pipeline, "sources_on_a_disagreeing_clock") == 1
    assert stats.clock_disagreeing_sources.keys() == {source}
    assert stats.clock_disagreeing_sources[source] == pytest.approx(jump_s, abs=0.01)
    counters = stats.sources[source]
    assert counters.late + counters.rejected == jumped
    named = [w for w in pipeline.warnings if "clock disagrees with the other sources' by" in w]
    assert len(named) == 1 and f"'{source}'" in named[0] and "+100.0" in named[0], named
    assert len(estimates) == len(gait.marker_frames)
    assert _rms_deg(full_body_model, gait, estimates, FAULT_START_S) < BOUND_DEG
    _settled(full_body_model, gait, estimates, end_s=0.0)


def test_the_marker_clock_jumping_ahead_alone_is_rejected_the_imus_go_on(
    full_body_model: BodyModel, gait: SimulatedSession
) -> None:
    """The mocap restamped 100 s ahead from 2 s on, for good, while the 13 IMUs keep the old
    clock: one source against 13, so the marker clock is the one that disagrees. No reset at all
    (before the fix: one, then the IMUs all late); every marker frame from 2 s on rejected and
    counted, the source named; the estimate goes on from the IMUs alone (output_rate_hz) to the
    end of the session, as through any marker loss."""
    jump_s = 100.0
    arrivals = _one_source_jumps(_arrivals(gait), lambda m: isinstance(m, MarkerFrame), jump_s)
    estimates, pipeline = _run(full_body_model, gait, arrivals)
    stats = pipeline.stats
    assert stats.clock_jumps == 0 and stats.resets == 0
    jumped = sum(t >= FAULT_START_S and isinstance(m, MarkerFrame) for t, m in arrivals)
    pending, rejected = _shown(pipeline, "stamp_jumps_rejected"), _shown(pipeline, "clock_disagreements_rejected")
    assert pending + rejected == jumped and pending < 0.2 * jumped
    assert stats.clock_disagreeing_sources.keys() == {"markers"}
    assert stats.sources["markers"].processed == len(gait.marker_frames) - jumped
    assert sum("clock disagrees with the other sources' by" in w and "'markers'" in w for w in pipeline.warnings) == 1
    stamps = np.array([e.stamp_s for e in estimates])
    assert np.all(np.diff(stamps) > 0.0) and stamps.max() < DURATION_S  # none on the marker clock
    assert stamps.max() > DURATION_S - 0.05 and stats.rate_estimates > 0.9 * (DURATION_S - FAULT_START_S) * 100.0
    assert _rms_deg(full_body_model, gait, estimates, 0.5, FAULT_START_S) < BOUND_DEG
    assert _rms_deg(full_body_model, gait, estimates, FAULT_START_S) < BOUND_DEG  # 13 IMUs for 3 s
    status = next(e for e in diagnostics.statuses(pipeline) if e.name.endswith("source markers"))
    assert "clock disagrees" in status.message and status.level == diagnostics.WARN


@pytest.mark.parametrize("jumping", ["imu", "markers"])
def test_with_two_sources_the_marker_clock_wins_a_tie(
    rigid_body_model: BodyModel, box: SimulatedSession, jumping: str
) -> None:
    """Markers and one IMU, one of them restamped 100 s ahead for good: one against one, the
    marker clock is the reference. The IMU jumping: its clock disagrees (rejected, no reset). The
    markers jumping: a clock jump (one reset), and the IMU, left on the old clock, then disagrees
    with the new one (rejected, named): the filter goes on on the marker clock, never an endless
    series of resets nor every marker frame late."""
    jump_s = 100.0
    arrivals = _one_source_jumps(_arrivals(box), lambda m: isinstance(m, MarkerFrame) == (jumping == "markers"), jump_s)
    estimates, pipeline = _run(rigid_body_model, box, arrivals)
    stats = pipeline.stats
    assert stats.resets == stats.clock_jumps == (1 if jumping == "markers" else 0)
    imu_source = next(m.source for _, m in arrivals if isinstance(m, ImuSample))
    assert stats.clock_disagreeing_sources.keys() == {imu_source}
    assert _shown(pipeline, "sources_on_a_disagreeing_clock") == 1
    imus_after = sum(t >= FAULT_START_S and isinstance(m, ImuSample) for t, m in arrivals)
    counters = stats.sources[imu_source]
    before = counters.received - imus_after
    assert counters.processed + counters.late + counters.rejected == counters.received
    # the markers jumping: the IMU samples until the vote (max_delay_s) are used or dropped at the reset
    assert before <= counters.processed <= before + (20 if jumping == "markers" else 0)
    assert _shown(pipeline, "clock_disagreements_rejected") > 0.9 * imus_after
    assert _shown(pipeline, "buffered_messages_dropped_at_reset") == counters.rejected - stats.clock_disagreements
    assert sum(f"'{imu_source}': its clock disagrees" in w for w in pipeline.warnings) == 1
    pending = stats.sources["markers"].late  # marker frames rejected until the vote (max_delay_s)
    assert pending <= 12 and len(estimates) == len(box.marker_frames) - pending
    back = [dataclasses.replace(e, stamp_s=e.stamp_s - jump_s) if e.stamp_s > jump_s else e for e in estimates]
    _settled(rigid_body_model, box, back, end_s=FAULT_START_S)


def test_one_imu_sample_stamped_zero_is_late_not_a_reset(full_body_model: BodyModel, gait: SimulatedSession) -> None:
    arrivals = _arrivals(gait)
    k = next(
        k
        for k, (t, m) in enumerate(arrivals)
        if t >= FAULT_START_S and isinstance(m, ImuSample) and m.frame_id == "l_thigh_imu"
    )
    arrivals[k] = (arrivals[k][0], dataclasses.replace(arrivals[k][1], stamp_s=0.0))
    estimates, pipeline = _run(full_body_model, gait, arrivals)
    assert pipeline.stats.resets == 0 and pipeline.stats.clock_jumps == 0
    assert _shown(pipeline, "stamp_jumps_rejected") == 1
    assert pipeline.stats.sources[arrivals[k][1].source].late == 1
    assert len(estimates) == len(gait.marker_frames)
    _settled(full_body_model, gait, estimates, end_s=FAULT_START_S)


def test_duplicate_marker_frames_are_processed_and_published_once(
    full_body_model: BodyModel, gait: SimulatedSession
) -> None:
    arrivals: Arrivals = []
    duplicated = 0
    for t, m in _arrivals(gait):
        arrivals.append((t, m))
        if isinstance(m, MarkerFrame) and _in_fault(t):
            arrivals.append((t + 0.001, m))  # the same frame again, 1 ms later
            duplicated += 1
    estimates, pipeline = _run(full_body_model, gait, arrivals)
    stamps = [e.stamp_s for e in estimates]
    assert len(stamps) == len(set(stamps)) == len(gait.marker_frames)
    assert _shown(pipeline, "duplicate_messages_dropped") == duplicated
    assert pipeline.stats.sources["markers"].processed == len(gait.marker_frames)
    _settled(full_body_model, gait, estimates)


# --------------------------------------------------------------------------- marker content
def _fault_frames(session: SimulatedSession, change: Callable[[MarkerFrame], MarkerFrame]) -> list[MarkerFrame]:
    return [change(f) if _in_fault(f.stamp_s) else f for f in session.marker_frames]


def _with_rows(frame: MarkerFrame, change: Callable[[np.ndarray], None]) -> MarkerFrame:
    positions = frame.positions_m.copy()
    change(positions)
    return dataclasses.replace(frame, positions_m=positions)


@pytest.mark.parametrize("which", ["gait", "box"])
def test_a_marker_at_the_origin_is_rejected_as_impossible(
    full_body_model: BodyModel, rigid_body_model: BodyModel, gait: SimulatedSession, box: SimulatedSession, which: str
) -> None:
    """One marker at exactly (0, 0, 0) for 1 s (a driver's placeholder for a lost marker): never
    used, counted, no re-initialisation, an estimate at every frame, accurate through the fault."""
    model, session = (full_body_model, gait) if which == "gait" else (rigid_body_model, box)

    def zero(rows: np.ndarray) -> None:
        rows[0] = 0.0

    frames = _fault_frames(session, lambda f: _with_rows(f, zero))
    estimates, pipeline = _run(model, session, _arrivals(session, frames))
    assert pipeline.stats.resets == 0
    assert len(estimates) == len(frames)
    assert _shown(pipeline, "markers_at_origin_rejected") == sum(_in_fault(f.stamp_s) for f in frames)
    assert any("(0, 0, 0)" in w and session.marker_frames[0].labels[0] in w for w in pipeline.warnings)
    assert _rms_deg(model, session, estimates, FAULT_START_S, FAULT_END_S) < BOUND_DEG
    _settled(model, session, estimates)


@pytest.mark.parametrize(("which", "pair"), [("gait", ("LKNE", "RKNE")), ("box", ("RB1", "RB2"))])
def test_two_swapped_labels_are_rejected_as_a_swap(
    full_body_model: BodyModel,
    rigid_body_model: BodyModel,
    gait: SimulatedSession,
    box: SimulatedSession,
    which: str,
    pair: tuple[str, str],
) -> None:
    """Two labels swapped for 1 s: each of the two is where the other should be; both rejected
    (not re-locked after gating.relock_frames), counted, no re-initialisation."""
    model, session = (full_body_model, gait) if which == "gait" else (rigid_body_model, box)
    i, j = (session.marker_frames[0].labels.index(label) for label in pair)

    def swap(rows: np.ndarray) -> None:
        rows[[i, j]] = rows[[j, i]]

    frames = _fault_frames(session, lambda f: _with_rows(f, swap))
    estimates, pipeline = _run(model, session, _arrivals(session, frames))
    assert pipeline.stats.resets == 0
    assert len(estimates) == len(frames)
    swapped_frames = sum(_in_fault(f.stamp_s) for f in frames)
    assert _shown(pipeline, "markers_rejected_as_swapped") >= 2 * (swapped_frames - 2)
    assert _rms_deg(model, session, estimates, FAULT_START_S, FAULT_END_S) < BOUND_DEG
    _settled(model, session, estimates)


def test_marker_frames_in_millimetres_are_rejected_and_named(
    full_body_model: BodyModel, gait: SimulatedSession
) -> None:
    """The mocap switches to millimetres for 1 s: those frames are rejected with a warning that
    names the unit, counted; the IMUs carry the estimate (at output.rate_hz) meanwhile."""
    frames = _fault_frames(gait, lambda f: dataclasses.replace(f, positions_m=1000.0 * f.positions_m))
    estimates, pipeline = _run(full_body_model, gait, _arrivals(gait, frames))
    assert pipeline.stats.resets == 0
    in_mm = sum(_in_fault(f.stamp_s) for f in frames)
    assert _shown(pipeline, "millimetre_frames_rejected") == in_mm
    assert pipeline.stats.rejections["marker coordinates in millimetres"] == in_mm
    assert sum("millimetres" in w for w in pipeline.warnings) == 1
    assert sum(_in_fault(e.stamp_s) for e in estimates) >= in_mm - 2  # the output goes on
    _settled(full_body_model, gait, estimates)


def test_a_ghost_repeating_a_label_drops_that_label_only(full_body_model: BodyModel, gait: SimulatedSession) -> None:
    """A ghost carrying a label already in the frame, for 1 s, through the MarkerArray reader the
    node and replay use: the ambiguous label is dropped (counted), the frame's other markers used."""
    label = "LKNE"
    frames = []
    for f in gait.marker_frames:
        labels, positions = list(f.labels), f.positions_m
        if _in_fault(f.stamp_s):
            labels.append(label)
            positions = np.vstack([positions, positions[labels.index(label)] + [0.0, 0.15, 0.0]])
        frames.append(cv.marker_frame_from_marker_array(cv.marker_array_msg(f.stamp_s, labels, positions, "world")))
    estimates, pipeline = _run(full_body_model, gait, _arrivals(gait, frames))
    ghosted = sum(_in_fault(f.stamp_s) for f in frames)
    assert len(estimates) == len(frames)
    assert _shown(pipeline, "ambiguous_labels_dropped") == ghosted
    assert pipeline.stats.ambiguous_labels == {label: ghosted}
    assert pipeline.stats.resets == 0
    assert _rms_deg(full_body_model, gait, estimates, FAULT_START_S, FAULT_END_S) < BOUND_DEG
    _settled(full_body_model, gait, estimates)


def test_a_ghost_repeating_a_label_through_a_bag_and_the_replay(
    full_body_model: BodyModel, gait: SimulatedSession, tmp_path: Path
) -> None:
    """The ghost of the test above recorded in a rosbag2 (the project's BagWriter) for 1 s of
    frames, replayed by ``replay_bag`` (the bag reader's field-skipping MarkerArray path, as
    ``biomech-ekf replay``): no frame dropped whole (none invalid), an estimate for every marker
    frame, the ambiguous label counted under the counter the summary shows, under 1° RMS."""
    label = "LKNE"
    frames = []
    for f in gait.marker_frames:
        if _in_fault(f.stamp_s):
            row = f.positions_m[f.labels.index(label)] + [0.0, 0.15, 0.0]
            f = dataclasses.replace(f, labels=(*f.labels, label), positions_m=np.vstack([f.positions_m, row]))
        frames.append(f)
    bag = write_session_bag(dataclasses.replace(gait, marker_frames=frames), full_body_model, tmp_path / "bag")
    result = replay_bag(bag, full_body_model, PipelineConfig(variant=Variant.FULL), gait.gyro_biases)
    pipeline, estimates = result.pipeline, result.estimates
    ghosted = sum(_in_fault(f.stamp_s) for f in frames)
    assert ghosted == 100 and result.invalid_messages == {} and not pipeline.stats.rejections
    assert [e.stamp_s for e in estimates] == [f.stamp_s for f in gait.marker_frames]
    assert pipeline.stats.sources["markers"].processed == len(frames)
    assert _shown(pipeline, "ambiguous_labels_dropped") == ghosted
    assert "ambiguous_labels_dropped=100;" in "\n".join(summary_lines(pipeline, result.invalid_messages))
    assert pipeline.stats.ambiguous_labels == {label: ghosted}
    assert sum(f"'{label}' came more than once" in w for w in pipeline.warnings) == 1
    assert pipeline.stats.resets == 0
    # the reader's field-skipping path and the type store's message give the same frames
    with BagReader(bag) as reader:
        read = [m for _, m in reader.read_measurements("/markers", imu_topics=[]) if _in_fault(m.stamp_s)]
    generic = [
        cv.marker_frame_from_marker_array(ts.deserialize(raw, msgtype))
        for _, msgtype, _, raw in iter_raw(bag, ["/markers"])
    ]
    generic = [f for f in generic if _in_fault(f.stamp_s)]
    assert len(read) == len(generic) == ghosted
    for fast, typestore in zip(read, generic, strict=True):
        assert fast.labels == typestore.labels and fast.ambiguous_labels == typestore.ambiguous_labels == (label,)
        np.testing.assert_array_equal(fast.positions_m, typestore.positions_m)
    assert _rms_deg(full_body_model, gait, estimates, FAULT_START_S, FAULT_END_S) < BOUND_DEG
    _settled(full_body_model, gait, estimates, end_s=0.0)


# --------------------------------------------------------------------------- IMU content
GYRO_RANGE_RAD_S, ACCEL_RANGE_M_S2 = np.radians(2000.0), 16.0 * 9.80665  # ±2000 °/s, ±16 g


def _clip_at_int16_range(values: np.ndarray, full_scale: float) -> np.ndarray:
    """A reading of an int16 sensor at ± full_scale: −full_scale ... (1 − 2⁻¹⁵) full_scale."""
    return np.clip(values, -full_scale, (1.0 - 2.0**-15) * full_scale)


def _burst(samples: Sequence[ImuSample], frame_id: str, start_s: float, length_s: float) -> list[ImuSample]:
    """A shock on one IMU: a 30 Hz oscillation 1.5× the range on top of the motion, clipped."""
    out = []
    for sample in samples:
        t = sample.stamp_s - start_s
        if sample.frame_id == frame_id and 0.0 <= t < length_s:
            shock = 1.5 * np.sin(2.0 * np.pi * 30.0 * t)
            sample = dataclasses.replace(
                sample,
                angular_velocity_rad_s=_clip_at_int16_range(
                    sample.angular_velocity_rad_s + shock * GYRO_RANGE_RAD_S, GYRO_RANGE_RAD_S
                ),
                linear_acceleration_m_s2=_clip_at_int16_range(
                    sample.linear_acceleration_m_s2 + shock * ACCEL_RANGE_M_S2, ACCEL_RANGE_M_S2
                ),
            )
        out.append(sample)
    return out


def test_a_burst_clipped_at_the_sensor_range_is_dropped(full_body_model: BodyModel, gait: SimulatedSession) -> None:
    """A 0.2 s shock on the right shank IMU, gyro and accelerometer clipped at ±2000 °/s and ±16 g
    (a 30 Hz oscillation 1.5× the range on top of the motion): the clipped samples and those
    between them are dropped, counted; no re-initialisation, back within 0.5 s."""
    burst_s = 0.2
    imus = _burst(gait.imu_samples, "r_shank_imu", FAULT_START_S, burst_s)
    in_burst = sum(s.frame_id == "r_shank_imu" and 0.0 <= s.stamp_s - FAULT_START_S < burst_s for s in imus)
    estimates, pipeline = _run(full_body_model, gait, _arrivals(gait, imus=imus))
    assert pipeline.stats.resets == 0
    clipped, between = _shown(pipeline, "imu_samples_clipped"), _shown(pipeline, "imu_samples_in_clipped_bursts")
    # at the range in runs of 2-3 samples (a 1.5× oscillation), each run caught from its second sample
    # (a clipped register repeats its value), the others between them: all but its first sample or two
    assert clipped > in_burst / 6 and clipped + between >= in_burst - 2
    assert len(estimates) == len(gait.marker_frames)
    _settled(full_body_model, gait, estimates, end_s=FAULT_START_S + burst_s)


def test_a_range_seen_held_clips_the_next_hold_from_its_first_sample(
    rigid_body_model: BodyModel, box: SimulatedSession
) -> None:
    """A gyro of a non-standard range (7 rad/s) held there twice, 10 samples each: the first hold
    is known from its third sample (two equal before it), the second from its first (the range
    is then known)."""
    holds = ((2.0, 2.05), (2.5, 2.55))
    imus = []
    for sample in box.imu_samples:
        if any(a <= sample.stamp_s < b for a, b in holds):
            gyro = sample.angular_velocity_rad_s.copy()
            gyro[0] = 7.0
            sample = dataclasses.replace(sample, angular_velocity_rad_s=gyro)
        imus.append(sample)
    held = [sum(a <= s.stamp_s < b for s in imus) for a, b in holds]
    assert held == [10, 10]
    config = PipelineConfig(variant=Variant.FULL, clip_holdoff_s=0.0)
    _, pipeline = _run(rigid_body_model, box, _arrivals(box, imus=imus), config)
    assert _shown(pipeline, "imu_samples_clipped") == (held[0] - 2) + held[1]


SHANKS = {"l_shank_imu": "r_shank_imu", "r_shank_imu": "l_shank_imu"}


def _swapped_imus(session: SimulatedSession, pair: dict[str, str]) -> list[ImuSample]:
    """The samples with the IMUs of ``pair`` swapped (frame_id and topic)."""
    topic = {s.frame_id: s.source for s in session.imu_samples}
    return [
        dataclasses.replace(s, frame_id=pair[s.frame_id], source=topic[pair[s.frame_id]]) if s.frame_id in pair else s
        for s in session.imu_samples
    ]


def _run_swapped(
    model: BodyModel, gait: SimulatedSession, pair: dict[str, str]
) -> tuple[list[Estimate], Pipeline, float]:
    """Run with the IMUs of ``pair`` swapped all session: both named once and dropped, counted and
    shown; returns (estimates, pipeline, when the last of the two was dropped)."""
    imus = _swapped_imus(gait, pair)
    estimates, pipeline = _run(model, gait, _arrivals(gait, imus=imus))
    dropped = pipeline.stats.dropped_imus
    assert set(dropped) == set(pair), dropped
    assert _shown(pipeline, "imus_dropped_as_disagreeing") == 2
    assert _shown(pipeline, "imu_samples_of_dropped_imus") > 0
    for name in pair:
        assert sum(w.startswith(f"IMU '{name}'") and "dropped" in w for w in pipeline.warnings) == 1
    return estimates, pipeline, max(dropped.values())


def test_two_swapped_imus_are_named_and_dropped(full_body_model: BodyModel, gait: SimulatedSession) -> None:
    """The shank IMUs swapped all session (frame_id and topic): each turns at the other shank's
    rate, which the markers show; both are reported by name and dropped (the healthy ones, the
    pelvis's among them, kept), and the estimate is back under 1° within 0.5 s."""
    estimates, _, when = _run_swapped(full_body_model, gait, SHANKS)
    assert when < FAULT_START_S
    _settled(full_body_model, gait, estimates, end_s=when)


TRUNK = {"pelvis_imu": "torso_imu", "torso_imu": "pelvis_imu"}


def test_swapped_imus_of_segments_turning_alike_are_named_and_dropped(
    full_body_model: BodyModel, gait: SimulatedSession
) -> None:
    """The pelvis and torso IMUs swapped all session (frame_id and topic): the two segments turn
    through nearly the same angle, so the angle test cannot tell them apart, but their mounts
    differ (the pelvis's on the back facing -x, the torso's on the chest facing +x) and each
    gyro's turn, as a rotation in its configured frame, is the other segment's: both reported by
    name and dropped (the healthy ones kept), and the estimate back under 1° within 0.5 s (before:
    neither found, 3.4° RMS from 2.75 s on). The check's first 1 s window (0.25–1.25 s)
    holds the still stand and the gait's onset, when the trunk scarcely tilts (0.16 rad/s of
    direction error, below ``min_error_rad_s``): found at the end of the next (0.73 rad/s)."""
    estimates, pipeline, when = _run_swapped(full_body_model, gait, TRUNK)
    for name in TRUNK:
        assert any(w.startswith(f"IMU '{name}'") and "rotation in its configured frame" in w for w in pipeline.warnings)
    assert when < FAULT_START_S + 0.5
    _settled(full_body_model, gait, estimates, end_s=when)


def test_a_healthy_session_drops_no_imu(full_body_model: BodyModel, gait: SimulatedSession) -> None:
    estimates, pipeline = _run(full_body_model, gait, _arrivals(gait))
    assert pipeline.stats.dropped_imus == {}
    assert pipeline.stats.realigned_imus == {}
    assert pipeline.stats.resets == 0
    _settled(full_body_model, gait, estimates, end_s=0.0)


SLIPPED_IMU, SLIP_DEG = "l_thigh_imu", 30.0


def test_an_imu_whose_strap_slips_is_realigned_from_its_segments_markers(
    full_body_model: BodyModel, gait: SimulatedSession
) -> None:
    """The left thigh's IMU turns 30° on the thigh at 2 s and stays so (a strap that slipped): the
    check finds the turn from the thigh's markers and the gyro within 1.5 s, to 2°, rotates its
    samples back (counted in the summary, warned by name), and the estimate is back under 1°
    within 0.5 s; with the realignment off it is not (the filter trusts the gyro's wrong axes)."""
    imus = slipped_samples(full_body_model, gait, SLIPPED_IMU, SLIP_DEG, FAULT_START_S)
    arrivals = _arrivals(gait, imus=imus)
    estimates, pipeline = _run(full_body_model, gait, arrivals)
    [(when, angle_deg)] = pipeline.stats.realigned_imus[SLIPPED_IMU]
    assert FAULT_START_S < when <= FAULT_START_S + 1.5
    assert angle_deg == pytest.approx(SLIP_DEG, abs=2.0)
    assert _shown(pipeline, "imu_realignments") == 1
    assert any(w.startswith(f"IMU '{SLIPPED_IMU}'") and "turned" in w for w in pipeline.warnings)
    assert pipeline.stats.resets == 0
    _settled(full_body_model, gait, estimates, end_s=when)
    off = PipelineConfig(variant=Variant.FULL, imu_check=ImuCheckConfig(realign_deg=0.0))
    unaligned, _ = _run(full_body_model, gait, arrivals, off)
    assert _rms_deg(full_body_model, gait, unaligned, when + SETTLE_S) > 2.0 * _rms_deg(
        full_body_model, gait, estimates, when + SETTLE_S
    )


def test_fast_motion_through_a_full_scale_value_is_not_clipped(full_body_model: BodyModel) -> None:
    """A fast real signal passes through a standard full-scale value (a foot's gyro through 500 °/s)
    and one sample may land within its 0.1 %: clipped only when the next repeats it (stress motion
    at 2×, nothing clipped in the simulation; before: 4 samples taken as clipped, 34 more dropped
    as their bursts)."""
    from biomech_ekf.bench import stress

    case = stress.StressCase("stress", stress.default_model_file(), 2.0, 1)
    _, true_model, session = stress.simulate_case(case, 8.0)  # the IMUs' true poses: no calibration needed
    pipeline = Pipeline(true_model, PipelineConfig(), session.gyro_biases)
    for measurement in session.measurements:
        pipeline.push(measurement, measurement.stamp_s)
    pipeline.flush()
    counted = pipeline.stats.robustness()
    assert counted["imu_samples_clipped"] == 0 and counted["imu_samples_in_clipped_bursts"] == 0
    assert pipeline.stats.dropped_imus == {}  # nor does the IMU check take fast motion for a swap


def _bursty(samples: Sequence[ImuSample], rng: np.random.Generator, start_s: float, end_s: float) -> list[ImuSample]:
    """Each IMU's samples lost in bursts of 0.1–0.5 s, one every 2 s on average from ``start_s``
    (a wireless IMU's radio)."""
    bursts: dict[str, list[tuple[float, float]]] = {}
    for frame_id in sorted({s.frame_id for s in samples}):
        t, spans = start_s, []
        while t < end_s:
            t += rng.exponential(2.0)
            spans.append((t, t + rng.uniform(0.1, 0.5)))
        bursts[frame_id] = spans
    return [s for s in samples if not any(a <= s.stamp_s < b for a, b in bursts[s.frame_id])]


def test_bursts_of_lost_imu_samples_drop_no_imu(full_body_model: BodyModel) -> None:
    """Wireless IMUs lose packets in bursts: every IMU silent for 0.1–0.5 s about every 2 s, stress
    motion at 2×. The IMU check's turn of an IMU over a fit interval with such a gap in its samples
    is unknown, not the turn of the samples it has: that interval is not compared. Before, the turns
    missed the rotation inside the gaps, and this pattern had the left upper arm's healthy IMU taken
    for the head's and dropped at 4.75 s (2 of 12 patterns dropped one). The estimate through the
    bursts stays below the markers-only variant's on the lossless recording."""
    from biomech_ekf.bench import stress

    case = stress.StressCase("stress", stress.default_model_file(), 2.0, 1)
    _, true_model, session = stress.simulate_case(case, 8.0)  # the IMUs' true poses: no calibration needed
    lossy = _bursty(session.imu_samples, np.random.default_rng(11), stress.STILL_S, 8.0)
    assert 0.8 < len(lossy) / len(session.imu_samples) < 0.95
    rms = {}
    for variant, imus in ((Variant.FULL, lossy), (Variant.MARKERS, session.imu_samples)):
        pipeline = Pipeline(true_model, PipelineConfig(variant=variant), session.gyro_biases)
        estimates = []
        for measurement in sorted([*session.marker_frames, *imus], key=lambda m: m.stamp_s):
            estimates += pipeline.push(measurement, measurement.stamp_s)
        estimates += pipeline.flush()
        assert pipeline.stats.dropped_imus == {} and pipeline.stats.realigned_imus == {}
        assert pipeline.stats.resets == 0
        rms[variant] = _rms_deg(true_model, session, estimates, stress.STILL_S)
        if variant is Variant.FULL:  # every burst counted, per IMU, in the summary and /diagnostics
            for frame_id, sample in {s.frame_id: s for s in lossy}.items():
                stamps = np.array([s.stamp_s for s in lossy if s.frame_id == frame_id])
                steps = np.diff(stamps)
                counters = pipeline.stats.sources[Pipeline.source_of(sample)]
                assert counters.sample_gaps == int(np.sum(steps > 0.04))
                if counters.sample_gaps:
                    assert counters.longest_gap_s == pytest.approx(steps.max())
                    shown = f"IMU {counters.imu}: {counters.sample_gaps} gaps"
                    assert any(line.startswith(shown) for line in summary_lines(pipeline))
            assert sum(c.sample_gaps for c in pipeline.stats.sources.values()) >= 10
    assert rms[Variant.FULL] < 0.5 * rms[Variant.MARKERS], rms


def test_noisy_markers_drop_no_healthy_imu(full_body_model: BodyModel) -> None:
    """3 mm marker noise (an arm's orientation fit then scatters by a few 0.01 rad): the check
    compares rotations over 0.25 s, not mean rate magnitudes, so no healthy IMU is taken for a
    swapped one, nor a segment whose few markers scatter its fit (before: 11 of 13 dropped within 1.1 s,
    the full variant at the markers' 0.7°; now 0.075°)."""
    noisy = simulate_session(
        full_body_model,
        SimulationConfig(duration_s=DURATION_S, seed=1, marker_noise_m=0.003, include_cluster_markers=False),
    )
    config = PipelineConfig(filter=FilterConfig(marker_std_m=0.003))
    pipeline = Pipeline(full_body_model, config, noisy.gyro_biases)
    for measurement in noisy.measurements:
        pipeline.push(measurement, measurement.stamp_s)
    pipeline.flush()
    assert pipeline.stats.dropped_imus == {}


def test_after_a_clock_jump_back_the_imu_checks_start_afresh(
    rigid_body_model: BodyModel, box: SimulatedSession
) -> None:
    """A looped recording (the stamps start again, arrival goes on) with a clipped burst: the
    second pass drops the burst's samples as the first did, no more (a burst hold-off or a
    segment fit from before the jump does not reach into the new clock's past)."""
    imus = _burst(box.imu_samples, "body_imu", FAULT_START_S, 0.2)
    once = _arrivals(box, imus=imus)
    pipeline = Pipeline(rigid_body_model, PipelineConfig(variant=Variant.FULL), box.gyro_biases)
    counts = []
    for shift_s in (0.0, DURATION_S):
        estimates: list[Estimate] = []
        for arrival_s, measurement in once:
            estimates += pipeline.push(measurement, arrival_s + shift_s)
        estimates += pipeline.flush()
        stats = pipeline.stats
        counts.append((stats.saturated_imu_samples, stats.clipped_burst_samples))
    assert pipeline.stats.clock_jumps == 1
    (clipped, between), (clipped_twice, between_twice) = counts
    assert clipped > 0 and between > 0
    first, second = clipped + between, (clipped_twice + between_twice) - (clipped + between)
    # the same samples again; at most the first of a clipped run more, now caught at the range the
    # first pass learned (before the fix: a hold-off reaching back over the new clock, 448 vs 52)
    assert first <= second <= first + 2 and clipped_twice >= 2 * clipped
    _settled(rigid_body_model, box, estimates, end_s=FAULT_START_S + 0.2)


def test_swapped_imus_are_found_after_a_clock_jump_back(full_body_model: BodyModel, gait: SimulatedSession) -> None:
    """A healthy pass, then the stamps start again (looped recording) with the shank IMUs
    swapped: found on the new clock (the segment fits of the old one forgotten at the reset)."""
    pipeline = Pipeline(full_body_model, PipelineConfig(variant=Variant.FULL), gait.gyro_biases)
    for shift_s, arrivals in ((0.0, _arrivals(gait)), (DURATION_S, _arrivals(gait, imus=_swapped_imus(gait, SHANKS)))):
        for arrival_s, measurement in arrivals:
            pipeline.push(measurement, arrival_s + shift_s)
        pipeline.flush()
        if not shift_s:
            assert pipeline.stats.dropped_imus == {}
    assert pipeline.stats.clock_jumps == 1
    assert set(pipeline.stats.dropped_imus) == set(SHANKS)
    assert max(pipeline.stats.dropped_imus.values()) < FAULT_START_S  # stamps of the second pass
