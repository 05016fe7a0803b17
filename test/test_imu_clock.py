"""The IMU clock's offset found online (pipeline/imu_clock.py) and the rigid-segment rates it uses."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from biomech_ekf.bench import stress
from biomech_ekf.bench.baselines import ekf_series
from biomech_ekf.calibration.rate_correlation import segment_rate_from_markers
from biomech_ekf.errors import ConfigError
from biomech_ekf.evaluation import score
from biomech_ekf.geometry import rotation_exp
from biomech_ekf.measurements import MarkerFrame
from biomech_ekf.model.body_model import GROUP_ROOT_ROTATION, BodyModel
from biomech_ekf.pipeline.diagnostics import statuses
from biomech_ekf.pipeline.imu_clock import ImuClockSearch, _Clock, _WindowEstimate
from biomech_ekf.pipeline.parameters import default_model_file
from biomech_ekf.pipeline.pipeline import PipelineConfig, Variant
from biomech_ekf.pipeline.time_alignment import AlignmentConfig
from biomech_ekf.simulation import SimulationConfig, simulate_session

ROOT = Path(__file__).resolve().parents[1]
RIGID = ROOT / "config" / "models" / "rigid_body" / "rigid_body.yaml"
IMU_LATE_S = 0.02  # the IMU stamps its samples this late: the offset to find is -0.02 s
MOVING_FROM_S = 2.5  # the simulator holds the start pose for still_s = 2.5 s


@pytest.fixture(scope="module")
def rigid() -> BodyModel:
    return BodyModel.load(RIGID)


def _session(model: BodyModel, late_s: float, duration_s: float = 10.0, **kw):
    return simulate_session(model, SimulationConfig(duration_s=duration_s, seed=4, imu_stamp_delay_s=late_s, **kw))


def _run(model: BodyModel, session, config: PipelineConfig | None = None):
    return ekf_series(
        model, session.marker_frames, session.imu_samples, Variant.FULL, session.gyro_biases, config or PipelineConfig()
    )


def _rotation_error_deg(model: BodyModel, session, series, from_s: float) -> float:
    truth = session.truth_series()
    result = score(series, truth, model.coordinate_kinds, model.coordinate_groups, mask=series.times_s >= from_s)
    rotation = np.array([g == GROUP_ROOT_ROTATION for g in result.groups])
    return float(np.sqrt(np.mean(result.rms["position"][rotation] ** 2)))


def _search_off() -> PipelineConfig:
    return PipelineConfig(alignment=AlignmentConfig(imu_clock_window_s=0.0))


def test_segment_rate_from_markers_is_the_body_frame_rate() -> None:
    # four markers on a body turning about a body-fixed axis whose rate varies: ω(t) = (1 + sin t) a
    rng = np.random.default_rng(0)
    local = rng.normal(scale=0.1, size=(4, 3))
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    start = rotation_exp(np.array([[0.4, 0.1, -0.7]]))[0]
    stamps = np.arange(0.0, 3.0, 0.01)
    angle = stamps - np.cos(stamps) + 1.0  # ∫ (1 + sin t) dt
    rotations = start @ rotation_exp(angle[:, None] * axis)
    positions = np.einsum("tij,lj->tli", rotations, local) + np.array([1.0, 2.0, 0.5])
    positions[100:110, 0] = np.nan  # a marker seen in 97 % of the frames: those 10 are a gap
    positions[200:205, 1] = 0.0  # a marker at the origin: the shape misfits, those 5 are a gap too
    at, rate = segment_rate_from_markers(stamps, positions, 0.15)
    assert len(at) > 150
    assert not np.any((at > 0.95) & (at < 1.15))  # the gap, and half a smoothing width each side
    assert not np.any((at > 1.95) & (at < 2.1))
    # the body-frame rate, rotated by the first frame's orientation (a constant)
    expected = (1.0 + np.sin(at))[:, None] * (rotations[0] @ axis)
    assert np.max(np.abs(rate - expected)) < 2e-3
    # two markers seen: no rate
    assert segment_rate_from_markers(stamps, positions[:, :2], 0.15)[0].size == 0


def _window_estimate(model: BodyModel, session, frames, samples):
    """The search's estimate of one window (its parts all at once) and the IMUs' refusals."""
    bias = np.array([session.gyro_biases.get(name, np.zeros(3)) for name in model.imu_names])
    search = ImuClockSearch(model, bias, 2.0, 0.001)
    for sample in samples:
        search.add(sample)
    job = _WindowEstimate(search, frames, search._samples)
    return job.finish(), job.refused


def test_rigid_segments_find_a_full_body_clock(full_body_model: BodyModel) -> None:
    session = simulate_session(
        full_body_model,
        SimulationConfig(duration_s=6.0, seed=1, still_s=3.0, motion_style="stress", imu_stamp_delay_s=IMU_LATE_S),
    )
    frames = [f for f in session.marker_frames if 3.5 <= f.stamp_s <= 5.5]
    samples = [s for s in session.imu_samples if 3.5 <= s.stamp_s <= 5.5]
    window, _ = _window_estimate(full_body_model, session, frames, samples)
    assert window is not None
    median_s, imus = float(np.median(list(window.values()))), len(window)  # each IMU's own offset
    assert imus >= 10
    assert abs(median_s + IMU_LATE_S) < 1e-3  # measured: 0.2-0.8 ms on 2 s windows


def test_the_pipeline_finds_and_applies_a_late_imu_clock(rigid: BodyModel) -> None:
    late = _session(rigid, IMU_LATE_S, duration_s=12.0)
    on_time = _session(rigid, 0.0, duration_s=12.0)
    series, pipeline = _run(rigid, late)
    stats = pipeline.stats
    assert stats.imu_clock_offset_applied
    assert abs(stats.imu_clock_offset_s + IMU_LATE_S) < 1e-3
    assert stats.imu_clock_windows_still >= 1  # the still start is passed over
    assert sum(c.late for c in stats.sources.values()) == 0  # the ramp keeps the stamps in order
    assert any("IMU clock -" in w and "added to every IMU stamp" in w for w in pipeline.warnings)
    assert statuses(pipeline)[-1].values["imu_clock_offset_ms"].startswith(f"{stats.imu_clock_offset_s * 1000:+.2f}")
    # one IMU: applied after two windows of movement (at 6 s), refined over five. Settled, the
    # estimate is near that with the IMU on time, and far better than with the clock as stamped
    settled_s = 9.0
    on_time_deg = _rotation_error_deg(rigid, on_time, _run(rigid, on_time)[0], settled_s)
    synced_deg = _rotation_error_deg(rigid, late, series, settled_s)
    unsynced_deg = _rotation_error_deg(rigid, late, _run(rigid, late, _search_off())[0], settled_s)
    assert synced_deg < on_time_deg + 0.03  # measured from 9 s: 0.020°, 0.038°, 1.84°
    assert unsynced_deg > 10.0 * synced_deg


def test_an_early_imu_clock_is_moved_later_without_a_jump(full_body_model: BodyModel) -> None:
    # IMU stamps 20 ms early on the full body's stress motion: moved 20 ms later at once, the gyros
    # disagreed at once with the velocities fused from them (z̈ 229 rad/s² off, τ 1230 N·m at 4.02 s)
    session = simulate_session(
        full_body_model,
        SimulationConfig(duration_s=6.0, seed=1, still_s=3.0, motion_style="stress", imu_stamp_delay_s=-IMU_LATE_S),
    )
    series, pipeline = ekf_series(
        full_body_model, session.marker_frames, session.imu_samples, Variant.FULL, session.gyro_biases
    )
    assert pipeline.stats.imu_clock_offset_applied
    assert abs(pipeline.stats.imu_clock_offset_s - IMU_LATE_S) < 1.5e-3  # measured: 1.06 ms off
    assert pipeline.stats.resets == 0
    truth = session.truth_series()
    after = series.times_s >= 4.0
    index = np.searchsorted(truth.times_s, series.times_s[after] - 1e-9)
    error = np.abs(series.acceleration[after] - truth.acceleration[index])
    assert np.max(error) < 20.0  # rad/s² or m/s²


def test_clocks_that_agree_change_nothing(rigid: BodyModel) -> None:
    session = _session(rigid, 0.0, duration_s=7.0)
    series, pipeline = _run(rigid, session)
    assert not pipeline.stats.imu_clock_offset_applied
    assert abs(pipeline.stats.imu_clock_offset_s) < 1e-3  # estimated, within its resolution
    assert "not applied" in statuses(pipeline)[-1].values["imu_clock_offset_ms"]
    off, _ = _run(rigid, session, _search_off())
    assert np.array_equal(series.position, off.position)
    assert np.array_equal(series.effort, off.effort)


def test_no_search_while_still_with_offsets_configured_or_markers_only(rigid: BodyModel) -> None:
    still = _session(rigid, IMU_LATE_S, duration_s=2.4)
    _, pipeline = _run(rigid, still)
    assert pipeline.stats.imu_clock_windows_still >= 1
    assert not pipeline.stats.imu_clock_offset_applied
    assert "not estimated" in statuses(pipeline)[-1].values["imu_clock_offset_ms"]
    (spec,) = rigid.imus
    configured = rigid.with_imus((replace(spec, time_offset_s=-IMU_LATE_S),))
    late = _session(rigid, IMU_LATE_S, duration_s=6.0)
    _, pipeline = _run(configured, late)
    assert pipeline.imu_clock is None
    assert statuses(pipeline)[-1].values["imu_clock_offset_ms"].startswith("off")
    _, pipeline = ekf_series(rigid, late.marker_frames, late.imu_samples, Variant.MARKERS)
    assert pipeline.imu_clock is None


@pytest.mark.parametrize("window_s", [0.5, -1.0, 120.0])
def test_a_bad_search_window_is_refused(window_s: float) -> None:
    with pytest.raises(ConfigError, match="imu_clock_window_s"):
        AlignmentConfig(imu_clock_window_s=window_s)
    with pytest.raises(ConfigError, match="imu_clock_min_offset_s"):
        AlignmentConfig(imu_clock_min_offset_s=-0.001)


def test_the_rigid_estimate_refuses_a_segment_with_too_few_markers(rigid: BodyModel) -> None:
    session = _session(rigid, IMU_LATE_S, duration_s=6.0)
    frames = [replace(f, positions_m=np.asarray(f.positions_m)[:2], labels=f.labels[:2]) for f in session.marker_frames]
    frames = [f for f in frames if 3.0 <= f.stamp_s <= 5.0]
    samples = [s for s in session.imu_samples if 3.0 <= s.stamp_s <= 5.0]
    window, refused = _window_estimate(rigid, session, frames, samples)
    assert window is None
    assert any("overlap on 0 frames" in reason for reason in refused)


def test_a_window_is_estimated_a_part_per_frame(full_body_model: BodyModel) -> None:
    """No marker frame carries a whole window's estimate (60-90 ms for the full body): the frame
    after the window stacks its markers, each of the next ones estimates one IMU."""
    session = simulate_session(
        full_body_model,
        SimulationConfig(duration_s=5.0, seed=1, still_s=1.0, motion_style="stress", imu_stamp_delay_s=IMU_LATE_S),
    )
    search = ImuClockSearch(full_body_model, np.zeros((len(full_body_model.imus), 3)), 2.0, 0.001)
    measurements = sorted([*session.marker_frames, *session.imu_samples], key=lambda m: m.stamp_s)
    window_closed_at: list[int] = []  # marker frame numbers: the frame that closed a window (2 s of them)
    estimated_at: list[int] = []  # ... the frame with which a window's estimate came
    frames = 0
    for measurement in measurements:
        if isinstance(measurement, MarkerFrame):
            frames += 1
            if measurement.stamp_s >= 2.0 * (len(window_closed_at) + 1):
                window_closed_at.append(frames)
        if search.add(measurement):
            estimated_at.append(frames)
    assert search.windows_still == 0 and search.windows_failed == 0
    assert len(estimated_at) == 2  # the windows ending at 2 and 4 s (the motion starts at 1 s)
    parts = 1 + len(full_body_model.imus)  # the markers stacked, then one IMU per frame
    assert [e - c for e, c in zip(estimated_at, window_closed_at, strict=False)] == [parts, parts]
    assert search.result is not None and abs(search.result.offset_s + IMU_LATE_S) < 1.5e-3


def test_the_offset_holds_across_a_clock_jump_back(rigid: BodyModel) -> None:
    """A looped bag: time jumps back, the filter resets; the offset found stays applied whole."""
    late = _session(rigid, IMU_LATE_S, duration_s=8.0)
    _, pipeline = _run(rigid, late)
    offset = pipeline.stats.imu_clock_offset_s
    assert pipeline.stats.imu_clock_offset_applied
    assert pipeline.imu_clock is not None and pipeline.imu_clock.offset_at(7.9) == pytest.approx(offset)
    resets = pipeline.stats.resets
    for measurement in sorted([*late.marker_frames[:50], *late.imu_samples[:100]], key=lambda m: m.stamp_s):
        pipeline.push(measurement, measurement.stamp_s)
    assert pipeline.stats.clock_jumps == 1 and pipeline.stats.resets == resets + 1
    assert pipeline.imu_clock.offset_at(0.1) == pytest.approx(offset)  # before the stamp it was found at


def test_a_drifting_clock_is_followed(rigid: BodyModel) -> None:
    """IMU stamps running 500 ppm slow (15 ms behind after 30 s): the offset is applied as a line
    through the windows' estimates (every 2 s, then every 10 s), and the error after the fit of
    22 s is near the on-time one (measured from 22 s: 0.028° against 0.021°; held at the mean of
    the first windows instead, 0.28°)."""
    drift = 500e-6
    session = _session(rigid, 0.0, duration_s=30.0)
    drifting = [replace(s, stamp_s=s.stamp_s * (1.0 + drift)) for s in session.imu_samples]
    series, pipeline = ekf_series(
        rigid, session.marker_frames, drifting, Variant.FULL, session.gyro_biases, PipelineConfig()
    )
    assert pipeline.stats.imu_clock_offset_applied
    assert pipeline.imu_clock is not None
    at_s = pipeline.imu_clock.result.at_s  # the last estimate's stamp
    assert abs(pipeline.imu_clock.offset_at(at_s + 1.0) + drift * at_s) < 1.5e-3
    on_time, _ = _run(rigid, session)
    late_deg = _rotation_error_deg(rigid, session, series, 22.0)
    on_time_deg = _rotation_error_deg(rigid, session, on_time, 22.0)
    assert late_deg < 2.0 * on_time_deg + 0.02


def _two_systems(full_body_model: BodyModel, late_s: float):
    """The stress motion with the legs' IMUs (thighs, shanks, feet) on a second system whose stamps are
    ``late_s`` late (and so never the upper body's), the others on time."""
    session = simulate_session(
        full_body_model, SimulationConfig(duration_s=10.0, seed=2, still_s=2.0, motion_style="stress")
    )
    legs = {s.frame_id for s in full_body_model.imus if any(k in s.segment for k in ("thigh", "shank", "foot"))}
    samples = [replace(s, stamp_s=s.stamp_s + late_s) if s.frame_id in legs else s for s in session.imu_samples]
    samples.sort(key=lambda s: s.stamp_s)
    return replace(session, imu_samples=samples), legs


def test_two_imu_systems_on_their_own_clocks_are_found_apart(full_body_model: BodyModel) -> None:
    late_s = 0.0213  # off the 5 ms sample grid: the legs' stamps are never the upper body's
    session, legs = _two_systems(full_body_model, late_s)
    series, pipeline = _run(full_body_model, session)
    search = pipeline.imu_clock
    assert search is not None and len(search.clocks) == 2
    leg_imus = [i for i, s in enumerate(full_body_model.imus) if s.frame_id in legs]
    upper_imus = [i for i in range(len(full_body_model.imus)) if i not in leg_imus]
    assert sorted(search.clocks[0].imus + search.clocks[1].imus) == list(range(len(full_body_model.imus)))
    assert {tuple(sorted(c.imus)) for c in search.clocks} == {tuple(leg_imus), tuple(upper_imus)}
    end_s = session.marker_frames[-1].stamp_s
    assert all(abs(search.offset_at(end_s, i) + late_s) < 1.5e-3 for i in leg_imus)  # measured: 0.1-0.4 ms
    assert all(abs(search.offset_at(end_s, i)) < 1e-3 for i in upper_imus)
    assert len(pipeline.stats.imu_clock_offsets_s) == 2
    assert any("the clock of" in w for w in pipeline.warnings)
    assert "clocks: " in statuses(pipeline)[-1].values["imu_clock_offset_ms"]  # /diagnostics names both
    # one clock for all: the median of 7 on time and 6 late IMUs leaves the legs' samples late
    one, _ = _run(full_body_model, session, PipelineConfig(alignment=AlignmentConfig(imu_clock_groups="one")))
    truth = session.truth_series()
    kinds, groups = full_body_model.coordinate_kinds, full_body_model.coordinate_groups

    def angle_deg(estimate) -> float:
        result = score(estimate, truth, kinds, groups, mask=estimate.times_s >= 7.0)  # both clocks settled
        return result.overall("position")

    apart_deg, one_deg = angle_deg(series), angle_deg(one)
    assert apart_deg < 0.2 * one_deg  # measured from 7 s: 0.039° against 1.05° (on time: 0.028°)


def test_an_unknown_clock_grouping_is_refused() -> None:
    with pytest.raises(ConfigError, match="imu_clock_groups"):
        AlignmentConfig(imu_clock_groups="each")


def test_unsynchronised_imus_of_one_system_share_one_clock(full_body_model: BodyModel) -> None:
    """IMUs each at its own phase share no stamps: they are one clock together, not one each (one IMU's
    offset alone is too noisy: on time, one clock each applied −3.75 ms to some of them)."""
    session = simulate_session(
        full_body_model, SimulationConfig(duration_s=4.5, seed=1, still_s=1.0, imu_phase_spread_s=0.004)
    )
    search = ImuClockSearch(full_body_model, np.zeros((len(full_body_model.imus), 3)), 2.0, 0.001)
    for measurement in sorted([*session.marker_frames, *session.imu_samples], key=lambda m: m.stamp_s):
        search.add(measurement)
    assert len(search.clocks) == 1 and sorted(search.clocks[0].imus) == list(range(len(full_body_model.imus)))


def _clock_after(windows_ms: list[tuple[float, float]], imus: int = 13):
    """A clock's estimates after windows (δ ms, its standard error ms), 2 s apart."""
    clock = _Clock(list(range(imus)), (), 0.001)
    results = [clock.update((d * 1e-3, e * 1e-3, imus, 2.0 * k), 2.0 * k + 1.0) for k, (d, e) in enumerate(windows_ms)]
    return clock, results


def test_a_poor_window_does_not_hold_the_offset_once_good_ones_come() -> None:
    """The windows of an on-time stress session (1× seed 4): the motion's first second gave
    −5.1 ± 1.5 ms, the next windows ±0.2–0.6 ms about 0. Applied after the first window (3.3
    standard errors), the offset must follow the good windows, not an equal share of the poor one
    (the plain mean kept −2.6, −1.7, −1.5 ms applied and the full variant at 0.25° against 0.08°)."""
    clock, results = _clock_after([(-5.06, 1.52), (-0.04, 0.24), (0.05, 0.40), (-1.04, 0.60)])
    assert results[0].applied
    assert [abs(r.offset_s) < 1e-3 for r in results[1:]] == [True, True, True]
    assert abs(clock.offset_at(20.0)) < 1e-3


def test_one_tight_window_does_not_make_a_small_offset_significant() -> None:
    """On time (1× seed 10): +1.2 ± 1.9, +0.4 ± 0.7, +1.3 ± 0.3 ms. Weighted by their own errors
    alone the third would decide (+1.2 ± 0.27 ms, applied); the error the IMUs of a window share
    (WINDOW_SHARED_ERROR_S) keeps it within the resolution, and a true 5 ms still comes out
    from the same errors."""
    _, results = _clock_after([(1.2, 1.9), (0.4, 0.7), (1.3, 0.3)])
    assert not any(r.applied for r in results)
    _, late = _clock_after([(-5.2, 1.9), (-4.6, 0.7), (-5.3, 0.3)])
    assert late[-1].applied and abs(late[-1].offset_s + 5.0e-3) < 0.5e-3


def test_a_new_clock_offset_drops_the_gyro_turns_gathered_on_the_old_one() -> None:
    """Stress 3× (seed 1), every IMU stamp 5 ms late. The offset is found within 0.1 ms from the motion's
    first second; the turns the IMU check had paired before were on the late clock, and kept they
    aligned the left foot's gyro 2.1° off its mount (from 6 s 0.26° against 0.10° on time). Dropped
    when the applied offset moves, no gyro is turned past a degree and the error from 6 s is the
    on-time one's."""
    case = stress.StressCase("stress", default_model_file(), 3.0, 1)
    errors = {}
    for late_s in (0.0, 0.005):
        nominal, true_model, session = stress.simulate_case(replace(case, imu_stamp_delay_s=late_s), 12.0)
        calibrated, gyro_bias, _ = stress.calibrate(nominal, true_model, session)
        series, pipeline = ekf_series(
            calibrated, session.marker_frames, session.imu_samples, Variant.FULL, gyro_bias, PipelineConfig()
        )
        row = stress.score_row(series, session.truth_series(), nominal, lambda t: (t >= 6.0) & (t <= 11.5))
        errors[late_s] = row["angle_deg"]
        if late_s:
            assert pipeline.stats.imu_clock_offset_applied
            assert abs(pipeline.stats.imu_clock_offset_s + late_s) < 0.5e-3
            assert max(pipeline.stats.gyro_alignment_deg.values(), default=0.0) < 1.0
            assert pipeline.stats.imu_clock_changes >= 1
            assert "gathered on the old clock dropped" in statuses(pipeline)[-1].values["imu_clock_offset_ms"]
    assert errors[0.005] < 1.3 * errors[0.0]
