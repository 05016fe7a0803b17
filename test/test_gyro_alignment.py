"""``imu_check.gyro_align_*`` (pipeline/imu_check.py): a gyro whose axes sit off its calibrated mount
is turned to fit its segment's marker turns; a gyro where the calibration put it stays there."""

from __future__ import annotations

import dataclasses

import numpy as np
import pinocchio as pin
import pytest
from pipeline_runs import push_in_arrival_order
from test_gyro_bias import _orientation_error_deg

from biomech_ekf.cli.replay import summary_lines
from biomech_ekf.errors import ConfigError
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.pipeline import PipelineConfig, Variant
from biomech_ekf.pipeline.imu_check import ImuCheckConfig, mount_turn
from biomech_ekf.pipeline.pipeline import Pipeline
from biomech_ekf.simulation.session import SimulatedSession, SimulationConfig, simulate_session

#: the gyro's axes turned from its accelerometer's (its own frame): 2.5°
GYRO_TURN_RAD = np.radians([1.0, -2.0, 1.0])


@pytest.fixture(scope="module")
def session(rigid_body_model: BodyModel) -> SimulatedSession:
    config = SimulationConfig(duration_s=24.0, still_s=1.0, onset_s=0.5, seed=11, motion_style="stress")
    return simulate_session(rigid_body_model, config)


def _gyro_turned(session: SimulatedSession) -> SimulatedSession:
    """Every gyro reads its rate in axes turned by GYRO_TURN_RAD (bias left in its own frame)."""
    turn = pin.exp3(GYRO_TURN_RAD)
    bias = np.array(next(iter(session.gyro_biases.values())))
    samples = [
        dataclasses.replace(s, angular_velocity_rad_s=turn.T @ (s.angular_velocity_rad_s - bias) + bias)
        for s in session.imu_samples
    ]
    return dataclasses.replace(session, imu_samples=samples)


def _run(model: BodyModel, session: SimulatedSession, check: ImuCheckConfig, variant: Variant = Variant.FULL):
    pipeline = Pipeline(model, PipelineConfig(variant=variant, imu_check=check), session.gyro_biases)
    return push_in_arrival_order(pipeline, session), pipeline


@pytest.mark.parametrize("variant", [Variant.FULL, Variant.GYRO])
def test_a_gyro_off_its_mount_is_turned_back(rigid_body_model: BodyModel, session: SimulatedSession, variant) -> None:
    model = rigid_body_model
    assert len(model.imus) == 1
    turned = _gyro_turned(session)
    held, off = _run(model, turned, ImuCheckConfig(gyro_align_window_s=0.0), variant)
    aligned, on = _run(model, turned, ImuCheckConfig(), variant)
    assert off.stats.gyro_alignments == 0
    stats = on.stats
    assert stats.gyro_alignments >= 1 and stats.gyro_alignments_clamped == 0
    # the gyro's rotation as applied undoes the turn: D ≈ exp([turn]×) (the mount A̅_s conjugates it)
    left = np.degrees(np.linalg.norm(pin.log3(on._gyro_correction[0] @ pin.exp3(GYRO_TURN_RAD).T)))
    assert left < 0.8, f"{left:.2f}° of the 2.5° turn left"  # the rest below one window's noise
    assert stats.gyro_alignment_deg[model.imu_names[0]] == pytest.approx(
        np.degrees(np.linalg.norm(GYRO_TURN_RAD)), abs=0.5
    )
    # the accelerometer keeps its calibrated frame
    np.testing.assert_array_equal(on._imu_correction[0], np.eye(3))
    assert any("imu_check.gyro_align_window_s" in line for line in summary_lines(on))
    assert not any("imu_check.gyro_align_window_s" in line for line in summary_lines(off))
    late = 12.0
    assert _orientation_error_deg(model, aligned, turned, late) < 0.7 * _orientation_error_deg(
        model, held, turned, late
    )


def test_a_gyro_where_the_calibration_put_it_stays(rigid_body_model: BodyModel, session: SimulatedSession) -> None:
    model = rigid_body_model
    steady, on = _run(model, session, ImuCheckConfig())
    held, _ = _run(model, session, ImuCheckConfig(gyro_align_window_s=0.0))
    assert on.stats.gyro_alignment_deg.get(model.imu_names[0], 0.0) < 0.3
    late = 12.0
    assert (
        _orientation_error_deg(model, steady, session, late)
        < 1.1 * _orientation_error_deg(model, held, session, late) + 0.005
    )


def test_the_fit_finds_a_turn_of_noisy_pairs() -> None:
    """mount_turn on the pairs of a 2° turn (the Gauss–Newton fit the alignment shares, unit weights), 1 mrad noise."""
    rng = np.random.default_rng(3)
    truth = np.radians([0.5, 1.5, -1.0])
    imu = rng.normal(0.0, 0.4, (20, 3))
    segment = imu @ pin.exp3(truth).T + rng.normal(0.0, 1e-3, (20, 3))
    delta, before, after = mount_turn(segment, imu)
    assert np.degrees(np.linalg.norm(delta - truth)) < 0.1
    assert after < 0.2 * before


@pytest.mark.parametrize(
    "changes",
    [{"gyro_align_gain": 0.0}, {"gyro_align_gain": 1.5}, {"gyro_align_max_deg": 0.0}, {"gyro_align_window_s": 0.1}],
)
def test_a_broken_alignment_config_is_refused(changes: dict) -> None:
    with pytest.raises(ConfigError, match="gyro_align"):
        ImuCheckConfig(**changes)


def test_an_alignment_beyond_its_bound_is_held_there_and_said(
    rigid_body_model: BodyModel, session: SimulatedSession
) -> None:
    model = rigid_body_model
    _, on = _run(model, _gyro_turned(session), ImuCheckConfig(gyro_align_max_deg=1.0))
    stats = on.stats
    assert stats.gyro_alignments_clamped >= 1
    assert stats.gyro_alignment_deg[model.imu_names[0]] == pytest.approx(1.0)
    assert np.degrees(np.linalg.norm(pin.log3(on._gyro_correction[0]))) == pytest.approx(1.0, abs=1e-6)
    assert any("gyro_align_max_deg" in w for w in on.warnings)
    assert on.stats.robustness()["gyro_alignments_clamped"] == stats.gyro_alignments_clamped
