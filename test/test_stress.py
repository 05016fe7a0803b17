"""The stress suite (issue 8): the ``"stress"`` motion style and :mod:`biomech_ekf.bench.stress`."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from biomech_ekf.bench import stress
from biomech_ekf.bench.broad import run_broad
from biomech_ekf.cli.main import build_parser
from biomech_ekf.errors import ConfigError
from biomech_ekf.geometry import rotation_angle_deg
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.pipeline.parameters import default_model_file
from biomech_ekf.simulation import Motion, SimulationConfig, simulate_session

MARGIN_RAD = math.radians(20.0)


@pytest.fixture(scope="module")
def full_body() -> BodyModel:
    return BodyModel.load(default_model_file())


def _stress(model: BodyModel, **kwargs) -> Motion:
    return Motion(model, style="stress", still_s=3.0, **kwargs)


@pytest.mark.parametrize("speed_factor", [1.0, 3.0])
def test_stress_derivatives_match_finite_differences(full_body: BodyModel, speed_factor: float) -> None:
    motion = _stress(full_body, seed=4, speed_factor=speed_factor, beyond_limits_rad=MARGIN_RAD)
    t = np.concatenate([np.linspace(2.9, 4.1, 61), np.linspace(4.5, 12.0, 31)])  # across the onset blend
    h = 1e-5
    z_p, zd_p, _ = motion(t + h)
    z_m, zd_m, _ = motion(t - h)
    _, zd, zdd = motion(t)
    assert np.abs((z_p - z_m) / (2 * h) - zd).max() < 1e-6 * max(1.0, np.abs(zd).max())
    assert np.abs((zd_p - zd_m) / (2 * h) - zdd).max() < 1e-5 * max(1.0, np.abs(zdd).max())
    still = motion(np.linspace(0.0, 3.0, 31))
    assert np.all(still[0] == motion.z0[None]) and np.all(still[1] == 0.0) and np.all(still[2] == 0.0)


def test_stress_amplitudes_and_bands(full_body: BodyModel) -> None:
    motion = _stress(full_body, seed=2)
    joints = motion.joint_angles
    amplitudes = np.abs(motion._amp).sum(axis=1)
    # joints: up to 0.9 rad (less where the limits shrink them), root rotations 0.3–0.5 rad
    assert amplitudes[joints].max() <= 0.9 + 1e-12 and np.median(amplitudes[joints]) > 0.4
    rotations = [i for i, g in enumerate(full_body.coordinate_groups) if g == "root_rotation"]
    assert np.all((amplitudes[rotations] >= 0.3) & (amplitudes[rotations] <= 0.5))
    frequencies_hz = motion._omega[motion._amp > 0] / (2.0 * math.pi)
    assert frequencies_hz.min() >= 0.3 and frequencies_hz.max() <= 1.2
    assert all(2 <= len(w.amplitudes) <= 3 for w in motion.waves)
    assert motion.speed_m_s == pytest.approx(0.1)


def test_speed_factor_scales_the_frequencies_only(full_body: BodyModel) -> None:
    slow = _stress(full_body, seed=5, speed_factor=1.0)
    fast = _stress(full_body, seed=5, speed_factor=2.0)
    np.testing.assert_allclose(fast._omega, 2.0 * slow._omega)
    np.testing.assert_array_equal(fast._amp, slow._amp)
    np.testing.assert_array_equal(fast._phase, slow._phase)
    # after the onset the oscillation at τ/2 (fast) is the one at τ (slow)
    tau = np.linspace(2.0, 6.0, 9)
    z_slow = slow(slow.still_s + tau)[0] - slow._progression[None] * (tau - 0.5 * slow.onset_s)[:, None]
    z_fast = fast(fast.still_s + tau / 2.0)[0] - fast._progression[None] * (tau / 2.0 - 0.5 * fast.onset_s)[:, None]
    np.testing.assert_allclose(z_fast, z_slow, atol=1e-12)
    gait = Motion(full_body, style="gait", speed_factor=2.0, stride_s=1.1)
    assert gait.stride_s == pytest.approx(0.55)
    with pytest.raises(ConfigError):
        Motion(full_body, style="stress", speed_factor=0.0)
    with pytest.raises(ConfigError):
        Motion(full_body, style="stress", beyond_limits_rad=-0.1)


def test_truth_goes_past_the_limits_by_at_most_the_margin(full_body: BodyModel) -> None:
    t = np.arange(4.0, 14.0, 0.01)
    fractions = []
    for seed in (1, 2, 3):
        motion = _stress(full_body, seed=seed, beyond_limits_rad=MARGIN_RAD)
        z = motion(t)[0]
        beyond = motion.beyond_limits(z)
        fractions.append(beyond[:, motion.joint_angles].mean())
        assert not beyond[:, ~motion.joint_angles].any()
        assert np.all(z >= motion.lower - MARGIN_RAD) and np.all(z <= motion.upper + MARGIN_RAD)
        inside = _stress(full_body, seed=seed)  # no margin: inside the URDF limits
        assert not inside.beyond_limits(inside(t)[0]).any()
    assert 0.02 < np.mean(fractions) < 0.08, fractions  # the suite's target: ≈ 4–6 %


def test_simulation_config_and_cli_wire_the_stress_motion(full_body: BodyModel) -> None:
    config = SimulationConfig(
        duration_s=0.2, still_s=0.1, motion_style="stress", speed_factor=2.0, beyond_limits_rad=0.3, amplitude_scale=0.5
    )
    motion = simulate_session(full_body, config).motion
    assert motion is not None and motion.style == "stress"
    assert (motion.speed_factor, motion.beyond_limits_rad, motion.amplitude_scale) == (2.0, 0.3, 0.5)
    with pytest.raises(ConfigError):
        simulate_session(full_body, SimulationConfig(duration_s=0.2, speed_factor=-1.0))
    args = build_parser().parse_args(
        ["simulate", "--out", "x", "--motion", "stress", "--speed-factor", "3", "--beyond-limits-deg", "20"]
    )
    assert (args.motion, args.speed_factor, args.beyond_limits_deg) == ("stress", 3.0, 20.0)


def test_perturbed_imus_are_20_to_60_degrees_and_2_to_4_cm_off(full_body: BodyModel) -> None:
    perturbed = stress.perturbed_imus(full_body, np.random.default_rng(0))
    for nominal, moved in zip(full_body.imus, perturbed, strict=True):
        assert 20.0 - 1e-9 <= rotation_angle_deg(nominal.rotation.T @ moved.rotation) <= 60.0 + 1e-9
        offset_m = float(np.linalg.norm(moved.position_m - nominal.position_m))
        assert 0.02 - 1e-12 <= offset_m <= 0.04 + 1e-12
        assert moved.cluster_m == nominal.cluster_m  # the cluster is fixed on the IMU case


def test_a_short_stress_case_runs_calibrates_and_scores() -> None:
    case = stress.StressCase("stress", default_model_file(), 2.0, 1)
    summary, rows = stress.run_case(case, duration_s=5.0)
    assert summary["beyond_limits_fraction"] > 0.0
    assert summary["beyond_limits_max_deg"] <= 20.0
    calibration = summary["calibration"]
    assert calibration["orientation_deg"] < 1.0 and calibration["position_mm"] < 3.0
    assert calibration["gyro_bias_rad_s"] < 0.005
    assert [r["method"] for r in rows] == list(stress.METHODS)
    by_method = {r["method"]: r for r in rows}
    for method in ("markers", "gyro", "full"):
        row = by_method[method]
        assert "error" not in row
        assert {"resets", "gated_markers", "gated_imu", "numerical_rejections"} <= set(row)
        assert math.isfinite(row["angle_deg"]) and row["samples"] > 100
    assert by_method["full"]["angle_deg"] < 2.0
    assert "resets" not in by_method["pipeline"] and by_method["pipeline"]["angle_deg"] < 2.0


def test_broad_table_skips_cleanly_without_the_data(tmp_path: Path) -> None:
    result = run_broad(True, tmp_path, tmp_path / "absent", trials=stress.BROAD_TRIALS)
    assert "skipped" in result and "02" in result["skipped"]
