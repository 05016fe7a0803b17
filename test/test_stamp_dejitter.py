"""IMU stamps de-jittered against the sensor's sample clock (pipeline/stamp_dejitter.py,
``alignment.imu_dejitter_window_s``): a regular clock's stamps pass bit for bit, lost packets and all;
stamps jittered by a tenth of a period come back within a fifth of their jitter; jitter too large to
tell a late sample from a lost one passes as it came; a rate change restarts the line."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from biomech_ekf.errors import ConfigError
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.pipeline.stamp_dejitter import StampDejitter
from biomech_ekf.pipeline.time_alignment import AlignmentConfig

PERIOD_S = 0.005
KEY = ("/imu", "l_foot_imu")


def _stamps(count: int, jitter_s: float, loss: float, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(the sampling instants kept, their stamps): a 200 Hz sensor clock, ``loss`` of the packets
    lost at random, each stamp off by N(0, jitter_s)."""
    rng = np.random.default_rng(seed)
    instants = 3.0 + PERIOD_S * np.arange(count)
    kept = rng.random(count) >= loss
    return instants[kept], instants[kept] + rng.normal(0.0, jitter_s, int(kept.sum()))


def _dejittered(stamps: np.ndarray) -> tuple[np.ndarray, StampDejitter]:
    dejitter = StampDejitter(1.0)
    return np.array([dejitter.stamp(KEY, float(t)) for t in stamps]), dejitter


def test_a_regular_clock_passes_bit_for_bit_lost_packets_and_all() -> None:
    _, stamps = _stamps(2000, 0.0, 0.05)
    out, dejitter = _dejittered(stamps)
    np.testing.assert_array_equal(out, stamps)
    assert dejitter.restamped == 0 and dejitter.restarts == 0


def test_jitter_of_a_tenth_of_a_period_comes_back_within_a_fifth() -> None:
    instants, stamps = _stamps(2000, 0.0005, 0.05)
    out, dejitter = _dejittered(stamps)
    settled = slice(300, None)  # after the first second and a half
    before = np.sqrt(np.mean((stamps[settled] - instants[settled]) ** 2))
    after = np.sqrt(np.mean((out[settled] - instants[settled]) ** 2))
    assert after < 0.2 * before, (before, after)
    assert np.all(np.diff(out) > 0.0), "never back"
    assert dejitter.restarts == 0
    line = dejitter.lines[KEY].state
    assert line.period_s == pytest.approx(PERIOD_S, rel=1e-3)
    assert line.jitter_s == pytest.approx(0.0005, rel=0.25)


def test_jitter_too_large_to_count_the_samples_passes_as_it_came() -> None:
    """2 ms at 5 ms (past an eighth of a period): a late sample and a lost one look alike."""
    _, stamps = _stamps(2000, 0.002, 0.05)
    out, dejitter = _dejittered(stamps)
    np.testing.assert_array_equal(out, stamps)
    assert dejitter.restamped == 0


def test_a_clock_step_restarts_the_line_and_it_settles_again() -> None:
    """The stamps step 2.2 ms (a driver restarted): off the line by more than a quarter period, the
    line starts again (counted) and settles on the new phase."""
    rng = np.random.default_rng(3)
    instants = 3.0 + PERIOD_S * np.arange(1200)
    stamps = instants + rng.normal(0.0, 0.0005, instants.size)
    stamps[600:] += 0.0022
    out, dejitter = _dejittered(stamps)
    assert dejitter.restarts == 1
    late = slice(-300, None)
    assert np.sqrt(np.mean((out[late] - instants[late] - 0.0022) ** 2)) < 0.2 * 0.0005


def test_a_rate_change_off_the_line_passes_as_it_came() -> None:
    """200 Hz, then 150 Hz (off the line's counts; 100 Hz would fall on every other one, as lost
    packets, and be stamped right by the same line): the stamps scatter about the line by a third of
    a period, and pass as they came rather than be moved onto a wrong count."""
    rng = np.random.default_rng(3)
    fast = 3.0 + PERIOD_S * np.arange(600)
    slower = fast[-1] + (PERIOD_S * 4.0 / 3.0) * np.arange(1, 601)
    instants = np.concatenate([fast, slower])
    stamps = instants + rng.normal(0.0, 0.0005, instants.size)
    out, _ = _dejittered(stamps)
    late = slice(-300, None)
    np.testing.assert_array_equal(out[late], stamps[late])


def test_a_broken_window_is_a_config_error() -> None:
    with pytest.raises(ConfigError, match="imu_dejitter_window_s"):
        dataclasses.replace(AlignmentConfig(), imu_dejitter_window_s=0.05)


def test_a_jittered_imu_stream_filters_as_an_unjittered_one(full_body_model: BodyModel) -> None:
    """Every IMU stamp off by N(0, 0.5 ms) (a driver stamping at arrival), stress motion at 2×, the
    full variant: de-jittered, the accelerations and torques are within 15 % of the unjittered run's
    (without, 54 → 135 °/s² and 0.15 → 0.25 N·m on the 12 s session, docs/benchmarks.md 6u); counted in
    the replay summary and /diagnostics."""
    from biomech_ekf.bench import stress
    from biomech_ekf.cli.replay import summary_lines
    from biomech_ekf.evaluation import score, series_from_estimates
    from biomech_ekf.pipeline import Pipeline, PipelineConfig, diagnostics

    case = stress.StressCase("stress", stress.default_model_file(), 2.0, 1)
    _, true_model, session = stress.simulate_case(case, 8.0)
    rng = np.random.default_rng(3)
    jittered = [dataclasses.replace(s, stamp_s=s.stamp_s + rng.normal(0.0, 0.0005)) for s in session.imu_samples]
    truth = session.truth_series()
    figures = {}
    runs = (("clean", session.imu_samples, 1.0), ("jittered", jittered, 1.0), ("off", jittered, 0.0))
    for name, imus, window_s in runs:
        config = PipelineConfig()
        config.alignment = dataclasses.replace(config.alignment, imu_dejitter_window_s=window_s)
        pipeline = Pipeline(true_model, config, session.gyro_biases)
        estimates = []
        for measurement in sorted([*session.marker_frames, *imus], key=lambda m: m.stamp_s):
            estimates += pipeline.push(measurement, measurement.stamp_s)
        estimates += pipeline.flush()
        series = series_from_estimates(estimates)
        inside = (series.times_s >= stress.STILL_S) & (series.times_s <= 7.5)
        result = score(series, truth, true_model.coordinate_kinds, true_model.coordinate_groups, mask=inside)
        figures[name] = (result.overall("acceleration"), result.overall("effort"))
        if name == "clean":
            assert pipeline.stats.imu_stamps_dejittered == 0  # a regular clock's stamps pass as they came
        if name == "jittered":
            stats = pipeline.stats
            assert stats.imu_stamps_dejittered > 0.9 * len(jittered) and stats.imu_dejitter_restarts == 0
            assert all(0.0003 < j < 0.0007 for j in stats.imu_stamp_jitter_s.values())
            assert any(line.startswith("IMU stamps de-jittered") for line in summary_lines(pipeline))
            values = diagnostics.statuses(pipeline)[-1].values
            assert values["imu_stamps_dejittered"] == str(stats.imu_stamps_dejittered)
    clean, jittered_figures, off = figures["clean"], figures["jittered"], figures["off"]
    assert jittered_figures[0] < 1.15 * clean[0] and jittered_figures[1] < 1.15 * clean[1], figures
    assert off[0] > 1.5 * clean[0], figures  # the test can fail: without, the jitter shows
