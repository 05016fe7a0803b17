"""The IMU/segment check (pipeline/imu_check.py): the deferred, pairwise integration of the gyro
turns equals the product of each sample's rotation in stamp order; the fit of a turned mount."""

from __future__ import annotations

import numpy as np

from biomech_ekf.geometry import rotation_exp, rotation_log
from biomech_ekf.model.body_model import BodyModel
from biomech_ekf.pipeline.imu_check import _MAX_PENDING_STAMPS, ImuCheckConfig, ImuDisagreement, mount_turn


def _sequential_turns(count: int, samples: list[tuple[float, np.ndarray, np.ndarray]], interval_s: float) -> np.ndarray:
    """R ← R exp([½ (ω₋ + ω)]× dt) per sample (the trapezoid rule, ω₋ the IMU's previous sample), one
    at a time, dt = 0 where not in (0, interval_s]."""
    turns = np.tile(np.eye(3), (count, 1, 1))
    last = np.full(count, np.nan)
    previous = np.full((count, 3), np.nan)
    for stamp, imus, gyro in samples:
        for imu, rate in zip(imus, gyro, strict=True):
            dt = stamp - last[imu]
            dt = dt if np.isfinite(dt) and 0.0 < dt <= interval_s else 0.0
            mean = 0.5 * (previous[imu] + rate) if dt > 0.0 else rate
            last[imu], previous[imu] = stamp, rate
            turns[imu] = turns[imu] @ rotation_exp((mean * dt)[None])[0]
    return turns


def test_the_turns_are_each_imus_rotations_in_stamp_order(full_body_model: BodyModel) -> None:
    config = ImuCheckConfig()
    check = ImuDisagreement(full_body_model, config)
    count = len(full_body_model.imus)
    rng = np.random.default_rng(7)
    samples = []
    stamp = 0.0
    for step in range(2 * _MAX_PENDING_STAMPS + 37):  # folded twice on the way (bounded memory)
        stamp += 0.004 if step != 90 else 0.5  # one gap longer than interval_s: that sample's dt is 0
        imus = rng.permutation(count)[: rng.integers(1, count + 1)]  # unsynchronised: any subset, any order
        samples.append((stamp, imus, rng.normal(0.0, 3.0, (imus.size, 3))))
        check.add_imus(*samples[-1])
    assert len(check._pending) < _MAX_PENDING_STAMPS
    check._integrate()
    expected = _sequential_turns(count, samples, config.interval_s)
    np.testing.assert_allclose(check._imu_turn, expected, atol=1e-12)
    # the order matters by far more than rounding: the same samples in reverse order turn elsewhere
    reversed_order = _sequential_turns(count, [(-t, i[::-1], g[::-1]) for t, i, g in samples[::-1]], config.interval_s)
    assert np.abs(reversed_order - expected).max() > 1e-2


def test_the_rotation_log_inverts_the_exponential_below_pi() -> None:
    rng = np.random.default_rng(3)
    vectors = rng.normal(size=(200, 3))
    vectors *= (rng.uniform(0.0, 3.1, 200) / np.linalg.norm(vectors, axis=1))[:, None]
    vectors[:3] = [[0.0, 0.0, 0.0], [1e-9, 0.0, 0.0], [0.0, 0.0, 1e-5]]
    assert np.abs(rotation_log(rotation_exp(vectors)) - vectors).max() < 1e-9


def test_a_turned_mount_is_found_from_the_turns_and_a_healthy_one_is_not() -> None:
    """Segment turns φ_k = exp([δ]×) v_k for the IMU's turns v_k in the segment frame by its
    calibrated mount: the Gauss–Newton fit finds δ (30°) to 0.3° (the ridge's pull) and explains the
    turns; turns about one axis only leave the turn about that axis unseen, and the ridge keeps it at 0."""
    rng = np.random.default_rng(5)
    imu_turns = rng.normal(scale=0.5, size=(8, 3))
    delta = np.radians(30.0) * np.array([0.6, 0.8, 0.0])
    segment_turns = imu_turns @ rotation_exp(delta[None])[0].T
    found, before, after = mount_turn(segment_turns, imu_turns)
    assert np.degrees(np.linalg.norm(found - delta)) < 0.3
    assert after < 0.01 < 0.1 < before
    healthy, before, after = mount_turn(imu_turns + rng.normal(scale=0.01, size=imu_turns.shape), imu_turns)
    assert np.degrees(np.linalg.norm(healthy)) < 3.0 and after > 0.5 * before
    axis = np.array([0.0, 0.0, 1.0])
    about_z = rng.normal(scale=0.5, size=(8, 1)) * axis  # a hinge: every turn about z
    spun, _, _ = mount_turn(about_z @ rotation_exp(np.radians(20.0) * axis[None])[0].T, about_z)
    assert np.linalg.norm(spun) < 1e-9
